"""Planning a pass with a scan reserved: the plan leaves room for the scan's joint rate, acceleration
and jerk wherever the scan runs, and the scan pauses where the plan needs an axis whole.

``plan_pass(pass_, mount, PlanOptions(scan=Scan(...)))`` comes here. The scan (``planner.scan``) is
superposed on the plan with its phase counted from AOS, from AOS to LOS, faded in and out over
``RAMP_PERIODS`` periods (``ScanPlan``); its demand on the joints grows where the map from beam
offsets to joints does (near the AZ/EL zenith as 1 / cos(el)), so a constant reservation would
starve the whole pass for the sake of its keyhole. The reservation is per sample instead:

1. The pass is planned as without a scan (the keyhole plan at the whole limits).
2. Where that plan plus the scan's phase-free bound (``scan_joint_bound``: it holds for any phase
   and any smaller radius) exceeds a limit, the scan pauses: those samples, widened by half a period
   each side, merged where the scan could not fade out and in again between them (two fades and a
   period).
3. The pass is planned again with the bound of the faded scan (zero in the pauses) reserved at
   every sample of the time line: the windows and their knots keep within the limits less it
   (``Timeline.reserve``, ``WindowProblem.reserve``), and the reference is reshaped wherever it
   leaves less room than that.
4. The sum, the plan's setpoints plus the scan's joint offsets at their exact phase
   (``planner.scan.scan_sum``), is checked against every rate, acceleration and jerk limit; where it
   breaks one the pause grows there and step 3 runs again (at most ``MAX_ROUNDS`` times, else
   ``LimitError``). A plan is never returned whose sum breaks a limit.

The plan carries the ``ScanPlan`` (``Plan.scan_plan``, written to the sidecar) and says each pause in
its notes: "scan paused t=307.2..349.0 s (keyhole: the plan needs the azimuth axis's whole rate)".
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from .errors import LimitError
from .options import PlanOptions
from .plan import Plan, _timeline, plan_candidates
from .scan import ScanPlan, merge_spans, scan_joint_bound, scan_sum, spans_of
from .strategy import choose_strategies

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .mounts import Mount

MAX_ROUNDS = 3          # plans made with the scan reserved before a sum that still breaks a limit is refused
_KIND_KEYS = (("rate", "max_rate_deg_s"), ("acceleration", "max_accel_deg_s2"), ("jerk", "max_jerk_deg_s3"))


def plan_pass_scanned(pass_: Pass | CircularPass, mount: Mount, options: PlanOptions, *, strategy_limit: int = 2,
                      workers: int | None = None) -> Plan:
    """The plan of ``pass_`` with ``options.scan`` reserved (the module docstring's steps)."""
    scan = options.scan
    if scan is None:
        raise ValueError("plan_pass_scanned needs options.scan")
    if getattr(mount, "controller", None) is not None:
        raise ValueError("a scan cannot be superposed on an on-off controller's command schedule (its axes run at "
                         "fixed speeds): plan without --scan")
    if options.start_state is not None:
        raise ValueError("a plan from a start state (planner.replan) does not reserve a scan yet: plan the whole "
                         "pass with the scan, then re-plan from the state without it")
    t_start = time.perf_counter()
    base = replace(options, scan=None)
    candidates = choose_strategies(pass_, mount, base)
    plan0 = plan_candidates(pass_, mount, base, candidates, strategy_limit, workers)
    duration = float(pass_.duration_s)
    half = 0.5 * scan.period_s
    ramp = ScanPlan(scan, 0.0, duration).ramp_s
    gap = 2.0 * ramp + scan.period_s
    always = ScanPlan(scan, float(plan0.t_s[0]) - 1e6, float(plan0.t_s[-1]) + 1e6)   # running everywhere, unfaded
    over = _over_bound(plan0, always)
    in_span = (plan0.t_s >= 0.0) & (plan0.t_s <= duration)
    pauses = merge_spans(spans_of(plan0.t_s, over.any(axis=0) & in_span, half), gap, 0.0, duration)
    grid = _timeline(pass_, mount, options)[0].t_s
    prev: Plan = plan0
    notes: list[str] = []
    for round_ in range(1, MAX_ROUNDS + 1):
        sp = ScanPlan(scan, 0.0, duration, tuple(pauses), _reasons(pauses, plan0, over))
        reserve = _reserve_on(grid, prev, sp)
        plan1 = plan_candidates(pass_, mount, options, candidates, strategy_limit, workers, reserve=reserve)
        total = scan_sum(plan1, sp)
        if not total.bad.any():
            axis, kind, left = total.tightest_running()
            sp = replace(sp, reasons=_reasons(pauses, plan0, over, plan1))
            notes += [f"scan {sp.summary()}; where it runs the plan plus the scan keeps {100 * left:.1f} % of the "
                     f"tightest limit ({axis} {kind})"] + sp.pause_lines()
            return replace(plan1, scan_plan=sp, notes=tuple(plan1.notes) + tuple(notes),
                           solve_time_s=time.perf_counter() - t_start)
        where = spans_of(plan1.t_s, total.bad, 0.0)
        notes.append(f"scan reserved, round {round_}: the plan plus the scan broke a limit at "
                     + ", ".join(f"{a:.1f}..{b:.1f} s" for a, b in where) + ": the pause is widened there")
        pauses = merge_spans(pauses + spans_of(plan1.t_s, total.bad & (plan1.t_s >= 0) & (plan1.t_s <= duration),
                                               half), gap, 0.0, duration)
        prev = plan1
    raise LimitError(f"the scan ({scan.kind}, r={scan.radius_deg:.4g} deg, {scan.period_s:g} s) could not be fitted "
                     f"beside the plan in {MAX_ROUNDS} rounds: " + "; ".join(notes))


def _over_bound(plan: Plan, sp: ScanPlan) -> np.ndarray:
    """(n_kinds * n_axes, N) where the plan's own motion plus the scan's bound exceeds a limit; rows in
    the order (axis 0: rate, acceleration, jerk; axis 1: ...)."""
    b = scan_joint_bound(plan.mount, plan.t_s, plan.q_deg, sp)
    dt = np.diff(plan.t_s)[:, None]
    jerk = np.abs(np.diff(plan.accel_deg_s2, axis=0)) / dt
    own = (np.abs(plan.rate_deg_s), np.abs(plan.accel_deg_s2), np.maximum(np.r_[jerk, jerk[-1:]], np.r_[jerk[:1], jerk]))
    rows = []
    for i, ax in enumerate(plan.mount.axes):
        for k, (_, key) in enumerate(_KIND_KEYS):
            rows.append(own[k][:, i] + b[k][:, i] > getattr(ax, key))
    return np.array(rows)


def _reasons(pauses: list[tuple[float, float]], plan0: Plan, over: np.ndarray, final: Plan | None = None) -> tuple[str, ...]:
    """Why each pause: the axes and kinds whose limit the plan needs whole there ("keyhole: " when the
    pause is in a keyhole window of the plan)."""
    plan = final if final is not None else plan0
    names = [(ax.name, kind) for ax in plan0.mount.axes for kind, _ in _KIND_KEYS]
    out = []
    for a, b in pauses:
        sel = (plan0.t_s >= a - 1e-9) & (plan0.t_s <= b + 1e-9)
        hit = [names[r] for r in range(over.shape[0]) if over[r, sel].any()]
        by_axis: dict[str, list[str]] = {}
        for axis, kind in hit:
            by_axis.setdefault(axis, []).append(kind)
        need = " and ".join(f"the {axis} axis's whole {_listed(kinds)}" for axis, kinds in by_axis.items())
        keyhole = any(w.keyhole and w.start_s < b and w.end_s > a for w in plan.windows)
        why = f"the plan needs {need}" if need else "no room for the scan's fades between pauses"
        out.append(("keyhole: " if keyhole else "") + why)
    return tuple(out)


def _listed(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def _reserve_on(grid: np.ndarray, plan: Plan, sp: ScanPlan) -> np.ndarray:
    """The scan's bound along ``plan`` (its joints), on the time line ``grid``: (3, N, n_axes)."""
    b = scan_joint_bound(plan.mount, plan.t_s, plan.q_deg, sp)
    out = np.empty((3, grid.size, b.shape[2]))
    for k in range(3):
        for i in range(b.shape[2]):
            out[k, :, i] = np.interp(grid, plan.t_s, b[k, :, i])
    # (between the plan's samples and the grid's, the fades' bound is taken where it is larger)
    return out * (1.0 + 1e-6)


__all__ = ["MAX_ROUNDS", "plan_pass_scanned"]

