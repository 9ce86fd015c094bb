"""Planning a pass: strategy, keyhole windows, reshaping, setpoints, baselines.

``plan_pass(pass_, mount, options)`` returns a :class:`Plan` whose setpoints respect every limit
of the mount (position, rate, acceleration, jerk) or raises; it never returns a plan it has not
checked. Steps:

1. Strategy (discrete, scored cheaply on the reference's demand at 1 Hz): IK branch (flip when
   the elevation axis allows it), whole azimuth turns within the range, the AZ/X/Y turntable
   (the X axis at beta = 0..150 deg to the orbit), and for every keyhole with a large azimuth
   swing, the swing the other way round (the two local optima of the problem).
2. Windows (``planner.windows``): where the reference needs more than a limit (rate,
   acceleration or jerk, sampled at the controller rate), padded so the optimiser has room, plus
   the running start (a pre-roll before AOS from a pre-positioned state at rest that the optimiser
   chooses, so the mount reaches AOS already moving) and the braking after LOS; each is a
   ``WindowProblem`` joined to the reference at its inner ends.
3. Reshaping: convex SCP from the first guesses in ``PlanOptions.initial_guesses`` (the
   reference; optionally a rate-limited chase of it); with the default objective
   ``max-then-time`` a second stage (least time above the tolerance, the worst error held within
   1 %); then CasADi warm-started from the convex result (``solver='casadi'``), shipped unless IPOPT
   fails, ends worse beyond its tolerance, or spends more time above the tolerance (max-then-time).
4. Setpoints at the controller rate: inside windows on the optimised constant-jerk motion, every
   step produced and checked by Ruckig (``timing.segment_setpoints``); the reference outside.
   Checked against the limits; if a window's setpoints do not fit, it is solved again with a
   growing margin on the limits (0.05 % up to 10 %).
5. Baselines on the same pass, and the toppra pre-positioning slew from park to the plan's first
   (resting) state.

``Plan.status`` (``STATUS_VALUES``): "ok"; "iteration-limit" or "solver-stopped" (an optimised plan
is shipped, validated, but a window's solver stopped before its convergence test); or
"baseline-shipped: solver-failed" / "baseline-shipped: limit-failed" /
"baseline-shipped: worse-than-baseline" (no optimised plan: the best baseline, a validated
followable stream, is shipped, ``Plan.shipped`` names it, ``Plan.status_reason`` says why).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .scan import ScanPlan
    from .schedule import SchedulePlan

from .baselines import TrackedPath, follower_job, run_servos, satnogs_flip_applies, stepping_job
from .candidates import beside, search
from .convex import ConvexReshaper
from .errors import LimitError, SolverError
from .fastplan import Grid
from .mounts import JointPath, Mount
from .options import PlanOptions, StartState
from .reshape import WindowProblem, WindowSolution
from .setpoints import validate_setpoints
from .slew import Slew, check_park, time_slew
from .strategy import (
    Strategy,
    _los,
    _path_at,
    _reference,
    choose_strategies,
    needs_reshaping_at_rates,
    pass_grid,
)
from .windows import PlanMemo, Timeline, WindowReport, plan_path, roll_s

# the baselines' time grid (seconds from AOS) with the line of sight and its derivatives on it

__all__ = ["Plan", "PlanOptions", "StartState", "Strategy", "WindowReport", "plan_pass", "plan_candidates",
           "plan_whole_from_state", "baselines_for",
           "choose_strategies", "needs_reshaping_at_rates", "STATUS_VALUES"]

STATUS_VALUES = ("ok", "iteration-limit", "solver-stopped", "baseline-shipped: solver-failed",
                 "baseline-shipped: limit-failed", "baseline-shipped: worse-than-baseline")
_CONVEX = ConvexReshaper()    # one solver per process: its compiled problems outlive a plan


@dataclass(frozen=True)
class Plan:
    """A checked plan. The arrays cover the whole motion: from the pre-roll before AOS (t_s < 0,
    the first row at rest) through the pass to the braking after LOS; ``in_pass`` marks AOS..LOS,
    where ``metrics`` and ``tracked`` are taken (as for the baselines)."""

    pass_: Pass | CircularPass
    mount: Mount
    strategy: Strategy
    options: PlanOptions
    t_s: np.ndarray
    q_deg: np.ndarray
    rate_deg_s: np.ndarray
    accel_deg_s2: np.ndarray
    los_enu: np.ndarray
    error_deg: np.ndarray
    reference_q_deg: np.ndarray
    windows: tuple[WindowReport, ...]
    baselines: dict[str, TrackedPath]
    slew: Slew
    solve_time_s: float
    notes: tuple[str, ...] = field(default=())
    status: str = "ok"                   # one of STATUS_VALUES
    shipped: str = "plan"                # "plan" or the name of the baseline shipped instead
    status_reason: str = ""
    window_solutions: tuple[tuple[WindowProblem, WindowSolution], ...] = field(default=(), repr=False, compare=False)   # (WindowProblem, WindowSolution)
    scan_plan: ScanPlan | None = None    # the scan the plan left room for, its span and pauses (planner.scanplan)

    @property
    def needs_reshaping(self) -> bool:
        """Does the reference of the chosen discrete strategy exceed a limit somewhere?"""
        return self.strategy.score > 0.0

    @property
    def in_pass(self) -> np.ndarray:
        return (self.t_s >= -1e-9) & (self.t_s <= float(self.pass_.duration_s) + 1e-9)

    @property
    def motion_start_s(self) -> float:
        """When the shipped motion starts (seconds from AOS): the mount must be at rest at q_deg[0] by then."""
        return float(self.t_s[0])

    @property
    def motion_end_s(self) -> float:
        return float(self.t_s[-1])

    def tracked(self) -> TrackedPath:
        """The plan from AOS to LOS as a tracked path, comparable with the baselines."""
        k = self.in_pass
        return TrackedPath("plan", self.t_s[k], self.q_deg[k], self.rate_deg_s[k], self.accel_deg_s2[k],
                           self.error_deg[k])

    def metrics(self) -> dict:
        return self.tracked().metrics(self.options.tolerance_deg)


def load_solvers() -> None:
    """Import now what the first plan imports (Clarabel and scipy.sparse, CasADi, toppra with the
    matplotlib it loads; each from its own module): ``import planner`` leaves them to the first
    plan, 1-4 s of imports here (CasADi the most) that hold the interpreter lock throughout. A
    long-running process that plans beside a real-time loop (the proxy, ``track-pass --serve``)
    calls this before the loop starts, as ``import planner`` did for it before the imports were
    made lazy."""
    from . import nlp  # noqa: F401  (CasADi, imported by planner/nlp.py)
    from .convex import _solver_modules
    from .slew import _toppra
    _solver_modules()
    _toppra()


def plan_pass(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions | None = None, *, strategy_limit: int = 2,
              workers: int | None = None) -> Plan | SchedulePlan:
    """Plan ``pass_`` (orbit.Pass or orbit.synthetic.CircularPass) for ``mount``. A mount with an
    on-off ``[controller]`` gets a command schedule instead (``planner.schedule``). ``workers``:
    threads for the screening of a candidate's variants (``planner.candidates``; default 2 where
    there are two cores, 1 runs everything in order; the plan is the same either way).

    With ``options.start_state`` (a mount that is already somewhere, moving) the pass is planned
    once as a whole, then re-planned from the state (``planner.replan``: one way to start from a
    state); the result starts at the state's time and state, or ``ReplanError`` is raised (a
    ``SolverError``: nothing that starts elsewhere is ever shipped)."""
    options = options or PlanOptions()
    check_park(options.park_deg, mount.axes)
    if options.scan is not None:
        from .scanplan import plan_pass_scanned
        return plan_pass_scanned(pass_, mount, options, strategy_limit=strategy_limit, workers=workers)
    if getattr(mount, "controller", None) is not None:
        from .schedule import plan_schedule
        return plan_schedule(pass_, mount, options, strategy_limit=strategy_limit)
    state = options.start_state
    if state is not None:
        from .replan import check_start, replan
        check_start(state, mount, pass_)
        whole_options = replace(options, start_state=None)      # the whole pass, as plan_pass plans it
        whole = plan_candidates(pass_, mount, whole_options, choose_strategies(pass_, mount, whole_options),
                                strategy_limit, workers)
        return replan(whole, state, options)
    return plan_candidates(pass_, mount, options, choose_strategies(pass_, mount, options), strategy_limit, workers)


def plan_whole_from_state(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions, *, strategy_limit: int = 2,
                          workers: int | None = None) -> Plan:
    """The whole-pass planner over a time line that starts at ``options.start_state`` (the strategy
    search, every window, the time stage, at the options' knots): what ``plan_pass`` did from a
    state before ``planner.replan``. Kept as the reference a re-plan is measured against
    (bench/bench_replan.py, tests/test_replan.py), never used live: it takes seconds. Raises
    ``SolverError``/``LimitError`` where it finds no plan (it never ships a baseline from AOS)."""
    from .replan import check_start
    state = options.start_state
    check_start(state, mount, pass_)
    candidates = choose_strategies(pass_, mount, options)
    if mount.type == "azxy":      # the turntable is where it is
        if state is None:
            raise ValueError("plan_whole_from_state: an AZ/X/Y mount needs options.start_state (where its turntable is)")
        candidates = [(replace(s, turntable_deg=state.q_deg[0]), m, p) for s, m, p in candidates[:1]]
    return plan_candidates(pass_, mount, options, candidates, strategy_limit, workers)


def plan_candidates(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions,
                    candidates: list[tuple[Strategy, Mount, JointPath]], strategy_limit: int = 2,
                    workers: int | None = None, reserve: np.ndarray | None = None) -> Plan:
    """``plan_pass`` over the given discrete candidates ((Strategy, Mount, JointPath), best first:
    ``choose_strategies``), or from ``options.start_state`` on (``plan_whole_from_state``).
    ``reserve``: (3, N, n_axes) rate, acceleration and jerk kept free at each sample of the plan's
    time line (a scan's demand: ``planner.scanplan``)."""
    t0 = time.perf_counter()
    tl, u_c, ud_c, udd_c = _timeline(pass_, mount, options, reserve)
    ins = tl.in_pass
    grid = pass_grid(pass_, options, tl, (u_c, ud_c, udd_c))       # the baselines' time grid
    # the first candidate's baselines beside the search (the compiled servo releases the GIL): the
    # plan's own unless it chooses another candidate's reference (then they are made for that one)
    early = beside(workers, _baselines_noted, pass_, candidates[0][1], candidates[0][0], options, grid)
    memo = PlanMemo()
    best, failures, notes = search(pass_, candidates, options, tl, (u_c, ud_c, udd_c), _CONVEX, memo,
                                   strategy_limit, workers)
    if best is None and options.start_state is not None:
        raise (SolverError if any(isinstance(e, SolverError) for e in failures) else LimitError)(
            "no plan from the start state: " + "; ".join(str(e) for e in failures))
    if best is None:
        return _ship_baseline(pass_, candidates[0], options, tl, u_c, notes, t0,
                              "solver-failed" if any(isinstance(e, SolverError) for e in failures) else "limit-failed",
                              "; ".join(str(e) for e in failures),
                              _baselines_chosen(early, candidates[0], candidates[0], pass_, options, notes, grid))
    _, parts = best
    m, strat = parts["mount"], parts["strategy"]
    baselines = _baselines_chosen(early, (strat, m), candidates[0], pass_, options, notes, grid)
    worst_ok = min(b.metrics()["max_error_deg"] for b in baselines.values())
    mine = float(np.max(parts["err"][ins]))
    if mine > worst_ok + 1e-9 and options.start_state is not None:
        # the baselines start at AOS on the reference, not where the mount is: none can be shipped instead
        notes.append(f"from the start state at {options.start_state.t_from_aos_s:.1f} s: {mine:.4f} deg over the rest "
                     f"of the pass; the baselines from AOS ({worst_ok:.4f} deg) cannot start there: the plan is kept")
    elif mine > worst_ok + 1e-9:
        # worse than a baseline: once more with knots twice as fine, else ship the best baseline
        finer = replace(options, knot_spacing_s=options.knot_spacing_s / 2)
        tl2, u2, ud2, udd2 = _timeline(pass_, mount, finer, reserve)
        try:
            score2, parts2 = plan_path(pass_, m, strat, parts["path"], finer, tl2, u2, ud2, udd2, _CONVEX)
            mine2 = float(np.max(parts2["err"][tl2.in_pass]))
        except (SolverError, LimitError) as exc:
            mine2 = math.inf
            notes.append(f"re-planning with {finer.knot_spacing_s:g} s knots failed: {exc}")
        notes.append(f"plan with {options.knot_spacing_s:g} s knots ({mine:.4f} deg) was worse than a baseline "
                     f"({worst_ok:.4f} deg): re-planned with {finer.knot_spacing_s:g} s knots ({mine2:.4f} deg)")
        if mine2 > worst_ok + 1e-9:
            return _ship_baseline(pass_, (strat, m, None), options, tl, u_c, notes + parts["notes"], t0,
                                  "worse-than-baseline", f"the optimised plan ({min(mine, mine2):.4f} deg) is worse "
                                  f"than a baseline ({worst_ok:.4f} deg)", baselines, parts["windows"])
        parts, tl, u_c = parts2, tl2, u2        # (mine2 is finite: parts2 was made)
    status = "ok"
    for word in ("iteration-limit", "solver-stopped"):
        if any(w.status.startswith(word) for w in parts["windows"]):
            status = word
    reason = "; ".join(f"window {w.start_s:.1f}-{w.end_s:.1f} s: {w.status}" for w in parts["windows"]
                       if w.status != "ok")
    slew = _slew(m, options, parts["q"][0])
    q_ref_full = parts["q_ref"]
    return Plan(pass_, m, strat, options, tl.t_s, parts["q"], parts["v"], parts["a"], u_c, parts["err"], q_ref_full,
                tuple(parts["windows"]), baselines, slew, time.perf_counter() - t0, tuple(notes + parts["notes"]),
                status, "plan", reason, tuple(parts["solved"]))


def _timeline(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions, reserve: np.ndarray | None = None
              ) -> tuple[Timeline, np.ndarray, np.ndarray, np.ndarray]:
    """The controller grid (seconds from AOS) with the line of sight and its derivatives on it.

    From AOS to the last whole step before LOS, plus (running start) a pre-roll before AOS and a
    braking time after LOS of ``roll_s`` each; or from ``options.start_state`` on."""
    rate = options.rate_hz
    duration = float(pass_.duration_s)
    n_pass = int(math.floor(duration * rate + 1e-9))
    post = roll_s(mount, options.knot_spacing_s) if options.running_start else 0.0
    n_post = int(round(post * rate))
    state = options.start_state
    start: np.ndarray | None
    if state is not None:
        t0 = float(state.t_from_aos_s)
        n = int(math.floor(((n_pass + n_post) / rate - t0) * rate + 1e-9))
        t = t0 + np.arange(n + 1) / rate
        start = np.array([state.q_deg, state.rate_deg_s, state.accel_deg_s2], float)
    elif options.running_start:
        t = np.arange(-n_post, n_pass + n_post + 1) / rate
        start = np.vstack([np.full(mount.n_axes, np.nan), np.zeros(mount.n_axes), np.zeros(mount.n_axes)])
    else:
        t, start = np.arange(n_pass + 1) / rate, None
    if reserve is not None and np.shape(reserve)[:2] != (3, t.size):
        raise ValueError(f"reserve has shape {np.shape(reserve)}, expected (3, {t.size}, n_axes) on the time line")
    return (Timeline(t, duration, start, brake=options.running_start, reserve=reserve), *_los(pass_, t))


def _slew(m: Mount, options: PlanOptions, first_q: np.ndarray) -> Slew:
    if options.start_state is not None:
        q = tuple(options.start_state.q_deg)
        return Slew(q, q, 0.0, "planned from the given start state: no pre-positioning slew")
    park = np.array(options.park_deg if options.park_deg is not None else
                    [min(max(0.0, a.min_deg), a.max_deg) if a.name != "elevation" else min(90.0, a.max_deg)
                     for a in m.axes], float)
    return time_slew(m.axes, park, first_q)


def _ship_baseline(pass_: Pass | CircularPass, candidate: tuple[Strategy, Mount, JointPath | None], options: PlanOptions,
                   tl: Timeline, u_c: np.ndarray, notes: list[str], t0: float, why: str, reason: str,
                   baselines: dict[str, TrackedPath] | None = None, windows: Sequence[WindowReport] = ()) -> Plan:
    """No optimised plan: ship the best baseline (a validated, followable stream) and say so."""
    strat, m, _ = candidate
    if baselines is None:
        baselines = _baselines_for(pass_, m, strat, options, notes)
    name, bl = min(baselines.items(), key=lambda kv: kv[1].metrics()["max_error_deg"])
    validate_setpoints(m, bl.t_s, bl.q_deg, bl.rate_deg_s, bl.accel_deg_s2, label=f"baseline {name}")
    notes = list(notes) + [f"no optimised plan ({why}: {reason}): the {name} baseline is shipped"]
    t_b = bl.t_s
    u_b = _los(pass_, t_b)[0]
    return Plan(pass_, m, strat, options, t_b, bl.q_deg, bl.rate_deg_s, bl.accel_deg_s2, u_b, bl.error_deg, bl.q_deg,
                tuple(windows), baselines, _slew(m, options, bl.q_deg[0]), time.perf_counter() - t0, tuple(notes),
                f"baseline-shipped: {why}", name, reason)


def _base_of(strategy: Strategy) -> Strategy:
    """The plain IK reference of a strategy (not its composite variants: over the top, other swing)."""
    return replace(strategy, branch=strategy.branch.split(">")[0], swing="reference")


def _baselines_for(pass_: Pass | CircularPass, m: Mount, strategy: Strategy, options: PlanOptions, notes: list[str],
                   grid: Grid | None = None) -> dict[str, TrackedPath]:
    t_ctrl, u_c, ud_c, udd_c = grid if grid is not None else pass_grid(pass_, options)
    base = _base_of(strategy)
    path = _path_at(m, u_c, base, base.turntable_deg)
    q_ref, v_ref, _ = _reference(m, path, ud_c, udd_c)
    jobs = {"follower": follower_job(q_ref, v_ref, u_c, base.branch),
            "gpredict": stepping_job(t_ctrl, q_ref, u_c, options.gpredict_tolerance_deg, branch=base.branch)}
    max_el = float(np.degrees(np.max(np.arcsin(np.clip(u_c[:, 2], -1, 1)))))
    if satnogs_flip_applies(m, max_el):
        try:
            flip = m.joint_path(u_c, "flip")
            fq, fv, _ = _reference(m, flip, ud_c, udd_c)
            jobs["satnogs-flip"] = follower_job(fq, fv, u_c, "flip", name="satnogs-flip")
        except LimitError as exc:
            notes.append(f"SatNOGS flip rule not applicable: {exc}")
    return dict(zip(jobs, run_servos(m, t_ctrl, jobs.values())))     # one servo loop for all of them


def _baselines_noted(pass_: Pass | CircularPass, m: Mount, strategy: Strategy, options: PlanOptions,
                     grid: Grid) -> tuple[dict[str, TrackedPath], list[str]]:
    notes: list[str] = []
    return _baselines_for(pass_, m, strategy, options, notes, grid), notes


def _baselines_chosen(early: Future[tuple[dict[str, TrackedPath], list[str]]] | None,
                      chosen: tuple[Strategy, Mount] | tuple[Strategy, Mount, JointPath],
                      first: tuple[Strategy, Mount, JointPath], pass_: Pass | CircularPass, options: PlanOptions,
                      notes: list[str], grid: Grid) -> dict[str, TrackedPath]:
    """The baselines of the chosen (strategy, mount): those made beside the search (``early``, a
    Future of the first candidate's, or None) when the chosen one has the first's reference, else
    made now; their notes go where a sequential plan puts them."""
    strat, m = chosen[0], chosen[1]
    if early is not None and m is first[1] and _base_of(strat) == _base_of(first[0]):
        baselines, more = early.result()
        notes.extend(more)
        return baselines
    return _baselines_for(pass_, m, strat, options, notes, grid)


def baselines_for(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions | None = None) -> dict[str, TrackedPath]:
    """What today's station software gets on ``pass_`` without planning it: the baselines of
    ``plan_pass`` on the plain reference of the best discrete strategy (``plan_pass`` uses the
    strategy its plan chose, which is this one unless a second candidate planned better)."""
    options = options or PlanOptions()
    strategy, m, _ = choose_strategies(pass_, mount, options)[0]
    return _baselines_for(pass_, m, strategy, options, [])
