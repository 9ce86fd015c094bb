"""Benchmark: this project's pass search against Skyfield's find_events, side by side, one run.

All LEO objects (mean motion > 11.25 rev/day) of the 2023-07-04 catalogue, 24 h, one station.
Prints wall time, peak memory, the per-satellite speed ratio against Skyfield and the agreement
(every Skyfield pass must be found; any extra pass is listed). Skyfield runs on a seeded sample
(``--skyfield-sats``, default 400; ``0`` means all) because it needs minutes for the full set.

Targets (issue 2): full LEO set < 5 s wall, >= 10x Skyfield per satellite, peak memory < 1 GB.

Run:  python bench/bench_passes.py [--skyfield-sats N] [--station fer-zagreb]
"""

from __future__ import annotations

import argparse
import datetime as dt
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import orbit

ROOT = Path(__file__).resolve().parents[1]
CATALOGUE = ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle"
START, END = "2023-07-04T12:00:00", "2023-07-05T12:00:00"


def peak_rss_mb() -> tuple[float, float]:
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return me, kids


def run_ours(sats, station, workers):
    t = time.perf_counter()
    passes = orbit.find_passes(sats, station, START, END, 0.0, workers=workers)
    return passes, time.perf_counter() - t


def run_skyfield(sats, station):
    from skyfield.api import EarthSatellite, load, wgs84
    ts = load.timescale(builtin=True)
    topos = wgs84.latlon(station.latitude_deg, station.longitude_deg, elevation_m=station.height_m)
    t0 = ts.from_datetime(dt.datetime.fromisoformat(START).replace(tzinfo=dt.timezone.utc))
    t1 = ts.from_datetime(dt.datetime.fromisoformat(END).replace(tzinfo=dt.timezone.utc))
    out = {}
    start = time.perf_counter()
    for s in sats:
        times, events = EarthSatellite.from_satrec(s.satrec, ts).find_events(topos, t0, t1, altitude_degrees=0.0)
        out[s.norad_id] = [(float(x.timestamp()), int(e)) for x, e in
                           zip(np.atleast_1d(times.utc_datetime()) if len(times) else [], events)]
    return out, time.perf_counter() - start


def unix(t_s):
    return float(orbit.from_seconds(t_s).astype("datetime64[us]").astype(np.int64)[0]) / 1e6


def agreement(passes, sky, sats):
    """Skyfield's rises/sets against ours: missing ones, extra ones, worst time difference."""
    by_sat = {}
    for p in passes:
        by_sat.setdefault(p.satellite.norad_id, []).append(p)
    missing, extra, worst = [], [], 0.0
    for s in sats:
        mine = by_sat.get(s.norad_id, [])
        for kind, code, attr, clip in (("rise", 0, "aos_s", "starts_in_progress"), ("set", 2, "los_s", "ends_in_progress")):
            theirs = [t for t, e in sky[s.norad_id] if e == code]
            ours = [unix(getattr(p, attr)) for p in mine if not getattr(p, clip)]
            for t in theirs:
                d = min((abs(t - u) for u in ours), default=np.inf)
                if d > 1.0:
                    missing.append((s.label(), kind, t))
                else:
                    worst = max(worst, d)
            for u in ours:
                if min((abs(t - u) for t in theirs), default=np.inf) > 1.0:
                    extra.append((s.label(), kind, u))
    return missing, extra, worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="pass search vs Skyfield")
    ap.add_argument("--skyfield-sats", type=int, default=400)
    ap.add_argument("--station", default="fer-zagreb")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", orbit.StaleElementsWarning)
    station = orbit.station_from_text(args.station)

    t = time.perf_counter()
    cat = orbit.load_elements(CATALOGUE)
    leo = [s for s in cat if s.mean_motion_rev_day > 11.25]
    t_load = time.perf_counter() - t
    print(f"catalogue: {len(cat)} objects, {len(leo)} LEO; loaded and validated in {t_load:.2f} s")
    print(f"window {START} .. {END} UTC, station {station.name}, min elevation 0 deg")

    passes, t_par = run_ours(leo, station, workers=None)
    rss_self, rss_kids = peak_rss_mb()
    _, t_one = run_ours(leo, station, workers=1)
    print(f"\nthis project, all cores : {len(passes):6d} passes in {t_par:6.2f} s "
          f"({t_par / len(leo) * 1e3:.3f} ms/satellite); with loading {t_par + t_load:.2f} s")
    print(f"this project, 1 process : {t_one:6.2f} s  (pool speed-up {t_one / t_par:.2f}x)")
    print(f"peak RSS: parent {rss_self:.0f} MB, largest worker {rss_kids:.0f} MB")

    rng = np.random.default_rng(4)
    n_sky = len(leo) if args.skyfield_sats <= 0 else min(args.skyfield_sats, len(leo))
    sample = [leo[i] for i in sorted(rng.choice(len(leo), n_sky, replace=False))]
    sky, t_sky = run_skyfield(sample, station)
    sample_ids = {s.norad_id for s in sample}
    mine_sample = [p for p in passes if p.satellite.norad_id in sample_ids]
    per_ours, per_sky = t_par / len(leo), t_sky / n_sky
    print(f"\nSkyfield find_events    : {n_sky} satellites in {t_sky:.2f} s ({per_sky * 1e3:.2f} ms/satellite)")
    print(f"ratio per satellite     : {per_sky / per_ours:.1f}x faster than Skyfield "
          f"(1 process: {per_sky / (t_one / len(leo)):.1f}x)")
    missing, extra, worst = agreement(mine_sample, sky, sample)
    n_events = sum(1 for s in sample for _, e in sky[s.norad_id] if e in (0, 2))
    print(f"agreement on the sample : {n_events} Skyfield rises/sets, {len(missing)} missed, "
          f"{len(extra)} extra, worst |dt| {worst:.3f} s")
    for m in missing:
        print("  MISSED", m)
    for e in extra:
        print("  EXTRA (not in Skyfield)", e)
    ok = t_par + t_load < 5.0 and per_sky / per_ours >= 10 and max(rss_self, rss_kids) < 1024 and not missing
    print(f"\ntargets: <5 s wall incl. loading: {t_par + t_load:.2f} s; >=10x Skyfield: {per_sky / per_ours:.1f}x; "
          f"<1 GB: {max(rss_self, rss_kids):.0f} MB; none missed: {not missing}  ->  {'MET' if ok else 'NOT MET'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
