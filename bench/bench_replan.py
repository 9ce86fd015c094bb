"""Benchmark: ``planner.replan`` from measured, moving states, against (a) the whole-pass planner
from the same state at fine knots and (b) continuing the plan at hand, side by side in one run.

Passes: random real passes of the 2023-07-04 catalogue (LEO: more than 11 revolutions a day) at
random stations (latitude -60..70 deg, any longitude; seeded), one day from 2023-07-04T00:00Z, per
mount kind:

* AZ/EL near the zenith (preset azel-4dps; culmination above 84 deg, a reference beyond the limits);
* X/Y at the axis (X axis north-south, +-90 deg, 4 deg/s, 10 deg/s^2, 50 deg/s^3: rising or setting
  within 1 deg of the X axis, a reference beyond the limits);
* AZ/X/Y (preset fersat-azxy) near the zenith (above 80 deg).

States: at instants around the plan's worst error (TCA-30..+10 s where the keyhole is at the zenith;
the keyhole's own time -30..+10 s clipped into the pass where it is at AOS or LOS), of five kinds:
on the plan (its row: ``replan`` keeps the plan from there, no solve), on the plan as a 0.01 deg
encoder reads it (the row's position rounded, its rate and acceleration), on the follower's path (the baseline servo chasing the IK reference: its row),
a Gpredict-like state (the 5 deg stepping baseline's row, moving), and at rest at the follower's
read-back (a stalled dish).

Per state: CPU seconds of ``replan(plan, state)`` (``time.process_time``, one thread: the re-plan
runs in the caller's thread), and the worst pointing error from the state to LOS of the re-plan,
of (a) ``plan_whole_from_state`` (the strategy search and every window from the state, convex, 0.5 s
knots, 0.2 s in the start windows: what plan_pass did before the re-plan) and of (b) the Ruckig
time-optimal join from the state onto the plan at hand, then the plan. A state from which no motion
inside the limits continues (``replan.no_continuation``: the rate overshoots before the acceleration
can be turned, or the axis cannot stop inside its travel) is counted with its proof, not planned.

Targets (issue 23): median <= 0.03 s and worst <= 0.1 s CPU; no failure where a continuation
exists; the re-plan's worst error within 2 % + 0.01 deg of the better of (a) and (b).

Old and new side by side: every state is re-planned twice in the same run, by the first build's
path (``replan(..., tuning=planner.replan.LEGACY)``: a window of 1.5 x the lag + 2 s, a second SCP
solve always) and by the default one, in alternating order (this machine's speed drifts); the
summary gives both, and counts the states where the new re-plan's worst error is above the old one's
by more than the SCP's own convergence test (0.1 % or 1e-4 deg).

Run:  python bench/bench_replan.py [--states-per-pass 12] [--passes 6] [--seed 23] [--no-whole]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import orbit
from planner.limits import load_mount, mount_from_dict
from planner.mounts import pointing_error_deg
from planner.plan import PlanOptions, StartState, plan_pass, plan_whole_from_state
from planner.replan import LEGACY, ReplanError, _Track, no_continuation, replan
from planner.timing import join

ROOT = Path(__file__).resolve().parents[1]
CATALOGUE = ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle"
KINDS = ("plan", "follower", "gpredict", "rest", "encoder")
SCP_TOL, SCP_ABS_DEG = 1e-3, 1e-4    # the re-plan SCP's convergence test (planner.replan._convex)


def _axis(lo, hi):
    return {"min_deg": lo, "max_deg": hi, "max_rate_deg_s": 4.0, "max_accel_deg_s2": 10.0, "max_jerk_deg_s3": 50.0}


def mounts():
    xy = mount_from_dict({"type": "xy", "name": "X/Y N-S 4/10/50", "x_axis_azimuth_deg": 0.0,
                          "axes": {"x": _axis(-90, 90), "y": _axis(-90, 90)}})
    return [("AZ/EL near the zenith", load_mount("azel-4dps"), "zenith", 84.0),
            ("X/Y at the axis", xy, "axis", 0.0),
            ("AZ/X/Y near the zenith", load_mount("fersat-azxy"), "zenith", 80.0)]


def find_passes(cat, mount, kind, min_el, n, rng):
    """``n`` passes of ``kind`` for ``mount``: random LEO satellites over random stations."""
    from planner.job import needs_reshaping
    leo = [s for s in cat.satellites if s.mean_motion_rev_day > 11.0]
    out = []
    for _ in range(400):
        st = orbit.Station(f"random {len(out)}", float(rng.uniform(-60, 70)), float(rng.uniform(-180, 180)), 0.0)
        sats = [leo[i] for i in rng.choice(len(leo), 60, replace=False)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            found = orbit.find_passes(sats, st, "2023-07-04T00:00", "2023-07-05T00:00", 0.0)
        for p in found:
            if p.starts_in_progress or p.ends_in_progress or p.duration_s < 120 or p.max_elevation_deg < min_el:
                continue
            if kind == "axis":
                near = [min(abs((az + 180) % 360 - 180), abs(az % 360 - 180)) for az in (p.aos_azimuth_deg,
                                                                                     p.los_azimuth_deg)]
                if not 0.05 < min(near) < 1.0:
                    continue
            try:
                if not needs_reshaping(p, mount, PlanOptions()):
                    continue
            except Exception:         # no branch fits the travel
                continue
            out.append(p)
            if len(out) >= n:
                return out
            break                     # one pass per station
    return out


def worst(t, err, t0, duration):
    k = (t >= t0 - 1e-9) & (t >= -1e-9) & (t <= duration + 1e-9)
    return float(np.max(err[k])) if k.any() else 0.0


def continue_plan(plan, state: StartState) -> float:
    """(b): the Ruckig join from the state onto the plan at hand, then the plan; its worst error."""
    m, p = plan.mount, plan.pass_
    track = _Track(plan)

    def at(t):
        x = track.at([t])[:, 0]
        return x[0], x[1], x[2]
    t0 = state.t_from_aos_s
    ts, qj, _, _ = join(m.axes, state.q_deg, at, t0, 1.0 / plan.options.rate_hz, start_v=state.rate_deg_s,
                        start_a=state.accel_deg_s2)
    ej = pointing_error_deg(m.forward(qj), p.los_derivatives(ts)[0])
    after = plan.t_s > ts[-1] + 1e-9
    return max(worst(ts, ej, t0, float(p.duration_s)), worst(plan.t_s[after], plan.error_deg[after], t0,
                                                             float(p.duration_s)))


def states_for(plan, n, rng):
    """``n`` (kind, StartState) around the plan's worst error."""
    p = plan.pass_
    dur = float(p.duration_s)
    k_worst = int(np.argmax(np.where(plan.in_pass, plan.error_deg, -1.0)))
    t_key = float(plan.t_s[k_worst])
    fol, gp = plan.baselines["follower"], next(b for n_, b in plan.baselines.items() if n_.startswith("gpredict"))
    out = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        t = float(np.clip(t_key + rng.uniform(-30.0, 10.0), 1.0, dur - 3.0))
        if kind in ("plan", "encoder"):
            k = int(np.argmin(np.abs(plan.t_s - t)))
            q = plan.q_deg[k] if kind == "plan" else np.round(plan.q_deg[k], 2)     # a 0.01 deg encoder
            out.append((kind, StartState(float(plan.t_s[k]), q, plan.rate_deg_s[k], plan.accel_deg_s2[k])))
            continue
        b = fol if kind in ("follower", "rest") else gp
        k = int(np.argmin(np.abs(b.t_s - t)))
        if kind == "rest":
            out.append((kind, StartState(float(b.t_s[k]), b.q_deg[k])))
        else:
            out.append((kind, StartState(float(b.t_s[k]), b.q_deg[k], b.rate_deg_s[k], b.accel_deg_s2[k])))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--passes", type=int, default=7, help="passes per mount kind (default 7: 70 states each, 210 in all)")
    ap.add_argument("--states-per-pass", type=int, default=10, help="states per pass (default 10: 2 of each kind)")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--no-whole", action="store_true", help="skip (a), the whole-pass planner from the state (slow)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(args.seed)
    cat = orbit.load_elements(CATALOGUE)
    t_start = time.perf_counter()
    summary = []
    for label, m, kind, min_el in mounts():
        passes = find_passes(cat, m, kind, min_el, args.passes, rng)
        print(f"\n== {label}: {len(passes)} passes ==", flush=True)
        rows = []
        for p in passes:
            plan = plan_pass(p, m, PlanOptions(solver="convex"))
            print(f"  {p.satellite.name.strip()[:24]:24s} AOS {orbit.isoformat(p.aos_s, 0)} max el "
                  f"{p.max_elevation_deg:5.1f}: plan {plan.metrics()['max_error_deg']:.4f} deg ({plan.status})",
                  flush=True)
            warm = states_for(plan, 1, np.random.default_rng(0))[0][1]
            replan(plan, warm)                                  # compile the window shapes
            replan(plan, warm, tuning=LEGACY)
            for n_state, (skind, st) in enumerate(states_for(plan, args.states_per_pass, rng)):
                row = {"kind": skind, "t": st.t_from_aos_s}
                proof = no_continuation(m, st)
                if proof is not None:
                    row["none"] = proof
                    rows.append(row)
                    continue
                for tag in (("old", "new") if n_state % 2 == 0 else ("new", "old")):
                    c0 = time.process_time()
                    try:
                        r = replan(plan, st, tuning=LEGACY if tag == "old" else None)
                        row["cpu" + tag] = time.process_time() - c0
                        row["mine" + tag] = worst(r.t_s, r.error_deg, st.t_from_aos_s, float(p.duration_s))
                    except ReplanError as exc:
                        row["cpu" + tag] = time.process_time() - c0
                        row["failed" + tag] = (f"{exc} [state {st}; pass {p.satellite.norad_id} AOS "
                                               f"{orbit.isoformat(p.aos_s, 3)}]")
                row["b"] = continue_plan(plan, st)
                if not args.no_whole:
                    try:
                        whole = plan_whole_from_state(p, m, PlanOptions(solver="convex", knot_spacing_s=0.5,
                                                                        start_state=st))
                        row["a"] = worst(whole.t_s, whole.error_deg, st.t_from_aos_s, float(p.duration_s))
                    except Exception as exc:            # (a) failing is a figure too
                        row["a_failed"] = f"{type(exc).__name__}: {exc}"[:160]
                best = min(row.get("a", math.inf), row["b"])
                for tag in ("old", "new"):
                    row["ok" + tag] = "mine" + tag in row and row["mine" + tag] <= 1.02 * best + 0.01
                # the new path no worse than the old beyond the SCP's own convergence test
                row["same"] = ("minenew" in row and "mineold" in row and
                               row["minenew"] <= row["mineold"] * (1 + SCP_TOL) + SCP_ABS_DEG) or \
                    ("mineold" not in row and "minenew" in row)
                rows.append(row)
                line = (f"    {skind:8s} t={st.t_from_aos_s:7.1f} s  cpu {row['cpuold']:.3f} -> {row['cpunew']:.3f} s  "
                        f"re-plan {row.get('mineold', math.nan):8.4f} -> {row.get('minenew', math.nan):8.4f}  "
                        f"(a) {row.get('a', math.nan):8.4f}  (b) {row['b']:8.4f} deg"
                        f"{'' if row['oknew'] else '  <-- ' + row.get('failednew', 'worse')}"
                        f"{'' if row['same'] else '  <-- above the old path'}")
                print(line, flush=True)
        summary.append((label, rows))
    print(f"\n== summary ({time.perf_counter() - t_start:.0f} s): old (the first build: tuning=LEGACY) -> new ==")
    print(f"{'mount':24s} {'states':>6s} {'none':>5s} {'failed':>7s} {'cpu median':>13s} {'cpu p99':>13s} "
          f"{'cpu worst':>13s} {'within':>13s} {'new>old':>7s} {'(a) failed':>10s} {'new<b':>6s} {'new<a':>6s}")
    all_ok = True
    for label, rows in summary:
        planned = [r for r in rows if "cpunew" in r]
        cpu = {tag: np.array([r["cpu" + tag] for r in planned]) if planned else np.zeros(1) for tag in ("old", "new")}
        failed = {tag: sum("failed" + tag in r for r in planned) for tag in ("old", "new")}
        within = {tag: sum(r["ok" + tag] for r in planned) for tag in ("old", "new")}
        above = sum(not r["same"] for r in planned)
        a_failed = sum("a_failed" in r for r in planned)
        better_b = sum(r["minenew"] < r["b"] - 1e-6 for r in planned if "minenew" in r)
        better_a = sum(r["minenew"] < r["a"] - 1e-6 for r in planned if "minenew" in r and "a" in r)
        none = sum("none" in r for r in rows)

        def pair(f: str, x: dict) -> str:
            return f"{f % x['old']} -> {f % x['new']}"
        print(f"{label:24s} {len(rows):6d} {none:5d} {pair('%d', failed):>7s} "
              f"{pair('%.4f', {k: float(np.median(v)) for k, v in cpu.items()}):>13s} "
              f"{pair('%.4f', {k: float(np.percentile(v, 99)) for k, v in cpu.items()}):>13s} "
              f"{pair('%.4f', {k: float(np.max(v)) for k, v in cpu.items()}):>13s} "
              f"{pair('%d', within):>9s}/{len(planned):<3d} {above:7d} {a_failed:10d} {better_b:6d} {better_a:6d}")
        for r in rows:
            if "none" in r:
                print(f"    no continuation ({r['kind']}, t={r['t']:.1f} s): {r['none']}")
        all_ok &= (failed["new"] == 0 and within["new"] == len(planned) and float(np.median(cpu["new"])) <= 0.03
                   and float(np.max(cpu["new"])) <= 0.1)
    print("targets (median <= 0.03 s, worst <= 0.1 s CPU, no failure, within 2 % + 0.01 deg of the better of (a), (b)):",
          "met" if all_ok else "NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
