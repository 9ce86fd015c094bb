"""The discrete part of planning: IK branch, whole turns, the AZ/X/Y turntable and the azimuth
swing direction, scored cheaply on the reference's demand (1 Hz), and the composite references
(over the top, the other swing) that the optimiser starts from."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .errors import LimitError
from .fastplan import Grid, control_grid
from .mounts import EDGE_TOL_DEG, JointPath, Mount, x_axis_azimuth_for_beta
from .options import PlanOptions

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .windows import Timeline


@dataclass(frozen=True)
class Strategy:
    branch: str
    turns: tuple[int, ...]
    turntable_deg: float | None = None
    swing: str = "reference"              # "reference" | "other way"
    score: float = 0.0

    def describe(self) -> str:
        parts = [f"branch {self.branch}", f"turns {list(self.turns)}"]
        if self.turntable_deg is not None:
            parts.append(f"turntable {self.turntable_deg:.1f} deg")
        if self.swing != "reference":
            parts.append(f"azimuth swing: {self.swing}")
        return ", ".join(parts)


# the line of sight (N, 3) and its first and second time derivatives
LineOfSight = tuple[np.ndarray, np.ndarray, np.ndarray]
# a reference's joint angles, rates and accelerations (N, n_axes)
Reference = tuple[np.ndarray, np.ndarray, np.ndarray]
# (sort key, Strategy, mount, path, (q, v, a at 1 Hz, whether every test of the reference but the rate passes))
_Candidate = tuple[float, Strategy, Mount, JointPath, tuple[np.ndarray, np.ndarray, np.ndarray, bool]]


def _los(pass_: Pass | CircularPass, t: np.ndarray) -> LineOfSight:
    return pass_.los_derivatives(t)



def pass_grid(pass_: Pass | CircularPass, options: PlanOptions, tl: Timeline | None = None,
               los: LineOfSight | None = None) -> Grid:
    """The baselines' grid: from AOS at the controller rate to the last whole step before LOS, with
    the line of sight and its derivatives there (taken from the plan's time line ``tl`` and its
    ``los`` where that holds the same instants; else :func:`fastplan.control_grid`)."""
    t = np.arange(int(math.floor(float(pass_.duration_s) * options.rate_hz + 1e-9)) + 1) / options.rate_hz
    if tl is not None and los is not None:
        k = np.flatnonzero(tl.in_pass)
        if k.size == t.size and np.array_equal(tl.t_s[k], t):
            u, ud, udd = los
            return t, u[k], ud[k], udd[k]
    return control_grid(pass_, options.rate_hz)


def _reference(mount: Mount, path: JointPath, ud: np.ndarray, udd: np.ndarray) -> Reference:
    v, a = mount.rates(path.q_deg, ud, udd)
    return path.q_deg, v, a


def _excess(mount: Mount, t: np.ndarray, v: np.ndarray, a: np.ndarray, moving: Sequence[int],
            q: np.ndarray | None = None, rate: bool = True) -> tuple[np.ndarray, float]:
    """Samples where the reference needs more than a limit, and a cheap score of by how much.

    Uses the same tests as ``validate_setpoints``: rate (unless ``rate`` is False), acceleration,
    forward-difference jerk and (given q) continuity, which also flags a jump of the IK path (a
    zenith crossed exactly).
    """
    over, score, _ = _excess_parts(mount, t, v, a, moving, q, rate)
    return over, score


def _excess_parts(mount: Mount, t: np.ndarray, v: np.ndarray, a: np.ndarray, moving: Sequence[int],
                  q: np.ndarray | None = None, rate: bool = True) -> tuple[np.ndarray, float, bool]:
    """``_excess``, and whether every test but the rate passes (its part of the score is zero)."""
    n = t.size
    dt = np.diff(t)
    over = np.zeros(n, bool)
    score = 0.0
    others_fit = True
    for i in moving:
        ax = mount.axes[i]
        vi = np.nan_to_num(v[:, i], nan=np.inf)
        ai = np.nan_to_num(a[:, i], nan=np.inf)
        ratios = [np.abs(vi) / ax.max_rate_deg_s] if rate else []
        ratios.append(np.abs(ai) / ax.max_accel_deg_s2)
        if n > 1:
            with np.errstate(invalid="ignore"):
                jerk = np.abs(np.diff(ai)) / dt / ax.max_jerk_deg_s3
            ratios.append(np.r_[jerk, 0.0])
            ratios.append(np.r_[0.0, jerk])
            if q is not None:
                with np.errstate(invalid="ignore"):
                    dq = np.abs(np.diff(q[:, i]) - vi[:-1] * dt - ai[:-1] * dt ** 2 / 2) / (
                        ax.max_jerk_deg_s3 * dt ** 3 / 6)
                ratios.append(np.r_[dq, 0.0])
                ratios.append(np.r_[0.0, dq])
        # all ratios of the axis in one array (each row's sum is the sum it had alone)
        r = np.nan_to_num(np.stack(ratios), nan=np.inf)
        over |= np.any(r > 1.0, axis=0)
        parts = np.sum(np.minimum(np.maximum(r - 1.0, 0.0), 1e3), axis=1)
        for part in parts.tolist():
            score += part
        others_fit = others_fit and not np.any(parts[1 if rate else 0:])
    return over, score, others_fit


def _moving(mount: Mount) -> list[int]:
    return [1, 2] if mount.type == "azxy" else list(range(mount.n_axes))


def needs_reshaping_at_rates(pass_: Pass | CircularPass, mount: Mount, rates_deg_s: Iterable[float],
                             los: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                             paths: Sequence[JointPath] | None = None) -> list[bool]:
    """For each max rate (applied to every axis; acceleration and jerk as in ``mount``): does the
    best discrete strategy still exceed a limit?

    The reference's demand is computed once: per candidate, the tests that do not involve the
    rate (acceleration, jerk, continuity) and the peak rate; a candidate fits at rate r when the
    former pass and peak / r <= 1 (the same division ``_excess`` makes, so the answer is the one
    a mount built with that rate gets). ``los`` = (t, u, ud, udd) at 1 Hz, as ``pass_`` gives it,
    lets a caller that classifies one pass for many mounts propagate it once, and ``paths``
    (``mount.fitting_paths`` of its line of sight, not for AZ/X/Y) reuse the paths it has.
    """
    if los is None:
        t = pass_.sample_times_s(1.0)
        los = (t, *_los(pass_, t))
    t = los[0]
    demand = []
    for _, _, m, _, (q, v, a, others_fit) in _candidates(*los, pass_, mount, paths):
        moving = _moving(m)
        peak = float(np.max(np.abs(np.nan_to_num(v[:, moving], nan=np.inf))))
        demand.append((others_fit, peak))
    return [not any(ok and peak / float(r) <= 1.0 for ok, peak in demand) for r in rates_deg_s]


def choose_strategies(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions | None = None
                      ) -> list[tuple[Strategy, Mount, JointPath]]:
    """All discrete candidates that fit the position limits, best (lowest score) first.

    With ``options.start_state`` after AOS (a plan that starts mid-pass, from where the mount is),
    the candidates are made and scored on the rest of the pass, from the start state's instant:
    their whole turns then count from the same first sample as the plan's own path (``_path_at``
    on the plan's time line, which starts there; counted from AOS, a pass whose azimuth crosses
    +-180 deg between AOS and the start would be planned a turn away from the mount), and the
    candidates the mount can slew to soonest (within ``NEAR_SLEW_S``) come first: the same
    pointing a turn further round, or the other branch, would cost the slew in pointing error."""
    state = getattr(options, "start_state", None) if options is not None else None
    t = pass_.sample_times_s(1.0)
    if state is None:
        return [(s, m, p) for _, s, m, p, _ in _candidates(t, *_los(pass_, t), pass_, mount)]
    t0 = float(state.t_from_aos_s)
    if t0 > 0.0:
        t = np.r_[t0, t[t > t0 + 0.5]]
    cands = _candidates(t, *_los(pass_, t), pass_, mount)
    k = int(np.searchsorted(t, max(t0, 0.0) - 1e-9))
    slew = [_slew_s(m, state.q_deg, p.q_deg[min(k, len(t) - 1)]) for _, _, m, p, _ in cands]
    near = min(slew) + NEAR_SLEW_S
    order = sorted(range(len(cands)), key=lambda i: (slew[i] > near, slew[i] if slew[i] > near else 0.0, i))
    return [cands[i][1:4] for i in order]


NEAR_SLEW_S = 2.0       # slews this much longer than the shortest one count as near, ranked by score


def _slew_s(m: Mount, q_from: ArrayLike, q_to: ArrayLike) -> float:
    """A lower bound of the time to slew between two joint positions (per axis: the distance at
    the top rate plus the time to reach it; the turntable of AZ/X/Y counts too)."""
    d = np.abs(np.asarray(q_to, float) - np.asarray(q_from, float)[:m.n_axes])
    return float(max(di / ax.max_rate_deg_s + ax.max_rate_deg_s / ax.max_accel_deg_s2 * (di > 1e-9)
                     for di, ax in zip(d, m.axes)))


def _candidates(t: np.ndarray, u: np.ndarray, ud: np.ndarray, udd: np.ndarray, pass_: Pass | CircularPass,
                mount: Mount, paths: Sequence[JointPath] | None = None) -> list[_Candidate]:
    """(sort key, Strategy, mount, path, (q, v, a at 1 Hz, whether every test of the reference but
    the rate passes)) for every candidate, best first."""
    cands: list[_Candidate] = []
    variants: list[tuple[float | None, Mount]]
    if mount.type == "azxy":
        variants = [(x_axis_azimuth_for_beta(pass_, beta), mount) for beta in (0, 30, 60, 90, 120, 150)]
    else:
        variants = [(None, mount)]
    for turntable, m in variants:
        for path in (paths if paths is not None and turntable is None else m.fitting_paths(u, turntable)):
            if turntable is not None:
                lo, hi = m.axes[0].min_deg, m.axes[0].max_deg
                k = math.ceil((lo - turntable) / 360.0)
                if turntable + 360 * k > hi:
                    continue
                path = JointPath(path.q_deg.copy(), path.branch, path.turns)
                path.q_deg[:, 0] = turntable + 360 * k
            q, v, a = _reference(m, path, ud, udd)
            _, score, others_fit = _excess_parts(m, t, v, a, _moving(m), q)
            travel = float(np.sum(np.abs(np.diff(q, axis=0))))
            cands.append((score + 1e-6 * travel, Strategy(path.branch, path.turns,
                                                          None if turntable is None else float(path.q_deg[0, 0]),
                                                          "reference", score), m, path, (q, v, a, others_fit)))
    if not cands:
        raise LimitError(f"no branch, turn or turntable setting keeps this pass inside the travel of mount "
                         f"{mount.name or mount.type}" + travel_hint(mount))
    cands.sort(key=lambda c: c[0])
    return cands


def _over_the_top(m: Mount, u: np.ndarray, path: JointPath, strategy: Strategy) -> tuple[Strategy, JointPath] | None:
    """For a flip-capable AZ/EL: the normal branch up to culmination, the flipped one after it
    (the dish goes over the top instead of swinging its azimuth). The switch is a jump the
    optimiser smooths out; the variant is offered only if it fits the travel."""
    if m.type != "azel" or m.axes[1].max_deg <= 90.0 or strategy.branch != "normal":
        return None
    k = int(np.argmax(u[:, 2]))
    flip = np.degrees(np.unwrap(np.radians(m.inverse(u, "flip")), axis=0))
    q = path.q_deg.copy()
    shift = 360.0 * np.round((q[k - 1 if k else 0, 0] - flip[k, 0]) / 360.0)
    q[k:, 0] = flip[k:, 0] + shift
    q[k:, 1] = flip[k:, 1]
    ax = m.axes[0]
    if q[:, 0].min() < ax.min_deg - 1e-9 or q[:, 0].max() > ax.max_deg + 1e-9:
        return None
    return Strategy("normal>flip", strategy.turns, None, "over the top", strategy.score), JointPath(q, "normal>flip",
                                                                                                     path.turns)


def _other_swing(path: JointPath, mount: Mount, over: np.ndarray) -> JointPath | None:
    """The reference with the azimuth swing of each large keyhole taken the other way round: the
    part after the middle of the keyhole shifted by a turn, then the whole path shifted by whole
    turns (as ``Mount.fitting_paths`` does) to fit the travel, the shift with the most room. None
    when no swing is large or no shift fits."""
    if mount.type != "azel" or not over.any():
        return None
    q = path.q_deg.copy()
    ax = mount.axes[0]
    edges = np.diff(np.r_[0, over.astype(np.int8), 0])
    changed = False
    for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
        swing = q[e, 0] - q[s, 0]
        if abs(swing) < 90.0:
            continue
        mid = (s + e) // 2 + 1
        q[mid:, 0] -= 360.0 * np.sign(swing)
        changed = True
    if not changed:
        return None
    lo, hi = float(q[:, 0].min()), float(q[:, 0].max())
    room = {k: min(lo + 360.0 * k - ax.min_deg, ax.max_deg - hi - 360.0 * k) for k in range(-3, 4)}
    fits = [k for k, r in room.items() if r >= -EDGE_TOL_DEG]
    if not fits:
        return None
    k = max(fits, key=lambda k: room[k])
    q[:, 0] += 360.0 * k
    return JointPath(mount._clip(q), path.branch, path.turns)


def _path_at(m: Mount, u: np.ndarray, strategy: Strategy, turntable: float | None) -> JointPath:
    q = np.degrees(np.unwrap(np.radians(m.inverse(u, strategy.branch, turntable)), axis=0))
    q += 360.0 * np.array(strategy.turns)
    if turntable is not None:
        q[:, 0] = turntable
    return JointPath(m._clip(q), strategy.branch, strategy.turns)


def travel_hint(mount: Mount) -> str:
    """Why a pass that fits the geometric travel may not fit this one: a pointing model moves the
    joints off the geometric angles (an index error on an axis that ends at the horizon takes a pass
    down to 0 deg beyond its end stop)."""
    pm = getattr(mount, "pointing_model", None)
    if pm is None or not any(abs(v) > 0 for v in pm.values_deg):
        return ""
    largest = max(abs(v) for v in pm.values_deg)
    return (f" with its [pointing_model] (terms up to {largest:g} deg move the joints off the geometric angles: "
            f"a pass to the horizon on an axis that ends there goes beyond its end stop; widen the travel by "
            f"the model's terms, or plan from --min-elevation 1)")
