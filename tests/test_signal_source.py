"""Received-signal sources (hardware.signal_source): file://, udp://, sim://, their errors and silence."""

import math
import re
import socket
from pathlib import Path

import numpy as np
import pytest

import orbit
from hardware.clocks import SimClock
from hardware.link import K_BOLTZMANN, LINK_PRESETS
from hardware.signal_source import (
    UNIX_J2000_S,
    FileSignal,
    SignalFormatError,
    SignalSilentError,
    SignalURLError,
    SimSignal,
    UdpSignal,
    open_signal,
    parse_line,
    sim_options,
    truth_offset_text,
    truth_propagator,
)
from planner.limits import load_mount
from planner.mounts import pointing_error_deg

FERSAT = LINK_PRESETS["fersat-x"]
AZEL = load_mount("azel-4dps")
T0 = float(orbit.to_seconds("2023-07-04T15:02:40Z")[0])


@pytest.fixture(scope="module")
def stsat3(catalogue):
    """STSAT-3 over FER, 2023-07-04 15:02-15:15 UTC: a 600 km sun-synchronous pass to 69 deg."""
    return orbit.find_passes(catalogue.select(["39422"]), orbit.PRESET_STATIONS["fer-zagreb"],
                             "2023-07-04T14:55Z", "2023-07-04T15:30Z", 0.0)[0]


def test_lines_parse_unix_and_iso_times_and_skip_comments():
    assert parse_line("1688482960.5 -120.25", where="x") == (pytest.approx(1688482960.5 - UNIX_J2000_S), -120.25)
    t, p = parse_line("2023-07-04T15:02:40Z  -99.5  # a comment", where="x")
    assert t == pytest.approx(T0) and p == -99.5
    assert parse_line("   # only a comment", where="x") is None and parse_line("", where="x") is None


@pytest.mark.parametrize("line, fragment", [
    ("1688482960.5", "has 1 field(s), expected '<ISO-8601 UTC or Unix seconds> <power dB>'"),
    ("1688482960.5 -120 7", "has 3 field(s)"),
    ("yesterday -120", "time 'yesterday' is neither Unix seconds nor ISO 8601 UTC"),
    ("1688482960.5 loud", "'loud' is not a finite number"),
    ("1688482960.5 nan", "'nan' is not a finite number"),
])
def test_malformed_lines_name_the_place_the_value_and_the_expectation(line, fragment):
    with pytest.raises(SignalFormatError, match="line 7") as exc:
        parse_line(line, where="signal file://x line 7")
    assert fragment in str(exc.value)


def test_file_replays_against_the_clock_in_time_order(tmp_path):
    path = tmp_path / "power.txt"
    path.write_text("# recorded\n" + "\n".join(f"{T0 + k * 0.5 + UNIX_J2000_S:.3f} {-120 - k:.1f}" for k in (3, 0, 1, 2))
                    + "\n")
    clock = SimClock(T0 - 1.0)
    src = open_signal(f"file://{path}", clock=clock)
    assert isinstance(src, FileSignal) and src.span_s == pytest.approx((T0, T0 + 1.5))
    assert len(src.samples(-math.inf)) == 0                      # nothing yet: its time has not come
    clock.t = T0 + 0.75
    got = src.samples(-math.inf)
    assert np.allclose(got.time_s, [T0, T0 + 0.5]) and np.allclose(got.power_db, [-120, -121])
    clock.t = T0 + 10
    rest = src.samples(float(got.time_s[-1]))
    assert np.allclose(rest.power_db, [-122, -123])
    assert src.silent_for_s() == pytest.approx(8.5)
    with pytest.raises(SignalSilentError, match=r"no sample for 8.5 s \(more than 5 s\)"):
        src.check_alive(None, 5.0)
    src.check_alive(None, 9.0)


def test_file_errors_name_the_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(f"{T0 + UNIX_J2000_S} -120\n{T0 + UNIX_J2000_S + 1} -120 dB\n")
    with pytest.raises(SignalFormatError, match=r"bad.txt line 2: .* has 3 field\(s\)"):
        open_signal(f"file://{path}", clock=SimClock(T0))
    with pytest.raises(SignalURLError, match="no such file"):
        open_signal(f"file://{tmp_path / 'none.txt'}", clock=SimClock(T0))
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(SignalFormatError, match="no sample lines"):
        open_signal(f"file://{tmp_path / 'empty.txt'}", clock=SimClock(T0))


@pytest.mark.realtime           # a live loopback socket
def test_udp_takes_datagrams_of_lines_without_blocking_and_reports_silence():
    clock = SimClock(T0)
    src = open_signal("udp://127.0.0.1:0", clock=clock)
    assert isinstance(src, UdpSignal) and src.port > 0 and src.url == f"udp://127.0.0.1:{src.port}"
    try:
        assert len(src.samples(-math.inf)) == 0                  # nothing sent: returns at once
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(f"{T0 + UNIX_J2000_S + 0.02:.3f} -101.5\n{T0 + UNIX_J2000_S:.3f} -101.0\n".encode(),
                      ("127.0.0.1", src.port))
            tx.sendto(b"2023-07-04T15:02:40.04Z -102.0", ("127.0.0.1", src.port))
            got = _wait_for(src, 3)
            assert np.allclose(got.time_s - T0, [0.0, 0.02, 0.04], atol=1e-6)
            assert np.allclose(got.power_db, [-101.0, -101.5, -102.0])
            # a stray sender mid-pass: its lines are skipped and said, the good lines beside them kept
            said: list[str] = []
            src.on_malformed = said.append
            tx.sendto(f"15:02 -100\n{T0 + UNIX_J2000_S + 0.06:.3f} -103.0\n".encode(), ("127.0.0.1", src.port))
            got = _wait_for(src, 1)
            assert np.allclose(got.time_s - T0, [0.06], atol=1e-6) and src.malformed == 1
            assert len(said) == 1 and said[0].startswith(f"signal udp://127.0.0.1:{src.port} datagram 3: time '15:02'")
            assert "skipped, the pass goes on (1 malformed line(s) so far" in said[0]
            tx.sendto(b"hello world\n", ("127.0.0.1", src.port))
            tx.sendto(b"x\n", ("127.0.0.1", src.port))
            _wait_malformed(src, 3)
            assert len(said) == 1                   # within the minute: counted, not said again
            clock.t = T0 + 61.0
            tx.sendto(b"1 2 3\n", ("127.0.0.1", src.port))
            _wait_malformed(src, 4)
            assert len(said) == 2 and "(4 malformed line(s) so far (2 more since the last said)" in said[1]
        clock.t = T0 + 73.0
        with pytest.raises(SignalSilentError, match="no sample for 72.9 s"):
            src.check_alive(None, 10.0)
    finally:
        src.close()


def _wait_malformed(src, n, tries=200):
    import time
    for _ in range(tries):                      # bounded, never a hang
        assert len(src.samples(-math.inf)) == 0
        if src.malformed >= n:
            return
        time.sleep(0.005)
    raise AssertionError(f"{src.malformed} malformed lines seen, expected {n}")


def _wait_for(src, n, tries=200):
    import time
    out = []
    for _ in range(tries):                      # loopback delivery is immediate; bounded, never a hang
        got = src.samples(-math.inf)
        out.extend(zip(got.time_s, got.power_db))
        if len(out) >= n:
            break
        time.sleep(0.005)
    t, p = (np.array(x) for x in zip(*out)) if out else (np.empty(0), np.empty(0))
    from hardware.signal_source import Samples
    return Samples(t, p)


@pytest.mark.parametrize("url, fragment", [
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("udp://127.0.0.1:notaport", "expected udp://HOST:PORT"),
    ("tcp://127.0.0.1:5005", "scheme 'tcp', expected sim, udp or file"),
    ("127.0.0.1:5005", "expected sim://..., udp://127.0.0.1:PORT or file://PATH"),
    ("file://", "expected file://PATH"),
    ("sim://?bias=0.1", "bias='0.1', expected AZ,EL in degrees (two numbers)"),
    ("sim://?cn0=loud", "cn0='loud' is not a number"),
    ("sim://?noise=3", "unknown key 'noise', expected one of truth, along, cross, bias, cn0, rate, seed"),
    ("sim://?cn0=70&cn0=60", "cn0 is given twice"),
    ("sim://?rate=0", "rate='0', expected samples per second > 0"),
    ("sim://?seed=-1", "seed='-1', expected a whole number"),
    ("sim://host", "expected sim://?truth=FILE&bias=AZ,EL&cn0=DBHZ"),
])
def test_malformed_urls_say_what_they_expected(url, fragment):
    with pytest.raises(SignalURLError) as exc:
        open_signal(url, clock=SimClock(T0), pass_=object(), mount=AZEL, link=FERSAT, pointing=lambda t: t)
    assert fragment in str(exc.value)


def test_sim_needs_the_pass_mount_link_and_pointing():
    with pytest.raises(SignalURLError, match="needs pass_, pointing"):
        open_signal("sim://", clock=SimClock(T0), mount=AZEL, link=FERSAT)


def test_sim_query_defaults_and_values():
    assert sim_options("sim://") == {"truth": None, "along_s": 0.0, "cross_km": 0.0, "bias_deg": (0.0, 0.0),
                                     "cn0_dbhz": None, "rate_hz": 50.0, "seed": 0}
    o = sim_options("sim://?along=1.5&cross=-1&bias=0.15,-0.05&cn0=71&rate=20&seed=4")
    assert o["along_s"] == 1.5 and o["cross_km"] == -1.0 and o["bias_deg"] == (0.15, -0.05)
    assert (o["cn0_dbhz"], o["rate_hz"], o["seed"]) == (71.0, 20.0, 4)


def _tle_text(*norad_ids):
    """The three-line entries of the bundled 2023 catalogue for these NORAD ids."""
    lines = (Path(__file__).parent / "data" / "celestrak-active-2023-07-04.tle").read_text().splitlines()
    out = []
    for k in range(0, len(lines) - 2, 3):
        if lines[k + 1][2:7].strip() in {str(n) for n in norad_ids}:
            out += lines[k:k + 3]
    return "\n".join(out) + "\n"


def test_truth_file_takes_the_same_satellite_or_refuses(stsat3, tmp_path):
    two = tmp_path / "two.tle"
    two.write_text(_tle_text(43249, 40014))
    with pytest.raises(SignalURLError, match=r"no elements of the plan's satellite STSAT-3 \(NORAD 39422\) among "
                                             r"its 2 set\(s\)"):
        truth_propagator(stsat3, {"truth": str(two)})
    other = tmp_path / "other.tle"        # a cold trial: one set of another satellite was flown without a word
    other.write_text(_tle_text(43249))
    with pytest.raises(SignalURLError, match=r"among its 1 set\(s\) \(.*\(43249\)\); expected that satellite's"):
        truth_propagator(stsat3, {"truth": str(other)})
    with pytest.raises(SignalURLError, match=r"truth=.*nope.tle: .*expected an elements file of the plan's satellite"):
        truth_propagator(stsat3, {"truth": str(tmp_path / "nope.tle")})      # (was a traceback in the simulator)
    one = tmp_path / "one.tle"
    one.write_text(_tle_text(39422))
    prop = truth_propagator(stsat3, {"truth": str(one), "along_s": 2.0})
    t = np.array([stsat3.tca_s])
    assert np.allclose(prop.state_teme(t).r_teme_km, stsat3.propagator.state_teme(t + 2.0).r_teme_km)
    # the simulator's first line says how far the truth is: 2 s along track, said as about 2 s
    text = truth_offset_text(stsat3, prop)
    m = re.fullmatch(r"the truth is (\d+\.\d+) deg from the plan's line of sight at culmination, about "
                     r"(\d+\.\d) s of its motion", text)
    assert m is not None and 0.3 < float(m[1]) < 1.5 and abs(float(m[2]) - 2.0) <= 0.15, text
    assert "is 0.000 deg" in truth_offset_text(stsat3, truth_propagator(stsat3, {"truth": str(one)}))


def test_sim_receiver_follows_the_link_budget_at_the_true_error(stsat3):
    """On the satellite, the reading is the budget's power at the true range within the meter's noise; the
    beam pattern at the true error (a 0.5 deg bias, the dish on the plan) costs 12 (0.5 / theta3)^2 dB
    less; the C/N0 the query sets moves the carrier; below the horizon only the noise floor remains."""
    t = stsat3.tca_s + np.arange(0.0, 2.0, 0.02)
    q = AZEL.inverse(stsat3.look(t - stsat3.aos_s).los_enu)
    sim = SimSignal(stsat3, AZEL, FERSAT, lambda tt: q, SimClock(T0), seed=3)
    la = stsat3.look(t - stsat3.aos_s)
    budget = FERSAT.received_power_dbw(la.range_km, 0.0)
    p = sim.power_at(t, q)
    sigma = 4.343 * math.sqrt(2.0 / 10 ** ((sim.cn0_dbhz - 10 * math.log10(50.0)) / 10))
    assert abs(np.mean(p - budget)) < 4 * sigma / math.sqrt(t.size) + 1e-4
    assert np.std(p - budget) == pytest.approx(sigma, rel=0.25)
    assert sim.noise_floor_dbw == pytest.approx(10 * math.log10(K_BOLTZMANN * FERSAT.noise_temperature_k * 50.0))
    off = SimSignal(stsat3, AZEL, FERSAT, lambda tt: q, SimClock(T0), bias_deg=(0.0, 0.5), seed=3)
    err = off.true_error_deg(t, q)
    assert np.allclose(err, 0.5, atol=1e-6)
    assert np.mean(off.power_at(t, q) - budget) == pytest.approx(-12 * (0.5 / FERSAT.beamwidth_deg) ** 2, abs=0.01)
    low = SimSignal(stsat3, AZEL, FERSAT, lambda tt: q, SimClock(T0), cn0_dbhz=sim.cn0_dbhz - 10.0, seed=3)
    assert np.mean(low.power_at(t, q) - budget) == pytest.approx(-10.0, abs=0.02)
    # an hour later the satellite is below the horizon: noise alone, exponential readings about the floor
    later = t + 3600.0
    noise = sim.power_at(later, AZEL.inverse(np.tile([0.0, 1.0, 0.0], (t.size, 1))))
    assert abs(np.mean(10 ** ((noise - sim.noise_floor_dbw) / 10)) - 1.0) < 4 / math.sqrt(t.size)


def test_sim_truth_is_the_displaced_orbit_and_samples_follow_the_clock(stsat3):
    clock = SimClock(stsat3.tca_s)
    seen = []

    def pointing(tt):
        seen.append(tt)
        return AZEL.inverse(stsat3.look(tt - stsat3.aos_s).los_enu)

    src = open_signal("sim://?along=1&cross=1&seed=2", clock=clock, pass_=stsat3, mount=AZEL, link=FERSAT,
                      pointing=pointing)
    assert isinstance(src, SimSignal)
    clock.t += 1.0
    got = src.samples(-math.inf)
    assert np.allclose(np.diff(got.time_s), 0.02) and got.time_s[-1] == pytest.approx(clock.t)
    assert got.time_s[0] == pytest.approx(stsat3.tca_s, abs=0.021)
    assert np.array_equal(seen[-1], got.time_s)
    clock.t += 0.5
    more = src.samples(float(got.time_s[-1]))
    assert len(more) == 25 and more.time_s[0] == pytest.approx(got.time_s[-1] + 0.02)
    # one second ahead along track and a kilometre across: the plan's pointing is off by about the
    # satellite's inertial travel in a second seen from ~600 km, not the look angle a second later
    la = src.truth_look(more.time_s)
    planned = stsat3.look(more.time_s - stsat3.aos_s)
    err = pointing_error_deg(la.los_enu, planned.los_enu)
    assert np.all((err > 0.3) & (err < 1.0))
