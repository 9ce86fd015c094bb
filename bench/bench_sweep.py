"""Benchmark: a year of one orbit over one station, 36 beta x 6 rates, on the local pool.

The FERSAT-like 500 km sun-synchronous orbit over FER Zagreb, X/Y mount, beta 0..175 deg in
5 deg steps, rates 1.5..6 deg/s, 10 deg/s^2. Printed: wall time of the full sweep (target < 10 min
on this 2-core machine, the pass search included), pass-and-beta classifications and sampled
keyhole plans per second per core (each kind of work timed apart in one process), and the
local-pool speed-up over one process, measured side by side on one month of the same grid.

Run:  python bench/bench_sweep.py [--days 365] [--plans-per-cell 6]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from studies.sweep import (SweepConfig, cells, classify_group, groups, read_rows, run_sweep, scenario_los,
                           scenario_passes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=365.0)
    ap.add_argument("--plans-per-cell", type=int, default=6)
    args = ap.parse_args(argv)
    grid = dict(scenario="fersat-sso", start="2023-07-04T00:00:00", mounts=("xy",),
                betas_deg=tuple(float(b) for b in range(0, 180, 5)), rates_deg_s=(1.5, 2.0, 3.0, 4.0, 5.0, 6.0),
                accels_deg_s2=(10.0,), max_plans_per_cell=args.plans_per_cell, link="fersat-x")
    tmp = Path(tempfile.mkdtemp())
    n_cores = len(os.sched_getaffinity(0))
    # speed-up, side by side on one month
    month = SweepConfig(days=30.0, **grid)
    times = {}
    for w in (1, n_cores):
        scenario_passes.cache_clear()
        scenario_los.cache_clear()
        t = time.perf_counter()
        run_sweep(month, tmp / f"month_{w}.csv", workers=w, resume=False)
        times[w] = time.perf_counter() - t
    print(f"one month, {len(cells(month))} cells: 1 process {times[1]:.1f} s, {n_cores} processes "
          f"{times[n_cores]:.1f} s, speed-up {times[1] / times[n_cores]:.2f}x")
    # the two kinds of work apart, one process: classification (line of sight included), then plans
    scenario_passes.cache_clear()
    scenario_los.cache_clear()
    n_month = len(scenario_passes(month))
    t = time.perf_counter()
    for g in groups(cells(month)):
        classify_group(g, month)
    t_cls = time.perf_counter() - t
    n_cls = n_month * len(grid["betas_deg"])
    month_rows = read_rows(tmp / "month_1.csv")
    month_planned = int(sum(r["planned"] for r in month_rows))
    month_followed = int(sum(r["followed"] for r in month_rows))
    per_core_cls = n_cls / t_cls
    per_core_plans = month_planned / max(times[1] - t_cls, 1e-9)
    print(f"one process: {n_cls} pass-and-beta classifications in {t_cls:.1f} s ({per_core_cls:.0f} per second per "
          f"core, each for all {len(grid['rates_deg_s'])} rates); {month_planned} sampled plans (with their "
          f"baselines) and the baselines on {month_followed} passes (the planned keyhole ones included) in the "
          f"remaining {times[1] - t_cls:.0f} s of the one-process month ({per_core_plans:.2f} plans per second "
          f"per core, with the baselines-only work counted against them)")
    # the full sweep
    full = SweepConfig(days=args.days, **grid)
    scenario_passes.cache_clear()
    scenario_los.cache_clear()
    t = time.perf_counter()
    n_pass = len(scenario_passes(full))
    t_pass = time.perf_counter() - t
    rows = run_sweep(full, tmp / "year.csv", workers=n_cores, resume=False)
    wall = time.perf_counter() - t                       # the pass search included
    planned = sum(r["planned"] for r in rows)
    keyhole = sum(r["keyhole"] for r in rows)
    classified = n_pass * len(grid["betas_deg"])        # one demand per pass and beta serves every rate
    print(f"{args.days:g} days: {n_pass} passes found in {t_pass:.1f} s; {len(rows)} cells in {wall:.0f} s in all "
          f"({wall / 60:.1f} min, target < 10 min) on {n_cores} cores")
    print(f"pass-and-beta classifications: {classified} (classification alone would take "
          f"{classified / per_core_cls / n_cores / 60:.1f} min of it); keyhole pass-cells {keyhole} of "
          f"{n_pass * len(rows)}, planned (sampled) {int(planned)}; planning every keyhole pass-cell would take about "
          f"{keyhole / per_core_plans / n_cores / 3600:.1f} h here")
    best = max(rows, key=lambda r: (r["plan_frac_within_tol"], -r["rate_deg_s"]))
    print(f"best cell for the plan: beta {best['beta_deg']:g} deg at {best['rate_deg_s']:g} deg/s, "
          f"{best['plan_frac_within_tol']:.3f} +- {best['plan_frac_within_tol_se']:.3f} within 0.1 deg "
          f"(follower {best['follower_frac_within_tol']:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
