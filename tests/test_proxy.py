"""The rotctld-compatible proxy (hardware.proxy) with real Hamlib 4.5.4 on both sides:
``rotctl -m 2`` (Hamlib's NET client, what the SatNOGS client uses) and raw sockets (what
Gpredict writes) as clients; ``rotctld -m 1`` (run with -vvvvv, so every position that reached
the backend is in its trace) or the simulator as the rotator behind.

The acceptance rehearsals (whole passes on one lockstep clock, figures that no load changes) are
at the end."""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

import orbit
from hardware.drivers import open_rotator
from hardware.identify import ClientCommand, PassIdentifier
from hardware.live import RealClock
from hardware.proxy import Proxy, ProxyLog, ProxyOptions, azel_of, joints_for, travel_in_azel
from hardware.rotctl_protocol import Backend as ProtocolBackend
from hardware.rotctl_protocol import RotctlServer, Session, parse_line
from hardware.service import check_listen_address
from hardware.simulator import RotatorModel, RotctldServer
from planner.limits import load_mount, mount_from_dict
from planner.plan import PlanOptions
from planner.setpoints import mount_to_dict

from hamlib_peers import Rotctld, require
from proxy_rehearsal import STATION, Station, bundled_pass, plan_error, rehearse, xy_behind_rotctld

warnings.filterwarnings("ignore")
CONVEX = ProxyOptions(plan_options=PlanOptions(solver="convex"))


def ask(port: int, line: bytes, wait_s: float = 0.25) -> bytes:
    """One command on a fresh connection; everything that came back within wait_s."""
    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        s.sendall(line)
        s.settimeout(wait_s)
        out = b""
        try:
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                out += chunk
        except socket.timeout:
            pass
    return out


class Conn:
    """A client connection kept open (a raw socket: what Gpredict does)."""

    def __init__(self, port):
        self.s = socket.create_connection(("127.0.0.1", port), timeout=2)
        self.buf = b""

    def cmd(self, line: bytes, lines: int = 1, wait_s: float = 2.0) -> bytes:
        self.s.sendall(line)
        deadline = time.monotonic() + wait_s
        while self.buf.count(b"\n") < lines and time.monotonic() < deadline:
            self.s.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                chunk = self.s.recv(4096)
            except socket.timeout:
                break
            if not chunk:
                break
            self.buf += chunk
        parts = self.buf.split(b"\n")
        out, self.buf = b"\n".join(parts[:lines]) + b"\n", b"\n".join(parts[lines:])
        return out if out.strip() else b""

    def close(self):
        self.s.close()


# ---- the protocol module: our emulation answers as rotctld -m 1 does ---------------------------

NUM = re.compile(rb"-?\d+\.\d+")
SAME_AS_HAMLIB = [b"P 10 20\n", b"+P 10 20\n", b"+\\set_pos 10 20\n", b"\\set_pos 10 20\n", b"p\n", b"+p\n", b";p\n",
                  b"|p\n", b"+\\get_pos\n", b"S\n", b"+S\n", b"+\\stop\n", b"K\n", b"+\\park\n", b"P abc 20\n",
                  b"+P abc 20\n", b"P 500 20\n", b"P 10 95\n", b"+\\set_pos 500 20\n", b"\\dump_state\n",
                  b"+\\dump_state\n", b"Z\n", b"\\bogus\n", b"P  10   20\n", b"P\t10\t20\n", b"P 1_0 20\n",
                  b"+P 1_0 20\n", b"P 10abc 20\n", b"P 0x10 20\n", b"P 1e999 20\n", b"P 1 2 3\n", b"\\\n", b"\n",
                  b"   \n", b"q\n"]


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
def test_the_simulators_rotctld_answers_like_hamlibs(tmp_path):
    dummy = Rotctld(1)
    sim = RotctldServer(RotatorModel([6.0, 6.0], [10.0, 10.0]), travel_deg=(-180.0, 450.0, 0.0, 90.0))
    # each line to both servers at once: ask() waits 0.25 s after the last reply byte, and the two
    # waits need not follow each other (each server still gets the lines in order, one at a time)
    from concurrent.futures import ThreadPoolExecutor
    try:
        with ThreadPoolExecutor(2) as both:
            for line in SAME_AS_HAMLIB:
                theirs, ours = both.map(lambda port: ask(port, line), (dummy.port, sim.port))
                assert NUM.sub(b"N", ours) == NUM.sub(b"N", theirs), line
        assert ask(dummy.port, b"+_\n").startswith(b"get_info:\nInfo: ") and \
            ask(sim.port, b"+_\n") == b"get_info:\nInfo: keyhole-planner simulator\nRPRT 0\n"
    finally:
        sim.close()
        dummy.stop()


def test_protocol_parser_and_strict_session():
    req = parse_line("+\\set_pos 10 20")
    assert (req.name, req.raw_args, req.separator) == ("set_pos", ("10", "20"), "\n")
    assert parse_line("|p").separator == "|" and parse_line("") is None

    class Backend(ProtocolBackend):
        moved = []

        def set_pos(self, az, el):
            self.moved.append((az, el))

        def get_pos(self):
            return 1.0, 2.0

    b = Backend()
    s = Session(b, strict=True)
    assert s.feed(b"P 10 20\r\n") == [b"RPRT 0\n"]
    bad = [b"P nan 20\n", b"P abc 20\n", b"P 1e999 20\n", b"\\\n", b"P 10\n", b"\x00\xff\xfe garbage\n", b"Z\n",
           b"A" * 5000 + b"\n", b"P " + b"1" * 3000 + b" 20\n", b"+\n"]
    for line in bad:
        assert s.feed(line) == [b"RPRT -1\n"], line
    assert b.moved == [(10.0, 20.0)]                        # nothing else reached the rotator
    assert s.feed(b"P 1_0 20\n") == [b"RPRT 0\n"] and b.moved[-1] == (1.0, 20.0)      # as Hamlib's sscanf reads it
    b.moved.clear()
    assert s.feed(b"A" * 3000) == [b"RPRT -1\n"] and s.feed(b"A" * 3000) == [] and s.feed(b"AAA\np\n") == [
        b"1.000000\n2.000000\n"]                           # a line split over reads, then the next one
    assert s.feed(b"+p\n") == [b"get_pos:\nAzimuth: 1.000000\nElevation: 2.000000\nRPRT 0\n"]
    assert s.feed(b"S\n") == [b"RPRT -11\n"]                # a backend without stop: Hamlib's -RIG_ENAVAIL
    ro = Session(b, read_only=True)
    assert ro.feed(b"P 1 2\nS\np\n") == [b"RPRT -9\n", b"RPRT -9\n", b"1.000000\n2.000000\n"]


def test_an_info_reply_is_one_line_whatever_the_backend_says():
    """get_info's text goes on one line, its control characters written as escapes: a newline in
    it (a satellite's name) would be a line more than a client reads (issue 26)."""
    class Backend(ProtocolBackend):
        def get_info(self):
            return "tracking ISS\n2023-07-05 finished\r\x1b[2J"

    s = Session(Backend(), strict=True)
    assert s.feed(b"_\n") == [b"tracking ISS\\n2023-07-05 finished\\r\\x1b[2J\n"]
    assert s.feed(b"+\\get_info\n") == [b"get_info:\nInfo: tracking ISS\\n2023-07-05 finished\\r\\x1b[2J\nRPRT 0\n"]


# ---- identification -------------------------------------------------------------------------------

def test_identification_finds_the_satellite_and_says_with_what_residual(catalogue):
    _, p = bundled_pass()
    ident = PassIdentifier(catalogue, STATION)                        # the whole 2023 catalogue: 8,109
    for dt in (100.0, 103.0):
        la = p.look(np.array([dt]))
        got = ident.add(ClientCommand(p.aos_s + dt, round(float(la.azimuth_deg[0]), 2),
                                      round(float(la.elevation_deg[0]), 2)))
    assert got is not None and got.satellite.norad_id == 25544 and got.residual_deg < 0.02
    assert got.pass_.aos_s == pytest.approx(p.aos_s, abs=0.1)
    assert "residual" in got.describe() and "next best" in got.describe()
    ident.clear()
    assert ident.add(ClientCommand(p.aos_s + 100, 10.0, 45.0)) is None          # one command is not enough
    assert ident.add(ClientCommand(p.aos_s + 103, 20.0, 45.0)) is None          # manual pointing: no match
    small = PassIdentifier(orbit.load_elements(orbit.bundled_elements_path()), STATION)
    pre = small.add(ClientCommand(p.aos_s - 60.0, round(p.aos_azimuth_deg % 360.0, 2), 0.0))
    assert pre is not None and pre.how == "pre-AOS" and pre.satellite.norad_id == 25544


# ---- the proxy in front of rotctld -m 1 ---------------------------------------------------------

@pytest.fixture
def dummy_behind(tmp_path):
    """rotctld -m 1 (traced) behind the proxy (AZ/EL 4 deg/s mount, real clock)."""
    dummy = Rotctld(1, log=tmp_path / "rotctld.trace")
    mount = load_mount("azel-4dps")
    rot = open_rotator(f"rotctld://127.0.0.1:{dummy.port}", mount=mount, timeout_s=2.0)
    log = ProxyLog(tmp_path / "proxy.log", RealClock())
    proxy = Proxy(rot, mount, orbit.load_elements(orbit.bundled_elements_path()).satellites, STATION,
                  clock=RealClock(), log=log, options=CONVEX, track_dir=tmp_path)
    srv = RotctlServer(proxy.session_for, on_disconnect=proxy.on_disconnect)
    yield dummy, proxy, srv, log
    srv.close()
    proxy.shutdown()
    rot.close()
    log.close()
    dummy.stop()


def _positions_sent(dummy) -> int:
    return dummy.set_position_calls()


def _until_no_controller(proxy, timeout_s: float = 2.0) -> None:
    """A closed client's disconnect reaches the proxy on the server's thread: wait for it."""
    deadline = time.monotonic() + timeout_s
    while proxy.controller is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proxy.controller is None, "the proxy did not see the client leave"


@pytest.mark.hamlib
@pytest.mark.realtime
def test_pass_through_with_hamlibs_client_and_limits_checked(dummy_behind, tmp_path):
    dummy, proxy, srv, log = dummy_behind
    rotctl = require("rotctl")
    out = subprocess.run([rotctl, "-m", "2", "-r", f"127.0.0.1:{srv.port}", "P", "100", "30"],
                         capture_output=True, text=True, timeout=15)
    assert out.returncode == 0, out.stdout + out.stderr
    time.sleep(0.3)
    assert _positions_sent(dummy) == 1 and "P 100.00 30.00 -> joints (100.00, 30.00)" in log.of("pass-through")[0]
    # dump_state: the mount's travel (-180..540) cut to what this rotctld reports (-180..450)
    state = ask(srv.port, b"\\dump_state\n")
    _until_no_controller(proxy)
    assert state.startswith(b"1\n2\nmin_az=-180.000000\nmax_az=450.000000\nmin_el=0.000000\nmax_el=90.000000\n")
    # outside the travel: RPRT -1, and nothing reaches the rotator (checked in rotctld's own trace)
    c = Conn(srv.port)
    try:
        for line in (b"P 500 20\n", b"P 10 95\n", b"P nan 10\n", b"P abc 20\n", b"\x01\x02garbage\n",
                     b"Z" * 5000 + b"\n", b"+P 500 20\n"):
            reply = c.cmd(line, lines=2 if line.startswith(b"+") else 1)
            assert reply.endswith(b"RPRT -1\n"), (line, reply)
        assert c.cmd(b"P 120 40\n") == b"RPRT 0\n"              # the connection survived all that
        time.sleep(0.3)
        assert _positions_sent(dummy) == 2
        # p: the real read-back (the dummy restarts its 6 deg/s motion on every set_pos)
        time.sleep(1.0)
        az, el = (float(x) for x in c.cmd(b"p\n", lines=2).split())
        assert 0.0 < az <= 120.0 and 0.0 < el <= 40.0
        assert c.cmd(b"+p\n", lines=4).startswith(b"get_pos:\nAzimuth: ")
        # S stops: the position then holds
        assert c.cmd(b"S\n") == b"RPRT 0\n"
        time.sleep(0.3)                 # the dummy takes its last step as the stop lands; then it stays
        a1 = c.cmd(b"p\n", lines=2)
        time.sleep(0.5)
        assert c.cmd(b"p\n", lines=2) == a1
        assert "dummy_rot_stop called" in dummy.log_text()
        assert c.cmd(b"K\n") == b"RPRT 0\n" and "dummy_rot_park called" in dummy.log_text()
        assert c.cmd(b"M 2 5\n") == b"RPRT -11\n"
        assert c.cmd(b"_\n").startswith(b"keyhole-planner proxy: pass-through")
    finally:
        c.close()
    text = (tmp_path / "proxy.log").read_text()
    assert "controls the rotator" in text and "outside the travel" in text and "longer than" in text
    # each refusal is one line naming the client, the command and the reason
    assert "'P 500.000000 20.000000': outside the travel" in text or "'P 500 20': outside the travel" in text
    assert "RPRT -1" not in text


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_second_client_is_served_read_only(dummy_behind):
    dummy, proxy, srv, log = dummy_behind
    first, second = Conn(srv.port), Conn(srv.port)
    try:
        assert first.cmd(b"P 50 20\n") == b"RPRT 0\n"
        time.sleep(0.2)
        n = _positions_sent(dummy)
        assert second.cmd(b"P 60 20\n") == b"RPRT -9\n" and second.cmd(b"S\n") == b"RPRT -9\n"
        assert len(second.cmd(b"p\n", lines=2).split()) == 2           # reading is allowed
        time.sleep(0.2)
        assert _positions_sent(dummy) == n and "dummy_rot_stop" not in dummy.log_text()
        assert any("read-only" in t for t in log.of("connect"))
        # the controller leaves: the read-only client's next motion command takes control
        first.close()
        _until_no_controller(proxy)
        assert second.cmd(b"P 60 20\n") == b"RPRT 0\n"
        time.sleep(0.2)
        assert _positions_sent(dummy) == n + 1 and proxy.controller is not None
        assert any("now controls the rotator" in t for t in log.of("connect"))
    finally:
        first.close()
        second.close()


@pytest.mark.realtime
def test_listening_beyond_loopback_needs_allow_remote(tmp_path, capsys):
    from hardware.cli import main
    check_listen_address("127.0.0.1", False)
    check_listen_address("::1", False)
    check_listen_address("0.0.0.0", True)
    with pytest.raises(ValueError, match="--allow-remote"):
        check_listen_address("0.0.0.0", False)
    assert main(["--allow-stale", "--serve", "0.0.0.0:4533", "--rotator", "sim://", "--log", str(tmp_path / "p.log")]) == 2
    assert "refusing to listen on '0.0.0.0'" in capsys.readouterr().err
    # an on-off controller would get 10 Hz setpoints: refused before anything moves
    from hamlib_peers import free_port
    assert main(["--allow-stale", "--serve", f"127.0.0.1:{free_port()}", "--rotator", "sim://", "--mount", "g5500-gs232b",
                 "--log", str(tmp_path / "p.log")]) == 2
    assert "on-off controller" in capsys.readouterr().err
    # track-pass flags the proxy does not use are refused, not silently ignored (--speedup would
    # otherwise leave a rehearsal at 1x while the operator's client runs at 8x)
    assert main(["--allow-stale", "--serve", f"127.0.0.1:{free_port()}", "--rotator", "sim://", "--speedup", "8",
                 "--lead", "10", "--log", str(tmp_path / "p.log")]) == 2
    assert "--serve does not take --speedup, --lead" in capsys.readouterr().err


@pytest.mark.realtime
def test_a_port_already_in_use_is_refused_in_one_line_not_a_traceback(tmp_path, capsys):
    # an operator's own rotctld often holds 4533 already: the proxy cannot bind there
    from hardware.cli import main
    holder = socket.create_server(("127.0.0.1", 0))
    try:
        port = holder.getsockname()[1]
        assert main(["--allow-stale", "--serve", f"127.0.0.1:{port}", "--rotator", "sim://", "--log", str(tmp_path / "p.log")]) == 2
        err = capsys.readouterr().err
        assert f"cannot listen on 127.0.0.1:{port}" in err and "Traceback" not in err
    finally:
        holder.close()


# ---- X/Y and AZ/X/Y geometry in the client's terms -----------------------------------------------

def _narrow_xy():
    doc = mount_to_dict(load_mount("cgc-type1-xy"))
    doc["axes"]["y"]["min_deg"], doc["axes"]["y"]["max_deg"] = -60.0, 60.0
    doc["protocol"] = {"axes": ["x", "y"], "offset_deg": [0.0, 0.0], "sign": [1, 1]}
    return mount_from_dict(doc)


@pytest.mark.realtime
def test_xy_mount_maps_az_el_both_ways_and_refuses_what_it_cannot_reach(tmp_path):
    mount = _narrow_xy()
    clock = RealClock()
    model = RotatorModel([4.0, 4.0], [10.0, 10.0], start_deg=(30.0, -20.0))
    sim = RotctldServer(model, travel_deg=(-90.0, 90.0, -90.0, 90.0))
    rot = open_rotator(f"rotctld://127.0.0.1:{sim.port}", mount=mount, timeout_s=2.0)
    log = ProxyLog(tmp_path / "xy.log", clock)
    with pytest.raises(ValueError, match=r"\[protocol\] table"):        # joints would go out as az/el
        Proxy(open_rotator(f"rotctld://127.0.0.1:{sim.port}", mount=load_mount("cgc-type1-xy")),
              load_mount("cgc-type1-xy"), [], STATION, clock=clock, log=log)
    proxy = Proxy(rot, mount, orbit.load_elements(orbit.bundled_elements_path()).satellites, STATION, clock=clock,
                  log=log, options=CONVEX)
    srv = RotctlServer(proxy.session_for)
    c = Conn(srv.port)
    try:
        az, el = (float(x) for x in c.cmd(b"p\n", lines=2).split())
        b = mount.forward(np.array([[30.0, -20.0]]))[0]
        assert az == pytest.approx(np.degrees(np.arctan2(b[0], b[1])) % 360, abs=1e-4)
        assert el == pytest.approx(np.degrees(np.arcsin(b[2])), abs=1e-4)
        travel = c.cmd(b"\\dump_state\n", lines=9)
        assert b"min_az=-180.000000\nmax_az=540.000000\nmin_el=0.000000\nmax_el=90.000000" in travel
        assert travel_in_azel(load_mount("cgc-type1-xy")).min_el_deg == 0.0
        n = len(model.commands)
        # X axis north-south: toward north y = 90 - el, so y within +-60 cannot go below 30 deg there
        assert c.cmd(b"P 0 10\n") == b"RPRT -1\n" and len(model.commands) == n      # north, 10 deg up: y = 80
        assert c.cmd(b"P 90 10\n") == b"RPRT 0\n"                                   # east, 10 deg up: x = -80
        assert list(model.target) == pytest.approx([-80.0, 0.0], abs=1e-6)
        assert c.cmd(b"P 0 45\n") == b"RPRT 0\n"                                    # north, 45 deg: y = 45
        assert list(model.target) == pytest.approx(list(joints_for(mount, 0.0, 45.0)), abs=1e-6)
        assert azel_of(mount, model.target) == pytest.approx((0.0, 45.0), abs=1e-6)
        assert any("needs y = " in t for t in log.of("refused"))
    finally:
        c.close()
        srv.close()
        rot.close()
        sim.close()
        log.close()


# ---- drives: identification, switch, drift, stop, disconnect (in process, on a lockstep clock) ------

def _direct(proxy, pass_, t_rel):
    la = pass_.look(np.array([t_rel]))
    proxy.set_pos(round(float(la.azimuth_deg[0]) % 360, 2), round(float(la.elevation_deg[0]), 2))


def _in_motion(st) -> bool:
    """The drive's session has started the plan's motion (pre-positioned, or joining it late)."""
    s = st.proxy._session
    return st.proxy.state == "tracking" and s is not None and s.checked is not None and \
        s.phase.value in ("tracking", "join") and st.clock.now() > s.checked.motion_start_utc_s + 0.5


def _wait(pred, timeout_s=20.0, clock=None):
    """Until ``pred()`` holds, at most ``timeout_s``: real seconds, or with ``clock`` (a lockstep
    clock this thread is a member of) seconds of that clock, which stands still while the proxy
    computes."""
    if clock is not None:
        t_end = clock.now() + timeout_s
        while clock.now() < t_end:
            if pred():
                return True
            clock.sleep(0.05)
        return bool(pred())
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def midpass(tmp_path, catalogue):
    """The ISS pass rehearsed from 90 s before its culmination, the simulator behind the proxy, and
    another satellite of the catalogue up at the same time; on a lockstep clock (the test's thread,
    the proxy's planning and drive threads its members): time stands still while the proxy plans,
    so no load on the machine changes what the test sees. The test sleeps and waits on it
    (``st.clock.sleep``, ``_wait(..., clock=st.clock)``)."""
    _, p = bundled_pass()
    start = orbit.isoformat(p.tca_s - 90.0, 3)
    la = p.look(np.array([p.tca_s - 90.0 - p.aos_s]))
    st = Station("azel-4dps", start, None, tmp_path, start_deg=("azel", (float(la.azimuth_deg[0]),
                                                                           float(la.elevation_deg[0]))),
                 catalogue=catalogue, options=CONVEX)
    yield st, p
    st.close()


@pytest.mark.hamlib
def test_mid_pass_identification_plans_and_drives_then_switches_satellite(midpass, catalogue):
    st, p = midpass
    proxy = st.proxy
    t = lambda: st.clock.now() - p.aos_s
    _direct(proxy, p, t())
    st.clock.sleep(3.0)
    _direct(proxy, p, t())
    assert proxy.state in ("planning", "tracking") and proxy.current.satellite.norad_id == 25544
    assert _wait(lambda: proxy.state == "tracking" and bool(st.log.of("drive")), 600.0, clock=st.clock)
    assert "ISS (ZARYA) (NORAD 25544)" in st.log.of("identified")[0] and "residual 0.0" in st.log.of("identified")[0]
    # under way: the whole pass's plan joined from the read-back, the rest planned beside it from the
    # state that join will have, and it says why and for when
    assert "planned worst error" in st.log.of("planned")[0]
    # under way: the session starts from the dish's measured state, the plan at hand re-planned from it
    assert st.log.of("drive")[0].startswith("ISS (ZARYA): starting from the dish's measured state"), \
        st.log.of("drive")[0]
    assert _wait(lambda: bool(st.log.of("recovered")), 100.0, clock=st.clock)
    assert re.search(r"late start at t=\S+ s: re-plan from the measured state", st.log.of("recovered")[0]), \
        st.log.of("recovered")[0]
    _direct(proxy, p, t())
    assert "the plan drives the rotator" in st.log.of("absorbed")[-1]
    # the client switches to a satellite that is up now (the first one above 20 deg besides the ISS)
    ident = PassIdentifier(catalogue, STATION)
    now = st.clock.now() + 10.0
    u = ident.predicted_los(np.array([now, now + 30.0]))
    up = [k for k in range(len(catalogue.satellites)) if np.all(u[k, :, 2] > np.sin(np.radians(20.0)))
          and catalogue.satellites[k].norad_id != 25544]
    other, op = next((catalogue.satellites[k], ident.pass_at(catalogue.satellites[k], now)) for k in up
                     if ident.pass_at(catalogue.satellites[k], now) is not None)     # a LEO pass, not a GEO
    for _ in range(3):
        tt = st.clock.now() - op.aos_s
        la = op.look(np.array([tt]))
        proxy.set_pos(round(float(la.azimuth_deg[0]) % 360, 2), round(float(la.elevation_deg[0]), 2))
        st.clock.sleep(3.0)
    assert st.log.of("switch") and other.name.strip() in st.log.of("identified")[-1]
    assert _wait(lambda: proxy.state == "tracking" and proxy.current.satellite is other, 600.0, clock=st.clock)
    assert _wait(lambda: other.name.strip() in st.log.of("recovered")[-1], 200.0, clock=st.clock), st.log.of("recovered")
    assert "from the measured state" in st.log.of("recovered")[-1]


@pytest.mark.hamlib
def test_drift_from_the_plan_is_recovered_from_the_moving_state_and_stop_ends_the_drive(midpass):
    st, p = midpass
    proxy = st.proxy
    proxy.opt = ProxyOptions(satellite="25544", plan_options=PlanOptions(solver="convex"))
    proxy.named = [s for s in proxy.identifier.satellites if s.norad_id == 25544][0]
    proxy.set_pos(10.0, 45.0)                  # anything: --satellite names the pass
    assert "named by --satellite" in st.log.of("identified")[0]
    assert _wait(lambda: _in_motion(st) and proxy._session.phase.value == "tracking", 600.0, clock=st.clock)
    # at TCA-20 s the elevation rises 0.9 deg/s and the azimuth turns 0.6 deg/s: with the elevation
    # stalled the dish still moves (a drift, recovered; one that does not move at all is stopped)
    st.clock.sleep(max(0.0, p.tca_s - 20.0 - st.clock.now()))
    n0 = len(st.log.of("recovered"))
    st.model.faults.stalled_axes = {1}
    assert _wait(lambda: any("drifted off the motion" in x for x in st.log.of("recovered")[n0:]), 300.0, clock=st.clock), \
        st.log.of("recovered")
    st.model.faults.stalled_axes = set()
    text = next(x for x in st.log.of("recovered")[n0:] if "drifted off the motion" in x)
    assert "from the measured state" in text and "recovery 1 of 2" in text
    assert proxy.state == "tracking" and proxy._session.phase.value in ("tracking", "recover")
    proxy.stop()
    assert proxy.state == "pass-through" and st.model.commands[-1][1] == "stop"
    assert "client stop" in st.log.of("end-drive")[-1]


@pytest.mark.hamlib
@pytest.mark.slow
def test_a_take_over_mid_keyhole_is_re_planned_from_the_moving_state(tmp_path):
    """Gpredict's traffic through rotctl -m 2 takes over 40 s before the ISS culmination (the
    antenna where the client had it: on the satellite), rehearsed to 25 s after it on a lockstep
    clock (the client's loop, the proxy's planning and drive threads, the sampler its members: no
    load changes a figure). With no plan at hand the whole pass is planned (on this clock, in no
    time); then the session starts from the dish's measured, moving state: the plan at hand
    re-planned from it (the one recovery path) and spliced in at once. The simulator's true worst
    error from the landing on is within 10 % + 0.2 deg of what that re-plan predicted, and the
    session never stopped. (The client's commands going through while a plan is computed in real
    time: bench/bench_live.py --rehearsals.)"""
    from hardware.session import EXIT_OK
    from planner.mounts import pointing_error_deg
    _, p = bundled_pass()
    t_take, t_end = p.tca_s - 40.0, p.tca_s + 25.0
    la = p.look(np.array([t_take - p.aos_s]))
    st = Station("azel-4dps", orbit.isoformat(t_take, 3), None, tmp_path, name="takeover",
                 start_deg=("azel", (float(la.azimuth_deg[0]) % 360, float(la.elevation_deg[0]))),
                 options=ProxyOptions(plan_options=PlanOptions(solver="convex")))
    try:
        client, _ = st.client("gpredict", orbit.isoformat(t_end, 3))
        while not st.clock.wait(client.done, 1.0):
            pass
        if client.error is not None:
            raise client.error
        assert client.rc == 0, client.transcript[-2000:]
        st._stop.set()
        st._sampler.join(5)
        session, log = st.proxy._session, st.log
        assert "ISS (ZARYA)" in log.of("identified")[0]
        assert log.of("drive")[0].startswith("ISS (ZARYA): starting from the dish's measured state"), log.of("drive")[0]
        recovered = log.of("recovered")[0]
        assert "late start at t=" in recovered and "re-plan from the measured state" in recovered, recovered
        assert not log.of("replan") and not log.of("plan-failed") and not log.of("drive-failed")
        assert session.result.exit_code == EXIT_OK and session.phase.value == "tracking"     # never stopped
        cont = session.continuation
        landed = cont.landing_t_s
        span = (cont.table.t_s >= cont.table.t_s[0]) & (cont.table.t_s <= t_end - p.aos_s)
        predicted = float(np.max(cont.table.planned_error_deg[span]))
        t = np.array([s_[0] for s_ in st._samples])
        q = np.array([s_[1] for s_ in st._samples])
        err = pointing_error_deg(st.mount.forward(q), p.los_enu(t - p.aos_s))
        start = p.aos_s + float(cont.table.t_s[0]) + 0.5
        measured = float(np.max(err[(t >= start) & (t <= t_end)]))
        print(f"\ntake-over at TCA-40 s: the re-plan from TCA{start - 0.5 - p.tca_s:+.1f} s predicted {predicted:.3f} deg "
              f"to TCA+25 s, measured {measured:.3f} deg; back on the plan's own error at TCA"
              f"{p.aos_s + landed - p.tca_s:+.1f} s")
        assert measured <= 1.1 * predicted + 0.2
    finally:
        st.close()


def _client_driving(st, p):
    """A client that points at the pass twice, 3 s apart (the proxy identifies it and drives), once
    the dish is in motion on the plan: its connection."""
    c = Conn(st.port)
    for _ in range(2):
        la = p.look(np.array([st.clock.now() - p.aos_s]))
        assert c.cmd(f"P {float(la.azimuth_deg[0]) % 360:.2f} {float(la.elevation_deg[0]):.2f}\n".encode()) \
            == b"RPRT 0\n"
        st.clock.sleep(3.0)
    assert _wait(lambda: _in_motion(st), 600.0, clock=st.clock)
    return c


@pytest.mark.hamlib
def test_the_proxys_own_stop_mid_drive_ends_the_drive_with_the_signals_exit_code(midpass):
    """Ctrl-C to the proxy while it drives a pass: the drive's finished line said exit 6 (not
    tracked, as when a client ends a drive); it is the drive cut by the station's own stop, and says
    130 as track-pass alone would (143 on SIGTERM), with what it measured up to then. The client cut
    off by the stop was said to have "left mid-pass: finishing the pass"; it is said as cut off."""
    import time
    st, p = midpass
    c = _client_driving(st, p)
    st.clock.detach()                # the test's thread lets the clock go: the drive's threads run on alone
    st.proxy.stopping()              # as hardware.service does: then its server closes the connections
    st.server.close()
    for _ in range(600):             # bounded: the server's threads say the disconnect at once
        if st.log.of("disconnect"):
            break
        time.sleep(0.05)
    assert st.log.of("disconnect")[-1].endswith("disconnected: the proxy is stopping"), st.log.of("disconnect")
    st.proxy.shutdown("Ctrl-C: the proxy stopping", 130)
    c.close()
    for _ in range(600):             # bounded: the drive ends at its next cycle
        if st.log.of("finished"):
            break
        time.sleep(0.05)
    fin = st.log.of("finished")[-1]
    assert "exit 130, the drive was ended before LOS" in fin and "measured worst error" in fin, fin
    assert st.proxy.results[-1][1].exit_code == 130 and not st.proxy.results[-1][1].tracked


@pytest.mark.parametrize("stop_on_disconnect", [False, True])
@pytest.mark.hamlib
def test_a_client_leaving_mid_pass(midpass, stop_on_disconnect):
    st, p = midpass
    proxy = st.proxy
    proxy.opt = ProxyOptions(stop_on_disconnect=stop_on_disconnect, plan_options=PlanOptions(solver="convex"))
    c = _client_driving(st, p)
    c.close()
    assert _wait(lambda: bool(st.log.of("disconnect")), 50.0, clock=st.clock)
    if stop_on_disconnect:
        assert "stopping" in st.log.of("disconnect")[0]
        assert _wait(lambda: proxy.state == "pass-through" and st.model.commands[-1][1] == "stop", 50.0, clock=st.clock)
        # the drive ended from outside still says what it measured, and that the rest went untracked
        assert _wait(lambda: bool(st.log.of("finished")), 50.0, clock=st.clock)
        fin = st.log.of("finished")[-1]
        assert "exit 6, the drive was ended before LOS" in fin and "(LOS) not tracked" in fin, fin
        assert "measured worst error" in fin and proxy.results[-1][1].exit_code == 6
    else:
        assert "finishing the pass of ISS" in st.log.of("disconnect")[0]
        n = len(st.model.commands)
        st.clock.sleep(5.0)
        assert proxy.state == "tracking" and len(st.model.commands) > n + 20     # still driving at 10 Hz


# ---- the command line ----------------------------------------------------------------------------

def _ended(proc) -> str:
    """A failure's text: the process stopped (if it still ran) and what it wrote (never a read that
    blocks on a process still running)."""
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate(timeout=20)
    return f"exit {proc.returncode}; stderr: {err[-3000:]}; stdout: {out[-1000:]}"


@pytest.mark.realtime
def test_track_pass_serve_on_the_command_line(tmp_path):
    from hamlib_peers import free_port
    port = free_port()
    log = tmp_path / "cli.log"
    launched = time.time()
    proc = subprocess.Popen([sys.executable, "-m", "hardware.cli", "--serve", f"127.0.0.1:{port}", "--rotator",
                             "sim://", "--station", "fer-zagreb", "--mount", "cgc-type1-xy", "--satellite", "25544",
                             "--now", "2023-07-05T04:28:00Z", "--log", str(log), "--solver", "convex"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # (deadlines for a process that starts and plans on a loaded machine; one that exits fails at once)
        listening = _wait(lambda: proc.poll() is not None or (log.exists() and "listen" in log.read_text()), 180.0)
        assert listening and proc.poll() is None, _ended(proc)
        seen = time.time()
        # the listen line gives the wall-clock instant at which the rehearsal clock read --now (a
        # client's --anchor, tests/rotctl_client.py): with it, --now gives the log's own stamps
        m = re.search(r"^(\S+) listen .*; rehearsal clock from 2023-07-05T04:28:00Z at unix (\d+\.\d{3}) "
                      r"\(a client's --anchor\)$", log.read_text(), re.M)
        assert m, log.read_text()
        anchor, stamp = float(m[2]), float(orbit.to_seconds([m[1]])[0])
        now0 = float(orbit.to_seconds(["2023-07-05T04:28:00Z"])[0])
        assert launched - 0.001 <= anchor <= seen and now0 <= stamp <= now0 + (seen - anchor) + 0.001
        c = Conn(port)
        assert c.cmd(b"P 10 45\n") == b"RPRT 0\n"
        assert _wait(lambda: proc.poll() is not None or "drive" in log.read_text(), 180.0) and proc.poll() is None, \
            _ended(proc)
        assert b"tracking ISS (ZARYA)" in c.cmd(b"_\n")
        c.close()
    finally:
        proc.send_signal(2)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130
    text = log.read_text()
    for word in ("listen", "connect", "identified", "planned", "drive", "disconnect", "shutdown"):
        assert word in text, word
    assert "named by --satellite" in err


# ---- acceptance: whole passes, real rotctl -m 2 as the client, rehearsed in lockstep ----------------
# On one LockstepClock (tests/proxy_rehearsal.py): the client's loop, the sampler, the proxy's drive
# and the session all sleep on it, and time moves only when all of them do, so the figures are the
# same on a quiet or a loaded machine. The same rehearsals at 8x real time: bench/bench_live.py
# --rehearsals (a benchmark, not a test).

def _rehearse(tmp_path, mount, satellite, window, pattern, plain="direct", mode="current"):
    """The pass rehearsed from 60 s before AOS, through the proxy and (``plain``) without it
    (proxy_rehearsal.rehearse); its figures printed."""
    r = rehearse(tmp_path, mount, satellite, window, pattern, plain, mode=mode)
    print(f"\n{pattern} ({mode}) on {getattr(mount, 'name', mount)}, {r.pass_.satellite.name.strip()} "
          f"{orbit.isoformat(r.pass_.aos_s, 0)}: {r.figures()} ({r.wall_s:.1f} s, {r.cpu_s:.1f} CPU s)")
    return r.pass_, r.ident, r.res, r.planned_deg, r.worst_deg, r.worst_raw_deg


@pytest.mark.hamlib
@pytest.mark.slow
def test_gpredict_through_the_proxy_on_the_iss_keyhole_pass(tmp_path):
    """AZ/EL 4 deg/s: Gpredict's traffic (1 s, 5 deg, parked at AOS) through rotctl -m 2."""
    p, ident, res, planned, worst, worst_raw = _rehearse(
        tmp_path, "azel-4dps", "25544", ("2023-07-05T04:00", "2023-07-05T05:00"), "gpredict")
    assert ident.satellite.norad_id == 25544 and ident.how == "pre-AOS"
    assert worst <= 1.1 * planned + 0.2
    assert worst_raw > 2.0 * worst                    # the raw commands lose the satellite at the zenith
    _ran_to_los(res)


@pytest.mark.hamlib
@pytest.mark.slow
def test_satnogs_through_the_proxy_on_the_iss_keyhole_pass(tmp_path):
    """AZ/EL: SatNOGS's traffic (3 s, 4 deg, from AOS: identified by its first command)."""
    p, ident, res, planned, worst, _ = _rehearse(
        tmp_path, "azel-4dps", "25544", ("2023-07-05T04:00", "2023-07-05T05:00"), "satnogs", plain=None)
    assert ident.satellite.norad_id == 25544
    assert worst <= 1.1 * planned + 0.2
    _ran_to_los(res)


@pytest.mark.hamlib
@pytest.mark.slow
def test_gpredict_through_the_proxy_on_an_xy_keyhole_pass(tmp_path):
    """X/Y (X axis north-south), az/el client: the first keyhole pass of cgc-type1-xy in the bundle
    (SwissCube, LOS at the X axis)."""
    p, ident, res, planned, worst, worst_raw = _rehearse(
        tmp_path, xy_behind_rotctld(), "35932", ("2023-07-05T05:30", "2023-07-05T06:30"), "gpredict", plain="proxy")
    assert ident.satellite.norad_id == 35932
    assert worst <= 1.1 * planned + 0.2
    assert worst_raw > 2.0 * worst
    _ran_to_los(res)


@pytest.mark.slow
def test_gpredicts_own_controller_keeps_the_drive_through_a_whole_xy_keyhole_pass(tmp_path):
    """X/Y, Gpredict's rotator controller itself (tests/rotctl_client.py --mode gpredict, from
    gtk-rot-ctrl.c: a new target only when the read-back is more than 5 deg off, leading the
    satellite to the threshold's edge), identified without --satellite among the bundle. Gpredict
    says nothing until its read-back is 5 deg off (here 67 s after AOS): the proxy identifies the
    pass from its first two commands, starts from the dish's measured state and keeps the drive
    to LOS (no switch, no end), tracked within the plan from its landing on, where the commands
    passed straight through lose the satellite at the axis."""
    r = rehearse(tmp_path, xy_behind_rotctld(), "35932", ("2023-07-05T05:30", "2023-07-05T06:30"), "gpredict",
                 plain="proxy", mode="gpredict")
    print(f"\nGpredict's controller on X/Y, SwissCube: identified {r.ident.how} at AOS+{r.joined_s - r.pass_.aos_s:.1f} s "
          f"(landed); from there to LOS: plan {r.planned_deg:.3f} deg, through the proxy {r.worst_joined_deg:.3f} deg, "
          f"its own commands {r.worst_raw_joined_deg:.3f} deg; {len(r.sent)} commands sent")
    assert r.ident.satellite.norad_id == 35932
    log = r.res                                         # the drive ran to LOS, tracked from its landing
    assert log.exit_code == 0 and "to LOS" in log.reason, log.summary()
    assert r.worst_joined_deg <= 1.1 * r.planned_deg + 0.2
    assert r.worst_raw_joined_deg > 2.0 * r.worst_joined_deg
    assert r.joined_s < r.pass_.los_s - 300.0            # most of the pass driven


@pytest.mark.hamlib
@pytest.mark.slow
@pytest.mark.parametrize("outage_s", [10.0, 60.0])
def test_a_rotctld_outage_mid_pass_is_survived_and_its_truth_is_in_the_finished_line(tmp_path, outage_s):
    """The rotator's rotctld gone 10 s and 60 s from TCA-20 s of the ISS keyhole pass while the proxy
    drives it for Gpredict's traffic (lockstep clock; the simulator served again on its port with
    its position kept): the drive's session reconnects (it keeps trying until LOS), recovers from
    the measured state and runs to LOS; its finished line says not tracked (exit 6) with the outage
    counted as time not known to be within tolerance, and the dish, by an independent reading,
    back within the plan's tolerance from the recovery's landing to LOS."""
    from hardware.session import EXIT_NOT_TRACKED
    cat, p = bundled_pass()
    # from TCA-50 s (half the pass's cost): the client takes over mid-pass, the drive starts from the
    # dish's state (a late start), and the outage comes 30 s later, in the keyhole
    t0 = p.tca_s - 50.0
    la = p.look(np.array([t0 - 5.0 - p.aos_s]))
    start, until = orbit.isoformat(t0, 3), orbit.isoformat(p.los_s + 2.0, 3)
    st = Station("azel-4dps", start, None, tmp_path,
                 start_deg=("azel", (float(la.azimuth_deg[0]) % 360.0, float(la.elevation_deg[0]))),
                 options=CONVEX, catalogue=cat, name=f"outage{outage_s:.0f}")
    try:
        client, out = st.client("gpredict", until, "25544")
        st.clock.sleep(p.tca_s - 20.0 - st.clock.now())
        port, travel = st.sim.port, st.sim.travel_deg
        st.sim.close()                                 # rotctld gone: its connections dropped, nothing listens
        st.clock.sleep(outage_s)
        st.sim = RotctldServer(st.model, port=port, travel_deg=travel)     # back on its port
        run = st.finish(p, client, out)
    finally:
        st.close()
    ident, res = st.proxy.results[-1]
    fin = run.log.of("finished")[-1]
    print(f"\n{outage_s:.0f} s outage: {fin[:400]}")
    assert len(st.proxy.results) == 1 and ident.satellite.norad_id == 25544     # one drive, kept through it
    assert res.exit_code == EXIT_NOT_TRACKED and res.reconnects >= 1 and res.recoveries >= 1, fin
    assert f": exit {EXIT_NOT_TRACKED}, " in fin, fin
    assert res.seconds_unknown_s >= outage_s - 0.5 and "without a read-back for longer than" in fin, fin
    assert "scored from the late start's landing at t=" in fin and "not tracked)" in fin, fin   # the take-over
    landed = st.proxy._session.continuation.landing_t_s
    assert math.isfinite(landed)
    after = run.worst_between(p.aos_s + landed + 0.5, p.los_s)
    planned = float(np.max(plan_error(run)))
    b = st.proxy._session.budget                     # the plan's tolerance: planned + quantisation + margin
    assert after <= planned + b.quantisation_deg + b.margin_deg, (after, planned)


def _ran_to_los(res):
    """Tracked to LOS (exit 0), every row on time and read back. (At 8x real time a 0.2 s stall of
    the process was 1.6 s of rehearsal time, and 'not tracked' because rows came late had to be
    let pass; on the lockstep clock no row is late.)"""
    from hardware.session import EXIT_OK
    assert res.exit_code == EXIT_OK, res.summary()
    assert res.rows_late == 0 and res.rows_without_readback == 0, res.summary()


def test_the_proxys_table_names_the_pass_so_the_session_scores_from_aos_to_los(tmp_path):
    """A cold trial: the proxy's 'finished' line gave SwissCube (X/Y) 0.682 deg measured for a
    0.318 deg plan: the table it drives had no AOS/LOS, so the session scored the pre-roll row at
    -2 s too. The table now names the pass, and the session scores only AOS..LOS; the 'planned'
    line, too, gives the worst error from AOS to LOS (it gave the pre-roll's)."""
    import types

    from hardware.clocks import SimClock
    from hardware.drivers import SimRotator
    from hardware.recovery import table_from_plan
    from hardware.session import TrackSession
    from planner.limits import load_mount
    from planner.plan import PlanOptions, plan_pass
    _, p = bundled_pass("35932", "2023-07-05T05:30", "2023-07-05T06:30")
    plan = plan_pass(p, load_mount("cgc-type1-xy"), PlanOptions(solver="convex"))
    table = table_from_plan(plan)
    axes = table.mount.axes
    clock = SimClock(p.aos_s - 60.0)
    model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes],
                         start_deg=tuple(table.q_deg[0]), clock=clock.now)
    s = TrackSession(table, SimRotator(model, axes=axes, clock=clock.now), tmp_path / "s.csv", clock=clock)
    lo, hi = s._scored
    scored = (table.t_s >= lo) & (table.t_s <= hi)
    assert np.array_equal(scored, plan.in_pass)
    assert np.max(table.planned_error_deg[scored]) == plan.metrics()["max_error_deg"]
    assert np.max(table.planned_error_deg[~scored]) > plan.metrics()["max_error_deg"]   # what it counted before
    lines = []
    Proxy._log_planned(types.SimpleNamespace(log=lambda kind, text: lines.append(text)), "SWISSCUBE", plan, 1.0, None)
    assert f"planned worst error {plan.metrics()['max_error_deg']:.3f} deg" in lines[0]
    assert f"{np.max(plan.error_deg):.3f} deg" not in lines[0]


def test_a_drive_whose_earlier_session_was_stopped_is_never_tracked():
    """A cold trial under load: the session of a drive stopped as not following in the keyhole (7.4
    deg true), the proxy planned it again from the measured state, and the new session's late start
    ended 'exit 0, tracked from t=355.7 s to LOS'. The drive's result is the drive's: exit 6, the
    worst over all its sessions, their time above and unknown added, what each one lost said."""
    from hardware.proxy import _with_earlier_sessions
    from hardware.report import TrackResult
    from hardware.session import EXIT_NOT_FOLLOWING, EXIT_NOT_TRACKED, EXIT_OK
    stopped = TrackResult(EXIT_NOT_FOLLOWING, "the rotator does not follow: ...; t=345.8..654.4 s (LOS) not tracked", 10, 10,
                          max_measured_error_deg=7.369, seconds_above_tolerance_s=3.2, seconds_unknown_s=1.0)
    last = TrackResult(EXIT_OK, "tracked from t=355.7 s to LOS (joined late: AOS..t=355.7 s not tracked)", 10, 10,
                       max_measured_error_deg=0.088, tracked=True, joined_late_t_s=355.7)
    res = _with_earlier_sessions(last, [stopped])
    assert res.exit_code == EXIT_NOT_TRACKED and not res.tracked
    assert res.reason.startswith("not tracked: an earlier session of this drive was stopped (session 1 stopped: "
                                 "the rotator does not follow")
    assert "t=345.8..654.4 s (LOS) not tracked" in res.reason and res.reason.endswith("the last session: " + last.reason)
    assert res.max_measured_error_deg == 7.369 and res.seconds_above_tolerance_s == 3.2 and res.seconds_unknown_s == 1.0
    assert res.summary().startswith("not tracked: an earlier session")
    # the worst is measured over every session, from the first's start: not labelled from the last's landing
    assert "(AOS..LOS, against the satellite)" in res.summary()
    assert "measured worst error 0.088 deg (t=355.7 s..LOS, from where the late join landed, against the " \
           "satellite)" in last.summary()
    # a last session that did not track either keeps its own exit code
    failed = TrackResult(4, "connection lost", 1, 1)
    assert _with_earlier_sessions(failed, [stopped]).exit_code == 4
