"""Benchmark: plans against the baselines, against an independent reference optimum, and against
the code of commit c25e7c7 (before the running start), side by side in one run.

Passes (2023-07-04 catalogue, FER Zagreb and Dnipro, 06-18 UTC), per mount:

* X/Y: X axis north-south, 4 deg/s, 10 deg/s^2, 50 deg/s^3, +-90 deg, mask 0 (issue 16): passes
  that rise or set within 1 deg of the X axis (the keyhole at AOS or LOS);
* AZ/EL 4 deg/s (preset azel-4dps) and the same with an elevation axis to 180 deg (flip), and the
  FERSAT AZ/X/Y: passes culminating above 80 deg (near the zenith);
* the preset cgc-type1-xy: SwissCube over FER Zagreb, 2023-07-05 05:57 (LOS on the X axis; a cold
  trial found it 19.5 s above tolerance against the follower's 9.5 s).

The best time above 0.1 deg reachable at the plan's worst error is searched apart from the shipped
path (``planner.besttime``: IPOPT on a smooth count of the 10 Hz samples above the tolerance, from
the follower, the IK reference, a chase and the plan, on every path). Where the plan does not beat
the follower's time, the search runs again at 1.01 x the plan's worst error: if even that stays
above the follower's time, the follower's time needs more error than max-then-time allows
(physics); if not, the planner falls short. The plan's time must be within 5 % of the best found.

For each pass: the convex plan, the CasADi plan (the default: max-then-time), and the reference
optimum, computed apart from the shipped path: CasADi/IPOPT alone (no convex stage) on one window
around the keyhole (30 s either side) at 0.2 s knots, judged like the plan on its motion at 10 Hz, from several first guesses (the IK reference of every branch,
i.e. both sides of the X axis, and for AZ/EL both swing directions; a rate-limited chase of each;
a continuation from a 0.5 s-knot solve),
with a free pre-positioned start at rest before AOS and braking to rest after LOS where the window
reaches them. Printed per pass: plan and optimum max error side by side; per mount: max error,
time above 0.1 deg and X-band link time lost for plan, follower and Gpredict, how many plans beat
the follower on all three, how many ship a baseline (and "never worse than a baseline" counted on
plans with status ok only), how often each solver's result is shipped and what CasADi changes;
then whole-plan timing medians against c25e7c7 (a worktree of that commit): each version plans every
pass in its own worker process, interleaved pass by pass and the order alternating between rounds, so
both see the same load (this machine's speed drifts by tens of per cent within minutes); the best of
TIMING_ROUNDS per pass; setpoints for a 15-minute pass at 10 Hz and plan-pass end to end, both
versions. The whole-plan medians are wall times; this version screens a candidate's other variants
on the second core (planner.candidates), so the CPU time of all its threads and its wall time in one
thread (workers=1) are printed beside them (c25e7c7 plans in one thread).

Targets (issue 16): within 2 % (+0.005 deg) of the optimum; whole plan median < 0.3 s convex and
< 1 s CasADi; setpoints < 0.1 s; plan-pass < 5 s.

Run:  python bench/bench_plans.py [--per-mount 3] [--xy-passes 5] [--baseline-tree /work/wt/base16]
      [--only LABEL] [--no-optimum] [--no-best-time] [--no-timing]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import orbit
from hardware.link import LINK_PRESETS, link_along
from planner.besttime import best_time_reachable
from planner.limits import load_mount, mount_from_dict
from planner.nlp import CasadiReshaper
from planner.plan import PlanOptions, plan_pass
from planner.reshape import WindowProblem, WindowSolution
from planner.setpoints import mount_to_dict
from planner.strategy import _excess, _moving, _other_swing, _reference
from planner.windows import roll_s

ROOT = Path(__file__).resolve().parents[1]
CATALOGUE = ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle"
REF_KNOT_S = 0.2         # knots; the reference is judged on its motion at the controller rate (10 Hz), between knots too
TOL = 0.1


def _axis(lo, hi, jerk=50.0):
    return {"min_deg": lo, "max_deg": hi, "max_rate_deg_s": 4.0, "max_accel_deg_s2": 10.0, "max_jerk_deg_s3": jerk}


def mounts():
    xy = {"type": "xy", "name": "X/Y N-S 4/10/50", "x_axis_azimuth_deg": 0.0,
          "axes": {"x": _axis(-90, 90), "y": _axis(-90, 90)}}
    flip = mount_to_dict(load_mount("azel-4dps"))
    flip["axes"]["elevation"]["max_deg"] = 180.0
    flip["name"] = "AZ/EL 4 deg/s flip"
    return [("X/Y axis AOS/LOS", mount_from_dict(xy), "xy-axis"), ("AZ/EL zenith", load_mount("azel-4dps"), "zenith"),
            ("AZ/EL flip zenith", mount_from_dict(flip), "zenith"), ("AZ/X/Y zenith", load_mount("fersat-azxy"), "zenith"),
            ("X/Y cgc-type1-xy SwissCube", load_mount("cgc-type1-xy"), "swisscube")]


def swisscube_pass():
    """The catalogue pass of a cold trial: SwissCube over FER Zagreb, 2023-07-05 05:57, LOS on the X axis."""
    sat = orbit.load_elements(CATALOGUE).select(["SWISSCUBE"])
    return orbit.find_passes(sat, orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-05T05:50", "2023-07-05T06:15", 0.0)[:1]


def find_passes(kind, n, sats, mount=None):
    """Passes of this kind; for the X axis: those whose reference exceeds a limit (a real keyhole)."""
    from planner.passlist import needs_reshaping
    out = []
    for st in ("fer-zagreb", "dnipro-dnu"):
        for p in orbit.find_passes(sats, orbit.PRESET_STATIONS[st], "2023-07-04T06:00", "2023-07-04T18:00", 0.0):
            if p.starts_in_progress or p.ends_in_progress or p.duration_s < 120:
                continue
            if kind == "zenith":
                ok = p.max_elevation_deg >= 80.0
            else:
                near = [min(abs((az + 180) % 360 - 180), abs(az % 360 - 180)) for az in (p.aos_azimuth_deg,
                                                                                     p.los_azimuth_deg)]
                ok = min(near) < 1.0 and min(near) > 0.05      # at 0.05 deg the IK leaves the +-90 travel
                try:
                    ok = ok and needs_reshaping(p, mount, PlanOptions())
                except Exception:       # no branch fits the travel
                    ok = False
            if ok:
                out.append(p)
            if len(out) >= n:
                return out
    return out


# ---- the reference optimum ---------------------------------------------------------------------

def _guess_solution(q, h, mv):
    qm = q[:, mv]
    v = np.gradient(qm, h, axis=0)
    a = np.gradient(v, h, axis=0)
    j = np.diff(a, axis=0) / h
    return WindowSolution(qm, v, a, j, math.inf, "guess", "guess", 0, 0.0)


def _chase(q, h, vmax):
    x = np.empty_like(q)
    x[0] = q[0]
    for k in range(1, q.shape[0]):
        x[k] = x[k - 1] + np.clip(q[k] - x[k - 1], -vmax * h, vmax * h)
    return x


def reference_optimum(p, m):
    """CasADi/IPOPT alone, fine knots, several first guesses (see the module docstring)."""
    roll = roll_s(m, REF_KNOT_S)
    t1 = p.sample_times_s(1.0)
    u1, ud1, udd1 = p.los_derivatives(t1)
    paths = []
    turntables = [None]
    if m.type == "azxy":
        from planner.mounts import x_axis_azimuth_for_beta
        turntables = [x_axis_azimuth_for_beta(p, b) for b in (90.0, 0.0)]
    for tt in turntables:
        for path in m.fitting_paths(u1, tt):
            if tt is not None:
                path.q_deg[:, 0] = tt
            paths.append(path)
            if m.type == "azel":
                q, v, a = _reference(m, path, ud1, udd1)
                over, _ = _excess(m, t1, v, a, _moving(m), q)
                other = _other_swing(path, m, over)
                if other is not None:
                    paths.append(other)
    best = None
    mv = _moving(m)
    vmax = np.array([m.axes[i].max_rate_deg_s for i in mv])
    seen, unique = set(), []
    for path in paths:        # whole turns of an axis are the same geometry: one of each
        key = (path.branch, round(float(path.q_deg[0, 0]) % 360.0, 3) if m.type == "azxy" else None,
               tuple(np.round(np.diff(path.q_deg[[0, -1]], axis=0)[0], 1)))
        if key not in seen:
            seen.add(key)
            unique.append(path)
    for path in unique:
        q1, v1, a1 = _reference(m, path, ud1, udd1)
        over, _ = _excess(m, t1, v1, a1, mv, q1)
        if not over.any():
            over[:] = False
            over[[0, -1]] = True
        idx = np.flatnonzero(over)
        ws, we = max(-roll, t1[idx[0]] - 30.0), min(p.duration_s + roll, t1[idx[-1]] + 30.0)
        if ws > 0 and ws < 20.0:
            ws = -roll
        if we < p.duration_s and we > p.duration_s - 20.0:
            we = p.duration_s + roll
        ws = math.floor(ws / REF_KNOT_S) * REF_KNOT_S            # knots on the controller grid
        k_n = int(math.ceil((we - ws) / REF_KNOT_S - 1e-9))
        tk = ws + REF_KNOT_S * np.arange(k_n + 1)
        uk = p.los_derivatives(tk)[0]
        qk = np.column_stack([np.interp(tk, t1, path.q_deg[:, i]) for i in range(m.n_axes)])
        if ws <= 0:
            start = np.vstack([np.full(m.n_axes, np.nan), np.zeros(m.n_axes), np.zeros(m.n_axes)])
            if m.type == "azxy":
                start[0, 0] = qk[0, 0]
        else:
            v0, a0 = m.rates(qk[:1], *p.los_derivatives(tk[:1])[1:])
            start = np.vstack([qk[0], v0[0], a0[0]])
        if we >= p.duration_s:
            end = np.vstack([np.full(m.n_axes, np.nan), np.zeros(m.n_axes), np.zeros(m.n_axes)])
        else:
            v1_, a1_ = m.rates(qk[-1:], *p.los_derivatives(tk[-1:])[1:])
            end = np.vstack([qk[-1], v1_[0], a1_[0]])
        scored = (tk >= 0) & (tk <= p.duration_s)
        prob = WindowProblem(m, tk, uk, start, end, "max", 1.0, scored)
        # continuation: solve on every 5th knot (0.5 s) from the IK reference and from a chase of it,
        # then on all knots from the best coarse motion (sampled at the fine knots) and from the IK
        # reference itself
        coarse_tk = tk[::5] if (tk.size - 1) % 5 == 0 else np.r_[tk[:-1:5], tk[-1]]
        coarse_tk = tk[0] + (coarse_tk[-1] - tk[0]) * np.arange(coarse_tk.size) / (coarse_tk.size - 1)
        cq = np.column_stack([np.interp(coarse_tk, tk, qk[:, i]) for i in range(m.n_axes)])
        cprob = WindowProblem(m, coarse_tk, p.los_derivatives(coarse_tk)[0], start, end, "max", 1.0,
                              (coarse_tk >= 0) & (coarse_tk <= p.duration_s))
        h_c = float(coarse_tk[1] - coarse_tk[0])
        chase = (np.column_stack([cq[:, :1], _chase(cq[:, mv], h_c, vmax)]) if m.type == "azxy"
                 else _chase(cq, h_c, vmax))
        coarse = None
        for guess in (cq, chase):
            sol = CasadiReshaper(max_iterations=600, expand=True).solve(cprob, _guess_solution(guess, h_c, mv))
            if sol.status == "optimal" and (coarse is None or sol.max_error_deg < coarse.max_error_deg):
                coarse = sol
        warm = [_guess_solution(qk, REF_KNOT_S, mv)]
        if coarse is not None:
            warm.insert(0, _resample(coarse, coarse_tk, tk))
        for w in warm:
            sol = CasadiReshaper(max_iterations=600, expand=True).solve(prob, w)
            if sol.status == "optimal":
                err = _max_at_10hz(prob, sol)
                if best is None or err < best[0]:
                    best = (err, prob, sol)
    return best


def _max_at_10hz(prob, sol):
    """The worst error of a knot solution's constant-jerk motion at the controller instants (10 Hz)
    from AOS to LOS: what the plan's figure counts."""
    tk = prob.t_s[prob.scored]
    ts = np.arange(math.ceil(tk[0] * 10 - 1e-9), math.floor(tk[-1] * 10 + 1e-9) + 1) / 10.0
    q = _resample(sol, prob.t_s, ts).q
    from planner.mounts import pointing_error_deg
    u = np.column_stack([np.interp(ts, prob.t_s, prob.los_enu[:, r]) for r in range(3)])
    return float(np.max(pointing_error_deg(prob.mount.forward(prob.full_q(q)), u / np.linalg.norm(u, axis=1)[:, None])))


def _resample(sol, tk_from, tk_to):
    """A knot solution's constant-jerk motion sampled at other knots (a warm start there)."""
    seg = np.clip(np.searchsorted(tk_from, tk_to, side="right") - 1, 0, tk_from.size - 2)
    tau = (tk_to - tk_from[seg])[:, None]
    jerk = np.diff(sol.a, axis=0) / (tk_from[1] - tk_from[0])
    q = sol.q[seg] + sol.v[seg] * tau + sol.a[seg] * tau ** 2 / 2 + jerk[seg] * tau ** 3 / 6
    v = sol.v[seg] + sol.a[seg] * tau + jerk[seg] * tau ** 2 / 2
    a = sol.a[seg] + jerk[seg] * tau
    h = tk_to[1] - tk_to[0] if tk_to.size > 1 else 1.0
    return WindowSolution(q, v, a, np.diff(a, axis=0) / h, math.inf, "warm", "warm", 0, 0.0)


# ---- baseline code in a subprocess ------------------------------------------------------------

WORKER_SCRIPT = r'''
import inspect, json, sys, time, warnings
warnings.simplefilter("ignore")
import orbit
from planner.limits import mount_from_dict
from planner.plan import PlanOptions, plan_pass
# a version that screens variants in a second thread (planner.candidates) is also timed in one
ONE_THREAD = {"workers": 1} if "workers" in inspect.signature(plan_pass).parameters else None
jobs = json.loads(sys.stdin.readline())
cat = orbit.load_elements(jobs["catalogue"])
work = []
for job in jobs["passes"]:
    sat = cat.select([str(job["norad"])])
    st = orbit.PRESET_STATIONS[job["station"]]
    ps = [p for p in orbit.find_passes(sat, st, job["from"], job["to"], 0.0) if abs(p.aos_s - job["aos_s"]) < 5]
    work.append((ps[0], mount_from_dict(job["mount"])))
for solver in ("convex", "casadi"):            # imports and first-call costs, alike in both versions
    plan_pass(work[0][0], work[0][1], PlanOptions(solver=solver))
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    if line.strip() == "setpoints":
        print(json.dumps({"setpoints_s": min(segment_seconds() for _ in range(3))}), flush=True)
        continue
    p, m = work[int(line)]
    row = {}
    for solver in ("convex", "casadi"):
        t, c = time.perf_counter(), time.process_time()
        pl = plan_pass(p, m, PlanOptions(solver=solver))
        row[solver] = time.perf_counter() - t
        row[solver + "_cpu"] = time.process_time() - c       # every thread of the process
        row[solver + "_err"] = float(pl.metrics()["max_error_deg"])
    t = time.perf_counter()
    if ONE_THREAD is not None:
        plan_pass(p, m, PlanOptions(solver="convex"), **ONE_THREAD)
    row["convex_1"] = time.perf_counter() - t if ONE_THREAD is not None else row["convex"]
    print(json.dumps(row), flush=True)
'''


# setpoints for a 15-minute pass at 10 Hz, all of it on optimised knots (the worst case): the same
# code runs in both versions (it is prepended to WORKER_SCRIPT)
SEGMENT_SRC = '''
def segment_seconds():
    import time
    import numpy as np
    from planner.limits import load_mount
    from planner.timing import segment_setpoints
    m = load_mount("azel-4dps")
    tk = np.arange(0.0, 901.0)
    q = np.column_stack([np.linspace(0, 300, 901), 45 + 10 * np.sin(tk / 50)])
    v = np.column_stack([np.full(901, 300 / 900), 10 / 50 * np.cos(tk / 50)])
    a = np.column_stack([np.zeros(901), -10 / 2500 * np.sin(tk / 50)])
    ts = np.arange(9001) / 10.0
    t = time.perf_counter()
    segment_setpoints(tk, q, v, a, m.axes, ts)
    return time.perf_counter() - t
'''


def _cli_time(tree: Path):
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "planner.cli", "--out", "/tmp/bench-plans-cli"], cwd=tree, env=env,
                       capture_output=True, text=True)
    return time.perf_counter() - t, r.returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-mount", type=int, default=3, help="zenith passes per AZ/EL and AZ/X/Y mount")
    ap.add_argument("--xy-passes", type=int, default=5, help="X/Y passes with the keyhole at AOS or LOS")
    ap.add_argument("--baseline-tree", type=Path, default=Path("/work/wt/base16"),
                    help="a worktree of commit c25e7c7 (git worktree add /work/wt/base16 c25e7c7)")
    ap.add_argument("--no-optimum", action="store_true", help="skip the (slow) reference optimum")
    ap.add_argument("--no-best-time", action="store_true",
                    help="skip the (slow) independent search of the best time above tolerance reachable")
    ap.add_argument("--no-timing", action="store_true", help="skip the timing against c25e7c7 and the on-off bench")
    ap.add_argument("--only", default=None, help="run only the mounts whose label contains this text")
    ap.add_argument("--azxy-optimum", action="store_true",
                    help="also compute the reference optimum on AZ/X/Y (slow: several turntable settings)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    leo = [s for s in orbit.load_elements(CATALOGUE) if s.mean_motion_rev_day > 11.25]
    rng = np.random.default_rng(16)
    sats = [leo[i] for i in rng.permutation(len(leo))[:2500]]
    link = LINK_PRESETS["fersat-x"]
    exact, fast = PlanOptions(), PlanOptions(solver="convex")
    all_rows, jobs = [], []
    for label, m, kind in mounts():
        if args.only and args.only not in label:
            continue
        t_mount = time.perf_counter()
        sample = (swisscube_pass() if kind == "swisscube" else
                  find_passes(kind, args.xy_passes if kind == "xy-axis" else args.per_mount, sats, m))
        print(f"\n== {label}: {len(sample)} passes ({m.name}) ==")
        print(f"  {'satellite':<22} {'AOS':<20} {'plan':>8} {'optimum':>8} {'ratio':>6} {'t>0.1 plan':>10} "
              f"{'best@max':>8} {'follower':>8} {'fol t':>6} {'status':<22} shipped solvers")
        rows = []
        for p in sample:
            st = "fer-zagreb" if p.station.name.startswith("FER") else "dnipro-dnu"
            jobs.append({"norad": p.satellite.norad_id, "station": st, "aos_s": p.aos_s,
                         "from": orbit.isoformat(p.aos_s - 60, 0), "to": orbit.isoformat(p.los_s + 60, 0),
                         "mount": mount_to_dict(m)})
            pc = plan_pass(p, m, fast)
            px = plan_pass(p, m, exact)
            pm = plan_pass(p, m, PlanOptions(objective="max"))
            rng_km = p.look(px.tracked().t_s).range_km
            tracks = {"plan": px.tracked(), "follower": px.baselines["follower"],
                      "gpredict": px.baselines["gpredict"]}
            r = {"label": label, "name": p.satellite.name, "status": px.status, "wall_convex": pc.solve_time_s, "wall_casadi": px.solve_time_s,
                 "convex_err": pc.metrics()["max_error_deg"], "max_err": pm.metrics()["max_error_deg"],
                 "convex_t": pc.metrics()["time_above_tolerance_s"],
                 "why": [w.shipped_because.split(" (")[0].split(":")[0] + ": " + _why_kind(w.shipped_because)
                         for w in px.windows],
                 "t_max": pm.metrics()["time_above_tolerance_s"],
                 "shipped": [w.solver for w in px.windows], "base_best": min(
                     b.metrics()["max_error_deg"] for b in px.baselines.values())}
            for name, tr in tracks.items():
                mt = tr.metrics(TOL)
                r[name] = (mt["max_error_deg"], mt["time_above_tolerance_s"],
                           link_along(link, p.look(tr.t_s).range_km if name != "plan" else rng_km, tr.error_deg,
                                      tr.t_s)["seconds_below_rate"])
            r["opt"] = r["best_t"] = r["best_t101"] = float("nan")
            r["best_how"] = ""
            if not args.no_optimum and not (m.type == "azxy" and not args.azxy_optimum):
                ref = reference_optimum(p, m)
                if ref is not None:
                    r["opt"] = ref[0]        # the independent reference alone (it may be a worse local optimum)
            if not args.no_best_time and px.shipped == "plan":
                # the least time above tolerance reachable at the plan's worst error (planner.besttime:
                # independent of the shipped path), and, where the plan does not beat the follower's
                # time, at 1.01 times it (can the follower's time be had for 1 % more error?)
                bt = best_time_reachable(px)
                r["best_t"], r["best_how"] = bt.time_s, bt.method
                if r["plan"][1] > r["follower"][1] + 1e-9:
                    r["best_t101"] = best_time_reachable(px, cap_deg=1.01 * r["plan"][0]).time_s
            rows.append(r)
            print(f"  {p.satellite.name[:22]:<22} {orbit.isoformat(p.aos_s, 0):<20} {r['plan'][0]:8.4f} {r['opt']:8.4f} "
                  f"{r['plan'][0] / r['opt']:6.3f} {r['plan'][1]:9.1f}s {r['best_t']:7.1f}s {r['follower'][0]:8.4f} "
                  f"{r['follower'][1]:5.1f}s {px.status:<22} {px.shipped} {','.join(r['shipped'])}")
            if r["best_how"]:
                print(f"  {'':22} best@max found by {r['best_how']}")
        all_rows += rows
        if rows:
            _mount_summary(rows, time.perf_counter() - t_mount)
    if args.no_timing:
        return 0
    _timing(all_rows, jobs, args.baseline_tree)
    print()
    import bench_onoff  # on-off rotators: schedules against Gpredict and SatNOGS (issue 12)
    bench_onoff.run()
    return 0


def _why_kind(why: str) -> str:
    """The reason a window ships its solver's result, without its figures."""
    if why.startswith("casadi"):
        return "IPOPT optimal"
    if "worse than the convex" in why:
        return "IPOPT worse beyond its tolerance"
    return why.split(": ", 1)[-1].split(" (")[0]


def _mount_summary(rows, elapsed):
    ok = [r for r in rows if r["status"] == "ok"]
    shipped_baseline = sum(r["status"].startswith("baseline-shipped") for r in rows)
    worse = sum(r["plan"][0] > r["base_best"] + 1e-9 for r in ok)
    beat = sum(all(r["plan"][i] <= r["follower"][i] + 1e-9 for i in range(3)) for r in rows)
    ratio = np.array([r["plan"][0] / r["opt"] for r in rows])
    within = int(np.sum((np.array([r["plan"][0] for r in rows]) <= 1.02 * np.array([r["opt"] for r in rows]) + 0.005)))
    below = int(np.sum(ratio < 1.0 - 1e-6))
    print(f"  {'':22} {'max error deg':>26} {'time > 0.1 deg, s':>26} {'X-band link lost, s':>26}")
    print(f"  {'(medians)':22} {'plan':>8} {'follower':>8} {'gpredict':>8} {'plan':>8} {'follower':>8} {'gpredict':>8} "
          f"{'plan':>8} {'follower':>8} {'gpredict':>8}")
    med = {k: np.median(np.array([r[k] for r in rows]), axis=0) for k in ("plan", "follower", "gpredict")}
    print(f"  {'':22} " + " ".join(f"{med[k][i]:8.3f}" if i == 0 else f"{med[k][i]:8.1f}"
                                   for i in range(3) for k in ("plan", "follower", "gpredict")))
    solvers = [s for r in rows for s in r["shipped"]]
    have = np.isfinite(ratio)
    optimum = (f"within 2 % (+0.005 deg) of the reference optimum: {within}/{int(have.sum())} (worst ratio "
               f"{np.nanmax(ratio):.3f}; the plan is below the reference on {below}: IPOPT alone found a worse local "
               f"optimum there)" if have.any() else "reference optimum not computed (--no-optimum, or AZ/X/Y without "
               "--azxy-optimum)")
    print(f"  {optimum}; beat the follower on all three: {beat}/{len(rows)}; baseline shipped: {shipped_baseline}; "
          f"worse than a baseline among status ok: {worse}/{len(ok)}")
    d = np.array([r["convex_err"] - r["plan"][0] for r in rows])
    dt_c = np.array([r["convex_t"] - r["plan"][1] for r in rows])
    whys = {}
    for r in rows:
        for w in r["why"]:
            whys[w] = whys.get(w, 0) + 1
    print(f"  windows shipping CasADi's result: {solvers.count('casadi')}/{len(solvers)} "
          f"({', '.join(f'{k} {v}' for k, v in sorted(whys.items()))}); convex-only plan minus CasADi plan: "
          f"max error median {np.median(d):+.5f}, min {np.min(d):+.5f}, max {np.max(d):+.5f} deg; time above "
          f"tolerance median {np.median(dt_c):+.1f}, min {np.min(dt_c):+.1f}, max {np.max(dt_c):+.1f} s")
    _time_verdicts(rows)
    dt = np.array([r["plan"][1] - r["t_max"] for r in rows])
    de = np.array([r["plan"][0] / r["max_err"] for r in rows])
    print(f"  max-then-time against --objective max: time above tolerance {np.median(dt):+.1f} s median, "
          f"{np.min(dt):+.1f} s best; max error ratio median {np.median(de):.4f}, worst {np.max(de):.4f}  "
          f"({elapsed:.0f} s)")


def _time_verdicts(rows):
    """Time above tolerance: the plan, the follower, the best reachable at the plan's worst error;
    where the plan does not beat the follower, physics (the best reachable at 1.01 x the plan's
    worst error does not either) or a planner shortfall (it does)."""
    best = np.array([r["best_t"] for r in rows])
    if not np.isfinite(best).any():
        return
    plan_t = np.array([r["plan"][1] for r in rows])
    ok = np.isfinite(best)
    within = int(np.sum(plan_t[ok] <= 1.05 * best[ok] + 1e-9))
    print(f"  time > 0.1 deg, medians: plan {np.median(plan_t):.1f} s, follower "
          f"{np.median([r['follower'][1] for r in rows]):.1f} s, best reachable at the plan's worst error "
          f"{np.nanmedian(best):.1f} s (planner.besttime); plan within 5 % of the best reachable: {within}/{int(ok.sum())}")
    for r in rows:
        if r["plan"][1] <= r["follower"][1] + 1e-9:
            continue
        b, b1 = r["best_t"], r["best_t101"]
        kind = ("physics: even at 1.01 x the plan's worst error the best found is above the follower's time"
                if b1 > r["follower"][1] + 1e-9 else
                "planner shortfall: the follower's time is reachable within 1.01 x the plan's worst error"
                if np.isfinite(b1) else "not judged (no best reachable)")
        print(f"    {r['name'][:22]:<22} plan {r['plan'][1]:.1f} s ({r['plan'][0]:.4f} deg) vs follower "
              f"{r['follower'][1]:.1f} s ({r['follower'][0]:.4f} deg); best reachable {b:.1f} s at the plan's worst "
              f"error, {b1:.1f} s at 1.01 x: {kind}; plan / best {r['plan'][1] / b if b > 0 else float('nan'):.3f}")


TIMING_ROUNDS = 3        # each pass planned this many times by each version, interleaved; the best counts


def _workers(jobs, trees: dict, rounds: int = TIMING_ROUNDS):
    """Plan every pass with each version in ``trees`` (name: source tree), each in its own worker
    process, interleaved pass by pass (the order of the versions alternating between rounds), so
    both see the same machine load; per pass and solver the best of ``rounds``. Returns per version
    (setpoints_s: the best of 3 in each round, [per-pass rows]) or raises RuntimeError with the
    worker's error."""
    import tempfile
    procs = {}
    for name, tree in trees.items():
        err = tempfile.TemporaryFile(mode="w+")
        proc = subprocess.Popen([sys.executable, "-c", SEGMENT_SRC + WORKER_SCRIPT], cwd=tree, text=True,
                                env=dict(os.environ, PYTHONPATH=str(tree)), stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=err)
        proc.stdin.write(json.dumps({"catalogue": str(CATALOGUE), "passes": jobs}) + "\n")
        proc.stdin.flush()
        procs[name] = (proc, err)

    def reply(name):
        proc, err = procs[name]
        line = proc.stdout.readline()
        if not line:
            err.seek(0)
            raise RuntimeError(f"the {name} worker ({trees[name]}) failed: {err.read()[-600:]}")
        return json.loads(line)
    for name in procs:
        reply(name)
    setpoints = {name: math.inf for name in procs}
    best = {name: [{} for _ in jobs] for name in procs}
    try:
        for r in range(rounds):
            order = list(procs) if r % 2 == 0 else list(procs)[::-1]
            for name in order:
                procs[name][0].stdin.write("setpoints\n")
                procs[name][0].stdin.flush()
                setpoints[name] = min(setpoints[name], reply(name)["setpoints_s"])
            for k in range(len(jobs)):
                for name in order:
                    procs[name][0].stdin.write(f"{k}\n")
                    procs[name][0].stdin.flush()
                    row = reply(name)
                    got = best[name][k]
                    for key in ("convex", "casadi", "convex_cpu", "casadi_cpu", "convex_1"):
                        got[key] = min(got.get(key, math.inf), row[key])
                    got["casadi_err"] = row["casadi_err"]
    finally:
        for proc, err in procs.values():
            proc.stdin.close()
            proc.wait(timeout=60)
            err.close()
    return {name: (setpoints[name], best[name]) for name in procs}


def _timing(rows, jobs, base_tree: Path):
    print(f"\n== timing (same passes, same machine, one run: each version in its own worker process, "
          f"interleaved pass by pass, best of {TIMING_ROUNDS}) ==")
    trees = {"this": ROOT}
    if (base_tree / "planner" / "plan.py").is_file():
        trees["c25e7c7"] = base_tree
    try:
        got = _workers(jobs, trees)
    except RuntimeError as exc:
        print(f"  {exc}")
        return
    seg, mine = got["this"]
    cx = float(np.median([x["convex"] for x in mine]))
    ca = float(np.median([x["casadi"] for x in mine]))
    med = {k: float(np.median([x[k] for x in mine])) for k in ("convex_cpu", "casadi_cpu", "convex_1")}
    cli, code = _cli_time(ROOT)
    if "c25e7c7" in got:
        bseg, base = got["c25e7c7"]
        bcx = float(np.median([x["convex"] for x in base]))
        bca = float(np.median([x["casadi"] for x in base]))
        per = {s: np.median([a[s] / b[s] for a, b in zip(mine, base)]) for s in ("convex", "casadi")}
        berr = np.array([x["casadi_err"] for x in base])
        err = np.array([x["casadi_err"] for x in mine])
        bcli, bcode = _cli_time(base_tree)
        print(f"  whole plan median, convex:  this {cx:.2f} s, c25e7c7 {bcx:.2f} s (ratio {cx / bcx:.2f}, per pass "
              f"{per['convex']:.2f}; target < 0.3 s)")
        print(f"      of which CPU (all threads): this {med['convex_cpu']:.2f} s; in one thread (workers=1): this "
              f"{med['convex_1']:.2f} s (ratio {med['convex_1'] / bcx:.2f}); c25e7c7 runs in one")
        print(f"  whole plan median, CasADi:  this {ca:.2f} s, c25e7c7 {bca:.2f} s (ratio {ca / bca:.2f}, per pass "
              f"{per['casadi']:.2f}; target < 1 s)")
        print(f"      of which CPU (all threads): this {med['casadi_cpu']:.2f} s")
        print(f"  setpoints 15 min at 10 Hz: this {seg:.3f} s, c25e7c7 {bseg:.3f} s (best of 3 a round; target < 0.1 s)")
        print(f"  plan-pass end to end:      this {cli:.2f} s (exit {code}), c25e7c7 {bcli:.2f} s (exit {bcode}) "
              f"(target < 5 s)")
        print(f"  max error, this / c25e7c7 (default options): median {np.median(err / berr):.3f}, "
              f"best {np.min(err / berr):.3f}, worst {np.max(err / berr):.3f}")
    else:
        print(f"  whole plan median: convex {cx:.2f} s, CasADi {ca:.2f} s; setpoints {seg:.3f} s; plan-pass {cli:.2f} s "
              f"(no baseline tree at {base_tree})")

if __name__ == "__main__":
    raise SystemExit(main())
