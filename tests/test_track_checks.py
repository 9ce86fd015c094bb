"""track-pass against real Hamlib 4.5.4 (``rotctld -m 1 -vvvvv``): every refusal before motion
leaves the rotator untouched (no ``rot_set_position called`` in rotctld's own log), every failure
has its exit code, its message and its log rows; rehearsal (``--now``) runs 2023 plans today.
"""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hardware.cli import main as track_main
from hardware.session import TrackOptions

from hamlib_peers import Rotctld
from live_plans import fast_mount, write_plan

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
START = "2023-07-05T04:00:00Z"


@pytest.fixture(scope="module")
def dummy(tmp_path_factory):
    """One Hamlib dummy for the refusal tests (each asserts the set_position count is unchanged)."""
    log = tmp_path_factory.mktemp("rotctld") / "rotctld.log"
    peer = Rotctld(1, log=log)
    yield peer
    peer.stop()


@pytest.fixture
def fresh_dummy(tmp_path):
    peer = Rotctld(1, log=tmp_path / "rotctld.log")
    yield peer
    peer.stop()


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _refused(dummy, argv, capsys, *expected):
    before = dummy.set_position_calls()
    capsys.readouterr()
    code = track_main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    for text in expected:
        assert text in err, err
    assert dummy.set_position_calls() == before, "a refusal sent a position"
    return err


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_pass_that_is_over_is_refused_naming_los_and_age(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}"], capsys,
             "the pass is over: LOS was 2023-07-05T04:00:06Z", "days ago", "--now")
    assert not list(tmp_path.glob("*.track*.csv"))             # no log of a run that never started


@pytest.mark.hamlib
@pytest.mark.realtime
def test_too_late_to_preposition_says_slew_and_time_left(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (60.0, 30.0), (0.2, 0.1), 6)
    err = _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now",
                           "2023-07-05T03:59:55Z"], capsys, "too late to pre-position", "needs", "are left", "--late")
    need = float(err.split("needs ")[1].split(" s")[0])
    left = float(err.split("to settle), ")[1].split(" s are left")[0])
    assert 15.0 < need < 30.0                                    # 60 deg at 4 deg/s, plus ramps and settling
    assert 3.0 < left < 5.1


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_plan_for_another_mount_type_is_refused(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (10.0, 20.0), (0.2, 0.1), 6, mount="cgc-type1-xy")
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T03:58:00Z"],
             capsys, "for an xy mount", "takes azimuth and elevation", "[protocol]")
    # --mount with the preset itself (no [protocol] table): the message shows the table to add
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T03:58:00Z",
                     "--mount", "cgc-type1-xy"], capsys,
             'a mount file with a [protocol] table', '[protocol] axes = ["x", "y"], offset_deg = [90.0, 90.0]')


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_plan_outside_the_reported_travel_is_refused(dummy, tmp_path, capsys):
    # azel-4dps travels to 540 deg; the dummy reports -180..450 in \dump_state
    plan = write_plan(tmp_path, START, (446.0, 20.0), (1.0, 0.0), 8)
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T03:55:00Z"],
             capsys, "leaves the rotator's travel", "row 7", "azimuth 451.000", "-180..450", "dump_state")


@pytest.mark.realtime
def test_bad_columns_are_refused_before_the_rotator_is_opened(tmp_path, capsys):
    from hamlib_peers import free_port
    port = free_port()                      # nobody listens: opening the rotator would be exit 4
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    lines = plan.read_text().splitlines()
    for row, col, value, message in [(3, 0, "2023-07-05T04:00:0x", "time_utc is '2023-07-05T04:00:0x'"),
                                      (4, 0, "2023-07-05T04:00:09.000Z", "time_utc 2023-07-05T04:00:09.000Z is"),
                                      (5, -1, "nan", "planned_error_deg is nan"),
                                      (6, -4, "nan", "target_azimuth_deg is nan"),
                                      (6, -2, "91", "target_geometric_elevation_deg is 91.0, expected a finite "
                                                    "number within -90..90"),
                                      (7, 2, "nan", "azimuth_deg is nan, expected a finite number"),
                                      (7, 6, "inf", "elevation_rate_deg_s is inf")]:
        cells = lines[row - 1].split(",")
        cells[col] = value
        plan.write_text("\n".join(lines[:row - 1] + [",".join(cells)] + lines[row:]) + "\n")
        capsys.readouterr()
        assert track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{port}", "--now", START]) == 2
        err = capsys.readouterr().err
        assert f"row {row}" in err and message in err, err


def test_unknown_url_scheme_is_a_usage_error(tmp_path, capsys):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    assert track_main([str(plan), "--rotator", "rotcltd://127.0.0.1:4533"]) == 2
    assert "unknown scheme 'rotcltd'" in capsys.readouterr().err


@pytest.mark.parametrize("url, message", [
    ("rotctld:/127.0.0.1:4533", "expected rotctld://HOST:PORT"),         # was: connected to the default host/port
    ("rotctld://127.0.0.1:45x3", "port '45x3', expected an integer 1..65535"),
    ("rotctld://127.0.0.1:99999", "port '99999'"),
    ("rotctld://127.0.0.1:4533?timeout=3", "unknown option timeout; rotctld:// takes no options"),
    ("gs232b:///dev/ttyUSB0?buad=9600", "unknown option buad; gs232b:// takes baud"),   # was: ignored
    ("gs232b:///dev/ttyUSB0?baud=96OO", "baud='96OO', expected a positive integer"),
    ("rot2prog://ttyUSB0", "expected rot2prog:///dev/PORT"),
])
def test_a_mistyped_rotator_url_is_a_usage_error_naming_it(tmp_path, capsys, url, message):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    assert track_main([str(plan), "--rotator", url, "--now", START]) == 2
    err = capsys.readouterr().err
    assert f"usage: rotator URL {url!r}: {message}" in err, err
    assert not list(tmp_path.glob("*.track*.csv"))


@pytest.mark.hamlib
@pytest.mark.realtime
def test_mount_option_when_the_sidecar_is_missing_and_a_wrong_one(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    plan.with_name("TEST.plan.json").unlink()
    url = f"rotctld://127.0.0.1:{dummy.port}"
    _refused(dummy, [str(plan), "--rotator", url], capsys, "no mount given", "--mount")
    # with --mount it reads; the pass is then refused for being over (nothing sent either way)
    _refused(dummy, [str(plan), "--rotator", url, "--mount", "azel-4dps"], capsys, "LOS was")
    xy = write_plan(tmp_path / "xy", START, (10.0, 20.0), (0.2, 0.1), 6, mount="cgc-type1-xy")
    _refused(dummy, [str(xy), "--rotator", url, "--mount", "azel-4dps"], capsys,
             "planned for an xy mount", "--mount azel-4dps is an azel mount")


@pytest.mark.hamlib
@pytest.mark.realtime
def test_an_existing_log_is_never_overwritten(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    old = tmp_path / "TEST.track.csv"
    old.write_text("an earlier run\n")
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--log", str(old)], capsys,
             "exists and is never overwritten")
    assert old.read_text() == "an earlier run\n"


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
def test_rehearsal_tracks_a_2023_plan_on_the_real_dummy_and_logs_times(fresh_dummy, tmp_path, capsys):
    # 1 Hz commands (the dummy restarts its motion on every set_pos: at 10 Hz it barely moves)
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.1, 0.05), 6, rate_hz=1.0)
    (tmp_path / "TEST.track.csv").write_text("an earlier run\n")
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T03:59:54Z", "--lead", "3"])
    cap = capsys.readouterr()
    assert code == 0, cap.err + cap.out
    assert "pass tracked; measured worst error" in cap.out and "0.0 s above the follow tolerance" in cap.out
    assert "0 rows without a read-back" in cap.out
    assert (tmp_path / "TEST.track.csv").read_text() == "an earlier run\n"
    rows = _rows(tmp_path / "TEST.track-2.csv")
    events = [r["event"] for r in rows]
    assert events[0] == "preposition" and "arrived" in events and events[-1] == "stop"
    track = [r for r in rows if r["event"] == "track"]
    assert len(track) == 7 and all(r["sent_utc"] and r["readback_utc"] for r in track)
    for r in track:                   # on time (rehearsal clock): read back, then the row's command sent
        assert r["sent_utc"][:19] == r["time_utc"][:19] and r["sent_utc"] >= r["readback_utc"] >= r["time_utc"]
    assert "error budget: planned max 0.000 deg + quantisation 0.007 deg" in cap.err
    assert fresh_dummy.set_position_calls() == 1 + 7


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_rotator_that_does_not_arrive_in_time_fails_with_its_own_code(fresh_dummy, tmp_path, capsys):
    # the mount file claims 30 deg/s, the dummy turns at 6 deg/s: the check allows it, the arrival fails
    plan = write_plan(tmp_path, START, (90.0, 45.0), (0.2, 0.1), 6, mount=fast_mount())
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T03:59:53Z", "--lead", "1"])
    cap = capsys.readouterr()
    assert code == 5, cap.err + cap.out
    assert "did not arrive" in cap.out and "from the first setpoint (90.00, 45.00) deg" in cap.out
    events = [r["event"] for r in _rows(tmp_path / "TEST.track.csv")]
    assert events[0] == "preposition" and "not-arrived" in events and events[-1] == "stop"
    assert "track" not in events
    assert "dummy_rot_stop called" in fresh_dummy.log_text()


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_rotator_that_does_not_follow_is_stopped(fresh_dummy, tmp_path, capsys):
    # a mount file that claims 30 deg/s and a plan at 9 deg/s: the dummy turns at 6 deg/s
    plan = write_plan(tmp_path, START, (2.0, 3.0), (9.0, 0.0), 20, rate_hz=10.0, mount=fast_mount())
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T03:59:56Z", "--lead", "2", "--follow-window", "1.5"])
    cap = capsys.readouterr()
    assert code == 3, cap.err + cap.out
    assert "does not follow" in cap.out and "above the tolerance 0.26 deg" in cap.out
    assert "tracked" not in cap.out.replace("not tracked", "")
    # two durations, each named: the stretch in a row that stopped it, and the run's total (before:
    # "above the tolerance for 3.0 s since t=559.8 s" and "3.3 s above tolerance", unexplained)
    in_a_row = float(cap.out.split("in every read-back for ")[1].split(" s in a row, since the first of them")[0])
    in_all = float(cap.out.split(" s above the follow tolerance in all (planned error + quantisation + margin; a read-back "
                                     "above it counts from the one before)")[0]
                   .rsplit(", ", 1)[1])
    assert 1.5 <= in_a_row <= in_all, cap.out
    rows = _rows(tmp_path / "TEST.track.csv")
    assert [r["event"] for r in rows][-2:] == ["not-following", "stop"]
    # stopped within seconds, not at LOS: after the drift recoveries from the moving state it tries first
    # (each a follow window), none of which brought it back within the plan's tolerance
    n = sum(r["event"] == "drifted" for r in rows)
    assert n <= TrackOptions.max_recoveries and float(rows[-2]["t_s"]) < 6.0 + n * 4.0


@pytest.mark.parametrize("sig, code, said", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                             (signal.SIGHUP, 129, "hung up (SIGHUP)")])
@pytest.mark.hamlib
@pytest.mark.realtime
def test_sigterm_stops_parks_and_logs_like_ctrl_c(fresh_dummy, tmp_path, sig, code, said):
    """SIGTERM (systemd, kill) and SIGHUP (the ssh session closed; before, it killed the run with
    no stop sent and a log ending on a track row) both stop, park and log."""
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.1, 0.05), 30, rate_hz=1.0)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.cli", str(plan), "--rotator",
                             f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now", "2023-07-05T03:59:53Z", "--lead", "2"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            # a session not under nohup (the suite itself may run under nohup, whose
                            # ignored SIGHUP the child would inherit and rightly keep)
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    log = tmp_path / "TEST.track.csv"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (log.exists() and sum(1 for _ in open(log)) > 5):
        time.sleep(0.1)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == code, err + out
    assert said in out and "park commanded" in out
    events = [r["event"] for r in _rows(log)]
    assert events[-2:] == ["stop", "park"]
    text = fresh_dummy.log_text()
    assert "dummy_rot_stop called" in text and "dummy_rot_park called" in text


@pytest.mark.parametrize("park, said, last", [
    ("20,10", "stop, then park at (20.00, 10.00) deg (--park)", ["stop", "park"]),
    ("none", "stop only (--park none)", ["track", "stop"])])
@pytest.mark.hamlib
@pytest.mark.realtime
def test_park_names_where_a_sigterm_parks_or_only_stops(fresh_dummy, tmp_path, park, said, last):
    """--park A,B commands that position after the stop (not the backend's K); --park none only
    stops; either is said before the run and in the final line."""
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.1, 0.05), 30, rate_hz=1.0)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.cli", str(plan), "--rotator",
                             f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now", "2023-07-05T03:59:53Z", "--lead", "2",
                             "--park", park], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    log = tmp_path / "TEST.track.csv"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (log.exists() and sum(1 for _ in open(log)) > 5):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 143, err + out
    assert f"track-pass: on Ctrl-C, SIGTERM or SIGHUP: {said}" in err, err
    rows = _rows(log)
    assert [r["event"] for r in rows][-2:] == last
    text = fresh_dummy.log_text()
    assert "dummy_rot_stop called" in text and "dummy_rot_park called" not in text
    if park == "none":
        assert "not parked (--park none)" in out
    else:
        assert "parking at (20.00, 10.00) deg" in out
        assert (float(rows[-1]["cmd_azimuth_deg"]), float(rows[-1]["cmd_elevation_deg"])) == (20.0, 10.0)


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_park_outside_the_rotators_travel_or_malformed_is_refused(dummy, tmp_path, capsys):
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.1, 0.05), 6)
    url = f"rotctld://127.0.0.1:{dummy.port}"
    _refused(dummy, [str(plan), "--rotator", url, "--now", "2023-07-05T03:59:30Z", "--park", "500,10"], capsys,
             "--park 500,10: azimuth 500 deg is outside the rotator's travel -180..450 deg (rotctld \\dump_state")
    _refused(dummy, [str(plan), "--rotator", url, "--now", "2023-07-05T03:59:30Z", "--park", "10"], capsys,
             "usage: --park '10': expected 'own', 'none' or the park position's joint angles")
    assert not list(tmp_path.glob("*.track*.csv"))
    help_text = " ".join(subprocess.run([sys.executable, "-m", "hardware.cli", "--help"], cwd=ROOT, capture_output=True,
                                        text=True, env=dict(os.environ, PYTHONPATH=ROOT)).stdout.split())
    assert "--park own|none|A,B[,C]" in help_text and "'own' (default) the rotator's own park" in help_text


@pytest.mark.parametrize("sig, code, said", [(signal.SIGTERM, 0, "SIGTERM: stopping (exit 0)"),
                                             (signal.SIGINT, 130, "Ctrl-C: stopping (exit 130)")])
@pytest.mark.realtime
def test_the_proxy_exits_0_on_sigterm_as_a_service_and_130_on_ctrl_c(tmp_path, sig, code, said):
    """track-pass --serve (the rotctld proxy) exited 143 on SIGTERM, a failure to systemd; now a
    SIGTERM is its clean stop (exit 0, the rotator stopped first), Ctrl-C 130, as --help and the
    README say (SIGHUP reloads: tests/test_proxy_service.py)."""
    from hamlib_peers import free_port
    log = tmp_path / "proxy.log"
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.cli", "--serve", f"127.0.0.1:{free_port()}",
                             "--rotator", "sim://", "--log", str(log), "--now", "2023-07-05T04:00:00Z"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.exists() and "listen" in log.read_text()):
        time.sleep(0.1)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err + out
    text = log.read_text()
    assert said in text and "proxy closed, rotator stopped" in text, text
    assert "Traceback" not in err, err
    help_text = subprocess.run([sys.executable, "-m", "hardware.cli", "--help"], env=env, cwd=ROOT,
                               capture_output=True, text=True).stdout
    assert "exit 0 SIGTERM (a clean stop for systemd), 130 Ctrl-C" in " ".join(help_text.split())
    readme = " ".join(open(os.path.join(ROOT, "README.md")).read().split())
    assert "`track-pass --serve` stops the rotator and exits 0 on SIGTERM, 130 Ctrl-C; SIGHUP reloads" in readme


@pytest.mark.hamlib
@pytest.mark.realtime
def test_an_xy_plan_with_a_protocol_table_is_checked_in_protocol_fields(dummy, tmp_path, capsys):
    """--mount adds the X/Y mount's [protocol] table (x -> azimuth field + 90, y -> elevation field
    + 90): the travel check then runs on the fields, and names the field and its joint."""
    xy = write_plan(tmp_path, START, (10.0, 20.0), (0.1, 0.1), 6, mount="cgc-type1-xy")
    toml = tmp_path / "cgc-on-az-el.toml"
    toml.write_text((__import__("planner").limits.PRESETS / "cgc-type1-xy.toml").read_text()
                    + '\n[protocol]\naxes = ["x", "y"]\noffset_deg = [90.0, 90.0]\nsign = [1, 1]\n')
    _refused(dummy, [str(xy), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--mount", str(toml), "--now",
                     "2023-07-05T03:58:00Z"], capsys,
             "row 2", "elevation field (y) 110.000 deg, outside 0..90")


@pytest.mark.hamlib
@pytest.mark.realtime
def test_rotctld_killed_mid_pass_is_connection_lost_in_the_exit_code_and_the_log(fresh_dummy, tmp_path):
    """rotctld dies while tracking: retries, reconnect attempts, then exit 4; the last log row says so."""
    import threading

    from hardware.clocks import RehearsalClock
    from hardware.drivers import RotctldRotator
    from hardware.session import EXIT_LOST, TrackOptions, TrackSession
    from planner.setpoints import read_setpoints
    table = read_setpoints(write_plan(tmp_path, START, (2.0, 3.0), (0.1, 0.05), 30, rate_hz=1.0))
    rot = RotctldRotator("127.0.0.1", fresh_dummy.port, timeout_s=1.0, axes=table.mount.axes)
    session = TrackSession(table, rot, tmp_path / "lost.csv", clock=RehearsalClock(
        __import__("orbit").to_seconds(["2023-07-05T03:59:56Z"])[0]),
        options=TrackOptions(lead_s=2.0, backoff_s=(0.1, 0.2)))

    def kill_when_tracking():
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and session.result.rows_measured < 3:
            time.sleep(0.05)
        fresh_dummy.proc.kill()
    killer = threading.Thread(target=kill_when_tracking)
    killer.start()
    try:
        res = session.run()
    finally:
        killer.join()
        rot.close()
    assert res.exit_code == EXIT_LOST, res.summary()
    assert "connection lost" in res.reason and "no stop could be sent" in res.reason
    rows = _rows(tmp_path / "lost.csv")
    assert rows[-1]["event"] == "connection-lost" and "track" in [r["event"] for r in rows]
    assert res.rows_logged == len(rows)


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_late_join_that_the_rotator_does_not_follow_is_stopped_within_the_window(fresh_dummy, tmp_path, capsys):
    """--late on the real dummy with a mount file claiming 30 deg/s (the dummy turns at 6): the join
    is read back as the link allows and the run stops within the follow window, not after the whole
    join with no read-back (before: a minute of slew on the bundled pass, found out only after it)."""
    plan = write_plan(tmp_path, START, (300.0, 60.0), (0.5, 0.0), 60, rate_hz=10.0, mount=fast_mount())
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T04:00:05Z", "--late", "--follow-window", "2"])
    cap = capsys.readouterr()
    assert code == 3, cap.err + cap.out
    assert "does not follow" in cap.out
    rows = _rows(tmp_path / "TEST.track.csv")
    events = [r["event"] for r in rows]
    assert events[-2:] == ["not-following", "stop"]
    assert any(r["readback_utc"] for r in rows if r["event"] == "recover")
    # within the window after each drift recovery it tries (none brings it back), not the join's end
    n = events.count("drifted")
    assert n <= TrackOptions.max_recoveries
    assert float(rows[-2]["t_s"]) - float(rows[0]["t_s"]) < 4.0 + n * 3.0


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
def test_a_late_join_read_back_as_it_goes_is_followed_by_the_dummy(fresh_dummy, tmp_path, capsys, monkeypatch):
    """The dummy advances its position when asked for it (get_pos): a join streamed at 10 Hz with
    no read-back left it where it was (80 deg behind after the bundled pass's 75 s join, exit 3);
    read back as the join goes, it follows and the pass is tracked. The late start is said when
    the join starts (before: only after the final line, once the pass was over)."""
    from hardware.session import TrackSession
    plan = write_plan(tmp_path, START, (30.0, 20.0), (0.5, 0.0), 20, rate_hz=10.0)
    said_before_run = []
    run = TrackSession.run

    def run_seen(self):
        said_before_run.append(capsys.readouterr())
        return run(self)
    monkeypatch.setattr(TrackSession, "run", run_seen)
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T04:00:02Z", "--late"])
    cap = capsys.readouterr()
    assert code == 0, cap.err + cap.out
    assert "tracked from t=" in cap.out and "(joined late: " in cap.out
    assert "pass tracked" not in cap.out                          # a late join is not the whole pass
    (before,) = said_before_run
    assert "late start (motion started 2.0 s ago)" in before.err and "onto the moving plan" in before.err \
        and "joining" in before.err, before.err
    assert "late start" not in cap.err + cap.out                 # said once, when it joined


@pytest.mark.hamlib
@pytest.mark.realtime
def test_the_pass_is_over_names_the_sidecars_los_not_the_last_braking_row(dummy, tmp_path, capsys):
    # plan-pass's rows run 2 s past LOS (braking to rest); the refusal names LOS itself, as the
    # sidecar gives it, and refuses once LOS is over even while braking rows remain
    import json
    plan = write_plan(tmp_path, START, (2.0, 3.0), (0.2, 0.1), 6)
    side = plan.with_name(plan.name.replace(".setpoints.csv", ".plan.json"))
    meta = json.loads(side.read_text())
    meta["pass"] = {"aos": "2023-07-05T04:00:01.000Z", "los": "2023-07-05T04:00:04.000Z"}
    side.write_text(json.dumps(meta))
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T04:00:05Z"],
             capsys, "the pass is over: LOS was 2023-07-05T04:00:04Z, 1.0 s ago")


def _place(dummy, az, el, timeout=20.0):
    """Put the dummy at rest at (az, el): one set_position, then polled until it is there."""
    import socket
    with socket.create_connection(("127.0.0.1", dummy.port), timeout=2.0) as s:
        f = s.makefile("rw")
        f.write(f"P {az} {el}\n")
        f.flush()
        assert f.readline().strip() == "RPRT 0"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            f.write("p\n")
            f.flush()
            got = (float(f.readline()), float(f.readline()))
            if abs(got[0] - az) < 0.01 and abs(got[1] - el) < 0.01:
                return
            time.sleep(0.2)
    raise AssertionError(f"the dummy did not reach ({az}, {el}): {got}")


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
def test_a_late_join_is_checked_onto_where_the_plan_will_be_and_said_so_at_the_end(fresh_dummy, tmp_path, capsys):
    """The dummy rests at (12, 10), 42 deg from the plan's first row but just ahead of where the
    plan is 40 s in (az 10, 1 deg/s), with 10 s to LOS: the slew to the first row (about 12 s) is
    not the join (a few seconds onto the moving plan). Before: refused 'too late even to join'
    with the first row's figure. Then the final line says from when it tracked, not 'pass tracked'."""
    _place(fresh_dummy, 12.0, 10.0)
    plan = write_plan(tmp_path, START, (-30.0, 10.0), (1.0, 0.0), 50, rate_hz=10.0)
    capsys.readouterr()
    code = track_main([str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                       "2023-07-05T04:00:40Z", "--late"])
    cap = capsys.readouterr()
    assert code == 0, cap.err + cap.out
    note = next(line for line in cap.err.splitlines() if "late start" in line)
    assert "motion started 40.0 s ago" in note and "onto the moving plan" in note, note
    need = float(note.split(" needs ")[1].split(" s")[0])
    land = float(note.split("landing at t=")[1].split(" s")[0])
    assert 0.5 < need < 8.0 and 40.0 < land < 48.0, note         # the join, not the 12 s slew to row 1
    assert "pass tracked" not in cap.out
    # the check's join from rest (the note) against the continuation driven from the measured state
    got = float(cap.out.split("tracked from t=")[1].split(" s")[0])
    assert abs(got - land) <= 1.0 and f"to LOS (joined late: the plan's start (t=0.0 s)..t={got:.1f} s " \
           f"not tracked)" in cap.out, cap.out


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_late_join_that_cannot_land_before_los_is_refused_before_motion(fresh_dummy, tmp_path, capsys):
    """At rest on the plan's first row, 17 s into a 20 s plan at 3 deg/s (51 deg away by then): the
    slew to the first row is nil, the join onto the plan is not possible before LOS. Before: let
    through, a 'no-join' row and exit 6 'not tracked'; now refused (exit 2) naming the join's
    duration and LOS, nothing sent (no rot_set_position in rotctld -vvvvv)."""
    _place(fresh_dummy, 12.0, 10.0)
    plan = write_plan(tmp_path, START, (12.0, 10.0), (3.0, 0.0), 20, rate_hz=10.0)
    err = _refused(fresh_dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{fresh_dummy.port}", "--now",
                                 "2023-07-05T04:00:17Z", "--late"], capsys,
                   "too late even to join: the jerk-limited join from (12.00, 10.00) deg onto the moving plan",
                   "LOS is in 3.0 s", "nothing was sent")
    need = float(err.split(" needs ")[1].split(" s")[0])
    assert need > 3.0, err
    assert not list(tmp_path.glob("*.track*.csv"))


@pytest.mark.hamlib
@pytest.mark.realtime
def test_park_with_serve_is_refused_naming_park_and_why(dummy, capsys):
    """--serve with --park was refused with the proxy's planning clock as the reason; the refusal
    names --park and why it does not apply (the proxy only stops; parking is the client's)."""
    from hamlib_peers import free_port
    err = _refused(dummy, ["--serve", f"127.0.0.1:{free_port()}", "--rotator", f"rotctld://127.0.0.1:{dummy.port}",
                           "--park", "200,45"], capsys,
                   "--park 200,45 is not available with --serve", "only stop the rotator",
                   "parking is the client's")
    assert "clock" not in err, err


def _unwritable_logs(tmp_path):
    """Log paths that cannot be written, with what the refusal says: a folder on the way that is a
    file (mkdir's FileExistsError), a folder that is a link to nothing, a folder that cannot be
    written (sysfs refuses a new file even to root: PermissionError)."""
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "afile").write_text("not a folder")
    (tmp_path / "gone").symlink_to(tmp_path / "nowhere" / "x")
    return [(tmp_path / "afile" / "track.csv", "afile is a file, not a folder"),
            (tmp_path / "afile" / "sub" / "track.csv", "afile is a file, not a folder"),
            (tmp_path / "gone" / "track.csv", "gone is a link to "),
            (Path("/sys/keyhole-track.csv"), "Permission denied")]


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_log_that_cannot_be_written_is_refused_in_one_line_before_the_rotator_is_opened(dummy, tmp_path, capsys):
    """Issue 26: a --log whose folder is a file, or cannot be made or written, was a traceback with
    exit 1 (track-pass and --serve alike). Refused, exit 2, one line naming the log and why; nothing
    reaches the rotator, and no log is left behind."""
    plan = write_plan(tmp_path, START, (10.0, 20.0), (0.2, 0.1), 6)
    for log, why in _unwritable_logs(tmp_path):
        err = _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now",
                               "2023-07-05T03:58:00Z", "--log", str(log)], capsys,
                       f"track-pass: refused: cannot write the log {log}: ", why)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    from hamlib_peers import free_port
    for log, why in _unwritable_logs(tmp_path / "serve"):
        err = _refused(dummy, ["--serve", f"127.0.0.1:{free_port()}", "--rotator", f"rotctld://127.0.0.1:{dummy.port}",
                               "--now", START, "--log", str(log)], capsys,
                       f"track-pass: refused: cannot write the log {log}: ", why)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.rglob("*.track*.csv"))
    # a log that can be written is not left behind by the check (the refusal after it here: too late)
    ok = tmp_path / "new" / "track.csv"
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T05:00:00Z",
                     "--log", str(ok)], capsys, "refused: ")
    assert (tmp_path / "new").is_dir() and not ok.exists()


FLOAT_OPTIONS_BAD = [("--margin", "nan", "--margin nan: expected a finite number of degrees >= 0"),
                     ("--margin", "-0.5", "--margin -0.5: expected a finite number of degrees >= 0"),
                     ("--follow-window", "nan", "--follow-window nan: expected a finite number of seconds > 0"),
                     ("--follow-window", "inf", "--follow-window inf: expected a finite number of seconds > 0"),
                     ("--follow-window", "0", "--follow-window 0.0: expected a finite number of seconds > 0"),
                     ("--lead", "nan", "--lead nan: expected a finite number of seconds >= 0"),
                     ("--lead", "-inf", "--lead -inf: expected a finite number of seconds >= 0"),
                     ("--timeout", "inf", "--timeout inf: expected a finite number of seconds > 0"),
                     ("--timeout", "0", "--timeout 0.0: expected a finite number of seconds > 0"),
                     ("--speedup", "nan", "--speedup nan: expected a finite number >= 0 (0: as fast as possible)"),
                     ("--speedup", "inf", "--speedup inf: expected a finite number >= 0 (0: as fast as possible)"),
                     ("--idle-timeout", "nan", "--idle-timeout nan: expected a finite number of seconds > 0"),
                     ("--idle-timeout", "0", "--idle-timeout 0.0: expected a finite number of seconds > 0")]


# beyond what an operator can mean (issue 26: --margin 1e6 and --follow-window 1e9 turned the checks
# off, --lead 1e12 said "pre-positioning now (due NaTZ, 999999999993.6 s ago")
FLOAT_OPTIONS_TOO_LARGE = [
    ("--margin", "1e6", "--margin 1000000.0: expected a finite number of degrees >= 0 and <= 10 (a wider margin "),
    ("--follow-window", "1e9", "--follow-window 1000000000.0: expected a finite number of seconds > 0 and <= 600 ("),
    ("--lead", "1e12", "--lead 1000000000000.0: expected a finite number of seconds >= 0 and <= 3600 ("),
    ("--timeout", "61", "--timeout 61.0: expected a finite number of seconds > 0 and <= 60 ("),
    ("--idle-timeout", "1e6", "--idle-timeout 1000000.0: expected a finite number of seconds > 0 and <= 86400 ("),
    ("--refresh-hours", "1000", "--refresh-hours 1000.0: expected a finite number of hours > 0 and <= 720 ("),
    ("--max-age-days", "400", "--max-age-days 400.0: expected a finite number of days > 0 and <= 365 (")]


def test_float_options_take_their_whole_range_and_nothing_beyond():
    import argparse

    from hardware.checks import FLOAT_OPTIONS
    from hardware.cli import check_float_options
    names = {o.attribute: None for o in FLOAT_OPTIONS}
    for o in FLOAT_OPTIONS:
        top = 1e300 if o.high is None else o.high
        for ok in ([o.low] if o.low_allowed else []) + [top]:
            assert check_float_options(argparse.Namespace(**{**names, o.attribute: ok})) is None, (o.flag, ok)
        if o.high is not None:
            bad = check_float_options(argparse.Namespace(**{**names, o.attribute: o.high * 1.001}))
            assert bad is not None and bad.startswith(f"{o.flag} {o.high * 1.001!r}: expected ") and \
                f"<= {o.high:g} ({o.why})" in bad, bad
            assert o.why and o.unit in bad


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.parametrize("flag,value,message", FLOAT_OPTIONS_BAD + FLOAT_OPTIONS_TOO_LARGE[:4])
def test_a_float_option_not_finite_or_out_of_range_is_refused_before_motion(dummy, tmp_path, capsys, flag, value,
                                                                              message):
    """--margin nan turned a stuck rotator into 'pass tracked', --follow-window nan|inf disabled the
    stuck-rotator stop, --lead nan never moved and never exited, --timeout inf crashed: each is
    refused (exit 2) before the rotator is touched, naming the option, the value and the range."""
    plan = write_plan(tmp_path, START, (10.0, 20.0), (0.2, 0.1), 6)
    _refused(dummy, [str(plan), "--rotator", f"rotctld://127.0.0.1:{dummy.port}", "--now", "2023-07-05T03:58:00Z",
                     f"{flag}={value}"], capsys, message)
    assert not list(tmp_path.glob("*.track*.csv"))


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.parametrize("flag,value,message", [FLOAT_OPTIONS_BAD[0], FLOAT_OPTIONS_BAD[7], *FLOAT_OPTIONS_BAD[-2:],
                                                FLOAT_OPTIONS_TOO_LARGE[0], *FLOAT_OPTIONS_TOO_LARGE[-3:]])
def test_a_float_option_out_of_range_is_refused_with_serve_too(dummy, capsys, flag, value, message):
    from hamlib_peers import free_port
    _refused(dummy, ["--serve", f"127.0.0.1:{free_port()}", "--rotator", f"rotctld://127.0.0.1:{dummy.port}",
                     f"{flag}={value}"], capsys, message)
