"""Benchmark: closed-loop tracking through a rotctld simulator with the received power over udp (issue 24).

Every run is the live loop: a ``TrackSession`` (hardware.session) driving the simulator served as a
rotctld (``hardware.simulator.RotctldServer``: a servo model with the mount's rate and acceleration
limits, over TCP through ``hardware.drivers``' rotctld driver), the station's receiver
(``hardware.simulator.SignalEmitter``: the ``sim://`` receiver computed from the model's TRUE position,
the mount bias added, against the TRUE satellite) sending ``<Unix time> <power dB>`` lines over udp to
the session's ``udp://`` source, and the closed loop (``hardware.closed_loop``) between them: open loop
(``--tracker none``: the signal read and logged, the commands as planned), step-track, and the
unscented Kalman filter with its conical scan. The noise floor is estimated from the samples before
AOS, as for any udp:// source.

The clock: a whole pass in real time is 12.5 min a run. By default the simulator, its receiver and the
session share one ``hardware.clocks.LockstepClock`` in this process (a separate process cannot share
it; time moves only when every thread sleeps, so a run takes only its CPU time, 1-2 min, and comes out
the same on a loaded machine). ``--process X`` runs the simulator as a separate process instead
(``python -m hardware.simulator rotctld --signal ... --signal-to udp://...``) on a rehearsal clock X
times faster than real time, shared with the session through ``--now``/``--anchor``.

STSAT-3's 69 deg pass over FER (2023-07-04 15:02 UTC, as bench_estimator), the FERSAT X-band link,
the AZ/EL (azel-4dps) and X/Y (cgc-type1-xy) mounts; the truth: the plan's elements shifted along
track by 0.5, 1, 2 and 5 s and 1 km across, a 0.15 deg mount bias, the budget's C/N0 and 10 dB lower,
and no signal (0 dBHz); the prior for 5-day-old elements. Per case and tracker: the worst TRUE
pointing error of the dish's beam (scan included) from AOS + 60 s to LOS, outside the keyhole windows
(where the plan's own planned error exceeds 0.02 deg or the scan pauses, widened by 10 s; none on
this pass for these mounts: said in the table) and the travel's stops (the dish within 0.005 deg of
a joint's end: the seconds said in the table), where the true elevation is above 0; the filter's
convergence time (its pointing sigma <= 0.01 deg from then on); the link time lost to pointing (below
the bit rate where perfect pointing would not be); the filter's estimates against the truth.

Run:  python bench/bench_closed_loop.py [--cases 1,3] [--mounts azel,xy] [--trackers none,step,filter]
      [--window S] [--process SPEEDUP] [--keyhole] [--scan]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import orbit  # noqa: E402
from hardware.closed_loop import ClosedLoop  # noqa: E402
from hardware.drivers import open_rotator  # noqa: E402
from hardware.estimate import orbital_speed_km_s, prior_for_age  # noqa: E402
from hardware.link import LINK_PRESETS  # noqa: E402
from hardware.report import plan_epoch_s  # noqa: E402
from hardware.session import TrackSession  # noqa: E402
from hardware.signal_source import UNIX_J2000_S, SimSignal, UdpSignal, truth_propagator  # noqa: E402

LINK = LINK_PRESETS["fersat-x"]
MOUNTS = {"azel": "azel-4dps", "xy": "cgc-type1-xy"}
# along s, cross km, bias deg, C/N0 vs the budget dB (None: 0 dBHz, no signal)
CASES = [(0.5, 1.0, (0.15, 0.15), 0.0), (1.0, 1.0, (0.15, -0.15), 0.0), (2.0, 1.0, (0.15, 0.15), 0.0),
         (2.0, 1.0, (0.15, 0.15), -10.0), (5.0, 1.0, (0.15, 0.15), 0.0), (2.0, 1.0, (0.15, 0.15), None)]
TRACKERS = ("none", "step", "filter")
RATE_HZ = 5.0            # the plan's rows (and commands): 20 a scan circle; 10 Hz doubles a run's time for 5e-4 deg
KEYHOLE_PLANNED_DEG = 0.02
KEYHOLE_WIDEN_S = 10.0


def the_pass(keyhole: bool = False):
    """STSAT-3's 69 deg pass (as bench_estimator); ``keyhole``: the ISS's 85.7 deg pass of the bundled
    elements (2023-07-05 04:23 UTC), through the AZ/EL mount's keyhole."""
    if keyhole:
        cat = orbit.load_elements(orbit.bundled_elements_path())
        ps = orbit.find_passes(cat.select(["25544"]), orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-05T04:00Z",
                               "2023-07-05T05:00Z", 0.0)
        return max(ps, key=lambda p: p.max_elevation_deg)
    cat = orbit.load_elements(ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle")
    return orbit.find_passes(cat.select(["39422"]), orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-04T14:55Z",
                             "2023-07-04T15:30Z", 0.0)[0]


def mount_for(name: str):
    """The mount as the session drives it through rotctld's az/el fields: an X/Y mount with the
    [protocol] table that passes its joints as they are."""
    from planner.limits import load_mount, mount_from_dict
    from planner.setpoints import mount_to_dict
    m = load_mount(MOUNTS[name])
    if m.type == "azel":
        return m
    doc = mount_to_dict(m)
    doc["protocol"] = {"axes": list(m.axis_names), "offset_deg": [0.0, 0.0], "sign": [1, 1]}
    return mount_from_dict(doc)


def plan_table(p, name: str, out: Path, scan: bool = False):
    """The plan's setpoints (and their file); ``scan``: planned with the conical scan reserved
    (``plan-pass --scan conical``: 0.2 dB on the FERSAT beam, 4 s), its sidecar's ``scan`` flown live."""
    from planner import read_setpoints
    from planner.job import PlanJob, write_outputs
    from planner.plan import PlanOptions, plan_pass
    from planner.scan import conical_scan
    mount = mount_for(name)
    d = out / f"plan-{name}-{p.satellite.norad_id}{'-scan' if scan else ''}"
    found = sorted(d.glob("*.setpoints.csv"))
    if not found:
        sc = conical_scan(LINK.beamwidth_deg, 4.0) if scan else None
        plan = plan_pass(p, mount, PlanOptions(solver="convex", rate_hz=RATE_HZ, scan=sc))
        write_outputs(PlanJob(plan, p, 1, (), scan_link="fersat-x" if scan else None), d, figure=False)
        found = sorted(d.glob("*.setpoints.csv"))
    return read_setpoints(found[0], mount), found[0]


def sim_query(case) -> str:
    along, cross, bias, shift = case
    return f"sim://?along={along:g}&cross={cross:g}&bias={bias[0]:g},{bias[1]:g}"


def receiver(p, mount, case, clock) -> SimSignal:
    along, cross, bias, shift = case
    truth = truth_propagator(p, {"along_s": along, "cross_km": cross})
    base = SimSignal(p, mount, LINK, lambda t: None, clock, truth=truth, bias_deg=bias)
    cn0 = 0.0 if shift is None else base.link_cn0_dbhz + shift
    return SimSignal(p, mount, LINK, lambda t: None, clock, truth=truth, bias_deg=bias, cn0_dbhz=cn0, seed=1,
                     url=sim_query(case) + f"&cn0={cn0:.1f}")


def keyhole_windows(table, aim: ClosedLoop) -> list[tuple[float, float]]:
    """Plan-time windows where the plan cannot follow the line of sight (planned error above
    KEYHOLE_PLANNED_DEG) or the scan pauses, widened by KEYHOLE_WIDEN_S."""
    bad = table.planned_error_deg > KEYHOLE_PLANNED_DEG
    if aim.pauses.paused.any():
        bad |= np.interp(table.t_s, aim.pauses.t_s, aim.pauses.paused.astype(float)) > 0
    span = (aim.pass_.aos_s - aim.epoch, aim.pass_.los_s - aim.epoch)      # AOS..LOS in plan time
    bad &= (table.t_s >= span[0]) & (table.t_s <= span[1])               # (not the pre-roll and the braking)
    out = []
    if bad.any():
        edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(np.int8), 0]))
        for s, e in zip(edges[::2], edges[1::2]):
            out.append((float(table.t_s[s]) - KEYHOLE_WIDEN_S, float(table.t_s[e - 1]) + KEYHOLE_WIDEN_S))
    return out


def run_lockstep(p, table, case, tracker, prior, tmp: Path, t_end_utc: float, record: list | None = None,
                 threaded: bool = True):
    """One run on the lockstep clock; ``record``: each command appended as (plan t_s, the plan's joints,
    the correction applied, the scan's radius scale, the joints sent). ``threaded``: the loop's update on
    its worker (a member of the clock, as in a live run), else inline on the session's thread."""
    from hardware.clocks import LockstepClock
    from hardware.simulator import RotatorModel, RotctldServer, SignalEmitter
    mount = table.mount
    epoch = plan_epoch_s(table)
    start = epoch + float(table.t_s[0]) - 35.0
    clock = LockstepClock(start)
    clock.attach()
    axes = mount.axes
    model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes],
                         start_deg=tuple(table.q_deg[0]), clock=clock.now, travel_deg=[(a.min_deg, a.max_deg) for a in axes])
    srv = RotctldServer(model, travel_deg=tuple(x for a in axes for x in (a.min_deg, a.max_deg)))
    src = UdpSignal("127.0.0.1", 0, clock)
    sim = receiver(p, mount, case, clock)
    emitter = SignalEmitter(model, sim, clock, "127.0.0.1", src.port, keep_history=True)
    rot = open_rotator(f"rotctld://127.0.0.1:{srv.port}", mount=mount, clock=clock.now, timeout_s=5.0)
    log = tmp / f"run-{mount.type}-{tracker}-{time.time_ns()}.track.csv"
    aim = ClosedLoop(p, table, LINK, src, tracker=tracker, prior=prior, corrections=log.with_suffix(".corr.csv"),
                     clock=clock if threaded else None)
    if record is not None:
        inner = aim.command

        def command(t_s, q):
            out = inner(t_s, q)
            corr = aim._corr_q.copy() if aim._corr_q is not None else np.zeros(len(q))
            record.append((float(t_s), np.array(q, float), corr, aim.scan_scale, np.array(out, float)))
            return out
        aim.command = command
    session = TrackSession(_cut(table, t_end_utc - epoch), rot, log, clock=clock, aim=aim)
    try:
        res = session.run()
    finally:
        rot.close()
        emitter.close()
        srv.close()
        aim.close()
        clock.detach()
    t, q = emitter.history()
    return res, aim, sim, t, q


def run_process(p, table, setpoints: Path, case, tracker, prior, tmp: Path, speedup: float, t_end_utc: float):
    """The simulator as a separate process (python -m hardware.simulator rotctld), both on a rehearsal
    clock ``speedup`` times real time from one anchor."""
    from hardware.clocks import RehearsalClock
    from hardware.signal_source import open_signal
    mount = table.mount
    epoch = plan_epoch_s(table)
    start = epoch + float(table.t_s[0]) - 35.0
    anchor = time.time() + 3.0              # the simulator's start-up (imports, the pass) before it
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = open_signal("udp://127.0.0.1:0", clock=RehearsalClock(start, speedup=speedup, anchor_unix_s=anchor))
    sim_url = receiver(p, mount, case, RehearsalClock(start)).url
    truth_log = tmp / f"truth-{time.time_ns()}.csv"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.simulator", "rotctld", "--plan", str(setpoints),
                             "--port", str(port),
                             "--start=" + ",".join(f"{x:g}" for x in table.q_deg[0]), "--signal", sim_url,
                             "--signal-to", f"udp://127.0.0.1:{src.port}", "--now", orbit.isoformat(start, 3),
                             "--anchor", repr(anchor), "--speedup", repr(speedup), "--truth-log", str(truth_log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        line = proc.stdout.readline()
        if not line.startswith("rotctld simulator"):
            raise RuntimeError(f"the simulator did not start: {line}{proc.stderr.read()}")
        clock = src.clock
        while clock.now() < start:
            time.sleep(0.05)
        rot = open_rotator(f"rotctld://127.0.0.1:{port}", mount=mount, clock=clock.now, timeout_s=2.0)
        log = tmp / f"run-{mount.type}-{tracker}-{time.time_ns()}.track.csv"
        aim = ClosedLoop(p, table, LINK, src, tracker=tracker, prior=prior,
                         corrections=log.with_suffix(".corr.csv"), clock=clock)
        session = TrackSession(_cut(table, t_end_utc - epoch), rot, log, clock=clock, aim=aim)
        try:
            res = session.run()
        finally:
            rot.close()
            aim.close()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    import csv
    rows = list(csv.DictReader(open(truth_log)))
    t = np.array([float(r["utc_s"]) for r in rows])
    q = np.array([[float(r[f"q{i}_deg"]) for i in range(mount.n_axes)] for r in rows])
    sim = receiver(p, mount, case, RehearsalClock(start))
    return res, aim, sim, t, q


def _cut(table, t_end_s: float):
    """The table up to plan time ``t_end_s`` (--window)."""
    if t_end_s >= float(table.t_s[-1]):
        return table
    from dataclasses import replace
    k = int(np.searchsorted(table.t_s, t_end_s)) + 1
    geo = table.target_geometric_elevation_deg
    return replace(table, time_utc=table.time_utc[:k], t_s=table.t_s[:k], q_deg=table.q_deg[:k],
                   rate_deg_s=table.rate_deg_s[:k], accel_deg_s2=table.accel_deg_s2[:k],
                   target_azimuth_deg=table.target_azimuth_deg[:k], target_elevation_deg=table.target_elevation_deg[:k],
                   planned_error_deg=table.planned_error_deg[:k], target_geometric_elevation_deg=None if geo is None
                   else geo[:k])


def measure(p, table, aim, sim, t, q, t_end_utc: float):
    """The truth: the worst true error (AOS + 60 s .. the end, outside the keyhole windows and the
    travel's stops, true elevation > 0) and the link time lost to pointing (``measure.at_stop_s``:
    the seconds at a stop left out)."""
    k = np.unique(np.searchsorted(t, np.arange(p.aos_s, min(p.los_s, t_end_utc), 0.1)))
    k = k[k < t.size]
    tt, qq = t[k], q[k]
    la = sim.truth_look(tt)
    err = sim.true_error_deg(tt, qq, la)
    up = la.geometric_elevation_deg > 0
    plan_t = tt - plan_epoch_s(table)
    inside = np.zeros(tt.size, bool)
    for a, b in keyhole_windows(table, aim):
        inside |= (plan_t >= a) & (plan_t <= b)
    # at a travel stop (the dish within 0.005 deg of a joint's end): a bias the correction takes out
    # asks a joint beyond it (AZ/EL with +0.15 deg in elevation: the satellite's last 2 s under the
    # 0 deg elevation stop); the mount cannot point there, closed loop or not, like a keyhole
    lo = np.array([a.min_deg for a in table.mount.axes])
    hi = np.array([a.max_deg for a in table.mount.axes])
    stop = np.any((qq <= lo + 0.005) | (qq >= hi - 0.005), axis=1)
    sel = (tt >= p.aos_s + 60.0) & up & ~inside & ~stop
    measure.at_stop_s = float(np.sum(stop & up & (tt >= p.aos_s + 60.0))) * 0.1
    margin = np.where(up, LINK.margin_db(la.range_km, err) + sim.carrier_shift_db, -np.inf)
    ideal = np.where(up, LINK.margin_db(la.range_km, 0.0) + sim.carrier_shift_db, -np.inf)
    dt = np.gradient(tt) if tt.size > 1 else np.ones(1)
    lost = float(np.sum(dt[(margin < 0) & (ideal >= 0)]))
    return float(np.max(err[sel])) if sel.any() else math.nan, lost


def main(argv=None) -> int:
    warnings.filterwarnings("ignore")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None, help="1-based case numbers, e.g. 1,3 (default all)")
    ap.add_argument("--mounts", default="azel,xy")
    ap.add_argument("--trackers", default=",".join(TRACKERS))
    ap.add_argument("--window", type=float, default=None, help="seconds from AOS (default: the whole pass)")
    ap.add_argument("--process", type=float, default=None, metavar="SPEEDUP",
                    help="the simulator as a separate process, on a rehearsal clock this many times real time")
    ap.add_argument("--age-days", type=float, default=5.0)
    ap.add_argument("--keyhole", action="store_true",
                    help="the ISS's 85.7 deg pass instead (2023-07-05 04:23 UTC, bundled elements): the AZ/EL "
                         "keyhole, where the scan pauses")
    ap.add_argument("--scan", action="store_true",
                    help="plan with the conical scan reserved (plan-pass --scan conical): the live loop flies the "
                         "plan's scan (its fades and pauses) instead of its own")
    args = ap.parse_args(argv)
    p = the_pass(args.keyhole)
    t_end = p.los_s if args.window is None else min(p.los_s, p.aos_s + args.window)
    prior = prior_for_age(args.age_days, speed_km_s=orbital_speed_km_s(p))
    cases = list(enumerate(CASES, 1))
    if args.cases:
        want = {int(x) for x in args.cases.split(",")}
        cases = [c for c in cases if c[0] in want]
    trackers = args.trackers.split(",")
    tmp = Path(tempfile.mkdtemp(prefix="bench-closed-loop-"))
    mode = (f"the simulator a separate process at {args.process:g}x real time" if args.process else
            "the simulator, its receiver and the session on one lockstep clock")
    print(f"{p.satellite.name} {p.summary()['aos']} .. {p.summary()['los']}, max {p.max_elevation_deg:.1f} deg; "
          f"{LINK.name}; "
          f"{mode}; prior for {args.age_days:g}-day-old elements; "
          + ("the plan's reserved scan (plan-pass --scan conical)" if args.scan else
             "plans without a reserved scan (the loop's own)"))
    head = ("| # | mount | truth (along s, cross km, bias deg) | C/N0 dBHz | worst true error open / step / filter deg "
            "| link lost open / step / filter s | filter converged after AOS s | filter estimate (tau s, cross km, "
            "bias deg) | excluded (keyhole windows; s at a stop open / step / filter) | run s |")
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for mname in args.mounts.split(","):
        table, setpoints = plan_table(p, mname, tmp, scan=args.scan)
        for n, case in cases:
            along, cross, bias, shift = case
            worst, lost, stops, est, conv, kh, took = {}, {}, {}, "", math.nan, "", 0.0
            cn0 = math.nan
            for tr in trackers:
                c0 = time.perf_counter()
                if args.process:
                    res, aim, sim, t, q = run_process(p, table, setpoints, case, tr, prior, tmp, args.process, t_end)
                else:
                    res, aim, sim, t, q = run_lockstep(p, table, case, tr, prior, tmp, t_end)
                took += time.perf_counter() - c0
                cn0 = sim.cn0_dbhz
                worst[tr], lost[tr] = measure(p, table, aim, sim, t, q, t_end)
                stops[tr] = measure.at_stop_s
                kh = "; ".join(f"{a:.0f}..{b:.0f} s" for a, b in keyhole_windows(table, aim)) or "none"
                if max(stops.values()) > 0:
                    kh += "; at a stop " + " / ".join(f"{stops.get(k, 0.0):.1f}" for k in trackers) + " s"
                if tr == "filter":
                    conv = aim.converged_s - p.aos_s
                    e = aim.tracker.estimate() if aim.tracker is not None else None
                    if e is not None:
                        est = (f"{e.value('time_offset_s'):+.3f} ± {e.sigma_of('time_offset_s'):.3f}, "
                               f"{e.value('cross_track_km'):+.2f} ± {e.sigma_of('cross_track_km'):.2f}, "
                               f"({e.value('bias1_deg'):+.3f}, {e.value('bias2_deg'):+.3f}) ± "
                               f"{max(e.sigma_of('bias1_deg'), e.sigma_of('bias2_deg')):.3f}"
                               + (f"; {aim.tracker.updates} updates" if shift is None else "")
                               + ("; searched" if aim.search_note else ""))
            fmt = lambda d: " / ".join(f"{d.get(k, math.nan):.3f}" for k in TRACKERS)   # noqa: E731
            fmt1 = lambda d: " / ".join(f"{d.get(k, math.nan):.1f}" for k in TRACKERS)  # noqa: E731
            print(f"| {n} | {mname} | {along:g}, {cross:g}, ({bias[0]:g}, {bias[1]:g}) | {cn0:.1f} | {fmt(worst)} | "
                  f"{fmt1(lost)} | {conv:.1f} | {est} | {kh} | {took:.0f} |", flush=True)
    print(f"(runs in {tmp}; UTC {orbit.isoformat(time.time() - UNIX_J2000_S, 0)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
