"""Command schedules for on-off controllers: which target to send when.

An on-off controller (``planner.controller``) runs each motor at one speed until the axis is at
its target. Streaming it 10 Hz setpoints starts and stops the motors all the time; what it needs
is a **schedule**: a few commands, each at a time and with a target chosen so that the fixed-
speed motion that follows keeps the pointing error small, within the shortest command interval
and the most motor starts a minute. ``plan_schedule(pass_, mount, options)`` builds one:

1. References: the discrete strategies of the servo planner (IK branch, whole azimuth turns;
   ``plan.choose_strategies``), and for a keyhole the azimuth swing taken the other way round and
   the flip over the top, as the servo plan tries them.
2. A tube per axis: an error bound e_i(t) on that axis's share of the pointing error is a band
   around the reference of half-width e_i / |J_i| (|J_i| the pointing change per unit of joint
   angle: cos(elevation) for azimuth), clipped to the travel, then tightened backward at the
   axis's speed (a point of the band from which the rest of the band cannot be followed at that
   speed is removed). Near the zenith the azimuth band is wide but tightening moves its
   constraint earlier: the azimuth swing starts early, on the side the reference chose.
3. Greedy holds in the tube: the axis holds a target level as long as it stays in the band,
   then, at the latest instant of the planning grid (0.25 s) that keeps the transit inside the
   band, is sent to the level (on the resolution grid, beyond the dead band) that it can then
   hold longest: it leads the satellite by about the band's width. The axes are planned in turn;
   a later axis departs only with an earlier one's command or at least the shortest command
   interval away from it (one command carries both targets), and a start that would exceed the
   starts a minute makes the bound infeasible.
4. The bound: the tracking tolerance (the controller's ``tracking_tolerance_deg``, by default its
   dead band + resolution; ``options.tolerance_deg`` if larger), split over the axes at each time
   as the cube root of their pointing rates (the split with the fewest starts), never narrower
   than a step the controller can make; where that tube is empty (a keyhole), the bound of the
   axis is raised there, and only there (the region padded by KEYHOLE_PAD_S, 3 and 9 times that
   if the swing needs more room; grown around the samples where the greedy fails, tried at the
   level the whole pass needs, when a start or command-interval limit is what fails; the whole
   pass as a last resort), to the smallest
   value (bisection) at which the greedy schedule exists. Outside it the tolerance holds.
   Then each axis is planned again in what the others' simulated motion leaves of the combined
   bound (``_share_what_is_left``), kept when that makes fewer motor starts.
5. The commands are run on the controller model (``controller.simulate``): the simulated
   pointing error, motor starts and command count are what is reported, for the schedule and
   for the baselines on the same model (Gpredict: 1 s cycle, 5 deg threshold against the
   read-back position, and its lead, the satellite's position where it is about to leave the
   threshold; SatNOGS: 3 s cycle, 4 deg threshold against the last target sent; a plain command
   every second). All start pre-positioned at rest; motor starts are counted from AOS by one
   function, ``motor_starts_from_aos``, for the plan and every baseline.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .baselines import satnogs_flip_applies
from .controller import OnOffController, OnOffMotion, simulate
from .errors import LimitError
from .mounts import JointPath, Mount, pointing_error_deg
from .slew import Slew

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .options import PlanOptions
    from .strategy import Strategy

GRID_MAX_S = 0.25            # planning grid: the command interval divided into steps no longer than this
PREPOSITION_MARGIN_S = 5.0   # the pre-position command arrives this long before AOS
SHARE_WINDOW_S = 30.0       # the tolerance's split over the axes follows their rates smoothed over this
KEYHOLE_PAD_S = 10.0         # a raised bound reaches this far past the samples whose tube is empty
_MAX_LEVELS = 720            # target levels tried per move
GROW_STEPS = 40              # a raise grows around a failing sample at most this many times

# one axis's holds: (the first level, the grid indices it departs at, the levels it moves to)
_Holds = tuple[float, list[int], list[float]]
# _axis_schedule's result: the holds, the error bound (N,) and where it was raised (N,)
_AxisSchedule = tuple[float, list[int], list[float], np.ndarray, np.ndarray]


class _Infeasible(Exception):
    def __init__(self, index: int):
        super().__init__(index)
        self.index = index


@dataclass(frozen=True)
class OnOffRun:
    """Commands (t_s from AOS, targets (M, n)) and their simulated motion and pointing error."""

    name: str
    cmd_t_s: np.ndarray
    cmd_q_deg: np.ndarray
    t_s: np.ndarray
    q_deg: np.ndarray
    rate_deg_s: np.ndarray
    error_deg: np.ndarray
    starts: tuple[int, ...]
    started: np.ndarray
    branch: str = "normal"

    @property
    def motor_starts(self) -> int:
        return int(sum(self.starts))

    @property
    def accel_deg_s2(self) -> np.ndarray:
        return np.zeros_like(self.q_deg)

    def metrics(self, tolerance_deg: float) -> dict:
        dt = np.gradient(self.t_s) if self.t_s.size > 1 else np.ones(1)
        return {"max_error_deg": float(np.max(self.error_deg)), "mean_error_deg": float(np.mean(self.error_deg)),
                "time_above_tolerance_s": float(np.sum(dt[self.error_deg > tolerance_deg])),
                "tolerance_deg": float(tolerance_deg), "motor_starts": self.motor_starts,
                "motor_starts_per_axis": list(self.starts), "commands": int(self.cmd_t_s.size)}


@dataclass(frozen=True)
class SchedulePlan:
    """A planned command schedule, shaped like ``plan.Plan`` where the two meet (the job, the
    summary, the link budget): ``t_s``, ``q_deg``, ``error_deg`` are the simulated motion on the
    controller grid. ``commands_t_s`` / ``commands_q_deg`` are what is sent (the first is the
    pre-position, before AOS)."""

    pass_: Pass | CircularPass
    mount: Mount
    strategy: Strategy
    options: PlanOptions
    t_s: np.ndarray
    q_deg: np.ndarray
    rate_deg_s: np.ndarray
    los_enu: np.ndarray
    error_deg: np.ndarray
    reference_q_deg: np.ndarray
    commands_t_s: np.ndarray
    commands_q_deg: np.ndarray
    commands_started: np.ndarray
    starts: tuple[int, ...]
    windows: tuple
    baselines: dict
    slew: Slew
    solve_time_s: float
    tolerance_deg: float
    bound_deg: np.ndarray
    notes: tuple[str, ...] = field(default=())
    kind: str = "schedule"

    @property
    def accel_deg_s2(self) -> np.ndarray:
        return np.zeros_like(self.q_deg)

    @property
    def needs_reshaping(self) -> bool:
        return bool(self.windows)

    @property
    def status(self) -> str:
        return "ok"

    shipped = "plan"             # a schedule is never replaced by a baseline (they are reported beside it)
    status_reason = ""

    @property
    def motion_start_s(self) -> float:
        """The pre-position command's time: the mount is on its target, at rest, from there."""
        return float(self.commands_t_s[0])

    @property
    def motion_end_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def motor_starts(self) -> int:
        return int(sum(self.starts))

    def run(self) -> OnOffRun:
        return OnOffRun("plan", self.commands_t_s[1:], self.commands_q_deg[1:], self.t_s, self.q_deg,
                        self.rate_deg_s, self.error_deg, self.starts, self.commands_started[1:],
                        self.strategy.branch)

    def tracked(self) -> OnOffRun:
        return self.run()

    def metrics(self) -> dict:
        out = self.run().metrics(self.tolerance_deg)
        out["commands"] = int(self.commands_t_s.size)      # with the pre-position
        return out


def schedule_tolerance_deg(controller: OnOffController, options: PlanOptions) -> float:
    """The tracking tolerance: the controller's ``tracking_tolerance_deg`` if set, else what it
    can hold, its dead band plus its resolution (or the pointing requirement, if larger)."""
    own = controller.tracking_tolerance_deg or controller.dead_band_deg + controller.resolution_deg
    return max(float(options.tolerance_deg), own)


def crosses_keyhole(pass_: Pass | CircularPass, mount: Mount) -> bool:
    """For an on-off mount: True when no discrete strategy's plain reference (branch, whole turns)
    stays within the controller's fixed speeds (acceleration and jerk mean nothing to it)."""
    from .strategy import choose_strategies
    t = pass_.sample_times_s(1.0)
    _, ud, _ = pass_.los_derivatives(t)
    if mount.controller is None:
        raise ValueError(f"mount {mount.name or mount.type!r} has no on-off [controller]")
    speed = np.array(mount.controller.speed_deg_s)
    for _, m, path in choose_strategies(pass_, mount):
        v = m.joint_rates(path.q_deg, ud)
        if np.all(np.nanmax(np.abs(np.nan_to_num(v, nan=np.inf)), axis=0) <= speed):
            return False
    return True


# ---- the tube and the greedy holds ------------------------------------------------------------

def _tighten(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray]:
    """Backward tightening at speed v: hi'(t) = min_{s>=t} hi(s) + v (s - t), lo' likewise."""
    hi2 = np.minimum.accumulate((hi + v * t)[::-1])[::-1] - v * t
    lo2 = np.maximum.accumulate((lo - v * t)[::-1])[::-1] + v * t
    return lo2, hi2


class _Tube:
    def __init__(self, t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        self.t, self.lo, self.hi, self.n = t, lo, hi, t.size

    def exits(self, levels: ArrayLike, starts: ArrayLike) -> np.ndarray:
        """First index >= starts[c] where levels[c] leaves the tube (n if never)."""
        levels = np.asarray(levels, float)
        starts = np.asarray(starts, int)
        out = np.full(levels.size, self.n)
        pending = starts < self.n
        lo_i = int(starts.min()) if starts.size else self.n
        width = 256
        while pending.any() and lo_i < self.n:
            hi_i = min(self.n, lo_i + width)
            idx = np.flatnonzero(pending)
            lv = levels[idx, None]
            cols = np.arange(lo_i, hi_i)
            bad = ((lv < self.lo[lo_i:hi_i] - 1e-9) | (lv > self.hi[lo_i:hi_i] + 1e-9)) & \
                  (cols[None, :] >= starts[idx, None])
            hit = bad.any(axis=1)
            out[idx[hit]] = lo_i + bad[hit].argmax(axis=1)
            pending[idx[hit]] = False
            lo_i = hi_i
            width *= 2
        return out


def _greedy(tube: _Tube, v: float, res: float, dead: float, step: int, max_per_min: float,
            blocked: np.ndarray | None = None) -> _Holds:
    """Hold levels and departures (grid indices at least ``step`` apart, none where ``blocked``:
    within a command interval of another axis's command) for one axis, or raise _Infeasible naming
    the sample where it fails."""
    t, lo, hi, n = tube.t, tube.lo, tube.hi, tube.n
    h = float(t[1] - t[0])
    res_eff = res if res > 0 else 0.01
    k0, k1 = math.ceil(lo[0] / res_eff - 1e-9), math.floor(hi[0] / res_eff + 1e-9)
    if k1 < k0:
        raise _Infeasible(0)
    cand = np.arange(k0, k1 + 1) * res_eff
    ex = tube.exits(cand, np.zeros(cand.size, int))
    best = np.flatnonzero(ex == ex.max())
    mid = 0.5 * (lo[0] + hi[0])
    a0 = float(cand[best[np.argmin(np.abs(cand[best] - mid))]])
    a, s = a0, 0
    deps: list[int] = []
    levels: list[float] = []
    kmin = int(math.floor(dead / res_eff + 1e-9)) + 1
    while True:
        e = int(tube.exits([a], [s])[0])
        if e >= n:
            break
        sg = 1.0 if a < lo[e] else -1.0
        d_latest = e - 1
        d_min = max(s, deps[-1] + step if deps else 0)
        if d_latest < d_min:
            raise _Infeasible(e)
        chosen: tuple[int, float, int] | None = None
        for d in range(d_latest, max(d_min, d_latest - 8 * step) - 1, -1):
            if blocked is not None and blocked[d]:
                continue
            if sum(1 for x in deps if t[x] > t[d] - 60.0) >= max_per_min:
                break                                  # earlier departures only have more starts in their minute
            far = float(np.max(hi[d:min(n, d + 1200)])) - a if sg > 0 else a - float(np.min(lo[d:min(n, d + 1200)]))
            kmax = min(kmin + _MAX_LEVELS, int(math.ceil(far / res_eff)) + 1)
            if kmax < kmin:
                continue
            ks = np.arange(kmin, kmax + 1)
            dist = ks * res_eff
            bs = a + sg * dist
            n_tr = np.ceil(dist / (v * h) - 1e-9).astype(int)
            j = np.arange(int(n_tr.max()) + 1)
            idx = np.minimum(d + j, n - 1)
            pos = a + sg * np.minimum(v * (t[idx] - t[d])[None, :], dist[:, None])
            inside = (pos >= lo[idx] - 1e-9) & (pos <= hi[idx] + 1e-9)
            ok = np.all(inside | (j[None, :] > n_tr[:, None]) | (d + j[None, :] >= n), axis=1)
            if not ok.any():
                continue
            arr = np.minimum(d + n_tr[ok], n)
            ex = tube.exits(bs[ok], arr)
            pick = int(np.flatnonzero(ex == ex.max())[0])          # the longest hold, the shortest move
            chosen = (d, float(bs[ok][pick]), int(arr[pick]))
            break
        if chosen is None:
            raise _Infeasible(e)
        d, a, s = chosen
        deps.append(d)
        levels.append(a)
        if s >= n:
            break
    return a0, deps, levels


def _axis_schedule(t: np.ndarray, q_ref: np.ndarray, scale: np.ndarray, v: float, c: OnOffController, step: int,
                   travel: tuple[float, float], floor_deg: ArrayLike, blocked: np.ndarray | None = None
                   ) -> _AxisSchedule:
    """Greedy holds for one axis with the bound raised only where the floor's tube is empty.
    Returns (a0, departures, levels, bound (N,), raised mask)."""
    n = t.size

    def attempt(bound: np.ndarray) -> _Holds:
        half = np.minimum(bound * scale, 360.0)
        lo, hi = _tighten(t, np.maximum(q_ref - half, travel[0]), np.minimum(q_ref + half, travel[1]), v)
        empty = lo > hi + 1e-9
        if empty.any():
            raise _Infeasible(int(np.flatnonzero(empty)[0]))
        return _greedy(_Tube(t, lo, hi), v, c.resolution_deg, c.dead_band_deg, step, c.max_motor_starts_per_min,
                       blocked)

    floor_deg = np.broadcast_to(np.asarray(floor_deg, float), (n,))
    floor = floor_deg.copy()
    try:
        return (*attempt(floor), floor, np.zeros(n, bool))
    except _Infeasible:
        pass
    half = np.minimum(floor * scale, 360.0)
    lo, hi = _tighten(t, np.maximum(q_ref - half, travel[0]), np.minimum(q_ref + half, travel[1]), v)
    empty = lo > hi + 1e-9
    regions: list[np.ndarray] = []
    if empty.any():
        # the region whose tube is empty, padded by KEYHOLE_PAD_S, then 3 and 9 times that if the
        # schedule needs more room around it (the swing starts earlier), the whole pass last
        for pad_s in KEYHOLE_PAD_S * np.array([1.0, 3.0, 9.0]):
            pad = int(math.ceil(pad_s / (t[1] - t[0])))
            regions.append(np.convolve(empty.astype(float), np.ones(2 * pad + 1), mode="same") > 0)
    def raised_in(mask: np.ndarray) -> _AxisSchedule | None:
        """The smallest raise (bisection) inside mask at which the greedy schedule exists, or None."""
        e_hi = float(np.max(floor_deg)) * 1.5
        result: _Holds | None = None
        while e_hi <= 90.0:
            try:
                result = attempt(np.where(mask, np.maximum(e_hi, floor_deg), floor_deg))
                break
            except _Infeasible:
                e_hi *= 1.6
        if result is None:
            return None
        e_lo = float(np.min(floor_deg[mask]))
        for _ in range(10):
            if e_hi - e_lo < 0.01 * e_hi:
                break
            mid = 0.5 * (e_lo + e_hi)
            try:
                result = attempt(np.where(mask, np.maximum(mid, floor_deg), floor_deg))
                e_hi = mid
            except _Infeasible:
                e_lo = mid
        bound = np.where(mask, np.maximum(e_hi, floor_deg), floor_deg)
        return (*result, bound, bound > floor_deg + 1e-9)          # where it was raised

    # the bound is raised only around the keyhole (the region whose tube is empty, padded): outside
    # it the tolerance holds. Spending the keyhole's error along the whole pass would save motor
    # starts but keep the antenna off the satellite for minutes (204 of 654 s above 2 deg on the
    # default pass). Where the greedy fails with a non-empty tube (a start or command-interval
    # limit), the region grows around the samples where it fails; the whole pass is the last resort
    for mask in regions:
        out = raised_in(mask)
        if out is not None:
            return out
    whole = raised_in(np.ones(n, bool))
    if whole is None:
        raise LimitError(f"no command schedule keeps the axis within 90 deg of the reference under the controller's "
                         f"limits (speed {v:g} deg/s, {c.max_motor_starts_per_min:g} starts a minute)")
    # grow at the level the whole pass needs (at least 4 x the floor): then a failure is the region's
    # width, not a level below what the keyhole needs (at 4 x the floor, a slow SPID's 17.6 deg
    # keyhole grew every region to the whole pass: 17.5 deg off for all 654 s of an ISS pass)
    level = max(float(np.max(floor_deg)) * 4.0, float(np.max(whole[-2])))
    pad = int(math.ceil(KEYHOLE_PAD_S / (t[1] - t[0])))
    mask = (regions[0] if regions else np.zeros(n, bool)).copy()
    for _ in range(GROW_STEPS):
        try:
            attempt(np.where(mask, np.maximum(level, floor_deg), floor_deg))
        except _Infeasible as exc:
            i = min(max(exc.index, 0), n - 1)
            grown = mask.copy()
            grown[max(0, i - pad):i + pad + 1] = True
            if np.array_equal(grown, mask):             # fails inside the region: widen all of it
                grown = np.convolve(mask.astype(float), np.ones(2 * pad + 1), mode="same") > 0
            mask = grown
            continue
        out = raised_in(mask)
        if out is not None:
            return out
        break
    return whole


def _share_what_is_left(m: Mount, c: OnOffController, t: np.ndarray, u: np.ndarray, q_ref: np.ndarray,
                        norms: np.ndarray, moving: list[int], step: int, per_axis: list[_Holds],
                        bounds: list[np.ndarray], budget: np.ndarray, blocked_by: Callable[[list[_Holds]], np.ndarray],
                        rounds: int = 3) -> list[_Holds]:
    """Each axis again, in turn, with what the others' actual motion leaves of the combined bound.

    The split of the bound over the axes (``shares``) is what each axis may use at worst; the
    schedule of the others uses less most of the time (an axis that has just arrived is close
    to its reference). Re-planned in a band of sqrt(budget^2 - the others' simulated deviation^2)
    (linearised), an axis needs fewer motor starts. A re-plan is kept when the simulated motion
    (the controller model on the planning grid) makes fewer starts and its exact pointing error
    exceeds the combined bound by no more than before; never where it would raise a bound."""
    def simulated(sched: list[_Holds]) -> tuple[np.ndarray, float, tuple[int, ...]]:
        a0, ct, cq = _merge(t, m.n_axes, moving, c.quantise(q_ref[0]), sched)
        motion = simulate(c, a0, ct, cq, t)
        dev = np.abs(motion.q_deg[:, moving] - q_ref[:, moving]) * norms[:, moving]
        err = pointing_error_deg(m.forward(motion.q_deg), u)
        return dev, float(np.max(err - budget)), motor_starts_from_aos(motion)

    if len(moving) < 2:
        return per_axis
    per_axis = list(per_axis)
    dev, excess, starts = simulated(per_axis)
    for _ in range(rounds):
        improved = False
        for j, i in enumerate(moving):
            others = np.sum(np.square(np.delete(dev, j, axis=1)), axis=1)
            wider = np.maximum(bounds[j], np.sqrt(np.maximum(budget ** 2 - others, 0.0)))
            ax = m.axes[i]
            try:
                a0_j, deps, levels, _, mask = _axis_schedule(t, q_ref[:, i], 1.0 / np.maximum(norms[:, i], 1e-3),
                                                             c.speed_deg_s[i], c, step, (ax.min_deg, ax.max_deg),
                                                             wider, blocked_by(per_axis[:j] + per_axis[j + 1:]))
            except LimitError:
                continue
            if mask.any():
                continue
            trial = per_axis[:j] + [(a0_j, deps, levels)] + per_axis[j + 1:]
            dev2, excess2, starts2 = simulated(trial)
            if sum(starts2) < sum(starts) and excess2 <= max(excess, 0.0) + 1e-6:
                per_axis, dev, excess, starts, improved = trial, dev2, excess2, starts2, True
        if not improved:
            break
    return per_axis


def _merge(t: np.ndarray, n_axes: int, moving: Sequence[int], fixed_q: ArrayLike,
           per_axis: Sequence[_Holds]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-axis (a0, departures, levels) -> command times and targets (both axes in each)."""
    a0 = np.array(fixed_q, float)
    events: dict[int, dict[int, float]] = {}
    for i, (start, deps, levels) in zip(moving, per_axis):
        a0[i] = start
        for d, b in zip(deps, levels):
            events.setdefault(int(d), {})[i] = b
    times: list[float] = []
    targets: list[np.ndarray] = []
    current = a0.copy()
    for d in sorted(events):
        for i, b in events[d].items():
            current[i] = b
        times.append(float(t[d]))
        targets.append(current.copy())
    return a0, np.array(times), np.array(targets).reshape(len(times), n_axes)


def motor_starts_from_aos(motion: OnOffMotion) -> tuple[int, ...]:
    """Motor starts per axis of a simulated motion (``controller.simulate``), counted from AOS
    (t_s >= 0: a pre-position before AOS is not the pass's). The one count used for the schedule
    and for every baseline."""
    return tuple(int(sum(1 for s in st if s >= -1e-9)) for st in motion.start_times_s)


def _run(name: str, c: OnOffController, q0: np.ndarray, cmd_t: ArrayLike, cmd_q: ArrayLike, t_ctrl: np.ndarray,
         mount: Mount, los: np.ndarray, branch: str = "normal") -> OnOffRun:
    motion = simulate(c, q0, cmd_t, cmd_q, t_ctrl)
    err = pointing_error_deg(mount.forward(motion.q_deg), los)
    starts = motor_starts_from_aos(motion)
    return OnOffRun(name, np.asarray(cmd_t, float), np.asarray(cmd_q, float).reshape(-1, len(q0)), motion.t_s,
                    motion.q_deg, motion.rate_deg_s, err, starts, motion.started, branch)


# ---- baselines on the controller model ----------------------------------------------------------

def _interp(t_ref: np.ndarray, q_ref: np.ndarray, t: np.ndarray | Sequence[float]) -> np.ndarray:
    return np.column_stack([np.interp(t, t_ref, q_ref[:, i]) for i in range(q_ref.shape[1])])


def gpredict_commands(t_ref: np.ndarray, q_ref: np.ndarray, c: OnOffController, q0: np.ndarray, cycle_s: float = 1.0,
                      threshold_deg: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Gpredict's rotator controller: every cycle, when the read-back position is more than the
    threshold from the satellite on either axis, send the satellite's position at the latest
    time it is still within the threshold of where it is now (found by halving steps down to a
    quarter cycle, as Gpredict does: its lead). The read-back is simulated on the same model."""
    from .controller import OnOffAxes
    axes = OnOffAxes(c, q0, 0.0)
    t_end = float(t_ref[-1])
    times: list[float] = []
    targets: list[np.ndarray] = []
    for t in np.arange(0.0, t_end + 1e-9, cycle_s):
        axes.advance(t)
        read = c.quantise(axes.q)
        now = _interp(t_ref, q_ref, [t])[0]
        if not np.any(np.abs(now - read) > threshold_deg):
            continue
        delta = t_end - t
        step_s = max(delta / 2.0, cycle_s)
        fut = now
        while step_s > cycle_s / 4.0:
            tf = t + delta
            fut = _interp(t_ref, q_ref, [min(max(tf, 0.0), t_end)])[0]
            if tf > t_end or tf < 0.0 or np.any(np.abs(fut - now) > threshold_deg):
                delta -= step_s
            else:
                delta += step_s
            step_s /= 2.0
        axes.command(t, fut)
        times.append(t)
        targets.append(fut)
    return np.array(times), np.array(targets).reshape(len(times), q_ref.shape[1])


def satnogs_commands(t_ref: np.ndarray, q_ref: np.ndarray, cycle_s: float = 3.0,
                     threshold_deg: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """SatNOGS client: every cycle, send the satellite's position when it has moved at least the
    threshold on either axis since the last position sent."""
    times: list[float] = []
    targets: list[np.ndarray] = []
    last: np.ndarray | None = None
    for t in np.arange(0.0, float(t_ref[-1]) + 1e-9, cycle_s):
        now = _interp(t_ref, q_ref, [t])[0]
        if last is not None and not np.any(np.abs(now - last) >= threshold_deg):
            continue
        times.append(t)
        targets.append(now)
        last = now
    return np.array(times), np.array(targets).reshape(len(times), q_ref.shape[1])


def every_second_commands(t_ref: np.ndarray, q_ref: np.ndarray, cycle_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    times = np.arange(0.0, float(t_ref[-1]) + 1e-9, cycle_s)
    return times, _interp(t_ref, q_ref, times)


def onoff_baselines(mount: Mount, c: OnOffController, t_ctrl: np.ndarray, q_ref: np.ndarray, u_c: np.ndarray,
                    flip_q: np.ndarray | None = None, branch: str = "normal") -> dict[str, OnOffRun]:
    q0 = c.quantise(q_ref[0])
    out = {"gpredict": _run("gpredict", c, q0, *gpredict_commands(t_ctrl, q_ref, c, q0), t_ctrl, mount, u_c, branch)}
    sq, sbranch = (flip_q, "flip") if flip_q is not None else (q_ref, branch)
    out["satnogs"] = _run("satnogs", c, c.quantise(sq[0]), *satnogs_commands(t_ctrl, sq), t_ctrl, mount, u_c, sbranch)
    out["every-second"] = _run("every-second", c, q0, *every_second_commands(t_ctrl, q_ref), t_ctrl, mount, u_c,
                               branch)
    return out


# ---- the planner --------------------------------------------------------------------------------

def _references(pass_: Pass | CircularPass, mount: Mount, t: np.ndarray, u: np.ndarray, ud: np.ndarray,
                udd: np.ndarray, strategy_limit: int) -> list[tuple[Strategy, Mount, JointPath, Strategy]]:
    from .strategy import (
        Strategy,
        _excess,
        _moving,
        _other_swing,
        _over_the_top,
        _path_at,
        _reference,
        choose_strategies,
    )
    refs: list[tuple[Strategy, Mount, JointPath, Strategy]] = []
    for strategy, m, _ in choose_strategies(pass_, mount)[:strategy_limit]:
        path = _path_at(m, u, strategy, strategy.turntable_deg)
        refs.append((strategy, m, path, strategy))
        q, v, a = _reference(m, path, ud, udd)
        over, _ = _excess(m, t, v, a, _moving(m), q)
        top = _over_the_top(m, u, path, strategy)
        if top is not None and over.any():
            refs.append((top[0], m, top[1], strategy))
        other = _other_swing(path, m, over)
        if other is not None:
            refs.append((Strategy(strategy.branch, strategy.turns, strategy.turntable_deg, "other way",
                                  strategy.score), m, other, strategy))
    return refs


def _schedule_for(m: Mount, c: OnOffController, t: np.ndarray, u: np.ndarray, path: JointPath, floor_deg: float,
                  t_ctrl: np.ndarray, u_ctrl: np.ndarray,
                  relaxed: bool = True) -> tuple[OnOffRun, np.ndarray, np.ndarray, np.ndarray]:
    from .strategy import _moving
    moving = _moving(m)
    q_ref = path.q_deg
    step = max(1, int(round(c.min_command_interval_s / (t[1] - t[0]))))
    norms = np.linalg.norm(m.jacobian(q_ref), axis=1)           # (N, n): pointing change per joint radian
    # the tolerance split over the axes, at each time, as the cube root of each one's pointing
    # rate (smoothed over SHARE_WINDOW_S): an axis makes about rate / (2 share) starts a second,
    # and that split of sqrt(sum share^2) = tolerance makes the fewest starts in all
    h = float(t[1] - t[0])
    rate = np.abs(np.gradient(q_ref[:, moving], h, axis=0)) * norms[:, moving]
    k = max(1, int(round(SHARE_WINDOW_S / h)))
    rate = np.column_stack([np.convolve(rate[:, j], np.ones(k) / k, mode="same") for j in range(len(moving))])
    w = np.cbrt(rate + 1e-4 * (np.max(rate) + 1e-9))
    shares = floor_deg * w / np.sqrt(np.sum(w ** 2, axis=1))[:, None]
    # but never so little that the band is narrower than a step the controller can make (about
    # dead band + resolution): the other axes give up what that takes
    # (an axis that hardly moves over the window needs only a level of the grid inside its band)
    half_k = max(1, k // 2)
    ahead = np.abs(q_ref[np.minimum(np.arange(t.size) + half_k, t.size - 1)][:, moving]
                   - q_ref[np.maximum(np.arange(t.size) - half_k, 0)][:, moving])
    still = (ahead <= c.dead_band_deg + c.resolution_deg) & relaxed
    step_deg = np.where(still, max(c.resolution_deg, 1e-3), c.dead_band_deg + c.resolution_deg)
    least = np.minimum(0.55 * step_deg * norms[:, moving], floor_deg / math.sqrt(len(moving)))
    short = shares < least
    if short.any():
        spare = np.sqrt(np.maximum(floor_deg ** 2 - np.sum(np.where(short, least, 0.0) ** 2, axis=1), 0.0))
        rest = np.sqrt(np.sum(np.where(short, 0.0, shares) ** 2, axis=1))
        shares = np.where(short, least, shares * (spare / np.maximum(rest, 1e-12))[:, None])
    per_axis: list[_Holds] = []
    bounds: list[np.ndarray] = []
    raised = np.zeros(t.size, bool)
    masks: list[np.ndarray] = []

    def blocked_by(schedules: list[_Holds]) -> np.ndarray:
        """Grid indices within a command interval of the given axes' commands (but not at them):
        commands of different axes either coincide (one command) or keep the interval."""
        out = np.zeros(t.size, bool)
        deps = sorted({d for _, ds, _ in schedules for d in ds})
        for d in deps:
            out[max(0, d - step + 1):d + step] = True
        out[deps] = False
        return out

    for i, share in zip(moving, shares.T):
        ax = m.axes[i]
        scale = 1.0 / np.maximum(norms[:, i], 1e-3)
        first, deps, levels, bound, mask = _axis_schedule(t, q_ref[:, i], scale, c.speed_deg_s[i], c, step,
                                                          (ax.min_deg, ax.max_deg), share, blocked_by(per_axis))
        per_axis.append((first, deps, levels))
        bounds.append(bound)
        masks.append(mask)
        raised |= mask
    # the combined bound at each time: the tolerance, raised only where a keyhole raised an axis's
    budget = np.sqrt(np.sum(np.square(bounds), axis=0))
    per_axis = _share_what_is_left(m, c, t, u, q_ref, norms, moving, step, per_axis, bounds, budget, blocked_by)
    a0, cmd_t, cmd_q = _merge(t, m.n_axes, moving, c.quantise(q_ref[0]), per_axis)
    run = _run("plan", c, a0, cmd_t, cmd_q, t_ctrl, m, u_ctrl, path.branch)
    return run, a0, budget, raised


def plan_schedule(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions | None = None, *,
                  strategy_limit: int = 2) -> SchedulePlan:
    """Plan a command schedule for ``pass_`` on a mount with an on-off controller."""
    from .options import PlanOptions
    from .strategy import _path_at, pass_grid
    from .windows import WindowReport
    c = mount.controller
    if not isinstance(c, OnOffController):
        raise ValueError(f"mount {mount.name or mount.type!r} has no on-off [controller]: plan it with plan_pass")
    options = options or PlanOptions()
    t0 = time.perf_counter()
    t_ctrl, u_c, ud_c, udd_c = pass_grid(pass_, options)
    m_steps = max(1, int(math.ceil(c.min_command_interval_s / GRID_MAX_S - 1e-9)))
    h = c.min_command_interval_s / m_steps
    t = np.arange(int(math.floor(float(t_ctrl[-1]) / h + 1e-9)) + 1) * h
    u, ud, udd = pass_.los_derivatives(t)
    tol = schedule_tolerance_deg(c, options)
    best = None
    for strategy, m, path, base_strategy in _references(pass_, mount, t, u, ud, udd, strategy_limit):
        # first with a narrow band for an axis that hardly moves (its share goes to the other);
        # if that raised a bound somewhere, again with every band a controller step wide
        for relaxed in (True, False):
            try:
                floor = tol
                for _ in range(3):
                    run, a0, bound, raised = _schedule_for(m, c, t, u, path, floor, t_ctrl, u_c, relaxed)
                    worst = float(np.max(run.error_deg))
                    # checked on the model: the band is sampled at the planning grid and linearised,
                    # so where the tolerance rules (no keyhole), a simulated excess narrows it
                    if raised.any() or worst <= tol * (1 + 1e-6):
                        break
                    floor *= 0.995 * tol / worst
            except LimitError:
                continue
            # below the tracking tolerance the controller cannot tell errors apart: fewer starts win
            key = (max(float(np.max(run.error_deg)), tol), run.motor_starts, float(np.max(run.error_deg)))
            if best is None or key < best[0]:
                best = (key, strategy, m, path, run, a0, bound, raised, base_strategy)
            if not raised.any():
                break
    if best is None:
        raise LimitError(f"no command schedule fits mount {mount.name or mount.type!r} on this pass")
    _, strategy, m, path, run, a0, bound, raised, base_strategy = best
    # the baselines on the plain reference of the chosen discrete strategy, on the control grid
    base = _path_at(m, u_c, base_strategy, base_strategy.turntable_deg)
    notes = []
    flip_q = None
    max_el = float(np.degrees(np.max(np.arcsin(np.clip(u_c[:, 2], -1, 1)))))
    if satnogs_flip_applies(m, max_el) and base.branch != "flip":
        try:
            flip_q = m.joint_path(u_c, "flip").q_deg
        except LimitError as exc:
            notes.append(f"SatNOGS flip rule not applicable: {exc}")
    baselines = onoff_baselines(m, c, t_ctrl, base.q_deg, u_c, flip_q, base.branch)
    # pre-position: from park at fixed speed, arriving PREPOSITION_MARGIN_S before AOS
    park = np.array(options.park_deg if options.park_deg is not None else
                    [min(max(0.0, a.min_deg), a.max_deg) if a.name != "elevation" else min(90.0, a.max_deg)
                     for a in m.axes], float)
    if park.size != m.n_axes:
        raise ValueError(f"park_deg {tuple(park)} has {park.size} angles, the mount has {m.n_axes} axes")
    slew_s = float(np.max(np.abs(a0 - park) / np.array(c.speed_deg_s)))
    slew = Slew(tuple(park), tuple(a0), slew_s, "fixed speed")
    t_pre = -(slew_s + PREPOSITION_MARGIN_S)
    cmd_t = np.r_[t_pre, run.cmd_t_s]
    cmd_q = np.vstack([a0, run.cmd_q_deg])
    started = np.vstack([np.abs(a0 - park) > c.dead_band_deg, run.started])
    windows = []
    if raised.any():
        edges = np.diff(np.r_[0, raised.astype(np.int8), 0])
        for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
            sel = (t_ctrl >= t[s]) & (t_ctrl <= t[e])
            worst_in = float(np.max(run.error_deg[sel], initial=0.0))
            if worst_in > tol * (1 + 1e-6):           # a raise the simulated motion did not need is no keyhole
                windows.append(WindowReport(float(t[s]), float(t[e]), 0, "schedule", "ok", worst_in, 0.0, 0))
    if windows:
        notes.append("keyhole: the error bound was raised to {:.2f} deg in {}".format(
            float(np.max(bound)), ", ".join(f"{w.start_s:.0f}-{w.end_s:.0f} s" for w in windows)))
    bound_ctrl = np.interp(t_ctrl, t, bound)
    return SchedulePlan(pass_, m, strategy, options, t_ctrl, run.q_deg, run.rate_deg_s, u_c, run.error_deg,
                        _interp(t, path.q_deg, t_ctrl),
                        cmd_t, cmd_q, started, run.starts, tuple(windows), baselines, slew,
                        time.perf_counter() - t0, tol, bound_ctrl, tuple(notes))
