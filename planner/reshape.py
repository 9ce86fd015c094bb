"""The reshaping model, shared by both solvers: a window of knots, the line of sight to follow,
the joint limits and the states to join at both ends.

Joint model: a triple integrator per axis with piecewise-constant jerk between knots, so the
knot states obey, for spacing h,

    q+ = q + h v + h^2/2 a + h^3/6 j,   v+ = v + h a + h^2/2 j,   a+ = a + h j,

with position, rate, acceleration and jerk bounds at the knots and the position also bounded at
each interval's midpoint. The rate is bounded over the whole interval, not only where it is
sampled: between knots it is the quadratic v + a t + j t^2/2, whose Bernstein coefficients on
[0, h] are v, v + h/2 a and v+; a quadratic lies in the hull of its coefficients, so bounding
the middle one (``rate_control_point``) as well as the knots keeps the rate inside its limit
throughout. (A bound at the midpoint alone let the rate peak up to 0.3 % over the limit between
the midpoint and the knot where a running start reaches full rate: STARLINK-1777 and COSMOS 2408
on X/Y at 4 deg/s, whose setpoints then did not fit and were solved again at smaller margins.)
The hull is exact when the rate peaks at a knot and conservative only where it peaks inside an
interval. Objective: the largest chord |beam - los| over the knots
(an increasing function of the pointing error, so the same optimum), with a small quadratic
tie-breaker; or, with ``objective='loss'``, the mean squared chord (proportional to the mean
pointing loss in dB of a Gaussian beam); or, with ``objective='time'`` (the second stage of
``max-then-time``), the summed excess of the chord over the tolerance (a convex surrogate of the
time above it) with every chord held under ``error_cap_deg``; or, with ``objective='count'``
(CasADi only: the independent best-reachable search of ``planner.besttime``), a smooth count of the
knots above the tolerance, sum of 1/2 (1 + tanh((e - tol) / step_width)), under the same cap.

Boundary states: ``start`` and ``end`` are (3, n_axes) arrays of q, v, a; a NaN position leaves
that position free (a running start from a pre-positioned state at rest that the optimiser
chooses: ``[[nan...], [0...], [0...]]``; likewise braking to rest anywhere after LOS). ``end``
None leaves the whole end state free. Only knots in ``scored`` count in the objective (the
pre-roll before AOS and the braking after LOS do not: the satellite is below the horizon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .mounts import Mount, pointing_error_deg

if TYPE_CHECKING:
    import casadi as ca

# what rate_control_point works on: numbers, numpy arrays, CasADi expressions
_Rate = TypeVar("_Rate", float, np.ndarray, "ca.MX", "ca.SX")


def rate_control_point(v: _Rate, a: _Rate, h: float | np.ndarray) -> _Rate:
    """The middle Bernstein coefficient of an interval's rate, v + h/2 a (v, a at its first knot):
    with the rates at both knots it bounds the rate over the interval. ``h``: the interval's length,
    or each interval's on graded knots. Works on numpy arrays and on the solvers' expressions
    (CasADi, cvxpy) alike."""
    return v + (h / 2) * a


def first_jerk_bounds(v0: ArrayLike, a0: ArrayLike, h: float, vmax: ArrayLike,
                      jmax: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The exact bounds (lo, hi) on the first interval's jerk j when the interval starts at a fixed
    rate ``v0`` and acceleration ``a0`` (arrays per axis): every j in [lo, hi] keeps the rate
    v0 + a0 t + j t^2/2 inside +-vmax over the whole of [0, h], and no other j does (the jerk limit
    intersected). Where the Bernstein hull (``rate_control_point``) asks v0 + h/2 a0 <= vmax, which a
    state at the rate limit accelerating outward never meets (|-3.98716 - 0.1 x 0.18497| = 4.0057 >
    4 at h = 0.2 s), this admits every state from which the rate can be turned in time.

    Upper side, with c = vmax - v0: the rate stays below vmax iff j <= 2 (c - a0 t) / t^2 for every
    t in (0, h]; that bound falls until t* = 2c / a0 (for a0 > 0) and rises after, so its least value
    is -a0^2 / (2c) when t* <= h and 2 (c - a0 h) / h^2 otherwise. The lower side is its mirror.
    lo > hi where no jerk keeps the rate inside over the interval."""
    v0, a0, vmax, jmax = (np.asarray(x, float) for x in (v0, a0, vmax, jmax))

    def upper(c: np.ndarray, a: np.ndarray) -> np.ndarray:
        # the room to the limit, never below the validators' round-off (1e-9 of the limit): a state
        # riding the limit with an acceleration of 1e-14 outward is at the limit, not beyond it
        c = np.maximum(c, 0.0) + 1e-9 * vmax
        peaks_inside = (a > 0) & (2.0 * c <= a * h)
        return np.where(peaks_inside, -a * a / (2.0 * c), 2.0 * (c - a * h) / (h * h))

    hi = np.minimum(jmax, upper(vmax - v0, a0))
    lo = np.maximum(-jmax, -upper(vmax + v0, -a0))
    return lo, hi


TIE_BREAK = 1e-4       # weight of the mean squared error (deg^2) next to the max error (deg)
JERK_WEIGHT = 1e-7     # weight of the mean squared jerk (deg^2/s^6): ~1e-4 deg at 40 deg/s^3


@dataclass(frozen=True)
class WindowProblem:
    mount: Mount
    t_s: np.ndarray                      # knot times (K+1,), seconds from AOS, uniform spacing (see ``graded``)
    los_enu: np.ndarray                  # (K+1, 3)
    start: np.ndarray                    # (3, n_axes): q, v, a to join at the first knot
    end: np.ndarray | None               # (3, n_axes) at the last knot, or None (free end)
    objective: str = "max"               # "max" | "loss" | "time" | "count"
    limit_scale: float = 1.0             # fraction of each limit the optimiser may use
    scored: np.ndarray | None = None     # (K+1,) bool: knots whose error counts (default all)
    tolerance_deg: float = 0.1           # objective 'time': the excess is counted above this
    error_cap_deg: float = math.inf      # objective 'time': every scored error stays below this
    excess_weights: np.ndarray | None = None   # objective 'time': per-knot weights of the excess (reweighted L1)
    step_width_deg: float = 0.01         # objective 'count': width of the smooth step at the tolerance
    # exact_start: the first interval's rate bounded exactly (``first_jerk_bounds`` on its jerk, from
    # the fixed start rate and acceleration) instead of by its Bernstein hull, and with a fixed end
    # the last interval's too: a re-plan from a measured, moving state joined to a plan (``planner.replan``)
    exact_start: bool = False
    # (3, K, n_moving) or None: rate, acceleration and jerk reserved per interval (a scan superposed on
    # the plan, ``planner.scan``): the limits there are the mount's less these, per knot and interval
    reserve: np.ndarray | None = field(default=None, repr=False, compare=False)
    # graded: the knot spacing may vary from interval to interval (the convex solver only: a re-plan
    # window fine from the state through its rejoin, coarse after it; ``planner.replan``)
    graded: bool = False
    # room: the fraction of the rate and acceleration limits kept clear of the solver's round-off
    # (``planner.replan``: a motion riding the rate limit comes back from Clarabel 1e-11 beyond it, its
    # setpoints clip the rate but not the position the excess carried, and Ruckig's step check then
    # finds no profile that fits the slot: 0.1003 s in 0.1000 s); 0 for the whole-pass planner
    room: float = 0.0

    def __post_init__(self) -> None:
        if self.objective not in ("max", "loss", "time", "count"):
            raise ValueError(f"objective {self.objective!r}, expected 'max', 'loss', 'time' or 'count'")
        if self.objective in ("time", "count") and not math.isfinite(self.error_cap_deg):
            raise ValueError(f"objective {self.objective!r} needs a finite error_cap_deg")
        h = np.diff(self.t_s)
        if self.graded:
            if h.size < 1 or np.min(h) <= 0:
                raise ValueError("knot times must be increasing")
        elif h.size < 1 or np.max(np.abs(h - h[0])) > 1e-9 * max(1.0, h[0]) or h[0] <= 0:
            raise ValueError("knot times must be uniformly spaced and increasing")
        if self.excess_weights is None:
            object.__setattr__(self, "excess_weights", np.ones(self.t_s.size))
        if self.scored is None:
            object.__setattr__(self, "scored", np.ones(self.t_s.size, bool))
        elif np.shape(self.scored) != self.t_s.shape or not np.any(self.scored):
            raise ValueError("scored must be a bool per knot with at least one True")

    @property
    def scored_mask(self) -> np.ndarray:
        """``scored`` as ``__post_init__`` fills it in: a bool per knot (every knot when not given)."""
        return np.ones(self.t_s.size, bool) if self.scored is None else self.scored

    @property
    def knot_excess_weights(self) -> np.ndarray:
        """``excess_weights`` as ``__post_init__`` fills it in (ones when not given)."""
        return np.ones(self.t_s.size) if self.excess_weights is None else self.excess_weights

    @property
    def free_start_q(self) -> bool:
        return bool(np.isnan(self.start[0]).any())

    @property
    def end_kind(self) -> str:
        """'fixed' (join the reference), 'rest' (brake to rest anywhere) or 'free'."""
        if self.end is None:
            return "free"
        return "rest" if np.isnan(self.end[0]).any() else "fixed"

    def start_q_guess(self, q_init_moving: np.ndarray) -> np.ndarray:
        """The start position (moving axes), taken from the first guess where it is free."""
        q0 = self.start[0, self.moving].copy()
        return np.where(np.isnan(q0), q_init_moving[0], q0)

    @property
    def h_s(self) -> float:
        """The knot spacing (uniform knots only: a graded window has ``h_k``)."""
        if self.graded:
            raise ValueError("a graded window has no single knot spacing: use h_k")
        return float(self.t_s[1] - self.t_s[0])

    @property
    def h_k(self) -> np.ndarray:
        """Each interval's spacing (K,): all ``h_s`` on uniform knots."""
        return np.diff(self.t_s) if self.graded else np.full(self.t_s.size - 1, self.h_s)

    @property
    def moving(self) -> list[int]:
        """Axes the optimiser moves: all but a fixed AZ/X/Y turntable."""
        return [1, 2] if self.mount.type == "azxy" else list(range(self.mount.n_axes))

    def limits(self) -> dict[str, np.ndarray]:
        ax = [self.mount.axes[i] for i in self.moving]
        s = self.limit_scale
        # positions keep a margin too (5 mdeg), so the cubic motion between knots does not overshoot the travel
        margin = 5e-3 + 0.5 * (1.0 - s)
        ends = [self.start[0, self.moving]] + ([] if self.end is None else [self.end[0, self.moving]])
        # (a free end position is NaN: fmin/fmax ignore it)
        lo = np.fmin(np.array([a.min_deg + margin for a in ax]), np.fmin.reduce(ends, axis=0))   # never cut off
        hi = np.fmax(np.array([a.max_deg - margin for a in ax]), np.fmax.reduce(ends, axis=0))   # the joined ends
        out = {"qmin": lo, "qmax": hi,
               "vmax": s * (1.0 - self.room) * np.array([a.max_rate_deg_s for a in ax]),
               "amax": s * (1.0 - self.room) * np.array([a.max_accel_deg_s2 for a in ax]),
               "jmax": s * np.array([a.max_jerk_deg_s3 for a in ax])}
        if self.reserve is not None:
            out.update(self._reserved(out))
        if self.exact_start:
            # the start state is the measured one: its rate and acceleration are not scaled down
            # with the limits, so the first interval's jerk bounds come from the full rate limit
            # where the start is beyond the scaled one
            mv = self.moving
            v0, a0 = self.start[1, mv], self.start[2, mv]
            # (and its unavoidable peak, v0 + a0|a0|/2jmax where it accelerates outward: the full
            # limit's, which a scaled one must not refuse)
            rise = np.where(a0 * v0 > 0, a0 * np.abs(a0) / (2.0 * out["jmax"]), 0.0)
            vlim = np.maximum(out["vmax"], np.abs(v0 + rise))
            out["j0"] = np.vstack(first_jerk_bounds(v0, a0, float(self.h_k[0]), vlim, out["jmax"]))
            if self.end is not None and self.end_kind == "fixed":
                # the joined end likewise: the last interval's rate, v_K - a_K s + j s^2/2 in the time
                # s back from the end, bounded exactly through its jerk (at a scaled limit, the hull
                # of an interval ending at the full rate with zero slope is the full rate itself)
                vk, ak = self.end[1, mv], self.end[2, mv]
                vlim = np.maximum(out["vmax"], np.abs(vk))
                out["jK"] = np.vstack(first_jerk_bounds(vk, -ak, float(self.h_k[-1]), vlim, out["jmax"]))
        return out

    def _reserved(self, full: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The limits less the reservation: knot rates and accelerations (K+1, n) take the more
        reserved of their two intervals (the acceleration is linear between knots, so bounded at them
        it is bounded throughout), the rate's middle control point ``vmid`` and the jerk (K, n) their
        interval's; never below 2 % of a limit (a plan that needs more there pauses the scan)."""
        r = np.asarray(self.reserve, float)
        def per_knot(x: np.ndarray) -> np.ndarray:
            return np.maximum(np.r_[x[:1], x], np.r_[x, x[-1:]])
        floor = 0.02
        out = {"vmax": np.maximum(full["vmax"] - per_knot(r[0]), floor * full["vmax"]),
               "vmid": np.maximum(full["vmax"] - r[0], floor * full["vmax"]),
               "amax": np.maximum(full["amax"] - per_knot(r[1]), floor * full["amax"]),
               "jmax": np.maximum(full["jmax"] - r[2], floor * full["jmax"])}
        return out

    def full_q(self, q_moving: np.ndarray) -> np.ndarray:
        q = np.repeat(self.start[0][None, :], q_moving.shape[0], axis=0).astype(float)
        q[:, self.moving] = q_moving
        return q

    def errors_deg(self, q_moving: np.ndarray) -> np.ndarray:
        """The pointing error at every knot (scored or not)."""
        return pointing_error_deg(self.mount.forward(self.full_q(q_moving)), self.los_enu)

    def scored_errors_deg(self, q_moving: np.ndarray) -> np.ndarray:
        return self.errors_deg(q_moving)[self.scored_mask]

    def objective_value(self, q_moving: np.ndarray) -> float:
        return self.objective_of_errors(self.errors_deg(q_moving))

    def objective_of_errors(self, errors_deg: np.ndarray) -> float:
        """``objective_value`` from the pointing errors at every knot (``errors_deg``), taken once."""
        e = np.asarray(errors_deg)[self.scored_mask]
        if self.objective == "max":
            return float(np.max(e))
        if self.objective == "loss":
            return float(np.mean(e ** 2))
        over_cap = max(0.0, float(np.max(e)) - self.error_cap_deg)
        if self.objective == "count":
            if self.graded:         # each knot stands for half of each interval beside it
                h = self.h_k
                span = np.r_[h[0] / 2, (h[:-1] + h[1:]) / 2, h[-1] / 2][self.scored_mask]
                return float(np.sum(span[e > self.tolerance_deg])) + 1e3 * over_cap
            return float(np.sum(e > self.tolerance_deg)) * self.h_s + 1e3 * over_cap
        w = self.knot_excess_weights[self.scored_mask]
        return float(np.mean(w * np.maximum(e - self.tolerance_deg, 0.0))) + 1e3 * over_cap


@dataclass(frozen=True)
class WindowSolution:
    q: np.ndarray          # (K+1, n_moving)
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray          # (K, n_moving)
    max_error_deg: float   # over the scored knots
    status: str            # "optimal" | "converged" | "max-iterations" | "stopped: ..." | "failed: ..."
    solver: str
    iterations: int
    solve_time_s: float
    notes: tuple[str, ...] = field(default=())
