"""Closed-loop tracking in the live run (hardware.closed_loop, issue 24): the plumbing against Hamlib's
dummy rotctld, the loop end to end through the rotctld simulator with its receiver over udp on a
lockstep clock, the acquisition search, the source's errors and silence, the corrections log."""

from __future__ import annotations

import csv
import math
import re
import socket
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from benches import load_bench

from hardware.clocks import RehearsalClock, SimClock
from hardware.closed_loop import (
    SCALE_RATE_PER_S,
    ClosedLoop,
    correction_columns,
    corrections_path,
    open_closed_loop,
    pass_from_metadata,
)
from hardware.drivers import RotctldRotator
from hardware.estimate import orbital_speed_km_s, prior_for_age
from hardware.link import LINK_PRESETS
from hardware.report import plan_epoch_s
from hardware.session import TrackOptions, TrackSession
from hardware.signal_source import UNIX_J2000_S, SignalURLError, SimSignal, UdpSignal, truth_propagator
from planner.scan import offsets_between_deg

from hamlib_peers import Rotctld

warnings.filterwarnings("ignore")
ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("bench_closed_loop")
LINK = LINK_PRESETS["fersat-x"]


@pytest.fixture(scope="module")
def stsat():
    return bench.the_pass()


@pytest.fixture(scope="module")
def plans(stsat, tmp_path_factory):
    out = tmp_path_factory.mktemp("plans")
    return {name: bench.plan_table(stsat, name, out) for name in ("azel", "xy")}


def test_the_pass_is_found_again_from_the_plans_sidecar(stsat, plans):
    table, _ = plans["azel"]
    p = pass_from_metadata(table.metadata)
    assert abs(p.aos_s - stsat.aos_s) < 0.05 and p.satellite.norad_id == stsat.satellite.norad_id
    with pytest.raises(ValueError, match="no elements text"):
        pass_from_metadata({"pass": {}})


def test_a_malformed_url_is_refused_before_anything_opens(plans, stsat):
    table, _ = plans["azel"]
    with pytest.raises(SignalURLError, match="unknown key 'along_s'"):
        open_closed_loop("sim://?along_s=2", table, clock=SimClock(stsat.aos_s), pass_=stsat)
    with pytest.raises(SignalURLError, match="expected udp://HOST:PORT"):
        open_closed_loop("udp://127.0.0.1", table, clock=SimClock(stsat.aos_s), pass_=stsat)


def _drive(aim, table, clock, t0_s, t1_s, step_s=0.1):
    """The dish following its commands exactly, read back every row (the aim's own loop, no session)."""
    q_hist = []
    for t in np.arange(t0_s, t1_s, step_s):
        k = min(int(np.searchsorted(table.t_s, t - 1e-9)), table.t_s.size - 1)
        q = aim.command(float(table.t_s[k]), table.q_deg[k])
        clock.t = plan_epoch_s(table) + float(table.t_s[k])
        aim.observe(float(table.t_s[k]), q)
        q_hist.append((clock.t, q))
    return np.array([a for a, _ in q_hist]), np.array([b for _, b in q_hist])


def test_the_acquisition_search_finds_a_satellite_the_beam_misses(stsat, plans, tmp_path):
    """Joined 300 s after AOS with the truth 5 s ahead, the beam is 2.1 deg off (the side lobes): the
    along-track raster finds it, the filter takes over and recovers the offset within 3 sigma, and
    the dish's true error falls under 0.1 deg."""
    table, _ = plans["xy"]
    epoch = plan_epoch_s(table)
    t0 = stsat.aos_s + 300.0
    clock = SimClock(t0)
    truth = truth_propagator(stsat, {"along_s": 5.0, "cross_km": 0.5})
    src = SimSignal(stsat, table.mount, LINK, lambda t: None, clock, truth=truth, bias_deg=(0.1, -0.1), seed=3)
    prior = prior_for_age(10.0, speed_km_s=orbital_speed_km_s(stsat))        # 3 sigma: 8 s
    aim = ClosedLoop(stsat, table, LINK, src, prior=prior, corrections=tmp_path / "s.corrections.csv")
    la = src.truth_look(np.array([t0]))
    open_err = float(src.true_error_deg(np.array([t0]), table.mount.inverse(stsat.look(np.array([300.0])).los_enu))[0])
    assert open_err > LINK.beamwidth_deg and la.geometric_elevation_deg[0] > 5
    t, q = _drive(aim, table, clock, t0 - epoch, t0 - epoch + 150.0)     # found ~100 s on, converged ~30 s later
    # joined mid-pass, the carrier there: the level fit is tried first, refused (the side lobe's flat
    # level, at the side-lobe floor), and the search starts at once, not search_after_s later
    searched = [n for n in aim.notes if n.startswith("acquisition: no level fit")]
    assert searched and int(re.search(r"fit (\d+) s after AOS", searched[0]).group(1)) < 300 + aim.search_after_s
    found = [n for n in aim.notes if n.startswith("acquisition: found")]
    assert found, aim.notes
    tau = float(re.search(r"along-track ([+-][\d.]+) s", found[0]).group(1))
    assert abs(tau - 5.0) < 1.5, found
    e = aim.tracker.estimate()
    assert abs(e.value("time_offset_s") - 5.0) <= 3 * e.sigma_of("time_offset_s"), aim.final_line()
    assert abs(e.value("cross_track_km") - 0.5) <= 3 * e.sigma_of("cross_track_km"), aim.final_line()
    assert math.isfinite(aim.converged_s)
    err = src.true_error_deg(t, q)
    after = t >= aim.converged_s + 5.0
    assert after.sum() > 100 and err[after].max() < 0.1, err[after].max()
    aim.close()
    # the log is planner.corrections' file: plan-pass --time-offset FILE takes its last converged row
    from planner.corrections import read_corrections, time_offset_from_file
    header, rows = read_corrections(tmp_path / "s.corrections.csv")
    assert header["norad_id"] == str(stsat.satellite.norad_id) and rows[-1]["converged"]
    off = time_offset_from_file(tmp_path / "s.corrections.csv", stsat.satellite.norad_id)
    assert abs(off.along_track_s - 5.0) <= 3 * off.sigma_s
    raw = list(csv.DictReader(line for line in open(tmp_path / "s.corrections.csv") if not line.startswith("#")))
    assert list(raw[0]) == correction_columns(table.mount)
    assert any(r["note"].startswith("search tau") for r in raw)


def test_no_signal_no_correction_beyond_the_prior(stsat, plans):
    table, _ = plans["azel"]
    clock = SimClock(stsat.aos_s - 5.0)
    src = SimSignal(stsat, table.mount, LINK, lambda t: None, clock, truth=truth_propagator(stsat, {"along_s": 2.0}),
                    cn0_dbhz=0.0)
    aim = ClosedLoop(stsat, table, LINK, src, prior=prior_for_age(5.0))
    epoch = plan_epoch_s(table)
    t, q = _drive(aim, table, clock, stsat.aos_s - epoch, stsat.aos_s - epoch + 60.0)
    plan_q = np.array([table.q_deg[min(int(np.searchsorted(table.t_s, x - epoch - 1e-9)), table.t_s.size - 1)]
                       for x in t])
    # the raster moves the centre (it searches); the filter itself is never updated: its state is the prior's
    assert aim.tracker.updates == 0 and np.all(aim.tracker.x == 0.0)
    assert "no signal locked" in aim.final_line()
    assert np.max(np.abs(q - plan_q)) < 10.0          # the search stays within the prior's 3 sigma


def test_a_silent_udp_source_is_said_once_and_the_estimate_kept(stsat, plans):
    table, _ = plans["azel"]
    clock = SimClock(stsat.aos_s - 20.0)
    src = UdpSignal("127.0.0.1", 0, clock)
    aim = ClosedLoop(stsat, table, LINK, src, tracker="step", noise_floor_dbw=-190.0)
    epoch = plan_epoch_s(table)
    _drive(aim, table, clock, stsat.aos_s - epoch - 20.0, stsat.aos_s - epoch + 25.0)
    silent = [n for n in aim.notes if "silent for" in n]
    # silent from the start: there never was an estimate to keep, and it says so
    assert len(silent) == 1 and "no estimate yet" in silent[0] and "last good estimate" not in silent[0], silent
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(f"{clock.t + UNIX_J2000_S:.3f} -150.0\n".encode(), ("127.0.0.1", src.port))
    _drive(aim, table, clock, stsat.aos_s - epoch + 25.0, stsat.aos_s - epoch + 27.0)
    assert any("samples again" in n for n in aim.notes)
    aim.close()


@pytest.mark.slow
def test_the_closed_loop_end_to_end_through_the_rotctld_simulator_on_a_lockstep_clock(stsat, plans, tmp_path):
    """The session drives the simulator served as a rotctld; the simulator's receiver sends the power
    from its true position over udp; the filter recovers the offsets within 3 sigma and the dish's
    TRUE error (the simulator's) from AOS + 60 s is under the 0.1 deg target (AOS .. +100 s)."""
    table, _ = plans["xy"]
    case = (2.0, 1.0, (0.15, -0.15), 0.0)
    prior = prior_for_age(5.0, speed_km_s=orbital_speed_km_s(stsat))
    res, aim, sim, t, q = bench.run_lockstep(stsat, table, case, "filter", prior, tmp_path, stsat.aos_s + 100.0)
    e = aim.tracker.estimate()
    for name, truth in (("time_offset_s", 2.0), ("cross_track_km", 1.0), ("bias1_deg", 0.15), ("bias2_deg", -0.15)):
        assert abs(e.value(name) - truth) <= 3 * e.sigma_of(name), (name, aim.final_line())
    worst, lost = bench.measure(stsat, table, aim, sim, t, q, stsat.aos_s + 100.0)
    assert worst < 0.1 and lost == 0.0, (worst, lost)
    assert any("noise floor" in n and "before AOS" in n for n in aim.notes)     # udp: the floor estimated
    # scored against the estimate: the first correction (0.3 deg at AOS) enters by its ramp, which the
    # controller follows without overshoot: never off the estimate beyond the tolerance (a step sent in
    # one 0.2 s row was: 0.315 deg, 0.2 s above it). (Exit 6 all the same: the run is cut at AOS + 100 s.)
    assert res.seconds_above_tolerance_s == 0.0 and res.max_measured_error_deg < 0.2, res.summary()


@pytest.fixture(scope="module")
def scanned(stsat, tmp_path_factory):
    """The AZ/EL plan made with the conical scan reserved (plan-pass --scan conical: its sidecar's scan)."""
    return bench.plan_table(stsat, "azel", tmp_path_factory.mktemp("scanned"), scan=True)


def test_the_live_loop_flies_the_plans_reserved_scan_and_the_sum_stays_inside_the_limits(stsat, scanned, tmp_path):
    """A plan made with --scan, tracked on the lockstep simulator (AOS .. +40 s, the first correction
    included): what went out minus the plan is the correction plus the radius scale times
    scan_joint_motion's offsets of the sidecar's ScanPlan (phase from AOS, its fade), and the sum's
    rate and acceleration (differenced over the commands) stay inside the mount's limits."""
    from planner.scan import ScanPlan, scan_joint_motion
    table, _ = scanned
    sp = ScanPlan.from_dict(table.metadata["scan"])
    offs = scan_joint_motion(table.mount, table.t_s, table.q_deg, sp)[0]
    case = (1.0, 1.0, (0.15, -0.15), 0.0)
    prior = prior_for_age(5.0, speed_km_s=orbital_speed_km_s(stsat))
    rec: list = []
    res, aim, sim, t, q = bench.run_lockstep(stsat, table, case, "filter", prior, tmp_path, stsat.aos_s + 40.0,
                                             record=rec)
    assert aim.scan_plan == sp and aim.scan == sp.scan
    said = [n for n in aim.notes if n.startswith("closed loop:")][0]
    assert f"scan: the plan's conical r={sp.scan.radius_deg:.4f} deg T=4 s" in said and "never paused" in said, said
    epoch = plan_epoch_s(table)
    live = [r for r in rec if stsat.aos_s <= epoch + r[0] <= stsat.los_s]
    assert len(live) >= 190                                            # 40 s of 5 Hz rows
    ts = np.array([r[0] for r in live])
    k = np.searchsorted(table.t_s, ts - 1e-6)                         # the session's plan time: the row's to 1e-7 s
    assert np.allclose(table.t_s[k], ts, atol=1e-6)
    plan_q, corr = np.array([r[1] for r in live]), np.array([r[2] for r in live])
    scale, sent = np.array([r[3] for r in live]), np.array([r[4] for r in live])
    assert np.max(np.abs(sent - plan_q - corr - scale[:, None] * offs[k])) < 1e-9
    assert scale.max() > 0.3 and np.max(np.abs(offs[k])) > 0.05          # the scan is flown, not left out
    assert np.max(np.abs(corr)) > 0.1                                   # and the correction moved the dish
    dt = np.diff(ts)[:, None]
    rate = np.diff(sent, axis=0) / dt
    accel = np.diff(rate, axis=0) / dt[1:]
    for i, ax in enumerate(table.mount.axes):
        assert np.max(np.abs(rate[:, i])) <= ax.max_rate_deg_s, (ax.name, np.max(np.abs(rate[:, i])))
        assert np.max(np.abs(accel[:, i])) <= ax.max_accel_deg_s2, (ax.name, np.max(np.abs(accel[:, i])))
    assert aim.worst_rate_share <= 0.9
    # the track log's cmd_<axis>_deg columns are what was sent (corrected, with the scan), plan_<axis>_deg the plan's
    log = sorted(tmp_path.glob("run-*.track.csv"))[-1]
    rows = [r for r in csv.DictReader(open(log)) if r["event"] == "track" and r["sent_utc"]]
    names = table.mount.axis_names
    logged = {round(float(r["t_s"]), 3): r for r in rows}
    both = [(r, logged[round(r[0], 3)]) for r in live if round(r[0], 3) in logged]
    assert len(both) >= 190
    cmd = np.array([[float(row[f"cmd_{a}_deg"]) for a in names] for _, row in both])
    planned = np.array([[float(row[f"plan_{a}_deg"]) for a in names] for _, row in both])
    assert np.max(np.abs(cmd - np.array([r[4] for r, _ in both]))) < 2e-6
    assert np.max(np.abs(planned - np.array([r[1] for r, _ in both]))) < 2e-6
    assert np.max(np.abs(cmd - planned)) > 0.1


def test_the_update_runs_off_the_loops_thread_and_a_lockstep_rehearsal_stays_deterministic(stsat, plans, tmp_path):
    """The once-a-second update (the filter, the corrections' next block) runs on the loop's worker, not
    on the session's thread, so it delays no command; on the lockstep clock the worker is a member
    (time stands still while it computes): the commands sent are the same as with the update inline."""
    import threading
    table, _ = plans["azel"]
    case = (1.0, 1.0, (0.15, -0.15), 0.0)
    prior = prior_for_age(5.0, speed_km_s=orbital_speed_km_s(stsat))
    out = {}
    for threaded in (True, False):
        rec: list = []
        where: list = []
        inner = ClosedLoop.update

        def update(self, now, _inner=inner, _where=where):
            _where.append(threading.current_thread().name)
            return _inner(self, now)
        ClosedLoop.update = update
        try:
            res, aim, *_ = bench.run_lockstep(stsat, table, case, "filter", prior, tmp_path / str(threaded),
                                              stsat.aos_s + 15.0, record=rec, threaded=threaded)
        finally:
            ClosedLoop.update = inner
        assert aim.threaded is threaded and aim.tracker.updates >= 10
        out[threaded] = (np.array([r[0] for r in rec]), np.array([r[4] for r in rec]), set(where))
    (t1, q1, w1), (t0, q0, w0) = out[True], out[False]
    assert t1.size >= 80
    assert w1 == {"closed-loop update"} and "closed-loop update" not in w0
    assert t1.size == t0.size and np.array_equal(t1, t0) and np.max(np.abs(q1 - q0)) < 1e-9


def test_a_start_refused_leaves_no_corrections_log_and_the_retry_is_not_refused(stsat, plans, tmp_path):
    """The corrections log is opened with its first row: a loop closed before any (a start refused
    after the aim was made) leaves no file, so the retry with the same stem starts; a file left by an
    earlier run is refused when the aim is made, before anything moves."""
    table, _ = plans["azel"]
    path = tmp_path / "x.corrections.csv"
    clock = SimClock(stsat.aos_s - 30.0)

    def loop():
        return ClosedLoop(stsat, table, LINK, SimSignal(stsat, table.mount, LINK, lambda t: None, clock),
                          prior=prior_for_age(5.0), corrections=path)
    loop().close()
    assert not path.exists()
    aim = loop()
    epoch = plan_epoch_s(table)
    _drive(aim, table, clock, stsat.aos_s - epoch, stsat.aos_s - epoch + 6.0)
    aim.close()
    # 6 s in, the pointing sigma is small but the along-track one is not (it matters at culmination): not
    # converged, said why, and no time offset offered for the next plan
    final = aim.final_line()
    assert aim.tracker.updates > 0 and "not converged at the end (" in final and "--time-offset" not in final, final
    assert "over the rest of the pass" in final or "pointing sigma" in final, final
    text = path.read_text()
    assert "# satellite = STSAT-3\n" in text and f"# norad_id = {stsat.satellite.norad_id}\n" in text
    assert len([line for line in text.splitlines() if not line.startswith("#")]) >= 3
    with pytest.raises(FileExistsError, match="exists"):
        loop()


def test_a_plan_without_a_reserved_scan_is_said_and_the_loops_own_scan_pauses_with_its_reason(stsat, plans):
    table, _ = plans["azel"]
    clock = SimClock(stsat.aos_s)
    src = SimSignal(stsat, table.mount, LINK, lambda t: None, clock)
    aim = ClosedLoop(stsat, table, LINK, src, prior=prior_for_age(5.0))
    said = [n for n in aim.notes if n.startswith("closed loop:")]
    assert len(said) == 1 and aim.scan_plan is None
    assert "scan: the plan reserved no room for it (planned without plan-pass --scan)" in said[0], said
    assert "its own conical r=0.1377 deg T=4 s" in said[0] and "inside the limits the whole pass" in said[0]
    # a sidecar's scan with a pause: flown with it, said with its reason, no scan offset inside it
    doc = {"kind": "conical", "radius_deg": 0.1377, "period_s": 4.0, "start_s": 0.0,
           "end_s": float(stsat.duration_s), "ramp_s": 8.0}
    doc["pauses"] = [{"start_s": 100.0, "end_s": 130.0, "reason": "keyhole: the plan needs the azimuth axis's "
                                                                  "whole rate"}]
    paused = replace(table, metadata=dict(table.metadata, scan=doc))
    aim2 = ClosedLoop(stsat, paused, LINK, SimSignal(stsat, table.mount, LINK, lambda t: None, clock),
                      prior=prior_for_age(5.0))
    said = [n for n in aim2.notes if n.startswith("closed loop:")][0]
    assert "scan: the plan's conical" in said
    assert "paused t=100.0..130.0 s: keyhole: the plan needs the azimuth axis's whole rate" in said, said
    k = np.searchsorted(table.t_s, [110.0, 120.0, 200.0])
    assert np.all(aim2._plan_scan[:, k[:2]] == 0.0) and np.max(np.abs(aim2._plan_scan[0, k[2]])) > 0.05
    assert aim2.pauses.intervals == ((100.0, 130.0),) and aim2.pauses.paused[k[:2]].all()
    aim.close()
    aim2.close()


def test_a_step_of_the_wanted_correction_enters_smoothly_inside_the_rate_left(stsat, plans):
    """The first correction (a step of the estimate, 0.25-0.3 deg at AOS) is taken in by the smoother
    step over a time sized from the step and the rate, acceleration and jerk left: no command
    moves the correction faster than the rate left, its second difference stays inside the
    acceleration left, and it reaches the wanted value."""
    from hardware.closed_loop import RATE_SHARE, _Block
    table, _ = plans["azel"]
    clock = SimClock(stsat.aos_s)
    aim = ClosedLoop(stsat, table, LINK, SimSignal(stsat, table.mount, LINK, lambda t: None, clock),
                     prior=prior_for_age(5.0))
    epoch = plan_epoch_s(table)
    k0 = int(np.searchsorted(table.t_s, stsat.aos_s - epoch + 100.0))
    ts = table.t_s[k0:k0 + 60]
    n = table.mount.n_axes
    step = np.array([0.0, 0.25])
    blk = _Block(epoch + ts, np.tile(step, (ts.size, 1)), np.zeros((ts.size, n)), np.zeros((3, ts.size, n)),
                 np.zeros(ts.size), table.rate_deg_s[k0:k0 + 60], table.accel_deg_s2[k0:k0 + 60],
                 np.zeros((ts.size, n)), np.zeros((ts.size, 3)))
    aim._block = lambda utc: blk                 # the wanted correction steps by 0.25 deg in elevation at once
    aim._corr_q, aim._corr_t = np.zeros(n), epoch + ts[0] - 0.2
    aim._want_blk = replace(blk, want=np.zeros_like(blk.want))
    corr = []
    for j, t in enumerate(ts):
        aim.command(float(t), table.q_deg[k0 + j])
        corr.append(aim._corr_q.copy())
    corr = np.array(corr)
    assert aim.ramps_made == 1 and aim.clipped_commands == 0
    assert np.allclose(corr[-1], step)
    rate = np.diff(corr, axis=0) / np.diff(ts)[:, None]
    accel = np.diff(rate, axis=0) / np.diff(ts)[1:, None]
    left_v = RATE_SHARE * 4.0 - np.abs(table.rate_deg_s[k0 + 1:k0 + 60])
    assert np.all(np.abs(rate) <= left_v + 1e-9)
    assert np.max(np.abs(accel)) <= RATE_SHARE * 10.0
    # spread over more than the one row a step took before (0.25 deg in 0.2 s: 1.25 deg/s, overshoot)
    moving = np.flatnonzero(np.abs(rate[:, 1]) > 1e-6)
    assert moving.size >= 3 and np.max(np.abs(rate[:, 1])) < 0.7, (moving, rate[:, 1])
    aim.close()


@pytest.mark.hamlib
@pytest.mark.realtime
def test_commands_to_hamlibs_dummy_follow_the_scan_inside_the_limits(stsat, plans, tmp_path):
    """Against rotctld -m 1 (real time, 10 s of the AZ/EL plan near azimuth 0): what reached Hamlib's
    backend is the plan plus the correction plus the conical scan (the filter's circle, 0.3-1 of its
    0.138 deg radius, at its phase: one turn in 4 s) inside the travel and the rate limits."""
    table, _ = plans["azel"]
    epoch = plan_epoch_s(table)
    lo = int(np.searchsorted(table.t_s, 500.0))
    hi = int(np.searchsorted(table.t_s, 510.0))
    geo = table.target_geometric_elevation_deg
    sl = replace(table, time_utc=table.time_utc[lo:hi], t_s=table.t_s[lo:hi], q_deg=table.q_deg[lo:hi],
                 rate_deg_s=table.rate_deg_s[lo:hi], accel_deg_s2=table.accel_deg_s2[lo:hi],
                 target_azimuth_deg=table.target_azimuth_deg[lo:hi],
                 target_elevation_deg=table.target_elevation_deg[lo:hi],
                 planned_error_deg=table.planned_error_deg[lo:hi],
                 target_geometric_elevation_deg=None if geo is None else geo[lo:hi],
                 metadata={k: v for k, v in table.metadata.items() if k != "motion_start_utc"})
    peer = Rotctld(1, log=tmp_path / "rotctld.log")
    try:
        clock = RehearsalClock(epoch + float(sl.t_s[0]) - 14.0)
        rot = RotctldRotator("127.0.0.1", peer.port, timeout_s=2.0, axes=sl.mount.axes)
        log = tmp_path / "dummy.track.csv"
        # the truth is the plan: no correction to make, so what goes out beyond the plan is the scan
        aim = open_closed_loop("sim://?seed=2", sl, clock=clock, pass_=stsat, corrections=corrections_path(log),
                               age_days=5.0)
        sent = []
        inner = aim.command

        def record(t_s, q):
            out = inner(t_s, q)
            # the plan + the correction, what went out, and whether the acquisition search held the loop
            sent.append((t_s, list(np.asarray(q) + aim._corr_q), out, aim._search is not None, aim.scan_scale))
            return out
        aim.command = record
        res = TrackSession(sl, rot, log, clock=clock, aim=aim, options=TrackOptions(lead_s=6.0)).run()
        rot.close()
        aim.close()
        text = peer.log_text()
    finally:
        peer.stop()
    assert res.commands_sent >= 45, res.summary()              # 10 s of 5 Hz rows (the slice is scored AOS..LOS: not tracked)
    calls = [tuple(map(float, m)) for m in re.findall(r"rot_set_position called az=(-?[\d.]+) el=(-?[\d.]+)", text)]
    tracking = [c for c in calls[1:]]                                   # after the pre-position
    outs = np.array([o for _, _, o, *_ in sent])
    assert len(tracking) >= len(outs) - 2 and np.allclose(np.array(tracking[-len(outs):]), outs, atol=0.006)
    # joined 500 s after AOS with the beam on the satellite (the truth is the plan): the level fit is
    # tried from the loop's first read-back before any search, made, and the loop scans from the start
    searching = np.array([x for *_, x, _ in sent])
    assert not searching.any() and not any(n.startswith("acquisition") for n in aim.notes), aim.notes
    assert aim.tracker.level_acquired
    scanning = ~searching
    outs = outs[scanning]
    t = np.array([a for a, *_ in sent])[scanning]
    centre_q = np.array([b for _, b, *_ in sent])[scanning]
    s = offsets_between_deg(sl.mount.forward(centre_q), sl.mount.forward(outs))      # the scan, on the sky
    phase = np.arctan2(s[:, 1], s[:, 0])
    want = 2 * math.pi / aim.scan.period_s * (t + epoch - stsat.aos_s)          # the conical scan's phase
    off = np.angle(np.exp(1j * (phase - want)))
    radius = np.hypot(*s.T)
    r = aim.scan.radius_deg
    scale = np.array([x for *_, x in sent])[scanning]
    assert np.max(np.abs(off)) < math.radians(20), np.degrees(off)
    # at the filter's radius scale: faded in from 0 after the search (at most SCALE_RATE_PER_S), then 0.3-1
    assert np.allclose(radius, scale * r, atol=0.015), (radius, scale * r)
    assert np.all(np.diff(scale) <= SCALE_RATE_PER_S * np.diff(t) + 1e-9) and scale[0] < 0.2
    later = t >= t[0] + 1.0
    assert later.sum() >= 10 and scale[later].min() >= 0.3 and scale.max() <= 1.0
    for i, ax in enumerate(sl.mount.axes):
        assert np.all((outs[:, i] >= ax.min_deg) & (outs[:, i] <= ax.max_deg))
        rate = np.abs(np.diff(outs[:, i]) / np.diff(t))
        assert rate.max() <= ax.max_rate_deg_s, (ax.name, rate.max())


def test_track_pass_refuses_a_bad_signal_before_the_rotator_opens(plans, capsys):
    from hardware.cli import main as track_main
    _, setpoints = plans["azel"]
    code = track_main([str(setpoints), "--speedup", "0", "--signal", "sim://?bias=0.1", "--log",
                       str(setpoints.with_name("bad.track.csv"))])
    err = capsys.readouterr().err
    assert code == 2 and "refused: --signal" in err and "expected AZ,EL" in err and "rotator:" not in err
    assert track_main([str(setpoints), "--speedup", "0", "--tracker", "step"]) == 2
    assert "--tracker and --element-age go with --signal" in capsys.readouterr().err


@pytest.mark.realtime
def test_the_simulator_process_serves_a_rotctld_and_sends_its_receivers_power_over_udp(plans, stsat, tmp_path):
    """python -m hardware.simulator rotctld --signal sim://... --signal-to udp://...: the rotctld answers
    on its port, and the power lines (parsed by the udp:// source) come from the model's position: the
    noise floor before AOS, the carrier (tens of dB above it) once the truth has risen, the dish there."""
    import os
    import subprocess
    import sys
    import time

    table, setpoints = plans["azel"]
    epoch = plan_epoch_s(table)
    k = int(np.searchsorted(table.t_s, 100.0))
    start = epoch + float(table.t_s[k]) - 1.0         # 1 s before t = 100 s, the dish at that row
    anchor = time.time() + 4.0
    src = UdpSignal("127.0.0.1", 0, RehearsalClock(start, anchor_unix_s=anchor))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.simulator", "rotctld", "--plan", str(setpoints),
                             "--port", "0", "--start=" + ",".join(f"{x:.4f}" for x in table.q_deg[k]),
                             "--signal", "sim://?along=0.5&seed=4", "--signal-to", f"udp://127.0.0.1:{src.port}",
                             "--now", orbit_iso(start), "--anchor", repr(anchor)],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        port = int(re.search(r"on 127\.0\.0\.1:(\d+)", line).group(1))
        assert "the receiver sim://?along=0.5&seed=4" in line and "C/N0 91.3 dBHz" in line, line
        rot = RotctldRotator("127.0.0.1", port, timeout_s=2.0, axes=table.mount.axes)
        got = []
        deadline = time.monotonic() + 20.0
        while sum(len(s) for s in got) < 100 and time.monotonic() < deadline:
            time.sleep(0.2)
            got.append(src.samples(-math.inf))
        q = rot.read_joints(list(table.q_deg[k]))
        rot.close()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "power samples in" in out, out
    assert np.allclose(q, table.q_deg[k], atol=0.01)
    p = np.concatenate([s.power_db for s in got])
    t = np.concatenate([s.time_s for s in got])
    assert p.size >= 100 and np.all(np.diff(t) > 0) and abs(np.median(np.diff(t)) - 0.02) < 1e-3
    floor = -189.85                                                 # k T_sys (150 K) at 50 samples a second
    assert np.median(p) > floor + 50.0, np.median(p)               # the carrier, the dish on the satellite


def orbit_iso(t_s: float) -> str:
    import orbit
    return orbit.isoformat(t_s, 3)


def test_the_final_lines_worst_error_says_an_end_stop_at_los():
    """The X/Y cold trial's worst error was the dish at its +90 deg travel stop at LOS: the final line says so."""
    from hardware.report import TrackResult
    r = TrackResult(0, "tracked", 100, 100, max_measured_error_deg=0.412, worst_error_t_s=702.4,
                    worst_error_where="y at its +90 deg end stop", worst_error_at_los=True)
    assert "measured worst error 0.412 deg at t=702.4 s (LOS), y at its +90 deg end stop: the travel, not the tracking" \
        in r.summary()
    assert "measured worst error 0.050 deg (AOS" in TrackResult(0, "tracked", 9, 9, max_measured_error_deg=0.05).summary()
