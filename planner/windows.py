"""Keyhole windows: where the reference needs more than a limit, padded and merged, plus the running
start before AOS and the braking after LOS; each solved as a ``WindowProblem`` (convex SCP, then
CasADi), turned into Ruckig-checked setpoints and checked against the limits; a window whose
error peaks at its edge is widened.

The plan's time line (``Timeline``) runs from a pre-roll before AOS (the mount waits at rest at a
position the optimiser chooses, then starts moving, so it reaches AOS already on the move) to a
post-roll after LOS (it keeps moving past LOS and brakes to rest). Errors count only from AOS to
LOS. With ``PlanOptions.start_state`` the time line starts at that state instead.

Solver outcomes are kept apart: a window's solver failure raises ``SolverError`` (no usable
solution), setpoints that do not fit the limits at any margin raise ``LimitError``, and a window
that shipped a solution reports ``ok``, ``iteration-limit`` or ``solver-stopped: ...`` in its status,
with the solver whose result it ships and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from .axes import time_to_rate_s
from .convex import ConvexReshaper
from .errors import LimitError, SolverError
from .mounts import JointPath, Mount, pointing_error_deg
from .options import PlanOptions
from .reshape import WindowProblem, WindowSolution
from .setpoints import validate_setpoints
from .strategy import Reference, Strategy, _excess, _los, _moving, _reference
from .timing import segment_setpoints

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

START_KNOT_S = 0.2            # knot spacing of a short window at the start or the end of the time line ...
START_WINDOW_FINE_S = 45.0    # ... when it is at most this long
BOUNDARY_KNOT_S = 0.5         # ... or of this spacing, when the reference there is followable
KNOT_BUCKET = 8               # windows grow to a multiple of this many knots, so compiled problems are reused
LIMIT_SCALES = (1.0, 0.9995, 0.998, 0.99, 0.97, 0.9)   # margins tried when setpoints do not fit
LEX_SLACK = 0.01              # max-then-time: the worst error may grow by this fraction in the second stage ...
LEX_CAP = 0.008               # ... of which the knots get this much (the rest covers the error between knots)
REWEIGHT_ROUNDS = 1           # max-then-time: convex rounds of the reweighted summed excess
REWEIGHT_EPS = 0.1            # ... w = 1 / (excess + REWEIGHT_EPS * tolerance)
TIME_STAGE_IPOPT_ITERATIONS = 150   # IPOPT's own try at the time stage, when the convex one did not help
CASADI_REL_TOL = 1e-5         # a CasADi result at most this much (relative, or 1e-5 deg) worse than the
                              # convex one is within IPOPT's own tolerance on the same problem: shipped


@dataclass(frozen=True)
class Timeline:
    """The controller grid of a plan (seconds from AOS), the pass's LOS time, and the state at its
    first sample: a NaN position means 'pre-positioned at rest where the optimiser chooses'."""

    t_s: np.ndarray
    duration_s: float
    start: np.ndarray | None   # (3, n_axes): q, v, a at t_s[0]; None: at rest on the reference (no pre-roll)
    brake: bool = True         # the last window ends at rest (after LOS); else its end state is free
    # (3, N, n_axes) or None: rate, acceleration and jerk reserved at each sample of t_s (a scan's
    # demand, ``planner.scan.scan_joint_bound``): the plan keeps within the limits less these
    reserve: np.ndarray | None = field(default=None, repr=False, compare=False)

    def reserved_over(self, v: np.ndarray, a: np.ndarray, moving: list[int], axes: tuple) -> np.ndarray:
        """Where a motion on the time line (v, a: (N, n_axes)) leaves less room than ``reserve`` asks
        (its rate, acceleration or jerk plus the reservation beyond a limit); all False without one."""
        out = np.zeros(self.t_s.size, bool)
        if self.reserve is None:
            return out
        dt = np.diff(self.t_s)
        for i in moving:
            ax = axes[i]
            out |= np.abs(v[:, i]) + self.reserve[0, :, i] > ax.max_rate_deg_s
            out |= np.abs(a[:, i]) + self.reserve[1, :, i] > ax.max_accel_deg_s2
            j = np.abs(np.diff(a[:, i])) / dt + np.maximum(self.reserve[2, 1:, i], self.reserve[2, :-1, i])
            over_j = j > ax.max_jerk_deg_s3
            out |= np.r_[over_j, False] | np.r_[False, over_j]
        return out

    def knot_reserve(self, tk: np.ndarray, moving: list[int]) -> np.ndarray | None:
        """The reservation on knots ``tk`` (the moving axes): per interval the most it asks over the
        samples of the interval (its ends included), (3, K, n); None without one."""
        if self.reserve is None:
            return None
        r = self.reserve[:, :, moving]
        lo = np.searchsorted(self.t_s, tk[:-1] - 1e-9, side="left")
        hi = np.searchsorted(self.t_s, tk[1:] + 1e-9, side="right")
        lo = np.clip(np.minimum(lo, hi - 1) - 1, 0, self.t_s.size - 1)    # one sample beyond each end
        hi = np.clip(hi + 1, 1, self.t_s.size)
        out = np.empty((3, tk.size - 1, len(moving)))
        for k, (a_, b_) in enumerate(zip(lo, hi)):
            out[:, k] = r[:, a_:b_].max(axis=1)
        return out

    @property
    def first_s(self) -> float:
        return float(self.t_s[0])

    @property
    def last_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def in_pass(self) -> np.ndarray:
        return (self.t_s >= -1e-9) & (self.t_s <= self.duration_s + 1e-9)


@dataclass(frozen=True)
class WindowReport:
    start_s: float
    end_s: float
    knots: int
    solver: str             # whose result the window ships: "casadi" | "convex"
    status: str             # "ok" | "iteration-limit" | "solver-stopped: ..."
    max_error_deg: float    # at the knots from AOS to LOS
    solve_time_s: float
    iterations: int
    shipped_because: str = ""
    objective: str = "max"  # the objective of the shipped stage: "max" | "time" | "loss"
    keyhole: bool = True    # the reference exceeds a limit inside the window (a keyhole); False: the
                            # window is the running start at AOS or the braking at LOS alone


# a candidate path's reference on the time line (q, v, a) and where it exceeds a limit
PaddedReference = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
# one window reshaped: its solution, its setpoints on the time line (q, v, a; None: the first stage
# alone), its knot times, which samples of the time line it covers, and the error at its scored knots
WindowResult = tuple[WindowSolution, tuple[np.ndarray, np.ndarray, np.ndarray] | None, np.ndarray, np.ndarray,
                     np.ndarray]


@dataclass
class PlanMemo:
    """What one ``plan_pass`` computes once for all its candidates (``plan_path``'s ``memo``): the
    padded references (by the ids of mount and path, which are held with them), the windows' first
    stages and the windows reshaped."""

    references: dict[tuple[int, int], tuple[JointPath, Mount, PaddedReference]] = field(default_factory=dict)
    first_stages: dict[tuple[object, ...], WindowSolution] = field(default_factory=dict)
    windows: dict[tuple[object, ...], WindowResult] = field(default_factory=dict)


class PathParts(TypedDict):
    """What ``plan_path`` makes of one candidate path besides its score."""

    mount: Mount
    strategy: Strategy
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    err: np.ndarray
    q_ref: np.ndarray
    v_ref: np.ndarray
    windows: list[WindowReport]
    notes: list[str]
    path: JointPath
    solved: list[tuple[WindowProblem, WindowSolution]]


def roll_s(mount: Mount, knot_spacing_s: float) -> float:
    """Length of the pre-roll before AOS and of the braking after LOS: twice the time an axis needs
    from rest to full rate (and at least two knots, 2 s), in whole seconds (so a knot lands on AOS)."""
    need = max(float(time_to_rate_s(a.max_rate_deg_s, a.max_accel_deg_s2, a.max_jerk_deg_s3)) for a in mount.axes)
    return float(math.ceil(max(2.0 * need, 2.0 * knot_spacing_s, 2.0) - 1e-9))


def _windows(tl: Timeline, q: np.ndarray, v: np.ndarray, a: np.ndarray, over: np.ndarray, mount: Mount,
             options: PlanOptions) -> list[tuple[float, float]]:
    """Padded, merged [start, end] intervals (seconds from AOS) to reshape: the running start,
    the braking after LOS, and every stretch where the reference exceeds a limit."""
    t = tl.t_s
    moving = _moving(mount)
    vmax = np.array([mount.axes[i].max_rate_deg_s for i in moving])
    amax = np.array([mount.axes[i].max_accel_deg_s2 for i in moving])
    jmax = np.array([mount.axes[i].max_jerk_deg_s3 for i in moving])
    inside = np.flatnonzero(tl.in_pass)
    k0, k1 = inside[0], inside[-1]

    def catch(k: int) -> float:      # time to reach the reference's motion at sample k from rest
        return float(np.max(time_to_rate_s(np.abs(v[k, moving]), amax, jmax) + np.abs(a[k, moving]) / jmax))

    spans: list[list[float]] = [[tl.first_s, max(t[k0], 0.0) + max(4.0 * catch(k0), 5.0)],
             [tl.duration_s - max(4.0 * catch(k1), 5.0), tl.last_s]]
    if over.any():
        edges = np.diff(np.r_[0, over.astype(np.int8), 0])
        for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1):
            travel = np.abs(q[e, moving] - q[s, moving])
            pad = max(options.window_pad_s, float(np.max(travel / vmax)) * 0.75)
            spans.append([t[s] - pad, t[e] + pad])
    spans = sorted([[max(tl.first_s, a_), min(tl.last_s, b_)] for a_, b_ in spans])
    merged: list[list[float]] = []
    for span in spans:
        if merged and span[0] <= merged[-1][1] + 2 * options.knot_spacing_s:
            merged[-1][1] = max(merged[-1][1], span[1])
        else:
            merged.append(list(span))
    return [(a_, b_) for a_, b_ in merged if b_ - a_ > 1e-6]


def _chase(q_ref: np.ndarray, h: float, vmax: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A rate-limited chase of the reference from the window's start (a feasible-ish first guess)."""
    x = np.empty_like(q_ref)
    x[0] = start
    for k in range(1, q_ref.shape[0]):
        x[k] = x[k - 1] + np.clip(q_ref[k] - x[k - 1], -vmax * h, vmax * h)
    return x


def _within(new: WindowSolution, old: WindowSolution, problem: WindowProblem, rate_hz: float,
            lexicographic: bool = False) -> bool:
    """Is ``new`` no worse than ``old`` on the problem, up to IPOPT's tolerance? (For the time
    stage: on the true time above the tolerance at the controller rate, the cap held.)"""
    if problem.objective == "max":
        # judged at the controller instants (between knots too); below 1 % of the tolerance the
        # tie-breakers (mean square, jerk) decide, not the max
        e_new, e_old = (float(np.max(_errors_at_rate(problem, x, rate_hz), initial=0.0)) for x in (new, old))
        ok = (new.max_error_deg <= old.max_error_deg + max(CASADI_REL_TOL * old.max_error_deg,
                                                           0.01 * problem.tolerance_deg)
              and e_new <= e_old + max(CASADI_REL_TOL * e_old, 0.01 * problem.tolerance_deg))
        if ok and lexicographic and new.max_error_deg > old.max_error_deg * (1 - LEX_SLACK):
            # max-then-time: at (about) the same worst error the time above the tolerance decides
            tol = problem.tolerance_deg
            return _time_above(problem, new, tol, rate_hz) <= _time_above(problem, old, tol, rate_hz) + 1e-9
        return ok
    if problem.objective == "time":
        return (new.max_error_deg <= problem.error_cap_deg * (1 + 1e-6) and
                _time_above(problem, new, problem.tolerance_deg, rate_hz)
                <= _time_above(problem, old, problem.tolerance_deg, rate_hz) + 1e-9)
    a, b = problem.objective_value(new.q), problem.objective_value(old.q)
    return a <= b + CASADI_REL_TOL * max(abs(b), 1e-3)


def _first_stage(problem: WindowProblem, q_ref_knots: np.ndarray, options: PlanOptions,
                 convex: ConvexReshaper) -> WindowSolution:
    """The convex minimax (or loss) from every first guess: the best of them."""
    mv = problem.moving
    vmax = np.min(np.atleast_2d(problem.limits()["vmax"]), axis=0)
    best: WindowSolution | None = None
    spent = 0.0
    for name in options.initial_guesses:     # (the chase built only when asked for)
        guess = (q_ref_knots[:, mv] if name == "reference" else
                 _chase(q_ref_knots[:, mv], problem.h_s, vmax, problem.start_q_guess(q_ref_knots[:, mv])))
        sol = convex.solve(problem, guess)
        spent += sol.solve_time_s
        if best is None or sol.max_error_deg < best.max_error_deg:
            best = sol
    assert best is not None        # (PlanOptions refuses an empty initial_guesses)
    return replace(best, solve_time_s=spent)


def _solve_window(problem: WindowProblem, q_ref_knots: np.ndarray, options: PlanOptions, convex: ConvexReshaper,
                  first: WindowSolution | None = None) -> WindowSolution:
    """Convex from every first guess (or ``first``, that stage's result already at hand); with
    max-then-time a second convex stage (least summed excess over the tolerance, the worst error
    capped near the first stage's); then CasADi on the last stage, warm-started from the convex
    result. The result's ``notes`` say which is shipped."""
    best = first if first is not None else _first_stage(problem, q_ref_knots, options, convex)
    spent = best.solve_time_s
    if not np.isfinite(best.max_error_deg):
        return best
    final, above = problem, math.nan
    time_stage: WindowProblem | None = None     # above: the shipped result's time above the tolerance
    if options.objective == "max-then-time" and best.max_error_deg > options.tolerance_deg:
        # least time above the tolerance, the worst error capped: the summed excess (L1), reweighted
        # (w = 1 / (excess + eps), Candes, Wakin & Boyd 2008) so it approaches the count of knots above
        tol, cap = options.tolerance_deg, best.max_error_deg * (1 + LEX_CAP)
        stage = time_stage = replace(problem, objective="time", error_cap_deg=cap, tolerance_deg=tol)
        incumbent, above = best, _time_above(problem, best, tol, options.rate_hz)
        for _ in range(REWEIGHT_ROUNDS):
            second = convex.solve(stage, incumbent.q, warm=incumbent)
            spent += second.solve_time_s
            if not (np.isfinite(second.max_error_deg) and second.max_error_deg <= cap * (1 + 1e-9)):
                break
            t_above = _time_above(problem, second, tol, options.rate_hz)
            if t_above < above - 1e-9:       # the true time (at the controller rate), not the surrogate
                best, above, final = second, t_above, stage
            incumbent = second
            excess = np.maximum(problem.errors_deg(second.q) - tol, 0.0)
            stage = replace(stage, excess_weights=1.0 / (excess + REWEIGHT_EPS * tol))
    why = "convex (--solver convex)"
    if options.solver == "casadi" and time_stage is not None and final is problem:
        # the convex time stage did not shorten the time: IPOPT tries the time stage itself
        from .nlp import CasadiReshaper
        exact = CasadiReshaper(max_iterations=TIME_STAGE_IPOPT_ITERATIONS).solve(time_stage, best)
        spent += exact.solve_time_s
        if exact.status == "optimal" and _within(exact, best, time_stage, options.rate_hz) and \
                _time_above(problem, exact, options.tolerance_deg, options.rate_hz) < above - 1e-9:
            return replace(exact, solve_time_s=spent, notes=("casadi: IPOPT optimal (the time stage; the convex "
                                                             "time stage did not shorten the time)", "time"))
    if options.solver == "casadi":
        from .nlp import CasadiReshaper
        exact = CasadiReshaper().solve(final, best)
        spent += exact.solve_time_s
        ships, why = casadi_ships(exact, best, final)
        if ships and time_stage is not None:
            ships, why = lexicographic_ships(exact, above, problem, options, why)
        if ships:
            best = exact
    return replace(best, solve_time_s=spent, notes=(why, final.objective))


def casadi_ships(exact: WindowSolution, convex: WindowSolution, problem: WindowProblem) -> tuple[bool, str]:
    """Does the window ship CasADi's solution ``exact`` of ``problem`` (warm-started from the convex
    result)? Yes unless IPOPT did not end optimal, or its objective (the problem's own: the worst
    error at the knots, the summed excess with the cap, or the mean square) is worse than the
    convex result's by more than IPOPT's tolerance: CASADI_REL_TOL relative, or 1e-5 absolute (1e-10 deg^2
    for the mean square), and
    for the worst error 1 % of the pointing tolerance (below that the NLP's tie-breakers, mean
    square and jerk, decide: an IPOPT optimum of a window far inside the tolerance trades a few
    1e-5 deg of its worst error for a smoother motion). Returns the answer and the reason the
    window reports."""
    if exact.status != "optimal":
        return False, f"convex: IPOPT {exact.status}"
    a, b = problem.objective_value(exact.q), problem.objective_value(convex.q)
    what = {"max": "worst error", "time": "summed excess", "loss": "mean square error"}[problem.objective]
    unit = " deg" if problem.objective == "max" else ""
    # the absolute floor in the objective's own unit: 1e-5 deg (worst error, summed excess), its
    # square for the mean square (deg^2: 1e-5 there let a window far inside the tolerance ship an
    # IPOPT result 5e-4 worse, 1.32521e-6 against 1.32451e-6)
    floor = 1e-10 if problem.objective == "loss" else 1e-5
    slack = max(CASADI_REL_TOL * abs(b), floor, 0.01 * problem.tolerance_deg if problem.objective == "max" else 0.0)
    if a <= b + slack:
        return True, f"casadi: IPOPT optimal ({what} {a:.6g}{unit}, convex {b:.6g}{unit})"
    return False, (f"convex: IPOPT's optimum ({what} {a:.6g}{unit}) is worse than the convex result's "
                   f"({b:.6g}{unit}) beyond IPOPT's tolerance")


def lexicographic_ships(exact: WindowSolution, t_convex: float, problem: WindowProblem, options: PlanOptions,
                        why: str) -> tuple[bool, str]:
    """Under max-then-time, a CasADi result that ``casadi_ships`` accepts (reason ``why``) ships
    only if it spends no more true time above the tolerance in the window than the convex result
    (``t_convex`` s, ``_time_above``, known from the time stage):
    the time is the objective's second criterion whichever stage is shipped, and a tie on the
    worst error (or on the summed excess, a surrogate) can hide more of it. STARLINK-4646 over
    FER Zagreb on AZ/EL: IPOPT's minimax optimum, 0.225718 deg against the convex 0.225714, spent
    13.8 s above the tolerance where the convex result had 11.4 s, and was shipped."""
    t_exact = _time_above(problem, exact, options.tolerance_deg, options.rate_hz)
    if t_exact > t_convex + 1e-9:
        return False, (f"convex: IPOPT's optimum is worse on the time above the tolerance ({t_exact:.1f} s in "
                       f"the window, convex {t_convex:.1f} s; max-then-time ranks the time second)")
    return True, why


def _time_above(problem: WindowProblem, sol: WindowSolution, tol: float, rate_hz: float) -> float:
    """Seconds above ``tol`` on the window's constant-jerk motion sampled at the controller rate
    (AOS to LOS only): what the plan's reported figure will count."""
    return float(np.sum(_errors_at_rate(problem, sol, rate_hz) > tol)) / rate_hz


def _errors_at_rate(problem: WindowProblem, sol: WindowSolution, rate_hz: float) -> np.ndarray:
    """The pointing error of the window's constant-jerk motion at the controller instants from AOS
    to LOS (the line of sight interpolated between knots)."""
    tk = problem.t_s
    scored_t = tk[problem.scored_mask]
    ts = np.arange(math.ceil(scored_t[0] * rate_hz - 1e-9), math.floor(scored_t[-1] * rate_hz + 1e-9) + 1) / rate_hz
    seg = np.clip(np.searchsorted(tk, ts, side="right") - 1, 0, tk.size - 2)
    tau = (ts - tk[seg])[:, None]
    jerk = np.diff(sol.a, axis=0) / problem.h_s
    q = sol.q[seg] + sol.v[seg] * tau + sol.a[seg] * tau ** 2 / 2 + jerk[seg] * tau ** 3 / 6
    los = np.column_stack([np.interp(ts, tk, problem.los_enu[:, r]) for r in range(3)])
    los /= np.linalg.norm(los, axis=1)[:, None]
    return pointing_error_deg(problem.mount.forward(problem.full_q(q)), los)


def _window_status(sol: WindowSolution) -> str:
    if sol.status in ("optimal", "converged"):
        return "ok"
    if sol.status == "max-iterations":
        return "iteration-limit"
    if sol.status.startswith("stopped"):
        return "solver-stopped: " + sol.status.split(": ", 1)[-1]
    return sol.status


def plan_path(pass_: Pass | CircularPass, m: Mount, strategy: Strategy, path: JointPath, options: PlanOptions,
              tl: Timeline, u_c: np.ndarray, ud_c: np.ndarray, udd_c: np.ndarray, convex: ConvexReshaper,
              memo: PlanMemo | None = None) -> tuple[tuple[float, ...], PathParts]:
    """Reshape every window of one candidate path; returns (score, parts). Raises SolverError or
    LimitError (a window the solver cannot solve, or whose setpoints never fit). ``memo`` (a PlanMemo
    kept for one plan_pass) reuses the solution of a window already solved for another candidate
    with the same knots, boundary states, first guess and options."""
    q_ref, v_ref, a_ref, over = reference_of(m, path, tl, ud_c, udd_c, memo)
    windows = _windows(tl, q_ref, v_ref, a_ref, over, m, options)
    q, v, a = q_ref.copy(), v_ref.copy(), a_ref.copy()
    reports: list[WindowReport] = []
    notes: list[str] = []
    solved: list[tuple[WindowProblem, WindowSolution]] = []
    pending = list(windows)
    prev_end = tl.first_s   # windows never reach into the one before (its solution is already in q)
    while pending:
        ws, we = pending.pop(0)
        for widen in range(4):
            room = (prev_end, pending[0][0] if pending else tl.last_s)
            # a window that may be widened for the time stage is first solved for its worst error
            # alone: the later stages run only on the window that stays
            first_only = widen < 3 and memo is not None and _may_widen_for_time(tl, ws, we, options)
            try:
                sol, seg, tk, inside, knot_err = _reshape_window(pass_, m, options, tl, q_ref, v_ref, a_ref,
                                                                 ws, we, convex, notes, room, memo, over, first_only)
                edge = _edge_active(knot_err, sol.max_error_deg, tk, tl, options)
                room_t = None if edge or widen == 3 else _time_room(tl, tk, sol, options, prev_end, pending)
                if seg is None and room_t is None and not edge:     # the window stays: its later stages
                    sol, seg, tk, inside, knot_err = _reshape_window(pass_, m, options, tl, q_ref, v_ref, a_ref,
                                                                     ws, we, convex, notes, room, memo, over)
                    edge = _edge_active(knot_err, sol.max_error_deg, tk, tl, options)
            except (LimitError, SolverError) as exc:
                # a window too short to join the reference at its end (its setpoints never fit, or
                # no solution at all: a start state far from the reference, a join inside a keyhole)
                if widen == 3 or (ws <= tl.first_s + 1e-9 and we >= tl.last_s - 1e-9):
                    raise
                notes.append(f"window {ws:.1f}-{we:.1f} s is too short to join the reference ({exc})")
                edge, sol, room_t = True, None, None
            if room_t is not None:
                ws, we = room_t
                notes.append(f"window widened to {ws:.1f}-{we:.1f} s (room for the time stage at a keyhole at "
                             f"AOS or LOS)")
                continue
            if not edge or widen == 3:
                break
            grow = 0.5 * (we - ws)
            ws, we = max(prev_end, ws - grow), min(tl.last_s, we + grow)
            while pending and pending[0][0] <= we + 2 * options.knot_spacing_s:   # swallow a neighbour
                we = max(we, pending.pop(0)[1])
            notes.append(f"window widened to {ws:.1f}-{we:.1f} s (the error peaked at its edge)")
        assert sol is not None and seg is not None     # (a window that stays is solved in full, else raised)
        q[inside], v[inside], a[inside] = seg
        prev_end = float(tk[-1])
        why, objective = sol.notes if len(sol.notes) == 2 else ("", "max")
        holds = bool(over[(tl.t_s >= tk[0] - 1e-9) & (tl.t_s <= tk[-1] + 1e-9)].any())
        reports.append(WindowReport(float(tk[0]), float(tk[-1]), tk.size, sol.solver, _window_status(sol),
                                    sol.max_error_deg, sol.solve_time_s, sol.iterations, why, objective, holds))
        solved.append((_problem_of(m, pass_, tk, tl, q_ref, options, sol), sol))
    validate_setpoints(m, tl.t_s, q, v, a, label="plan")   # a plan beyond a limit is a bug: never return it
    err = pointing_error_deg(m.forward(q), u_c)
    return score_of(err[tl.in_pass], tl.t_s[tl.in_pass], options), {
        "mount": m, "strategy": strategy, "q": q, "v": v, "a": a, "err": err, "q_ref": q_ref, "v_ref": v_ref,
        "windows": reports, "notes": notes, "path": path, "solved": solved}


def _time_room(tl: Timeline, tk: np.ndarray, sol: WindowSolution, options: PlanOptions, prev_end: float,
               pending: list[tuple[float, float]]) -> tuple[float, float] | None:
    """max-then-time: a window at AOS or LOS whose error exceeds the tolerance, widened into the
    pass as far as its knots stay fine (``START_WINDOW_FINE_S``): the time stage leads the keyhole
    from the inner side earlier than the minimax needs. The new (start, end), or None."""
    t0, t1 = float(tk[0]), float(tk[-1])
    if options.objective != "max-then-time" or sol.max_error_deg <= options.tolerance_deg:
        return None
    at_start, at_end = t0 <= tl.first_s + 1e-9, t1 >= tl.last_s - 1e-9
    if at_start == at_end or t1 - t0 >= START_WINDOW_FINE_S - 1.0:
        return None
    if at_end:
        ws = max(prev_end, tl.last_s - START_WINDOW_FINE_S)
        return (ws, t1) if ws < t0 - 1.0 else None
    hi = pending[0][0] - 2 * options.knot_spacing_s if pending else tl.last_s
    we = min(hi, tl.first_s + START_WINDOW_FINE_S)
    return (t0, we) if we > t1 + 1.0 else None


def _may_widen_for_time(tl: Timeline, ws: float, we: float, options: PlanOptions) -> bool:
    """Could ``_time_room`` widen the window [ws, we] (its error aside)? A cheap test on the
    window before it is solved; a wrong yes costs nothing, a wrong no only the saving."""
    at_start, at_end = ws <= tl.first_s + 1e-9, we >= tl.last_s - 1e-9
    return options.objective == "max-then-time" and at_start != at_end and we - ws < START_WINDOW_FINE_S - 1.0


def score_of(err_deg: np.ndarray, t_s: np.ndarray, options: PlanOptions) -> tuple[float, ...]:
    """How candidates are ranked (lower is better): the max error, then (max-then-time) the
    time above tolerance among those within LEX_SLACK of the best max; the loss objective: the
    mean squared error."""
    if options.objective == "loss":
        return (float(np.mean(err_deg ** 2)),)
    dt = np.gradient(t_s) if t_s.size > 1 else np.ones(1)
    return (float(np.max(err_deg)), float(np.sum(dt[err_deg > options.tolerance_deg])))


def better(a: tuple[float, ...], b: tuple[float, ...] | None, options: PlanOptions) -> bool:
    if b is None:
        return True
    if options.objective == "max-then-time" and abs(a[0] - b[0]) <= LEX_SLACK * min(a[0], b[0]):
        return a[1] < b[1] - 1e-9 or (a[1] <= b[1] + 1e-9 and a[0] < b[0])
    return a[0] < b[0]


def reference_of(m: Mount, path: JointPath, tl: Timeline, ud_c: np.ndarray, udd_c: np.ndarray,
                 memo: PlanMemo | None = None) -> PaddedReference:
    """A candidate path's padded reference (q, v, a on the time line) and where it exceeds a limit
    (``over``, on the pass only: the held reference outside it is no demand), memoised in ``memo``
    for one plan_pass: its strategy loop, the screening and the full plan ask for the same path.
    A composite reference (other swing, over the top) jumps where it switches; _excess flags the
    jump through its continuity test, so the window covers it."""
    key = (id(m), id(path))
    hit = memo.references.get(key) if memo is not None else None
    if hit is not None and hit[0] is path and hit[1] is m:
        return hit[2]
    q_ref, v_ref, a_ref = _padded_reference(m, path, tl, ud_c, udd_c)
    ins = tl.in_pass
    over = np.zeros(tl.t_s.size, bool)
    over[ins] = _excess(m, tl.t_s[ins], v_ref[ins], a_ref[ins], _moving(m), q_ref[ins])[0]
    over[ins] |= tl.reserved_over(v_ref, a_ref, _moving(m), m.axes)[ins]     # (a scan reserved: its room too)
    out = (q_ref, v_ref, a_ref, over)
    if memo is not None:
        memo.references[key] = (path, m, out)      # path and mount held: their ids stay theirs
    return out


def _padded_reference(m: Mount, path: JointPath, tl: Timeline, ud_c: np.ndarray, udd_c: np.ndarray) -> Reference:
    """The IK reference on the pass, held still before AOS and after LOS (the first guess there)."""
    ins = tl.in_pass
    q = np.empty((tl.t_s.size, m.n_axes))
    v = np.zeros_like(q)
    a = np.zeros_like(q)
    q[ins], v[ins], a[ins] = _reference(m, path, ud_c[ins], udd_c[ins])
    k0, k1 = np.flatnonzero(ins)[[0, -1]]
    q[:k0], q[k1 + 1:] = q[k0], q[k1]
    return q, v, a


def _reshape_window(pass_: Pass | CircularPass, m: Mount, options: PlanOptions, tl: Timeline, q_ref: np.ndarray,
                    v_ref: np.ndarray, a_ref: np.ndarray, ws: float, we: float, convex: ConvexReshaper, notes: list[str],
                    room: tuple[float, float], memo: PlanMemo | None = None, over: np.ndarray | None = None,
                    first_only: bool = False) -> WindowResult:
    """Solve one window [ws, we]; it may grow to a whole knot bucket inside ``room`` (lo, hi).
    ``first_only``: the first stage alone at the full limits, no setpoints (seg None), kept in
    ``memo`` for the later stages."""
    mv = _moving(m)
    at_start, at_end = ws <= tl.first_s + 1e-9, we >= tl.last_s - 1e-9
    # the running start and the braking are short, fast transients: knots of 0.2 s when the window is
    # short and holds a keyhole (a keyhole at AOS or LOS), of 0.5 s when the reference there is followable
    h0 = options.knot_spacing_s
    if (at_start or at_end) and we - ws <= START_WINDOW_FINE_S:
        keyhole = over is None or bool(over[(tl.t_s >= ws) & (tl.t_s <= we)].any())
        h0 = min(h0, START_KNOT_S if keyhole else BOUNDARY_KNOT_S)
    k_n = max(2, int(math.ceil((we - ws) / h0 - 1e-9)))
    grown = KNOT_BUCKET * int(math.ceil(k_n / KNOT_BUCKET))
    if grown != k_n and not (at_start and at_end):
        # grow the window (keeping the spacing) where the time line leaves room; the ends of the
        # time line stay put (so a knot stays on AOS and on the last sample)
        extra = grown * h0 - (we - ws)
        lo, hi = room
        if at_start:
            new_ws, new_we = ws, min(hi, ws + grown * h0)
        elif at_end:
            new_ws, new_we = max(lo, we - grown * h0), we
        else:
            new_ws, new_we = max(lo, ws - extra / 2), min(hi, we + extra / 2)
            if new_we - new_ws < grown * h0 - 1e-9:      # one side is at the edge of the room: use the other
                new_ws = max(lo, new_we - grown * h0)
                new_we = min(hi, new_ws + grown * h0)
        if new_we - new_ws >= grown * h0 - 1e-9:
            ws, we, k_n = new_ws, new_ws + grown * h0, grown
            at_end = we >= tl.last_s - 1e-9
    tk = ws + (we - ws) * np.arange(k_n + 1) / k_n
    uk, udk, uddk = _los(pass_, tk)
    qk_ref = _interp_path(tl.t_s, q_ref, tk)
    if not at_start:
        start = _state_at(m, tk[0], tl, q_ref, udk[:1], uddk[:1])
    elif tl.start is None:
        start = np.vstack([q_ref[0], np.zeros(m.n_axes), np.zeros(m.n_axes)])
    else:
        start = tl.start.copy()
        fixed = [i for i in range(m.n_axes) if i not in mv]      # a held AZ/X/Y turntable
        start[0, fixed] = np.where(np.isnan(start[0, fixed]), q_ref[0, fixed], start[0, fixed])
    if at_end and not tl.brake:
        end = None
    elif at_end:
        end = np.vstack([np.full(m.n_axes, np.nan), np.zeros(m.n_axes), np.zeros(m.n_axes)])   # brake to rest
    else:
        end = _state_at(m, tk[-1], tl, q_ref, udk[-1:], uddk[-1:])
    scored = (tk >= -1e-9) & (tk <= tl.duration_s + 1e-9)
    inside = (tl.t_s >= ws - 1e-9) & (tl.t_s <= we + 1e-9)
    objective = "loss" if options.objective == "loss" else "max"
    key: tuple[object, ...] | None = None
    shape: tuple[object, ...] = ()
    if memo is not None:
        shape = (tk.tobytes(), qk_ref.tobytes(), start.tobytes(), None if end is None else end.tobytes(),
                 m.x_axis_azimuth_deg)
        key = shape + (options,)
        if key in memo.windows:
            return memo.windows[key]
    # a time line from a measured state (PlanOptions.start_state): its first interval's rate bounded
    # exactly (the hull refuses a state at the rate limit accelerating outward)
    exact = bool(at_start and tl.start is not None and not np.isnan(start[0]).any() and
                 np.any(start[1:] != 0.0))
    failed: list[str] = []
    for scale in LIMIT_SCALES:
        problem = WindowProblem(m, tk, uk, start, end, objective, scale, scored, options.tolerance_deg,
                                exact_start=exact, reserve=tl.knot_reserve(tk, mv))
        first: WindowSolution | None = None
        if key is not None and memo is not None:
            # the first stage depends on the problem and the first guesses alone: shared by the
            # screening (convex minimax) and the full plan of a candidate, whatever their solver
            first_key = ("first stage", scale, objective, options.initial_guesses, options.tolerance_deg) + shape
            first = memo.first_stages.get(first_key)
            if first is None and (first_only or scale == LIMIT_SCALES[0]):
                first = memo.first_stages[first_key] = _first_stage(problem, qk_ref, options, convex)
            if first_only and first is not None and np.isfinite(first.max_error_deg):
                return first, None, tk, inside, problem.errors_deg(first.q)[scored]
        sol = _solve_window(problem, qk_ref, options, convex, first)
        if not np.isfinite(sol.max_error_deg):
            failed.append(sol.status)
            continue
        full_q = problem.full_q(sol.q)
        full_v = np.zeros_like(full_q)
        full_a = np.zeros_like(full_q)
        full_v[:, mv], full_a[:, mv] = sol.v, sol.a
        try:
            seg = segment_setpoints(tk, full_q, full_v, full_a, m.axes, tl.t_s[inside])
            validate_setpoints(m, tl.t_s[inside], *seg, label=f"window {ws:.1f}-{we:.1f} s")
            out: WindowResult = (sol, seg, tk, inside, problem.errors_deg(sol.q)[scored])
            if key is not None and memo is not None:
                memo.windows[key] = out
            return out
        except LimitError as exc:
            notes.append(f"window {ws:.1f}-{we:.1f} s: the solution at {scale:.4g} of the limits did not fit "
                         f"them ({exc}); solved again with a margin" if scale != LIMIT_SCALES[-1] else
                         f"window {ws:.1f}-{we:.1f} s at {scale:.4g} of the limits: {exc}")
    if len(failed) == len(LIMIT_SCALES):
        raise SolverError(f"window {ws:.1f}-{we:.1f} s: the solver found no solution ({failed[0]})",
                          status=failed[0])
    raise LimitError(f"window {ws:.1f}-{we:.1f} s: no solution whose setpoints fit the limits at any margin "
                     f"down to {LIMIT_SCALES[-1]:g} of them"
                     + (f" (the solver failed at {len(failed)} margins: {failed[0]})" if failed else ""))


def _edge_active(errs: np.ndarray, max_error_deg: float, tk: np.ndarray, tl: Timeline, options: PlanOptions) -> bool:
    """True when the error near an inner edge of the window is close to the window's worst."""
    if max_error_deg <= options.tolerance_deg or errs.size < 4:
        return False
    n = min(3, errs.size // 4)
    near = []
    if tk[0] > tl.first_s + 1e-9:
        near.append(errs[1:1 + n])
    if tk[-1] < tl.last_s - 1e-9:
        near.append(errs[-1 - n:-1])
    return bool(near) and float(np.max(np.concatenate(near))) >= 0.7 * max_error_deg


def _interp_path(t: np.ndarray, q: np.ndarray, tk: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(tk, t, q[:, i]) for i in range(q.shape[1])])


def _state_at(m: Mount, tk: float, tl: Timeline, q_ref: np.ndarray, ud: np.ndarray, udd: np.ndarray) -> np.ndarray:
    """The reference's state at tk: on the pass, the IK rates there; outside it, held at rest."""
    qk = _interp_path(tl.t_s, q_ref, np.array([tk]))
    if not -1e-9 <= tk <= tl.duration_s + 1e-9:
        return np.vstack([qk[0], np.zeros(m.n_axes), np.zeros(m.n_axes)])
    v, a = m.rates(qk, ud, udd)
    return np.vstack([qk[0], v[0], a[0]])


def _problem_of(m: Mount, pass_: Pass | CircularPass, tk: np.ndarray, tl: Timeline, q_ref: np.ndarray,
                options: PlanOptions, sol: WindowSolution) -> WindowProblem:
    """The window's problem again (boundary states from the solution itself), for later solves."""
    mv = _moving(m)
    start = np.vstack([np.repeat(np.nan, m.n_axes), np.zeros(m.n_axes), np.zeros(m.n_axes)])
    end = start.copy()
    fixed_q = _interp_path(tl.t_s, q_ref, tk[:1])[0]
    for k, row in ((0, start), (-1, end)):
        row[0] = fixed_q
        row[0, mv], row[1, mv], row[2, mv] = sol.q[k], sol.v[k], sol.a[k]
    scored = (tk >= -1e-9) & (tk <= tl.duration_s + 1e-9)
    return WindowProblem(m, tk, _los(pass_, tk)[0], start, end, "max", 1.0, scored, options.tolerance_deg)
