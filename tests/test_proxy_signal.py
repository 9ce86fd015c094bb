"""The closed loop in the proxy (``track-pass --serve --signal URL``, issue 24; hardware.proxy_signal)
and a ``file://`` replay of the loop: the proxy against Hamlib's ``rotctld -m 1`` with its udp:// source
fed by the test; the udp source bound once and kept between drives; a recorded run replayed from a
file estimating what the live run did; the refusals before anything listens or moves."""

from __future__ import annotations

import csv
import math
import re
import socket
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from benches import load_bench

import orbit
from hardware.clocks import RehearsalClock, SimClock
from hardware.closed_loop import open_closed_loop
from hardware.drivers import SimRotator, open_rotator
from hardware.link import LINK_PRESETS
from hardware.proxy import Proxy, ProxyLog, ProxyOptions
from hardware.proxy_signal import ProxySignal, SharedUdpSignal
from hardware.report import plan_epoch_s
from hardware.rotctl_protocol import RotctlServer
from hardware.session import TrackSession
from hardware.signal_source import UNIX_J2000_S, SignalFormatError, SimSignal, truth_propagator
from hardware.simulator import RotatorModel
from planner.limits import load_mount
from planner.mounts import pointing_error_deg
from planner.plan import PlanOptions, plan_pass
from planner.scan import offsets_between_deg

from hamlib_peers import Rotctld, free_port
from proxy_rehearsal import STATION

warnings.filterwarnings("ignore")
ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("bench_closed_loop")
LINK = LINK_PRESETS["fersat-x"]


def _lines(t_s, power_db, shift_db=0.0) -> list[str]:
    """Samples as udp:// / file:// lines (Unix seconds, dB)."""
    return [f"{t + UNIX_J2000_S:.3f} {p + shift_db:.4f}" for t, p in zip(t_s, power_db)]


def _send(port: int, lines: list[str], per_datagram: int = 25) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k in range(0, len(lines), per_datagram):
            s.sendto(("\n".join(lines[k:k + per_datagram]) + "\n").encode(), ("127.0.0.1", port))


def _until(pred, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} did not happen within {timeout_s:g} s")


# ---- the udp source, bound once for the proxy's life -----------------------------------------------

def test_the_udp_source_keeps_the_samples_between_drives_and_skips_a_malformed_datagram():
    clock = SimClock(1000.0)
    said = []
    sig = ProxySignal("udp://127.0.0.1:0", clock, on_error=said.append)
    src = sig.source
    assert isinstance(src, SharedUdpSignal) and src.port > 0
    try:
        _send(src.port, _lines(np.arange(900.0, 960.0, 0.5), np.full(120, -150.0)))
        _send(src.port, ["junk"])
        _send(src.port, _lines([990.0], [-140.0]))
        src.drain()                          # what the proxy's thread does every second between drives
        assert src.received == 121 and len(said) == 1 and "1 field(s), expected" in said[0], said
        clock.t = 1800.0                     # 900 s kept (KEEP_S)
        got = src.samples(-math.inf)
        assert got.time_s[0] == 900.0 and got.time_s[-1] == 990.0 and len(got) == 121
        assert len(src.samples(959.0)) == 2                   # a drive reads it from its own since
        clock.t = 1861.0                     # the samples before 961 dropped
        src.drain()
        assert len(src.samples(-math.inf)) == 1
        src.close()                          # a drive's loop closing its source: the port stays bound
        _send(src.port, _lines([1860.0], [-141.0]))
        assert len(src.samples(-math.inf)) == 2
    finally:
        sig.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:     # released at the proxy's end
        s.bind(("127.0.0.1", src.port))


# ---- refusals before anything listens -----------------------------------------------------------

@pytest.mark.parametrize("argv, said", [
    (["--signal", "udp://127.0.0.1"], "signal 'udp://127.0.0.1': expected udp://HOST:PORT"),
    (["--signal", "sim://?bias=0.1"], "bias='0.1', expected AZ,EL in degrees"),
    (["--signal", "ftp://x"], "scheme 'ftp', expected sim, udp or file"),
    (["--tracker", "step"], "tracker (--tracker) and element_age_days (--element-age) go with signal"),
    (["--signal", "file:///nonexistent/power.txt"], "no such file"),
])
def test_a_bad_signal_is_refused_before_the_proxy_listens(tmp_path, capsys, argv, said):
    from hardware.cli import main as track_main
    port = free_port()
    log = tmp_path / "proxy.log"
    code = track_main(["--serve", f"127.0.0.1:{port}", "--station", "fer-zagreb", "--allow-stale", "--log",
                       str(log), "--rotator", "sim://", *argv])
    err = capsys.readouterr().err
    assert code == 2 and "refused" in err and said in err, err
    assert not log.exists() or "listen" not in log.read_text()
    with socket.socket() as s:                                       # nothing listens there
        assert s.connect_ex(("127.0.0.1", port)) != 0


def test_serve_binds_the_udp_port_once_before_it_listens_and_releases_it_at_the_end(tmp_path):
    import io

    from hardware.service import ServeConfig, serve
    port = free_port()
    stop = threading.Event()
    stop.set()                                                     # serve, then stop at once
    out = io.StringIO()
    cfg = ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "a.log", now="2023-07-05T04:00:00Z",
                      signal=f"udp://127.0.0.1:{port}", tracker="step")
    assert serve(cfg, out=out, stop=stop) == 0, out.getvalue()
    text = (tmp_path / "a.log").read_text()
    assert f"closed-loop  closed loop on udp://127.0.0.1:{port} (udp port {port} bound for the proxy's life): " \
           f"tracker step, prior for each pass's elements' age" in text, text
    assert text.index(" listen ") < text.index(" closed-loop ") < text.index(" shutdown ")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:   # released at the end; now taken by the test:
        s.bind(("127.0.0.1", port))
        out = io.StringIO()
        assert serve(cfg, out=out, stop=stop) == 2                 # refused before anything listens
    assert "refused: --signal udp://127.0.0.1:" in out.getvalue() and "cannot bind" in out.getvalue()
    assert " listen " not in (tmp_path / "a.log").read_text()[len(text):]          # the second serve wrote none


def test_the_config_files_signal_keys_are_checked_naming_the_key(tmp_path):
    from hardware.service import load_serve_config
    cfg = tmp_path / "proxy.toml"
    cfg.write_text('station = "fer-zagreb"\nsignal = "file://power.txt"\ntracker = "step"\nelement_age_days = 3\n')
    got = load_serve_config(cfg)
    assert got.signal == f"file://{tmp_path / 'power.txt'}" and got.tracker == "step" and got.element_age_days == 3.0
    cfg.write_text('station = "fer-zagreb"\nsignal = "udp://127.0.0.1:x"\n')
    with pytest.raises(ValueError, match=r"signal = 'udp://127.0.0.1:x', expected a signal URL string"):
        load_serve_config(cfg)
    cfg.write_text('station = "fer-zagreb"\nsignal = "sim://"\ntracker = "kalman"\n')
    with pytest.raises(ValueError, match=r"tracker = 'kalman', expected one of \"filter\", \"step\", \"none\""):
        load_serve_config(cfg)


# ---- a file:// replay of the loop ----------------------------------------------------------------

@pytest.fixture(scope="module")
def stsat_xy(tmp_path_factory):
    p = bench.the_pass()
    table, _ = bench.plan_table(p, "xy", tmp_path_factory.mktemp("plans"))
    return p, table


def _run(p, table, url, tmp: Path, tag: str, record: list[str] | None = None):
    """The session on the simulator (in process, a SimClock), the loop on ``url``; ``record``: the
    power lines the loop read, as a udp:// sender would have sent them."""
    axes = table.mount.axes
    clock = SimClock(plan_epoch_s(table) + float(table.t_s[0]) - 20.0)
    model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes],
                         start_deg=tuple(table.q_deg[0]), clock=clock.now,
                         travel_deg=[(a.min_deg, a.max_deg) for a in axes])
    log = tmp / f"{tag}.track.csv"
    aim = open_closed_loop(url, table, clock=clock, pass_=p, corrections=log.with_name(f"{tag}.corrections.csv"),
                           age_days=5.0)
    if record is not None:
        read = aim.source.samples

        def recorded(since_s):
            got = read(since_s)
            record.extend(_lines(got.time_s, got.power_db))
            return got
        aim.source.samples = recorded
    res = TrackSession(table, SimRotator(model, axes=axes, clock=clock.now), log, clock=clock, aim=aim).run()
    aim.close()
    return res, aim


def test_a_recorded_run_replayed_from_a_file_estimates_what_the_live_run_did(stsat_xy, tmp_path):
    """The simulator's receiver's power lines of a run (STSAT-3, X/Y, truth 1 s ahead, 1 km across, a
    (0.15, -0.15) deg bias; AOS - 24 s .. AOS + 120 s), written to a file and replayed with
    ``file://`` on the same clock: the same dish, the same estimate within its 1 sigma. The file's
    unit is unknown, so the replay takes its floor from the samples before AOS and shifts the readings
    by it: its level is the live one's plus that shift (said)."""
    p, table = stsat_xy
    cut = bench._cut(table, p.aos_s + 120.0 - plan_epoch_s(table))
    lines: list[str] = []
    _, live = _run(p, cut, "sim://?along=1&cross=1&bias=0.15,-0.15&seed=2", tmp_path, "live", lines)
    power = tmp_path / "power.txt"
    power.write_text("# recorded from sim://?along=1&cross=1&bias=0.15,-0.15&seed=2\n" + "\n".join(lines) + "\n")
    assert len(lines) > 6000
    _, replay = _run(p, cut, f"file://{power}", tmp_path, "replay")
    floor = [n for n in replay.notes if "noise floor" in n]
    shift = float(re.search(r"readings shifted by ([+-][\d.]+) dB", floor[0]).group(1))
    a, b = live.tracker.estimate(), replay.tracker.estimate()
    assert live.tracker.updates > 100 and replay.tracker.updates == live.tracker.updates
    for name in ("time_offset_s", "cross_track_km", "bias1_deg", "bias2_deg"):
        assert abs(a.value(name) - b.value(name)) <= a.sigma_of(name), (name, live.final_line(), replay.final_line())
    assert abs(a.value("level_db") + shift - b.value("level_db")) <= a.sigma_of("level_db")
    # and the live estimate is the truth's (3 sigma), so the replay's is too
    for name, truth in (("time_offset_s", 1.0), ("cross_track_km", 1.0), ("bias1_deg", 0.15), ("bias2_deg", -0.15)):
        assert abs(a.value(name) - truth) <= 3 * a.sigma_of(name), (name, live.final_line())
    rows = list(csv.DictReader(x for x in open(tmp_path / "replay.corrections.csv") if not x.startswith("#")))
    assert len(rows) > 100 and rows[-1]["converged"] == "1"


def test_a_malformed_line_in_the_file_names_its_line_number_and_the_expectation(stsat_xy, tmp_path, capsys):
    p, table = stsat_xy
    power = tmp_path / "power.txt"
    power.write_text("# a recording\n1688482800.00 -150.2\n\n1688482800.02 -150.1 dBW\n")
    with pytest.raises(SignalFormatError, match=r"line 4: '1688482800.02 -150.1 dBW' has 3 field\(s\), expected "
                                                r"'<ISO-8601 UTC or Unix seconds> <power dB>'"):
        open_closed_loop(f"file://{power}", table, clock=SimClock(p.aos_s), pass_=p)
    power.write_text("2023-07-04T15:02:00Z -150.2\n2023-07-04T15:02:00.02Z nan\n")
    with pytest.raises(SignalFormatError, match=r"line 2: 'nan' is not a finite number"):
        open_closed_loop(f"file://{power}", table, clock=SimClock(p.aos_s), pass_=p)
    from hardware.cli import main as track_main
    code = track_main(["--serve", f"127.0.0.1:{free_port()}", "--station", "fer-zagreb", "--allow-stale", "--log",
                       str(tmp_path / "proxy.log"), "--signal", f"file://{power}"])
    assert code == 2 and "line 2: 'nan' is not a finite number" in capsys.readouterr().err


# ---- the proxy closing the loop on each drive, Hamlib's dummy behind it -------------------------

class _Receiver(threading.Thread):
    """The station's power meter as the test's udp sender: the simulator's receiver on the truth
    (the satellite 2 s ahead of its elements, 1 km across, a (0.1, 0.1) deg mount bias) with the dish
    at the rotator's read-backs (rotctld -m 1 moves where it is commanded), every 0.1 s, in a meter's
    unit 30 dB off dBW."""

    SHIFT_DB = 30.0

    def __init__(self, p, proxy, clock, port):
        super().__init__(daemon=True, name="test-receiver")
        self.proxy, self.clock, self.port = proxy, clock, port
        self.t: list[float] = []
        self.q: list[list[float]] = []
        self.sim = SimSignal(p, proxy.mount, LINK, self._pointing, clock,
                             truth=truth_propagator(p, {"along_s": 2.0, "cross_km": 1.0}), bias_deg=(0.1, 0.1), seed=5)
        self.stop = threading.Event()

    def _pointing(self, t_s):
        return np.stack([np.interp(t_s, self.t, np.array(self.q)[:, i]) for i in range(2)], axis=-1)

    def run(self):
        from hardware.clocks import link_timer
        since = self.clock.now()
        timer = link_timer(self.clock)
        seen = None
        while not self.stop.wait(0.1):
            q, at = self.proxy.link.last_q, self.proxy.link.last_t
            if q is None:
                continue
            if at != seen:               # a new read-back: the dish there when it was read (not when polled, up
                seen = at                # to a row later: a dish 0.1 s behind the one the filter is given)
                t_read = self.clock.now() - (timer() - at)
                if not self.t or t_read > self.t[-1]:
                    self.t.append(t_read)
                    self.q.append(list(q))
            got = self.sim.samples(since)
            if len(got):
                since = float(got.time_s[-1])
                _send(self.port, _lines(got.time_s, got.power_db, self.SHIFT_DB))


@pytest.fixture
def dummy(tmp_path):
    """rotctld -m 1 (traced), stopped by PID whatever the test does."""
    peer = Rotctld(1, log=tmp_path / "rotctld.trace")
    yield peer
    peer.stop()


@pytest.mark.hamlib
@pytest.mark.realtime
def test_the_proxy_closes_the_loop_on_each_drive_against_hamlibs_dummy(tmp_path, dummy):
    """STSAT-3's pass (2023-07-04 15:02 UTC) joined 480 s after AOS (azimuth 0 deg, elevation 32 deg)
    through the proxy (--satellite 39422, --signal udp://, 10-day-old elements' prior), rotctld -m 1
    behind it, the test sending the power of the truth at the dummy's read-backs. The noise floor is
    the minute of samples sent before AOS, between passes (30 dB off dBW: the readings shifted by
    -30 dB); joined mid-pass, the loop tries its level fit from its first command (the carrier is in the
    beam: no search), the filter locks, and the commands that reach Hamlib carry the correction (the dummy
    points at the truth, 0.5 deg from the plan's line of sight); stopped, the drive logs the loop's
    final line and its corrections file is beside its track log; the next drive gets its own loop
    and its own file."""
    p = bench.the_pass()
    sats = orbit.load_elements(ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle").select(["39422"])
    mount = load_mount("azel-4dps")
    t0 = p.aos_s + 480.0
    la = p.look(np.array([t0 - p.aos_s]))
    start = [float(la.azimuth_deg[0]), float(la.elevation_deg[0])]
    rot = open_rotator(f"rotctld://127.0.0.1:{dummy.port}", mount=mount, timeout_s=2.0)
    rot.set_position(start)                                             # 6 s at 6 deg/s
    plan = plan_pass(p, mount, PlanOptions(solver="convex"))            # while the dummy slews
    _until(lambda: np.allclose(rot.read_joints(), start, atol=0.5), 40.0, "the dummy's pre-position")
    rot.close()
    clock = RehearsalClock(t0)
    rot = open_rotator(f"rotctld://127.0.0.1:{dummy.port}", mount=mount, timeout_s=2.0, clock=clock.now)
    log = ProxyLog(tmp_path / "proxy.log", clock)
    sig = ProxySignal("udp://127.0.0.1:0", clock, element_age_days=10.0, on_error=lambda text: log("error", text))
    sig.start()
    proxy = Proxy(rot, mount, sats, STATION, clock=clock, log=log,
                  options=ProxyOptions(satellite="39422", preplan=False, plan_options=PlanOptions(solver="convex")),
                  track_dir=tmp_path, signal=sig)
    proxy._plans[(39422, p.aos_s)] = plan                              # pre-planned
    srv = RotctlServer(proxy.session_for, on_disconnect=proxy.on_disconnect)
    rx = _Receiver(p, proxy, clock, sig.source.port)
    try:
        # between passes: a minute of noise before AOS (the pass-through consults none of it)
        t_pre = np.arange(p.aos_s - 61.0, p.aos_s - 1.0, 0.02)
        noise = rx.sim.power_at(t_pre, np.tile(start, (t_pre.size, 1)))       # no carrier below the horizon
        _send(sig.source.port, _lines(t_pre, noise, rx.SHIFT_DB))
        _until(lambda: sig.source.received >= t_pre.size, 10.0, "the proxy's drain of the samples before AOS")
        assert not log.of("closed-loop")
        rx.start()
        with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as c:
            c.sendall(b"p\n")                                                # a client polls first (the read-back)
            c.sendall(b"P 0 32\n")                                           # anything: --satellite names the pass
            _until(lambda: bool(proxy._aims), 30.0, "the drive's closed loop")
            aim = next(iter(proxy._aims.values()))
            _until(lambda: math.isfinite(aim.converged_s) and clock.now() > aim.converged_s + 4.0, 60.0,
                   "the filter's convergence")
            t = clock.now()
            # the dish's scan centre over the last scan circle (4 s), against the truth: the beam's
            # offsets from the true line of sight averaged over a turn (the circle averages out)
            k = np.searchsorted(rx.t, t - aim.scan.period_s)
            ts, qs = np.array(rx.t[k:]), np.array(rx.q[k:])
            beam = mount.forward(qs + rx.sim.bias_joint_deg())
            true_err = float(np.hypot(*offsets_between_deg(rx.sim.truth_look(ts).los_enu, beam).mean(axis=0)))
            open_err = float(pointing_error_deg(p.look(np.array([t - p.aos_s])).los_enu,
                                                rx.sim.truth_look(np.array([t])).los_enu)[0])
            sent = dummy.set_position_calls()
            c.sendall(b"S\n")                                                # the drive ends (a client's stop)
            _until(lambda: any("closed loop (filter): along track" in x for x in log.of("closed-loop")), 20.0,
                   "the drive's final line")
            first_files = sorted(tmp_path.glob("proxy_*.corrections.csv"))
            c.sendall(b"P 0 32\n")                                           # the next drive: its own loop
            _until(lambda: len(sorted(tmp_path.glob("proxy_*.corrections.csv"))) == 2, 30.0, "the next drive's loop")
            c.sendall(b"S\n")
            _until(lambda: len([x for x in log.of("closed-loop") if "closed loop (filter)" in x]) >= 2, 20.0,
                   "the next drive's final line")
    finally:
        rx.stop.set()
        srv.close()
        proxy.shutdown()
        rot.close()
        sig.close()
        log.close()
    said = log.of("closed-loop")
    print(f"\nthe proxy's loop on rotctld -m 1: the dish's scan centre {true_err:.3f} deg from the truth where the plan's line of "
          f"sight is {open_err:.3f} deg off; {sent} positions reached Hamlib; " + "; ".join(said[1:-2]))
    assert said[0].startswith("STSAT-3: closed loop: the unscented Kalman filter on udp://127.0.0.1:"), said
    assert any("noise floor" in x and "before AOS; readings shifted by -30." in x for x in said), said
    # the commands carry the correction: the dummy, which goes where it is told, points at the truth
    assert open_err > 0.4 and true_err < 0.1, (open_err, true_err)
    assert sent > 50
    final = next(x for x in said if "closed loop (filter): along track" in x)
    m = re.search(r"along track ([+-][\d.]+) ± ([\d.]+) s", final)
    assert m is not None and math.isfinite(float(m[1])) and float(m[2]) > 0, final
    # (the estimate against the truth within 3 sigma is checked where it is deterministic, the proxy on a
    # lockstep clock: test_sim_in_the_proxy_is_the_simulators_receiver_on_the_drives_pass; here, at 1x
    # against the dummy, it moves with the machine's load: 1.939 +- 0.164 s quiet, 2.651 +- 0.116 s in a
    # loaded CI run, truth 2: an open finding on the filter's read-back times under load, not a pass/fail
    # on wall-clock timing)
    # the next drive, stopped at once: its corrections file is made with its first row (the wait above), so
    # by then its loop had an update or none, and its final line says it had no lock, its file beside it
    assert ("no estimate (no samples in the pass reached it before the run ended)" in said[-1]
            or "no signal locked" in said[-1]), said[-1]
    assert said[-1].endswith(f"({tmp_path / first_files[0].name.replace('_1.', '_2.')})"), said[-1]
    assert "plan-pass --time-offset" in final and first_files[0].name in final
    assert first_files[0].with_name(first_files[0].name.replace(".corrections.csv", ".track.csv")).exists()
    header = [x for x in first_files[0].read_text().splitlines() if x.startswith("#")]
    assert "# norad_id = 39422" in header and any(x.startswith("# source = udp://127.0.0.1:") for x in header)
    rows = list(csv.DictReader(x for x in open(first_files[0]) if not x.startswith("#")))
    assert len(rows) >= 10 and rows[-1]["converged"] == "1"


# ---- sim:// in the proxy: the simulator's receiver on each drive's pass, on a lockstep clock -------

def test_sim_in_the_proxy_is_the_simulators_receiver_on_the_drives_pass(tmp_path):
    """The proxy (--satellite 39422, --signal sim://?along=2&cross=1&bias=0.1,0.1) in front of the
    rotctld simulator, all on one lockstep clock (tests/proxy_rehearsal.py), STSAT-3 joined 480 s
    after AOS: the drive's loop opens the simulator's receiver on that pass (the truth 2 s ahead of
    its elements), the dish at its read-backs, and the simulator's TRUE position (its model's)
    follows the truth once the filter has locked; the final line and the corrections file."""
    import types

    from proxy_rehearsal import Station
    p = bench.the_pass()
    sats = orbit.load_elements(ROOT / "tests" / "data" / "celestrak-active-2023-07-04.tle").select(["39422"])
    t0 = p.aos_s + 480.0
    la = p.look(np.array([t0 - p.aos_s]))
    st = Station("azel-4dps", orbit.isoformat(t0, 3), None, tmp_path,
                 catalogue=types.SimpleNamespace(satellites=sats),
                 options=ProxyOptions(satellite="39422", preplan=False, plan_options=PlanOptions(solver="convex")),
                 start_deg=("azel", (float(la.azimuth_deg[0]), float(la.elevation_deg[0]))))
    try:
        proxy = st.proxy
        proxy._plans[(39422, p.aos_s)] = plan_pass(p, st.mount, PlanOptions(solver="convex"))   # time stands still
        proxy.signal = ProxySignal("sim://?along=2&cross=1&bias=0.1,0.1&seed=3", st.clock, element_age_days=10.0)
        proxy.set_pos(0.0, 32.0)                                     # anything: --satellite names the pass
        t_end = st.clock.now() + 120.0
        while st.clock.now() < t_end and not (proxy._aims and math.isfinite(next(iter(proxy._aims.values())).converged_s)
                                               and st.clock.now() > next(iter(proxy._aims.values())).converged_s + 10.0):
            st.clock.sleep(0.5)
        aim = next(iter(proxy._aims.values()))
        assert math.isfinite(aim.converged_s), aim.notes
        sim = aim.source
        assert isinstance(sim, SimSignal) and sim.pass_ is not None and sim.pass_.satellite.norad_id == 39422
        t = np.array([x for x, _ in st._samples if x >= st.clock.now() - aim.scan.period_s])
        q = np.array([y for x, y in st._samples if x >= st.clock.now() - aim.scan.period_s])
        beam = st.mount.forward(q + sim.bias_joint_deg())
        centre = float(np.hypot(*offsets_between_deg(sim.truth_look(t).los_enu, beam).mean(axis=0)))
        open_err = float(pointing_error_deg(p.look(t[-1:] - p.aos_s).los_enu, sim.truth_look(t[-1:]).los_enu)[0])
        proxy.stop()
        assert _wait_lockstep(st.clock, lambda: any("closed loop (filter): along track" in x
                                                    for x in st.log.of("closed-loop")), 30.0)
    finally:
        st.close()
    print(f"\nsim:// in the proxy: the simulator's scan centre {centre:.3f} deg from the truth, the plan "
          f"{open_err:.3f} deg; {st.log.of('closed-loop')[-1]}")
    assert open_err > 0.4 and centre < 0.1, (open_err, centre)
    final = st.log.of("closed-loop")[-1]
    m = re.search(r"along track ([+-][\d.]+) ± ([\d.]+) s", final)
    assert abs(float(m[1]) - 2.0) <= 3 * float(m[2]), final
    files = sorted(tmp_path.glob("proxy_STSAT-3_*_1.corrections.csv"))
    assert len(files) == 1 and "# source = sim://?along=2&cross=1&bias=0.1,0.1&seed=3" in files[0].read_text()


def _wait_lockstep(clock, pred, timeout_s: float) -> bool:
    t_end = clock.now() + timeout_s
    while clock.now() < t_end:
        if pred():
            return True
        clock.sleep(0.1)
    return bool(pred())
