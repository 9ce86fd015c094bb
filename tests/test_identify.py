"""Which pass is a client tracking (hardware.identify): a command is judged by its residual to
the pass's track, not by its angle to the satellite at that instant, because trackers lead the
satellite (Gpredict) or lag it (SatNOGS, read-back gated). The command streams here come from
the Gpredict-like controller of tests/rotctl_client.py driving a dish model that follows its
targets at 4 deg/s per axis; no rotator is needed (the proxy's rotator is the simulator)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import orbit
from hardware.clocks import SimClock
from hardware.identify import ClientCommand, Identification, PassIdentifier, track_residual
from orbit.propagators import propagator_for
from planner.mounts import pointing_error_deg

from proxy_rehearsal import STATION, bundled_pass
from rotctl_client import gpredict_command

warnings.filterwarnings("ignore")


@pytest.fixture(scope="module")
def iss():
    cat, p = bundled_pass()
    return cat, p, PassIdentifier(cat, STATION)


def _los_of(ident, satellite):
    k = ident.satellites.index(satellite)
    return lambda t: ident.predicted_los(t)[k:k + 1]


def _across(los, t_s, d_deg):
    """The satellite's direction at t_s moved d_deg across its track (perpendicular to its motion)."""
    u0, u1 = los(np.array([t_s, t_s + 0.01]))[0]
    along = u1 - u0 - u0 * np.dot(u1 - u0, u0)
    n = np.cross(u0, along / np.linalg.norm(along))
    return np.cos(np.radians(d_deg)) * u0 + np.sin(np.radians(d_deg)) * n


@pytest.mark.parametrize("from_tca_s", [-300.3, -30.3, -12.1, -3.7, 0.4, 100.6])
def test_a_command_on_the_track_20_s_ahead_has_no_residual_and_one_across_it_its_distance(iss, from_tca_s):
    _, p, ident = iss
    los = _los_of(ident, p.satellite)
    t = p.tca_s + from_tca_s
    for d_deg in (0.0, 1.0, 5.0):
        b = _across(los, t + 20.37, d_deg)
        res, off = track_residual(los, [t], b[None])
        assert res[0, 0] == pytest.approx(d_deg, abs=2e-3), d_deg
        assert off[0, 0] == pytest.approx(20.37, abs=0.02)
        assert float(pointing_error_deg(los(np.array([t]))[0], b[None])[0]) > 1.0   # far from the satellite now
    la = p.look(np.array([t - 15.0 - p.aos_s]))                        # rounded as a client sends it, 15 s behind
    fit = ident.fit(p.satellite, ClientCommand(t, round(float(la.azimuth_deg[0]), 2),
                                               round(float(la.elevation_deg[0]), 2)))
    assert fit.residual_deg < 0.01 and fit.offset_s == pytest.approx(-15.0, abs=0.05)
    assert "15.0 s behind" in fit.describe()


def test_beyond_the_span_the_residual_is_the_nearest_in_it(iss):
    """A command on the track 120 s ahead is 30 s beyond the +-90 s span: not on it."""
    _, p, ident = iss
    los = _los_of(ident, p.satellite)
    t = p.tca_s - 150.0
    b = los(np.array([t + 120.0]))[0]
    res, off = track_residual(los, [t], b[None])
    assert res[0, 0] > 5.0 and off[0, 0] == pytest.approx(90.0, abs=0.5)


def gpredict_stream(satellite, station, t0_s, t1_s, dish_deg, rate_deg_s=4.0, threshold_deg=5.0):
    """Gpredict's commands (every 1 s) for ``satellite`` from t0 to t1, the dish following its
    targets at ``rate_deg_s`` per axis from ``dish_deg`` (az, el)."""
    prop = propagator_for(satellite)
    passes = orbit.find_passes(satellite, station, orbit.from_seconds(t0_s - 1200)[0], orbit.from_seconds(t1_s + 3600)[0])

    def look(t):
        la = orbit.look_angles(prop, station, np.array([t]))
        return float(la.azimuth_deg[0]) % 360.0, float(la.elevation_deg[0])

    dish = np.array(dish_deg, float)
    target = dish.copy()
    cmds = []
    for t in np.arange(t0_s, t1_s, 1.0):
        got = gpredict_command(look, float(t), passes, (float(dish[0]), float(dish[1])), threshold_deg, 1.0)
        if got is not None:
            cmds.append(ClientCommand(float(t), round(got[0], 2), round(got[1], 2)))
            target = np.array(got, float)
        step = np.array([(target[0] - dish[0] + 180.0) % 360.0 - 180.0, target[1] - dish[1]])
        dish = dish + np.clip(step, -rate_deg_s, rate_deg_s)
        dish[0] %= 360.0
    return cmds


@pytest.fixture(scope="module")
def keyhole_stream(iss):
    """Gpredict's commands through the culmination of the ISS keyhole pass (max el 85.7 deg)."""
    _, p, _ = iss
    la = p.look(np.array([p.tca_s - 120.0 - p.aos_s]))
    return gpredict_stream(p.satellite, STATION, p.tca_s - 120.0, p.tca_s + 60.0,
                           (float(la.azimuth_deg[0]), float(la.elevation_deg[0])))


def test_gpredicts_leading_commands_are_on_the_track_though_degrees_off_the_satellite(iss, keyhole_stream):
    _, p, ident = iss
    cmds = keyhole_stream
    near_tca = [c for c in cmds if abs(c.t_s - p.tca_s) < 30.0]
    assert len(near_tca) >= 4, [c.t_s - p.tca_s for c in cmds]
    los = _los_of(ident, p.satellite)
    t = np.array([c.t_s for c in cmds])
    b = orbit.frames.enu_from_azimuth_elevation(np.array([c.azimuth_deg for c in cmds]),
                                                np.array([c.elevation_deg for c in cmds]))
    instant = pointing_error_deg(los(t)[0], b)
    res, off = track_residual(los, t, b)
    assert np.median(instant) > 2.0                     # the old test (1 deg at the instant) fails them
    assert np.all(res[0] < 0.05) and np.all(off[0] > 0.0), (res, off)   # on the track, ahead


def test_a_leading_stream_identifies_the_pass_among_the_whole_catalogue(catalogue, iss, keyhole_stream):
    _, p, _ = iss
    ident = PassIdentifier(catalogue, STATION)                     # 8,109 satellites
    got = None
    for c in keyhole_stream[:2]:
        got = ident.add(c)
    assert got is not None and got.satellite.norad_id == 25544 and got.residual_deg < 0.05
    assert got.pass_.aos_s == pytest.approx(p.aos_s, abs=0.1) and got.offset_s > 0.0
    assert "to its track over 2 commands" in got.describe() and "s ahead" in got.describe()


def test_docked_objects_share_the_track_and_the_freshest_elements_are_chosen(catalogue, iss):
    """NAUKA and the crew vehicles docked to the ISS lie on its track within 0.04 deg, their two-week
    old elements about 10 s ahead of the station's own (fresh) ones: a leading stream matches all;
    the ISS (ZARYA) elements are taken, and the identification says why."""
    _, p, _ = iss
    z = next(s for s in catalogue.satellites if s.norad_id == 25544)
    la = p.look(np.array([p.tca_s - 56.0 - p.aos_s]))
    cmds = gpredict_stream(z, STATION, p.tca_s - 50.0, p.tca_s, (float(la.azimuth_deg[0]), float(la.elevation_deg[0])))
    ident = PassIdentifier(catalogue, STATION)
    got = None
    for c in cmds[:2]:
        got = ident.add(c)
    assert got is not None and got.satellite.norad_id == 25544 and got.same_track >= 1
    assert "more on this track within the threshold: the freshest elements chosen" in got.describe()


@pytest.fixture
def proxy_on_the_iss(tmp_path, iss):
    """A proxy (the simulator as its rotator) driving the ISS pass, as far as set_pos can tell."""
    from hardware.drivers import open_rotator
    from hardware.proxy import Proxy, ProxyLog, ProxyOptions
    from hardware.simulator import RotatorModel, RotctldServer
    from planner.limits import load_mount
    cat, p, _ = iss
    clock = SimClock(p.tca_s - 120.0)
    model = RotatorModel([4.0, 4.0], [10.0, 10.0], start_deg=(100.0, 45.0))
    sim = RotctldServer(model, travel_deg=(-180.0, 540.0, 0.0, 90.0))
    rot = open_rotator(f"rotctld://127.0.0.1:{sim.port}", mount=load_mount("azel-4dps"), timeout_s=2.0)
    log = ProxyLog(tmp_path / "proxy.log", clock)
    proxy = Proxy(rot, load_mount("azel-4dps"), cat.satellites, STATION, clock=clock, log=log,
                  options=ProxyOptions(identify=False))
    proxy.current = Identification(p.satellite, p, 0.0, 2, "matched")
    proxy.state = "tracking"
    try:
        yield proxy, clock, log, p
    finally:
        proxy.shutdown()
        rot.close()
        sim.close()
        log.close()


def test_the_proxy_absorbs_gpredicts_stream_through_the_culmination_and_says_the_residual(
        proxy_on_the_iss, keyhole_stream):
    proxy, clock, log, p = proxy_on_the_iss
    for c in keyhole_stream:
        clock.t = c.t_s
        assert proxy._consistent(c), (c.t_s - p.tca_s, proxy._consistent(c).text)
        proxy.set_pos(c.azimuth_deg, c.elevation_deg)
    assert proxy.state == "tracking" and not log.of("switch")
    absorbed = log.of("absorbed")
    assert len(absorbed) == len(keyhole_stream)
    assert all("on the ISS (ZARYA) pass" in x and "deg from its track, nearest" in x and "s ahead" in x
               for x in absorbed), absorbed


def test_pointing_by_hand_ends_the_drive_in_two_commands_and_says_how_far_off(proxy_on_the_iss):
    proxy, clock, log, p = proxy_on_the_iss
    t = p.tca_s - 60.0
    la = p.look(np.array([t - p.aos_s]))
    az = round((float(la.azimuth_deg[0]) + 20.0) % 360.0, 2)
    for k in range(2):
        clock.t = t + k
        fit = proxy._consistent(ClientCommand(clock.t, az, 30.0))
        assert not fit and "deg from its track" in fit.text
        proxy.set_pos(az, 30.0)
    assert proxy.state == "pass-through"
    assert "1 in a row" in log.of("absorbed")[-1] and "more than 1 deg" in log.of("absorbed")[-1]
    sw = log.of("switch")
    assert len(sw) == 1 and "2 commands in a row off the ISS (ZARYA) pass" in sw[0] and "deg from its track" in sw[0]


def test_gpredict_switching_to_another_satellite_ends_the_drive_in_two_commands(catalogue, proxy_on_the_iss):
    proxy, clock, log, p = proxy_on_the_iss
    t = p.tca_s - 60.0
    ident = PassIdentifier(catalogue, STATION)
    u = ident.predicted_los(np.array([t, t + 60.0]))
    up = [k for k in range(len(catalogue.satellites)) if np.all(u[k, :, 2] > np.sin(np.radians(20.0)))
          and catalogue.satellites[k].norad_id != 25544 and ident.pass_at(catalogue.satellites[k], t) is not None]
    cmds = gpredict_stream(catalogue.satellites[up[0]], STATION, t, t + 30.0, (0.0, 10.0))
    assert len(cmds) >= 2
    for c in cmds[:2]:
        clock.t = c.t_s
        assert proxy.identifier.fit(p.satellite, c).residual_deg > 3.0
        proxy.set_pos(c.azimuth_deg, c.elevation_deg)
    assert proxy.state == "pass-through" and len(log.of("switch")) == 1


# ---- against real Hamlib: rotctld -m 1 behind the proxy, the Gpredict-like client in front ---------

def _gpredict_client(port, satellite, clock, until_s, out, elements):
    import subprocess
    import sys
    import time
    from pathlib import Path
    here = Path(__file__).resolve().parent
    args = [sys.executable, str(here / "rotctl_client.py"), "--mode", "gpredict", "--port", str(port),
            "--satellite", satellite, "--elements", str(elements), "--now", orbit.isoformat(clock.now(), 3),
            "--anchor", repr(time.time()), "--cycle", "1", "--threshold", "5",
            "--until", orbit.isoformat(until_s, 3), "--out", str(out)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.xdist_group("rotctld-1x")     # its own worker: 140 s of real time, mostly waiting (tests/conftest.py)
def test_gpredict_keeps_the_drive_through_the_keyhole_culmination_then_a_switch_ends_it(tmp_path, catalogue):
    """rotctld -m 1 (real time) behind the proxy, identification among the whole catalogue: the
    Gpredict-like client from 50 s before the culmination of the ISS keyhole pass to 25 s after
    it; every command it sends once the pass is identified is absorbed as on the pass, none
    ends the drive. Then it switches to another satellite up at the time: the drive ends within
    its first three commands and that satellite is identified."""
    import json
    import socket
    import time

    from conftest import CATALOGUE

    from hardware.clocks import RehearsalClock
    from hardware.drivers import open_rotator
    from hardware.proxy import Proxy, ProxyLog, ProxyOptions
    from hardware.rotctl_protocol import RotctlServer
    from planner import load_solvers
    from planner.limits import load_mount
    from planner.plan import PlanOptions

    from hamlib_peers import Rotctld

    _, p = bundled_pass()
    t_start = p.tca_s - 50.0
    la = p.look(np.array([t_start - 6.0 - p.aos_s]))                # the dish where the ISS was 6 s before
    dummy = Rotctld(1)
    procs, srv, rot, log, proxy = [], None, None, None, None
    try:
        with socket.create_connection(("127.0.0.1", dummy.port), timeout=2) as s:
            s.sendall(f"P {float(la.azimuth_deg[0]) % 360.0:.2f} {float(la.elevation_deg[0]):.2f}\n".encode())
            deadline = time.monotonic() + 90.0            # 6 deg/s: at most 60 s to get there
            f = s.makefile("rb")
            f.readline()
            while time.monotonic() < deadline:
                s.sendall(b"p\n")
                got = (float(f.readline()), float(f.readline()))
                if abs(got[0] - float(la.azimuth_deg[0]) % 360.0) < 0.1 and abs(got[1] - float(la.elevation_deg[0])) < 0.1:
                    break
                time.sleep(0.2)
            else:
                pytest.fail(f"rotctld -m 1 did not reach the start in 90 s: {got}")
        load_solvers()
        clock = RehearsalClock(t_start, speedup=1.0, anchor_unix_s=time.time())
        mount = load_mount("azel-4dps")
        rot = open_rotator(f"rotctld://127.0.0.1:{dummy.port}", mount=mount, clock=clock.now, timeout_s=2.0)
        log = ProxyLog(tmp_path / "proxy.log", clock)
        proxy = Proxy(rot, mount, catalogue.satellites, STATION, clock=clock, log=log,
                      options=ProxyOptions(plan_options=PlanOptions(solver="convex")), track_dir=tmp_path)
        srv = RotctlServer(proxy.session_for, on_disconnect=proxy.on_disconnect)
        out1 = tmp_path / "gpredict.iss.json"
        procs.append(_gpredict_client(srv.port, "25544", clock, p.tca_s + 25.0, out1, CATALOGUE))
        text, _ = procs[0].communicate(timeout=180)
        assert procs[0].returncode == 0, text
        sent = json.loads(out1.read_text())["sent"]
        ident = log.of("identified")
        assert len(ident) == 1 and "ISS (ZARYA) (NORAD 25544)" in ident[0] and "to its track" in ident[0], ident
        assert log.of("drive"), log.of("drive")                       # the plan drove the dish
        assert not log.of("switch") and not log.of("end-drive"), (log.of("switch"), log.of("end-drive"))
        absorbed = log.of("absorbed")
        assert not [x for x in absorbed if "off the" in x], absorbed
        on = {x.split(":")[0] for x in absorbed if "on the ISS (ZARYA) pass" in x}
        at_tca = [c for c in sent if abs(c[0] - p.tca_s) <= 20.0 and f"P {c[1]:.2f} {c[2]:.2f}" in on]
        assert len(at_tca) >= 3, (sent, absorbed)             # Gpredict spoke through the culmination: kept
        # the switch: another satellite up now, Gpredict-like commands for it
        now = clock.now()
        u = proxy.identifier.predicted_los(np.array([now, now + 20.0]))
        other = next(s for k, s in enumerate(catalogue.satellites) if np.all(u[k, :, 2] > np.sin(np.radians(25.0)))
                     and s.norad_id != 25544 and proxy.identifier.pass_at(s, now) is not None)
        n_before = len(log.of("absorbed"))
        out2 = tmp_path / "gpredict.other.json"
        procs.append(_gpredict_client(srv.port, str(other.norad_id), clock, now + 10.0, out2, CATALOGUE))
        text, _ = procs[1].communicate(timeout=60)
        assert procs[1].returncode == 0, text
        sent2 = json.loads(out2.read_text())["sent"]
        sw = log.of("switch")
        assert len(sw) == 1 and "deg from its track" in sw[0], sw
        on_iss = [x for x in log.of("absorbed")[n_before:] if "ISS (ZARYA)" in x]
        assert len(sent2) >= 2 and len(on_iss) <= 2 and all("off the" in x for x in on_iss), on_iss  # within 3
        assert other.name.strip() in log.of("identified")[-1], log.of("identified")
    finally:
        for pr in procs:
            if pr.poll() is None:
                pr.kill()
        if srv is not None:
            srv.close()
        if proxy is not None:
            proxy.shutdown()
        if rot is not None:
            rot.close()
        if log is not None:
            log.close()
        dummy.stop()
