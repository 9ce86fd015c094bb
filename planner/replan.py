"""Re-planning from a measured, moving state: a receding-horizon window joined to the plan at hand.

``replan(plan, state)`` is what the live side calls when the dish is not where the plan has it (a
stalled loop, a rotator that came back elsewhere, a client that took over, drift): one window from
the state (position, rate and acceleration at a time) over the next seconds, reshaped for the least
pointing error (the convex solver by default), ending on the plan at hand's own motion, the rest of
that plan kept row for row. No strategy search, no baselines, no time line from AOS.

- **The window** is sized from the state's lag against the plan: Ruckig's time-optimal join from
  the state (moving) onto the plan (``timing.join``) gives the least time to rejoin, and the window
  is 1.5 times that plus ``PAD_S`` (at least ``MIN_WINDOW_S``). Knots every ``KNOT_S`` (coarser in
  long windows), counted in buckets of ``KNOT_BUCKET`` so the compiled problems are reused; a
  window beyond ``GRADED_FROM_S`` graded (``_graded_knots``: fine from the state and through the
  rejoin, 1.5 s while catching up, 2 s on the plan after it; the convex solver only). Warm started
  from the plan at hand with the state's offset faded out over the join, or in a long window from
  the time-optimal join onto the plan. A window the solver fails on, whose setpoints do not fit at
  any margin, or whose error peaks at its join end, is doubled (``TRIES`` times, to the end of the
  time line, where it ends at rest).
- **Feasibility at the state:** the first interval's rate is bounded exactly
  (``reshape.first_jerk_bounds``; ``WindowProblem.exact_start``), not by its Bernstein hull, which
  no state at the rate limit accelerating outward satisfies. Where no jerk-limited continuation
  inside the limits exists at all (the rate would overshoot its limit before the acceleration can
  be turned, or the axis cannot stop inside its travel) the state is refused (``LimitError``
  naming the axis and the proof): no plan can start there. The rate and acceleration limits are
  kept ``LIMIT_ROOM`` (1e-7) clear of Clarabel's round-off (``WindowProblem.room``): a motion riding
  the rate limit came back 1e-11 beyond it, and Ruckig's step check refused its setpoints (0.1003 s
  in a 0.1000 s slot), so the window was solved again at 0.9995 of the limits, a worse error.
- **Off the plan's branch** (more than ``ON_BRANCH_DEG`` from the plan: a whole turn away, the
  other IK branch; on AZ/X/Y a turntable more than ``TURNTABLE_TOL_DEG`` from the plan's): the
  better, by the worst error to LOS, of rejoining the plan at hand and the candidate nearest by
  slew, its whole turns counted from the state. Before AOS that candidate is planned from AOS and
  rejoined (a plan's time); after AOS, or on AZ/X/Y, it is planned whole from the state
  (``plan.plan_whole_from_state``: seconds, not milliseconds; a rotator that came back a turn
  away mid-pass is rare).
- **On a row of the plan** (the state equal to it within ``ON_PLAN``) the plan is kept from there.
- **CPU** (``ReplanTuning``): the SCP stops after one Clarabel solve when its first step moved no
  knot by more than ``settle_step_deg`` (0.05 deg) and the linearised errors at the new knots are
  the true ones within its convergence test (1e-4 deg): the second linearisation is then the first
  to within the step's curvature, and the full SCP gained at most 5e-7 deg after such a first
  step on the windows of bench/bench_replan.py measured (5 passes x 10 states a mount: states read
  by an encoder, on the follower's path, a stalled dish near the plan; 9e-6 deg at 0.07 deg, 2e-4
  at 1.25 deg); a rejected step whose model sees no gain converges from the second iteration. ``LEGACY``
  keeps the first build's path callable (always a second solve) for the benchmark's old column.
  A lagging state's window (a first step of 2-11 deg from the time-optimal join) takes a second
  solve: on the 54 moving states of ``bench_replan.py --passes 3 --states-per-pass 8`` it gained at
  most 4.6e-4 of the worst error (1.6e-3 deg), below the convergence test, but nothing at hand
  predicts that (the first linearisation is 0.07-0.27 deg off the true errors at the step's end,
  the model ~1 % above them), so it stays. Each Clarabel solve runs without iterative refinement
  first (``ReplanTuning.fast_ipm``), half the time of an interior-point iteration.
- **A failure raises** ``ReplanError`` (a ``SolverError``): the live side keeps driving what it
  drives; nothing that starts at another time or place is ever returned.

The result is a normal, validated ``Plan`` whose first row is the state itself (time and state),
then rows on the plan at hand's time grid.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Sequence, TypedDict

import numpy as np
from numpy.typing import ArrayLike

from .errors import LimitError, SolverError
from .mounts import Mount, pointing_error_deg
from .options import PlanOptions, StartState
from .reshape import WindowProblem, WindowSolution
from .setpoints import validate_setpoints
from .slew import Slew
from .strategy import _los, _moving
from .timing import join, join_path, segment_setpoints, stopping_positions
from .windows import KNOT_BUCKET, LIMIT_SCALES, WindowReport, _solve_window, _window_status

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .convex import ConvexReshaper
    from .plan import Plan
    from .schedule import SchedulePlan

__all__ = ["replan", "ReplanError", "ReplanTuning", "LEGACY", "check_start", "no_continuation"]

KNOT_S = 0.2            # knot spacing of a re-plan window up to LONG_WINDOW_S ...
LONG_WINDOW_S = 24.0
LONG_KNOT_S = 0.5       # ... and beyond it
MIN_WINDOW_S = 4.0
PAD_S = 2.0
TRIES = 4               # the window doubled at most this many times less one
ON_BRANCH_DEG = 90.0    # a state this close to the plan on every axis is on its branch and turns
TURNTABLE_TOL_DEG = 0.05  # AZ/X/Y: a turntable read this close to the plan's is the plan's, turned with it
GRADED_FROM_S = 8.0     # windows longer than this are graded (_graded_knots): the window's own
NEAR_S = 4.0            # ... spacing this long from the state (a window of 24 s or less: 0.2 s),
CATCH_KNOT_S = 1.5      # ... these while catching up,
REJOIN_BEFORE_S = 5.0   # ... fine again from this long before the time-optimal landing
REJOIN_AFTER_S = 10.0   # ... to this long after it (at LONG_KNOT_S, or the window's own if coarser),
COARSE_KNOT_S = 2.0     # ... and these on the plan after the rejoin
LIMIT_ROOM = 1e-7       # the rate and acceleration limits' fraction kept clear of Clarabel's round-off (WindowProblem.room)
EDGE_REL = 1e-7         # a state whose rate must rise to within this fraction of its limit has no margin


class ReplanError(SolverError):
    """No re-plan from the state: the live side keeps driving what it drives."""


@dataclass(frozen=True)
class ReplanTuning:
    """How a re-plan spends its CPU (issue 23's targets), every field a cost, none a tolerance:

    - ``lag_factor``, ``pad_s``: the window is ``lag_factor`` x the time-optimal join plus ``pad_s``
      (at least ``MIN_WINDOW_S``); a window whose error peaks at its join is doubled, as before.
    - ``settle_step_deg``, ``flat_after``: the SCP's ``ConvexReshaper`` settings (one solve when the
      first step is at most this and the linearisation holds at its end; a rejected step whose
      model sees no gain converges after this many iterations).
    - ``settle_later``: the settled test after every kept step, not only the first.
    - ``graded``: a window's knots graded (``_graded_knots``): on the lagging states of
      bench/bench_replan.py 113 -> ~60 knots, the same worst errors to 1e-4 deg (but one, +0.007
      deg of 8.76, at the whole-pass planner's (a) there), the window's CPU ~0.12 -> ~0.07 s.
    - ``join_guess``: a long window (beyond ``LONG_WINDOW_S``: a dish far behind) starts the SCP from
      the time-optimal join onto the plan (``timing.join_path``, landing at the lag), then the plan,
      not from the plan with the state's offset faded out: on the lagging states of
      bench/bench_replan.py (follower, Gpredict, at rest near the zenith, ~35 s behind) the first
      step fell from ~22 deg to ~9 and the SCP from three Clarabel solves to two.
    - ``fast_ipm``: each Clarabel solve first without its iterative refinement (``ConvexReshaper``
      ``fast``; ~45 % of an interior-point iteration; the same iteration counts within ~2 %), the
      refined settings only where that stops on a numerical error.

    ``LEGACY`` is the first build's (bench/bench_replan.py's baseline column)."""

    lag_factor: float = 1.5
    pad_s: float = PAD_S
    settle_step_deg: float | None = 0.05
    flat_after: int = 1
    settle_later: bool = True
    join_guess: bool = True
    graded: bool = True
    fast_ipm: bool = True


LEGACY = ReplanTuning(lag_factor=1.5, pad_s=PAD_S, settle_step_deg=None, flat_after=2, settle_later=False,
                      join_guess=False, graded=False, fast_ipm=False)
DEFAULT_TUNING = ReplanTuning()


class _Window(TypedDict):
    """One re-plan window from the state (``_window``)."""

    sol: WindowSolution
    seg: tuple[np.ndarray, np.ndarray, np.ndarray]   # q, v, a at t
    t: np.ndarray              # the rows' times: the state's, then the plan's grid to te
    tk: np.ndarray             # the knot times
    te: float                  # where the window joins the plan (or ends the time line)
    edge: bool                 # the error peaked at the join
    scale: float               # the fraction of the limits it was solved at
    max: float                 # its worst error
    at_end: bool               # it runs to the end of the time line, braking to rest


def check_start(state: StartState | None, mount: Mount, pass_: Pass | CircularPass) -> None:
    """Refuse a start state the mount cannot be in, or one at LOS: naming the value and the range."""
    if state is None:
        return
    if len(state.q_deg) != mount.n_axes:
        raise ValueError(f"start state has {len(state.q_deg)} joint angles, the mount has {mount.n_axes} axes "
                         f"{mount.axis_names}")
    if not state.t_from_aos_s < float(pass_.duration_s) - 1.0:
        raise ValueError(f"start state at {state.t_from_aos_s:.1f} s from AOS: expected before LOS "
                         f"({float(pass_.duration_s):.1f} s) by at least 1 s")
    for i, ax in enumerate(mount.axes):
        for what, val, lo, hi in (("position", state.q_deg[i], ax.min_deg, ax.max_deg),
                                  ("rate", state.rates_deg_s[i], -ax.max_rate_deg_s, ax.max_rate_deg_s),
                                  ("acceleration", state.accels_deg_s2[i], -ax.max_accel_deg_s2,
                                   ax.max_accel_deg_s2)):
            if not lo <= val <= hi:
                raise LimitError(f"start state: axis '{ax.name}' {what} {val:.10g} is outside {lo:g}..{hi:g} (a "
                                 f"read-back at a limit: clip it into the travel and the limits first, as "
                                 f"hardware.proxy does)", axis=ax.name, value_deg=val)


def no_continuation(mount: Mount, state: StartState) -> str | None:
    """Why no jerk-limited motion inside the limits continues from ``state`` (the proof), or None.

    Per axis: the rate peaks at v + a|a| / (2 jmax) when the acceleration is turned at the full
    jerk (no motion turns it sooner), which must lie within the rate limit (and, when it must still
    rise to get there, not within ``EDGE_REL`` of it: the only continuations would then ride the
    limit exactly, with nothing left for round-off, and Ruckig's step check refuses them); and
    braking as hard as the limits allow (Ruckig) must come to rest inside the travel."""
    q, v, a = (np.asarray(x, float) for x in (state.q_deg, state.rate_deg_s, state.accel_deg_s2))
    for i, ax in enumerate(mount.axes):
        rise = a[i] * abs(a[i]) / (2.0 * ax.max_jerk_deg_s3)
        peak, vmax = v[i] + rise, ax.max_rate_deg_s
        head = (f"axis '{ax.name}' at {v[i]:.10g} deg/s accelerating at {a[i]:.5g} deg/s^2 reaches {peak:.10g} "
                f"deg/s before the acceleration can be turned at {ax.max_jerk_deg_s3:g} deg/s^3")
        if abs(peak) > vmax * (1 + 1e-9):
            return f"{head}: beyond its {vmax:g} deg/s"
        if abs(rise) > 1e-9 * vmax and abs(peak) > vmax * (1 - EDGE_REL) and rise * v[i] > 0:
            # the only continuations touch the limit itself, at the full jerk: no margin is left for
            # the solver's round-off, and the setpoint check (Ruckig's, exact) refuses every step
            return f"{head}: its {vmax:g} deg/s limit itself, with no margin (within {EDGE_REL:g} of it)"
    stop = stopping_positions(mount.axes, q, v, a)
    for i, ax in enumerate(mount.axes):
        if not ax.min_deg - 1e-6 <= stop[i] <= ax.max_deg + 1e-6:
            return (f"axis '{ax.name}' at {q[i]:.4f} deg moving {v[i]:.4g} deg/s comes to rest at {stop[i]:.4f} "
                    f"deg at the earliest: outside its {ax.min_deg:g}..{ax.max_deg:g} deg")
    return None


def replan(plan: Plan | SchedulePlan, state: StartState, options: PlanOptions | None = None,
           tuning: ReplanTuning | None = None) -> Plan:
    """Re-plan the rest of ``plan`` (a ``planner.Plan``, or an on-off mount's ``SchedulePlan``: its
    simulated motion) from the measured ``state``; see the module docstring. ``options`` default
    to the plan's own with the convex solver; ``start_state`` is set to ``state``. Returns a
    ``Plan`` starting at ``state`` (its time, position, rate and acceleration), or raises
    ``LimitError`` (a state outside the limits, or one no motion inside them continues from),
    ``ValueError`` (a state with the wrong number of axes, within 1 s of LOS, or before a plan at
    hand that does not start from rest) or ``ReplanError`` (no re-plan found). ``tuning``: how it
    spends its CPU (``ReplanTuning``; ``LEGACY`` the first build's, for the benchmark's baseline)."""
    t_begin = time.perf_counter()
    tune = DEFAULT_TUNING if tuning is None else tuning
    m, pass_ = plan.mount, plan.pass_
    if options is None:     # the loop's default: the convex solver, the worst error from the state
        options = replace(plan.options, solver="convex",
                          objective="loss" if plan.options.objective == "loss" else "max")
    opts = replace(options, start_state=state)
    check_start(state, m, pass_)
    why = no_continuation(m, state)
    if why is not None:
        raise LimitError(f"no motion inside the limits continues from the start state at "
                         f"{state.t_from_aos_s:.2f} s: {why}")
    t0 = float(state.t_from_aos_s)
    if t0 < float(plan.t_s[0]) - 1e-9 and np.any(np.abs(plan.rate_deg_s[0]) + np.abs(plan.accel_deg_s2[0]) > 1e-9):
        raise ValueError(f"start state at {t0:.2f} s is before the plan at hand starts moving "
                         f"({float(plan.t_s[0]):.2f} s, not from rest): re-plan the pass instead")
    notes: list[str] = []
    if not _on_branch(plan, state, notes):
        return _off_branch(plan, state, opts, notes, t_begin, tune)
    return _rejoin(plan, state, opts, notes, t_begin, tune)


def _off_branch(plan: Plan | SchedulePlan, state: StartState, opts: PlanOptions, notes: list, t_begin: float,
                tune: ReplanTuning) -> Plan:
    """A state off the plan's branch or turns: the better (worst error from the state to LOS) of
    rejoining the plan at hand (a slew, where there is time for it) and the nearest candidate by
    slew, its turns counted from the state: before AOS (a dish parked away from the plan's start:
    its turns are those from AOS) planned from AOS and rejoined from the state, a plan's time;
    after AOS, or on AZ/X/Y (the turntable is where it is), planned whole from the state, seconds."""
    from .plan import plan_candidates, plan_whole_from_state
    from .strategy import choose_strategies
    t0 = float(state.t_from_aos_s)
    tried, why = [], []
    try:
        tried.append(_rejoin(plan, state, opts, list(notes), t_begin, tune))
    except (SolverError, LimitError) as exc:
        why.append(f"rejoining the plan at hand: {exc}")
    nearest = choose_strategies(plan.pass_, plan.mount, opts)[0]
    base = plan.strategy.branch.split(">")[0], plan.strategy.turns
    # (the turns compare only before AOS: after it the candidate's count from the state)
    if (nearest[0].branch, nearest[0].turns) != base or plan.mount.type == "azxy" or t0 > 0.0:
        alt = None
        if plan.mount.type != "azxy" and t0 <= 0.0:
            # (after AOS the candidate's turns, counted from the state, need not be those its path
            # from AOS has; on AZ/X/Y the turntable is where it is: planned whole from the state)
            try:
                whole = plan_candidates(plan.pass_, plan.mount, replace(opts, start_state=None), [nearest], 1, 1)
                if _on_branch(whole, state, []):
                    alt = _rejoin(whole, state, opts, list(notes) + [
                        f"the nearest candidate by slew ({whole.strategy.describe()}) planned from AOS"], t_begin, tune)
            except (SolverError, LimitError) as exc:
                why.append(f"the nearest candidate by slew planned from AOS: {exc}")
        if alt is None:
            try:
                alt = plan_whole_from_state(plan.pass_, plan.mount, opts, strategy_limit=1, workers=1)
                alt = replace(alt, notes=alt.notes + tuple(notes) + (
                    f"re-planned from the state at {t0:.2f} s on the nearest candidate by slew "
                    f"({alt.strategy.describe()}, turns counted from the state), planned whole from there",))
            except (SolverError, LimitError) as exc:
                why.append(f"the nearest candidate by slew from there: {exc}")
        if alt is not None:
            tried.append(alt)
    if not tried:
        raise ReplanError(f"no re-plan from the start state at {t0:.2f} s: {notes[-1]}; " + "; ".join(why),
                          status="replan-failed")
    worst = [float(np.max(x.error_deg[x.in_pass], initial=0.0)) for x in tried]
    best = tried[int(np.argmin(worst))]
    other = (f"; the other way: {max(worst):.4f} deg" if len(tried) == 2 else
             "; " + "; ".join(why) if why else "")
    return replace(best, notes=best.notes + (f"off the plan's branch: the better of rejoining the plan at hand and "
                                             f"the nearest candidate: {min(worst):.4f} deg{other}",),
                   solve_time_s=time.perf_counter() - t_begin)


def _rejoin(plan: Plan | SchedulePlan, state: StartState, opts: PlanOptions, notes: list, t_begin: float,
            tune: ReplanTuning) -> Plan:
    """The receding-horizon window from the state joined to the plan at hand (module docstring)."""
    m = plan.mount
    t0 = float(state.t_from_aos_s)
    track = _Track(plan)
    s0 = np.array([state.q_deg, state.rate_deg_s, state.accel_deg_s2], float)
    kept = _on_plan(plan, s0, t0, opts)
    if kept is not None:
        return kept
    t_last = float(plan.t_s[-1])
    lag_s = _lag_s(m, s0, track, t0, 1.0 / opts.rate_hz)
    width = max(MIN_WINDOW_S, tune.lag_factor * lag_s + tune.pad_s, -t0 + MIN_WINDOW_S)
    failures: list[str] = []
    for attempt in range(TRIES):
        try:
            out: _Window | None = _window(plan, track, s0, t0, min(width, t_last - t0), opts, tune, lag_s)
        except (SolverError, LimitError) as exc:
            failures.append(str(exc))
            out = None
        if out is not None and (out["edge"] and attempt < TRIES - 1 and out["te"] < t_last - 1e-9):
            failures.append(f"the {out['te'] - t0:.1f} s window from {t0:.1f} s: the error peaked at its join "
                            f"({out['max']:.4f} deg)")
            out = None
        if out is not None:
            break
        if t0 + width >= t_last - 1e-9:
            break
        width *= 2.0
    if out is None:
        raise ReplanError(f"no re-plan from the start state at {t0:.2f} s ({', '.join(f'{x:.3f}' for x in s0[0])} "
                          f"deg): " + "; ".join(failures), status="replan-failed")
    if failures:
        notes.append("re-plan window widened: " + "; ".join(failures))
    return _assemble(plan, track, out, opts, notes, time.perf_counter() - t_begin)


ON_PLAN = (1e-9, 1e-9, 1e-9)     # deg, deg/s, deg/s^2: a state this close to a row of the plan is that row


def _on_plan(plan: Plan | SchedulePlan, s0: np.ndarray, t0: float, opts: PlanOptions) -> Plan | None:
    """The plan at hand from its row at ``t0`` on, when the state is that row (within ``ON_PLAN``:
    round-off, so the result still starts at the state), else None."""
    k = int(np.searchsorted(plan.t_s, t0 - 1e-9))
    if k >= plan.t_s.size or abs(float(plan.t_s[k]) - t0) > 1e-9:
        return None
    off = np.abs(s0 - np.array([plan.q_deg[k], plan.rate_deg_s[k], plan.accel_deg_s2[k]]))
    if np.any(off > np.array(ON_PLAN)[:, None]):
        return None
    from .plan import Plan
    rows = slice(k, None)
    q0 = tuple(float(x) for x in plan.q_deg[k])
    return Plan(plan.pass_, plan.mount, plan.strategy, opts, plan.t_s[rows],
                plan.q_deg[rows], plan.rate_deg_s[rows], plan.accel_deg_s2[rows], plan.los_enu[rows],
                plan.error_deg[rows], plan.reference_q_deg[rows], tuple(w for w in plan.windows if w.end_s > t0),
                plan.baselines, Slew(q0, q0, 0.0, "re-planned from the given start state: no pre-positioning slew"),
                0.0, tuple(plan.notes) + (f"re-planned from the state at {t0:.2f} s: the state is the plan's own row "
                                          f"(within {ON_PLAN[0]:g} deg, {ON_PLAN[1]:g} deg/s, {ON_PLAN[2]:g} deg/s^2): "
                                          f"the plan kept from there",), plan.status, plan.shipped, plan.status_reason, ())


class _Track:
    """The plan at hand's motion at any instant: its rows, quintic Hermite between them (exact for
    the constant-jerk motion of a reshaped window, to ~1e-10 deg on the reference's), at rest at its
    first row before it."""

    def __init__(self, plan: Plan | SchedulePlan) -> None:
        self.t, self.q, self.v, self.a = plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2
        self.u = plan.los_enu

    def los(self, t_s: ArrayLike, pass_: Pass | CircularPass) -> np.ndarray:
        """The line of sight at ``t_s``: the plan's own on its rows; elsewhere propagated (one call
        for all the instants off the rows)."""
        t_s = np.asarray(t_s, float)
        row = np.clip(np.searchsorted(self.t, t_s - 1e-9), 0, self.t.size - 1)
        hit = np.abs(self.t[row] - t_s) < 1e-9
        u = np.empty((t_s.size, 3))
        u[hit] = self.u[row[hit]]
        if not hit.all():
            u[~hit] = _los(pass_, t_s[~hit])[0]
        return u

    def at1(self, t_s: float) -> np.ndarray:
        """``at`` at one instant, (3, n_axes): the same quintic Hermite, its basis in floats and
        one product (the time-optimal join's search asks for one instant at a time)."""
        t = self.t
        if t_s < float(t[0]) - 1e-9:
            return np.stack([self.q[0], np.zeros_like(self.q[0]), np.zeros_like(self.q[0])])
        k = min(max(int(np.searchsorted(t, t_s, side="right")) - 1, 0), t.size - 2)
        tk, tk1 = float(t[k]), float(t[k + 1])
        row = k + 1 if abs(t_s - tk1) < abs(t_s - tk) else k
        if abs(t_s - float(t[row])) < 1e-9:
            return np.stack([self.q[row], self.v[row], self.a[row]])
        h = tk1 - tk
        s = min(max((t_s - tk) / h, 0.0), 1.0)
        s2, s3, s4, s5 = s * s, s ** 3, s ** 4, s ** 5
        basis = np.array([
            [1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5,
             10 * s3 - 15 * s4 + 6 * s5, -4 * s3 + 7 * s4 - 3 * s5, 0.5 * s3 - s4 + 0.5 * s5],
            [(-30 * s2 + 60 * s3 - 30 * s4) / h, (1 - 18 * s2 + 32 * s3 - 15 * s4) / h,
             (s - 4.5 * s2 + 6 * s3 - 2.5 * s4) / h, (30 * s2 - 60 * s3 + 30 * s4) / h,
             (-12 * s2 + 28 * s3 - 15 * s4) / h, (1.5 * s2 - 4 * s3 + 2.5 * s4) / h],
            [(-60 * s + 180 * s2 - 120 * s3) / (h * h), (-36 * s + 96 * s2 - 60 * s3) / (h * h),
             (1 - 9 * s + 18 * s2 - 10 * s3) / (h * h), (60 * s - 180 * s2 + 120 * s3) / (h * h),
             (-24 * s + 84 * s2 - 60 * s3) / (h * h), (3 * s - 12 * s2 + 10 * s3) / (h * h)]])
        ends = np.stack([self.q[k], self.v[k] * h, self.a[k] * h * h, self.q[k + 1], self.v[k + 1] * h,
                         self.a[k + 1] * h * h])
        return basis @ ends

    def at(self, t_s: ArrayLike) -> np.ndarray:
        """(3, n_axes): q, v, a at the instants ``t_s`` (an array: (3, M, n_axes))."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        t = self.t
        k = np.clip(np.searchsorted(t, t_s, side="right") - 1, 0, t.size - 2)
        h = (t[k + 1] - t[k])[:, None]
        s = np.clip((t_s - t[k])[:, None] / h, 0.0, 1.0)
        q0, v0, a0, q1, v1, a1 = self.q[k], self.v[k] * h, self.a[k] * h * h, self.q[k + 1], self.v[k + 1] * h, \
            self.a[k + 1] * h * h
        # quintic Hermite basis on [0, 1] (q, h q', h^2 q'' at both ends)
        s2, s3, s4, s5 = s * s, s ** 3, s ** 4, s ** 5
        b = [1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5,
             10 * s3 - 15 * s4 + 6 * s5, -4 * s3 + 7 * s4 - 3 * s5, 0.5 * s3 - s4 + 0.5 * s5]
        db = [-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4, s - 4.5 * s2 + 6 * s3 - 2.5 * s4,
              30 * s2 - 60 * s3 + 30 * s4, -12 * s2 + 28 * s3 - 15 * s4, 1.5 * s2 - 4 * s3 + 2.5 * s4]
        ddb = [-60 * s + 180 * s2 - 120 * s3, -36 * s + 96 * s2 - 60 * s3, 1 - 9 * s + 18 * s2 - 10 * s3,
               60 * s - 180 * s2 + 120 * s3, -24 * s + 84 * s2 - 60 * s3, 3 * s - 12 * s2 + 10 * s3]
        ends = (q0, v0, a0, q1, v1, a1)
        zero = np.zeros(())          # (sum's own start, 0, as an array: the same sums)
        q = sum((bi * e for bi, e in zip(b, ends)), zero)
        v = sum((bi * e for bi, e in zip(db, ends)), zero) / h
        a = sum((bi * e for bi, e in zip(ddb, ends)), zero) / (h * h)
        # on a row (within 1e-9 s of k or k + 1): the row itself
        near_k1 = np.abs(t_s - t[k + 1]) < np.abs(t_s - t[k])
        row = np.where(near_k1, k + 1, k)
        hit = np.abs(t_s - t[row]) < 1e-9
        q[hit], v[hit], a[hit] = self.q[row[hit]], self.v[row[hit]], self.a[row[hit]]
        before = t_s < t[0] - 1e-9
        q[before], v[before], a[before] = self.q[0], 0.0, 0.0
        return np.stack([q, v, a])


def _lag_s(m: Mount, s0: np.ndarray, track: _Track, t0: float, cycle_s: float) -> float:
    """The least time from the state onto the plan's motion (Ruckig's time-optimal join)."""
    def plan_state(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = track.at1(t)
        return x[0], x[1], x[2]
    try:
        return float(join(m.axes, s0[0], plan_state, t0, cycle_s, start_v=s0[1], start_a=s0[2], horizon_only=True))
    except LimitError:
        return float(track.t[-1] - t0)


def _on_branch(plan: Plan | SchedulePlan, state: StartState, notes: list) -> bool:
    """Is the state on the plan's branch, turns and turntable (every moving axis within
    ``ON_BRANCH_DEG`` of the plan then, the turntable where the plan has it)?"""
    m = plan.mount
    mv = _moving(m)
    here = np.asarray(state.q_deg, float)
    q_p = _Track(plan).at([float(state.t_from_aos_s)])[0, 0]
    fixed = [i for i in range(m.n_axes) if i not in mv]
    if any(abs(here[i] - q_p[i]) > TURNTABLE_TOL_DEG for i in fixed):
        notes.append(f"the turntable is at {here[0]:.3f} deg, the plan's at {q_p[0]:.3f} deg")
        return False
    far = float(np.max(np.abs(here[mv] - q_p[mv])))
    if far > ON_BRANCH_DEG:
        notes.append(f"the start state is {far:.1f} deg from the plan ({plan.strategy.describe()}): another branch "
                     f"or turn")
        return False
    return True


def _knots(t0: float, width: float, t_last: float, a0: np.ndarray, m: Mount,
           mv: Sequence[int]) -> tuple[np.ndarray, bool]:
    """Knot times from t0 over about ``width`` s: KNOT_S (LONG_KNOT_S in long windows), at least
    the time the full jerk needs to turn the start's acceleration, in buckets of KNOT_BUCKET knots;
    to the end of the time line (at_end) when the bucket would pass it."""
    h = KNOT_S if width <= LONG_WINDOW_S else LONG_KNOT_S
    turn = max(abs(a0[i]) / m.axes[i].max_jerk_deg_s3 for i in mv)      # the first interval holds the
    h = max(h, 0.05 * math.ceil(turn / 0.05 - 1e-9) + (0.05 if turn > h - 0.05 else 0.0))   # turn, and room after
    k = KNOT_BUCKET * max(1, int(math.ceil(width / h / KNOT_BUCKET - 1e-9)))
    if t0 + k * h >= t_last - 1e-9:
        k = max(2, int(math.ceil((t_last - t0) / h - 1e-9)))
        return t0 + (t_last - t0) * np.arange(k + 1) / k, True
    return t0 + h * np.arange(k + 1), False


def _graded_knots(tk: np.ndarray, width: float, lag_s: float, t_last: float) -> np.ndarray | None:
    """A window's knots graded (``ReplanTuning.graded``, windows beyond ``GRADED_FROM_S``): ``tk``'s
    spacing h near the state (``NEAR_S``), ``LONG_KNOT_S`` (or h if coarser) through the rejoin
    (from ``REJOIN_BEFORE_S`` before the time-optimal join's landing at ``lag_s`` to
    ``REJOIN_AFTER_S`` after it: the solution is back on the plan a few seconds after the landing),
    ``CATCH_KNOT_S`` while catching up, ``COARSE_KNOT_S`` on the plan after the rejoin; None where
    that would pass the end of the time line or give no fewer knots (the uniform knots then).
    (A 20.8 s window 12 s behind near the zenith: 105 knots at 0.2 s -> 54, the same worst error.)"""
    t0, h = float(tk[0]), float(tk[1] - tk[0])
    fine = max(h, LONG_KNOT_S)         # through the rejoin (a shorter window's 0.2 s only near the state)
    segs: list[tuple[int, float]] = []

    def extend(until_s: float, spacing: float) -> None:
        done = sum(k * x for k, x in segs)
        if until_s > done + 1e-9:
            segs.append((max(1, int(math.ceil((until_s - done) / spacing - 1e-9))), spacing))
    extend(NEAR_S, h)
    extend(lag_s - REJOIN_BEFORE_S, max(h, CATCH_KNOT_S))
    extend(lag_s + REJOIN_AFTER_S, fine)
    extend(width, max(h, COARSE_KNOT_S))
    steps = np.repeat([x for _, x in segs], [k for k, _ in segs])
    out = t0 + np.r_[0.0, np.cumsum(steps)]
    return None if out[-1] >= t_last - 1e-9 or out.size >= tk.size else out


def _window(plan: Plan | SchedulePlan, track: _Track, s0: np.ndarray, t0: float, width: float,
            opts: PlanOptions, tune: ReplanTuning, lag_s: float | None = None) -> _Window:
    """One re-plan window from the state: its solution, setpoints and figures (a dict), or raises."""
    m, pass_ = plan.mount, plan.pass_
    mv = _moving(m)
    tk, at_end = _knots(t0, width, float(plan.t_s[-1]), s0[2], m, mv)
    graded = False
    if (tune.graded and lag_s is not None and not at_end and width > GRADED_FROM_S and opts.solver == "convex"
            and "chase" not in opts.initial_guesses):
        # (the convex solver only: CasADi's model and the chase guess take uniform knots)
        fewer = _graded_knots(tk, width, lag_s, float(plan.t_s[-1]))
        if fewer is not None:
            tk, graded = fewer, True
    te = float(tk[-1])
    uk = track.los(tk, pass_)
    on_plan = track.at(tk)[0]                   # the plan at hand at the knots
    fade = np.clip(1.0 - (tk - t0) / max(0.6 * (te - t0), 1e-9), 0.0, 1.0)[:, None]
    guess = on_plan + (s0[0] - on_plan[0]) * fade
    if tune.join_guess and lag_s is not None and te - t0 > LONG_WINDOW_S and t0 + lag_s < te:
        # a long window (a dish far behind): the time-optimal join onto the plan, then the plan, is a
        # first guess nearer the optimum than the offset faded out (on lagging states near the zenith
        # the first step fell from ~20 deg to ~9, and the SCP from three solves to two)
        try:
            inside = tk <= t0 + lag_s
            guess = on_plan.copy()
            guess[inside] = join_path(m.axes, s0, track.at1(t0 + lag_s), lag_s, tk[inside] - t0)
        except LimitError:
            pass
    end = (np.vstack([np.full(m.n_axes, np.nan), np.zeros(m.n_axes), np.zeros(m.n_axes)]) if at_end
           else track.at([te])[:, 0])
    scored = (tk >= -1e-9) & (tk <= float(pass_.duration_s) + 1e-9)
    if not scored.any():
        raise LimitError(f"the {te - t0:.1f} s window from {t0:.1f} s ends before AOS")
    # the plan's rows after the state, none within half a row of it (a row a hair after the state is
    # a step of no time that the state's motion cannot make: seen at a state 1e-10 s before a row)
    gap = 0.5 * float(np.median(np.diff(track.t[:50]))) if track.t.size > 1 else 1e-9
    t_grid = track.t[(track.t > t0 + gap) & (track.t <= te + 1e-9)]
    if t0 < float(track.t[0]):          # before the plan at hand starts: its grid, extended back
        step = 1.0 / opts.rate_hz
        back = float(track.t[0]) - step * np.arange(1, int((float(track.t[0]) - t0) / step + 1e-9) + 1)[::-1]
        t_grid = np.r_[back[back > t0 + 1e-9], t_grid]
    sample_t = np.r_[t0, t_grid]
    if at_end and sample_t[-1] < te - 1e-9:
        sample_t = np.r_[sample_t, te]
    objective = "loss" if opts.objective == "loss" else "max"
    tried: list[str] = []
    limit_failed = False
    for scale in LIMIT_SCALES:
        problem = WindowProblem(m, tk, uk, s0.copy(), end, objective, scale, scored, opts.tolerance_deg,
                                exact_start=True, graded=graded, room=LIMIT_ROOM)
        sol = _solve_window(problem, guess, opts, _convex(tune))
        if not np.isfinite(sol.max_error_deg):
            tried.append(sol.status)
            continue
        full_q = problem.full_q(sol.q)
        full_v, full_a = np.zeros_like(full_q), np.zeros_like(full_q)
        full_v[:, mv], full_a[:, mv] = sol.v, sol.a
        try:
            seg = segment_setpoints(tk, full_q, full_v, full_a, m.axes, sample_t)
            seg[0][0], seg[1][0], seg[2][0] = s0          # the first row is the state itself
            validate_setpoints(m, sample_t, *seg, label=f"re-plan window {t0:.1f}-{te:.1f} s")
        except LimitError as exc:
            tried.append(f"at {scale:.4g} of the limits: {exc}")
            limit_failed = True
            continue
        errs = problem.errors_deg(sol.q)
        plan_errs = pointing_error_deg(m.forward(on_plan), uk)
        n = min(3, max(1, tk.size // 4))
        near, near_plan = errs[-1 - n:-1][scored[-1 - n:-1]], plan_errs[-1 - n:-1][scored[-1 - n:-1]]
        edge = bool(not at_end and near.size and sol.max_error_deg > opts.tolerance_deg and
                    float(np.max(near)) >= 0.7 * sol.max_error_deg and
                    float(np.max(near - near_plan)) > 0.01)
        return {"sol": sol, "seg": seg, "t": sample_t, "tk": tk, "te": te, "edge": edge, "scale": scale,
                "max": sol.max_error_deg, "at_end": at_end}
    raise (LimitError if limit_failed else SolverError)(
        f"the {te - t0:.1f} s window from {t0:.1f} s: " + "; ".join(tried[:2]))


def _assemble(plan: Plan | SchedulePlan, track: _Track, w: _Window, opts: PlanOptions, notes: list[str],
              spent_s: float) -> Plan:
    """The window's rows, then the plan at hand's rows after it; validated; a Plan."""
    from .plan import Plan
    m, pass_ = plan.mount, plan.pass_
    t_new, (q_new, v_new, a_new) = w["t"], w["seg"]
    keep = plan.t_s > w["te"] + 1e-9
    u_new = track.los(t_new, pass_)
    t = np.r_[t_new, plan.t_s[keep]]
    q_kept = plan.q_deg[keep]
    err_kept = plan.error_deg[keep]
    fixed = [i for i in range(m.n_axes) if i not in _moving(m)]
    if fixed and np.any(q_kept[:, fixed] != q_new[0, fixed]):
        # AZ/X/Y: the turntable is where the state has it (within TURNTABLE_TOL_DEG of the plan's):
        # the kept rows turned with it, their pointing errors taken again
        q_kept = q_kept.copy()
        q_kept[:, fixed] = q_new[0, fixed]
        err_kept = pointing_error_deg(m.forward(q_kept), plan.los_enu[keep])
    q = np.vstack([q_new, q_kept])
    v = np.vstack([v_new, plan.rate_deg_s[keep]])
    a = np.vstack([a_new, plan.accel_deg_s2[keep]])
    # never return a plan beyond a limit: the window's rows and the seam onto the first kept row;
    # the kept rows are the plan at hand's own (checked once a plan, _rows_valid), each check being
    # per row or between consecutive rows (on AZ/X/Y the turntable's constant is the seam row's);
    # where the plan at hand's rows do not pass, every row, as before (its message's row numbers)
    seam = t_new.size + 1
    if _rows_valid(plan):
        validate_setpoints(m, t[:seam], q[:seam], v[:seam], a[:seam], label="re-plan")
    else:
        validate_setpoints(m, t, q, v, a, label="re-plan")
    u = np.vstack([u_new, plan.los_enu[keep]])
    err = np.r_[pointing_error_deg(m.forward(q_new), u_new), err_kept]
    q_ref = np.vstack([np.column_stack([np.interp(t_new, plan.t_s, plan.reference_q_deg[:, i])
                                        for i in range(m.n_axes)]), plan.reference_q_deg[keep]])
    sol, tk = w["sol"], w["tk"]
    why, objective = sol.notes if len(sol.notes) == 2 else ("", "max")
    holds = any(x.keyhole and x.end_s > tk[0] and x.start_s < tk[-1] for x in plan.windows)  # over a keyhole
    report = WindowReport(float(tk[0]), float(tk[-1]), tk.size, sol.solver, _window_status(sol), sol.max_error_deg,
                          sol.solve_time_s, sol.iterations, why, objective, holds)
    windows = (report,) + tuple(x for x in plan.windows if x.end_s > w["te"] + 1e-9)
    status = "ok" if report.status == "ok" else report.status.split(":")[0]
    if status not in ("ok", "iteration-limit", "solver-stopped"):
        status = "solver-stopped"
    reason = "" if report.status == "ok" else f"re-plan window {report.start_s:.1f}-{report.end_s:.1f} s: {report.status}"
    joined = "the end of the time line, at rest" if w["at_end"] else f"the plan at {w['te']:.1f} s"
    notes = list(notes) + [f"re-planned from the state at {float(t[0]):.2f} s: a {w['te'] - float(t[0]):.1f} s window "
                           f"({tk.size} knots, {w['scale']:.4g} of the limits) joined to {joined}"]
    q0 = tuple(float(x) for x in q[0])
    out = Plan(pass_, m, plan.strategy, opts, t, q, v, a, u, err, q_ref, windows, plan.baselines,
               Slew(q0, q0, 0.0, "re-planned from the given start state: no pre-positioning slew"), spent_s,
               tuple(plan.notes) + tuple(notes), status, "plan", reason, (), )
    _mark_valid(out)            # its rows checked (the next re-plan's plan at hand, in a loop)
    return out


_VALID: dict[int, weakref.ref] = {}      # plans whose rows passed validate_setpoints, by id (alive)


def _mark_valid(plan: Plan | SchedulePlan) -> None:
    key = id(plan)

    def forget(_ref: weakref.ref) -> None:       # the plan gone: its id may be reused
        _VALID.pop(key, None)
    _VALID[key] = weakref.ref(plan, forget)


def _rows_valid(plan: Plan | SchedulePlan) -> bool:
    """Do the plan at hand's rows pass ``validate_setpoints`` (checked once a plan object: a plan's
    arrays are not written after it is made; ~4 ms on a 7600-row pass, each re-plan)?"""
    ref = _VALID.get(id(plan))
    if ref is not None and ref() is plan:
        return True
    try:
        validate_setpoints(plan.mount, plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2)
    except LimitError:
        return False
    _mark_valid(plan)
    return True


_CONVEX_REPLAN: dict[tuple[float | None, int, bool, bool], ConvexReshaper] = {}


def _convex(tune: ReplanTuning) -> ConvexReshaper:
    """The re-plan's own convex solver, one per SCP setting (its compiled window shapes kept
    between re-plans)."""
    key = (tune.settle_step_deg, tune.flat_after, tune.settle_later, tune.fast_ipm)
    if key not in _CONVEX_REPLAN:
        from .convex import ConvexReshaper
        # converged at 0.1 % (1e-4 deg) of improvement, not 0.01 %: one Clarabel solve fewer in most
        # re-plans, at most 0.1 % on a worst error the whole-pass plan already has
        _CONVEX_REPLAN[key] = ConvexReshaper(tol=1e-3, abs_tol_deg=1e-4, settle_step_deg=tune.settle_step_deg,
                                             flat_after=tune.flat_after, settle_later=tune.settle_later,
                                             fast=tune.fast_ipm)
    return _CONVEX_REPLAN[key]
