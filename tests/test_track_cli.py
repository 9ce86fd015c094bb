"""track-pass on the command line: a planned file in simulated time, planning on the fly, and a
refused file (exit codes as documented)."""

import csv

from hardware.cli import main as track_main
from planner.cli import main as plan_main


def test_plan_then_track_in_simulated_time(tmp_path, capsys):
    assert plan_main(["--solver", "convex", "--park", "100,45", "--out", str(tmp_path)]) == 0
    assert "from [100.0, 45.0]" in capsys.readouterr().out
    csv_path = next(tmp_path.glob("*.setpoints.csv"))
    assert track_main([str(csv_path), "--rotator", "sim://", "--speedup", "0"]) == 0
    cap = capsys.readouterr()
    # what happened on the way (here the arrival) is said before the final line that sums the run up
    assert "arrived " in cap.err and "before motion start" in cap.err, cap.err
    assert cap.out.strip().splitlines()[-1].startswith("track-pass: pass tracked"), cap.out
    log = next(tmp_path.glob("*.track.csv"))
    rows = list(csv.DictReader(open(log)))
    n = sum(1 for _ in open(csv_path)) - 1
    track = [r for r in rows if r["event"] == "track"]
    assert len(track) == n and rows[0]["event"] == "preposition" and rows[-1]["event"] == "stop"
    assert max(float(r["measured_error_deg"]) for r in track) < 6.0
    assert all(float(r["measured_error_deg"]) <= float(r["tolerance_deg"]) for r in track)


def test_track_plans_on_the_fly(tmp_path, capsys):
    assert track_main(["--speedup", "0", "--plan", "--solver", "convex", "--pass", "next", "--hours", "6",
                       "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "pass tracked; measured worst error" in out and "0.0 s above the follow tolerance" in out
    assert list(tmp_path.glob("*.track.csv"))


def test_a_file_beyond_the_limits_is_refused_before_anything_moves(tmp_path, capsys):
    assert plan_main(["--solver", "convex", "--pass", "next", "--hours", "6", "--out", str(tmp_path)]) == 0
    csv_path = next(tmp_path.glob("*.setpoints.csv"))
    lines = csv_path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[5] = "95.0"          # elevation beyond the 0..90 travel on row 6
    csv_path.write_text("\n".join(lines[:5] + [",".join(cells)] + lines[6:]) + "\n")
    capsys.readouterr()
    assert track_main([str(csv_path), "--rotator", "sim://", "--speedup", "0"]) == 2
    assert "row 6" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.track.csv"))



def test_a_start_after_the_pre_position_time_says_how_long_ago_it_was_due():
    """Started after its pre-position time (with time left for the slew), track-pass pre-positions
    at once and says when that was due (it printed the past time as if ahead: found in a trial)."""
    import orbit
    from hardware.cli import preposition_when
    t = float(orbit.to_seconds(["2023-07-05T04:19:43.4Z"])[0])
    assert preposition_when(t, t - 12.2) == "in 12 s (2023-07-05T04:19:43.4Z"
    assert preposition_when(t, t + 0.2) == "now (2023-07-05T04:19:43.4Z"
    assert preposition_when(t, t + 7.8) == "now (due 2023-07-05T04:19:43.4Z, 7.8 s ago"


def test_track_pass_flags_after_plan_are_refused_naming_them(tmp_path, capsys):
    """Issue 26: --plan takes the rest of the line, so a --now after it went to plan-pass and came
    back as plan-pass's 'unrecognized arguments'. The track-pass flags found after --plan are named,
    with where they go, before anything is planned; plan-pass's own flags there stay plan-pass's
    (--mount, --solver), and a flag neither takes is still plan-pass's error."""
    import pytest
    assert track_main(["--plan", "--solver", "convex", "--pass", "next", "--now", "2023-07-05T04:20:00Z",
                       "--rotator=sim://", "--now", "2023-07-05T04:21:00Z", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert ("track-pass: usage: --now, --rotator came after --plan, which takes the rest of the line as plan-pass "
            "flags, and plan-pass does not take them: give track-pass's flags before --plan (track-pass --now ... "
            "--rotator ... --plan PLAN-PASS-FLAGS)") in err, err
    assert not list(tmp_path.iterdir())                    # nothing planned
    assert track_main(["--plan", "--mount", "azel-4dps", "--late"]) == 2
    err = capsys.readouterr().err
    assert "track-pass: usage: --late came after --plan" in err and "plan-pass does not take it:" in err, err
    with pytest.raises(SystemExit) as exc:
        track_main(["--plan", "--pass", "next", "--bogus"])
    assert exc.value.code == 2 and "plan-pass: error: unrecognized arguments: --bogus" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        track_main(["--help"])
    assert "so --plan comes last" in " ".join(capsys.readouterr().out.split())


def test_speedup_against_rotctld_is_a_rehearsal_on_the_clock_both_share(tmp_path, capsys):
    """A cold trial: the simulator's rotctld takes --speedup, track-pass refused it against any
    rotator but sim://, so a separate-process rehearsal took a pass's real time. With --now and
    --anchor (the simulator's clock) it runs, saying so; without them, or against a serial port,
    it is refused naming what it needs."""
    import socket
    assert plan_main(["--solver", "convex", "--pass", "next", "--hours", "6", "--out", str(tmp_path)]) == 0
    csv_path = next(tmp_path.glob("*.setpoints.csv"))
    capsys.readouterr()
    for extra in ([], ["--now", "2023-07-05T02:40:00Z"]):
        assert track_main([str(csv_path), "--rotator", "rotctld://127.0.0.1:4533", "--speedup", "4", *extra]) == 2
        assert "--speedup needs --rotator sim://, or rotctld:// with --now and --anchor" in capsys.readouterr().err
    assert track_main([str(csv_path), "--rotator", "gs232b:///dev/null", "--speedup", "4", "--now",
                       "2023-07-05T02:40:00Z", "--anchor", "1800000000"]) == 2
    capsys.readouterr()
    with socket.socket() as s:                  # a free port nobody listens on: the rotator cannot be opened
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = track_main([str(csv_path), "--rotator", f"rotctld://127.0.0.1:{port}", "--speedup", "4", "--now",
                     "2023-07-05T02:40:00Z", "--anchor", "1800000000", "--timeout", "1"])
    err = capsys.readouterr().err
    assert "rehearsal at 4x against rotctld://127.0.0.1" in err and "--speedup 4)" in err, err
    assert rc == 4 and not list(tmp_path.glob("*.track.csv"))          # (nothing to drive: refused, nothing logged)
