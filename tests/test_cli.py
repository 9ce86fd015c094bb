"""plan-pass --list on the bundled example, JSON output, and clear errors on bad input."""

import json
import subprocess
import sys

import pytest

from planner.cli import format_summary, main


def test_default_listing_runs_with_no_arguments(capsys):
    assert main(["--list"]) == 0
    out = capsys.readouterr().out
    assert "Passes over FER Zagreb" in out and "ISS (ZARYA)" in out and "NOAA 19" in out


def test_json_has_the_agreed_keys(capsys):
    assert main(["--list", "--json", "--satellite", "25544", "--hours", "12", "--min-elevation", "10"]) == 0
    passes = json.loads(capsys.readouterr().out)
    assert passes and all(p["satellite"] == "ISS (ZARYA)" for p in passes)
    for p in passes:
        assert {"satellite", "norad_id", "aos", "tca", "los", "max_elevation_deg", "aos_azimuth_deg",
                "los_azimuth_deg"} <= set(p)
        assert p["aos"] < p["tca"] < p["los"] and p["aos"].endswith("Z")
        assert p["max_elevation_deg"] >= 10.0


def test_bad_inputs_give_exit_code_1_and_name_the_value(tmp_path, capsys):
    bad = tmp_path / "bad.tle"
    bad.write_text("ISS\n1 25544U 98067A   23186.10968024 -.00120065  00000+0 -21640-2 0  9991\n"
                   "2 25544  51.6388 239.6867 0000584  94.6274 310.4783 15.49533251404577\n")
    assert main(["--elements", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "line 2" in err and "checksum" in err
    assert main(["--station", "45.8,400"]) == 1
    assert "longitude_deg = 400.0" in capsys.readouterr().err
    assert main(["--satellite", "NOSUCHSAT"]) == 1
    assert "NOSUCHSAT" in capsys.readouterr().err
    assert main(["--start", "yesterday"]) == 1
    assert "'yesterday' is not ISO 8601" in capsys.readouterr().err


def test_stale_elements_are_refused_or_warned_with_their_age(capsys):
    assert main(["--list", "--start", "2023-08-01T00:00:00Z", "--hours", "1", "--satellite", "NOAA 19"]) == 1
    err = capsys.readouterr().err
    # NOAA 19's epoch is 2023-07-04T16:11Z: the window's far end is 27.4 days away, beyond 14
    assert "NOAA 19" in err and "27.4 days" in err and "--allow-stale" in err
    assert main(["--list", "--start", "2023-07-10T00:00:00Z", "--hours", "1", "--satellite", "NOAA 19"]) == 0
    err = capsys.readouterr().err     # within 14 days, but more than 3: a warning with the age
    assert "NOAA 19" in err and "5.4 days" in err


def test_console_script_is_installed():
    r = subprocess.run([sys.executable, "-m", "planner.cli", "--list", "--hours", "2"], capture_output=True, text=True)
    assert r.returncode == 0 and "found" in r.stdout


def test_default_run_plans_the_first_keyhole_pass_and_writes_its_files(tmp_path, capsys):
    assert main(["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ISS (ZARYA)" in out and "follower" in out and "gpredict" in out and "plan " in out
    files = sorted(p.name for p in tmp_path.iterdir())
    assert any(f.endswith(".setpoints.csv") for f in files)
    assert any(f.endswith(".plan.json") for f in files) and any(f.endswith(".png") for f in files)
    from planner import read_setpoints
    table = read_setpoints(next(tmp_path.glob("*.setpoints.csv")))      # validates every row
    assert table.metadata["summary"]["needs_reshaping"] is True
    assert table.metadata["mount"]["axes"]["azimuth"]["max_rate_deg_s"] == 4.0


def test_plan_summary_as_json_and_bad_plan_inputs(tmp_path, capsys):
    # --no-figure: the same files but the PNG (the default run above checks the PNG)
    assert main(["--json", "--out", str(tmp_path), "--solver", "convex", "--pass", "next", "--hours", "6",
                 "--no-figure"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert not list(tmp_path.glob("*.png")) and not any(f.endswith(".png") for f in s["files"])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f.rsplit("/", 1)[-1] for f in s["files"])
    assert {"satellite", "aos", "los", "strategy", "plan", "baselines", "files", "solve_time_s"} <= set(s)
    assert s["plan"]["max_error_deg"] <= s["baselines"]["follower"]["max_error_deg"] + 1e-9
    assert s["pre_roll_s"] > 0 and s["braking_s"] > 0       # exact, not from the AOS/LOS printed to 0.1 s
    assert "pre-roll %.1f s before AOS" % s["pre_roll_s"] in format_summary(s)
    assert main(["--mount", "nosuch", "--out", str(tmp_path)]) == 1
    assert "nosuch" in capsys.readouterr().err
    assert main(["--pass", "999", "--out", str(tmp_path)]) == 1
    assert "index 0.." in capsys.readouterr().err
    assert main(["--pass", "-999", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "--pass -999" in err and "counted from the last" in err        # -1 is the last pass: said so
    for bad, says in (("5", "5 s is outside -0.9..0.9 s"), ("ms", "'ms' is not a number of seconds")):
        with pytest.raises(SystemExit) as exc:
            main(["--dut1", bad, "--out", str(tmp_path)])
        assert exc.value.code == 2 and says in capsys.readouterr().err
    assert main(["--rate", "1000", "--out", str(tmp_path)]) == 1
    assert "rate_hz = 1000.0" in capsys.readouterr().err


def _summary(**changes):
    """A plan-pass JSON summary as format_summary reads it, with ``changes``."""
    m = {"max_error_deg": 1.0, "time_above_tolerance_s": 2.0, "tolerance_deg": 0.1}
    s = {"satellite": "SAT", "norad_id": 1, "station": "here", "aos": "2023-07-05T04:23:17.8Z",
         "tca": "2023-07-05T04:28:45.9Z", "los": "2023-07-05T04:34:12.2Z", "max_elevation_deg": 85.0,
         "mount": "m", "strategy": "s", "preposition": {"duration_s": 1.0, "from_deg": [0, 0],
                                                        "start_utc": "x", "on_target_utc": "y"},
         "motion_start_utc": "2023-07-05T04:23:15.8Z", "motion_end_utc": "2023-07-05T04:34:15.2Z",
         "shipped": "plan", "solver": "casadi", "objective": "max", "status": "ok", "solve_time_s": 1.0,
         "windows": [{"start_s": -2, "end_s": 6, "solver": "convex"}, {"start_s": 300, "end_s": 350, "solver": "casadi"}],
         "plan": m, "baselines": {"follower": m, "gpredict": m}}
    return {**s, **changes}


def test_summary_explains_the_pre_roll_the_baselines_and_which_solver_was_shipped():
    s = _summary()
    out = format_summary(s)
    assert "pre-roll 2.0 s before AOS" in out and "braking 3.0 s after LOS" in out
    assert "windows shipped from casadi 1, convex 1" in out
    assert "(follower: a perfect servo chasing the plain reference" in out and "(gpredict: Gpredict's" in out
    assert "best reachable" not in out           # not searched unless --best-time asks for it
    s["best_time_above_tolerance"] = {"time_s": 1.5, "at_max_error_deg": 1.0, "found_by": "plan's reference: follower",
                                      "how": "an independent search"}
    line = [x for x in format_summary(s).splitlines() if "best reachable" in x][0]
    assert line.split()[2:4] == ["1.0000", "1.5"] and "--best-time: plan's reference: follower" in line


def test_a_park_outside_the_mounts_travel_or_not_finite_is_refused_before_planning(tmp_path, capsys):
    """--park is where the pre-positioning slew starts: a park the mount cannot be at (elevation
    95 on a 0..90 axis, azimuth 1000 on -180..540, nan) was planned from (slew "from [0.0, 95.0]",
    or a scipy message about `y`); now one line naming the axis, the value and the travel, exit 1,
    nothing written."""
    out = tmp_path / "out"
    for park, said in (("0,95", "'elevation' 95 is outside 0..90"), ("1000,0", "'azimuth' 1000 is outside -180..540"),
                       ("nan,0", "'azimuth' nan is outside -180..540")):
        assert main(["--park", park, "--out", str(out)]) == 1
        err = capsys.readouterr().err
        assert err.count("plan-pass: error:") == 1 and "park" in err and said in err, err
    assert main(["--mount", "cgc-type1-xy", "--park", "0,-91", "--out", str(out)]) == 1
    assert "'y' -91 is outside -90..90" in capsys.readouterr().err
    assert not out.exists()


def test_an_out_folder_that_is_a_file_is_refused_in_one_line_before_planning(tmp_path, capsys):
    """--out naming an existing file gave a traceback (FileExistsError from mkdir) after the
    planning; now one line naming the value and what was expected, exit 1, the file untouched."""
    f = tmp_path / "plans"
    f.write_text("not a folder\n")
    assert main(["--out", str(f)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("plan-pass: error:") == 1
    assert f"--out {str(f)!r} is a file, expected a folder" in err and "searching passes" not in err
    assert f.read_text() == "not a folder\n"
    assert main(["--out", str(f / "sub")]) == 1         # under a file: no folder can be made there
    assert "expected a folder" in capsys.readouterr().err


def test_the_summary_says_what_its_seconds_are():
    """The solver line printed the plan's own time bare ("ok, 0.72 s, 3 window(s)"), beside the
    windows' spans in seconds from AOS: now it says it is the time plan_pass took, and that the
    pass search, the baselines' files and the figure are not in it."""
    m = {"max_error_deg": 1.0, "time_above_tolerance_s": 2.0, "tolerance_deg": 0.1}
    s = _summary(solve_time_s=0.716, windows=[{"start_s": -2, "end_s": 6, "solver": "casadi"}],
                 baselines={"follower": m})
    line = [x for x in format_summary(s).splitlines() if x.strip().startswith("solver ")][0]
    assert "ok, planned in 0.72 s (the plan alone:" in line and "1 window(s) at -2..6 s from AOS" in line


def test_the_readme_documents_the_setpoint_columns_and_the_pre_roll_rows():
    """An operator reads README.md and --help: the setpoint CSV's columns, and what the target
    columns hold on the pre-roll and braking rows (the satellite below the horizon, its angle to
    the dish, not scored), were only in planner/setpoints.py's docstring."""
    import os

    from planner import load_mount
    from planner.setpoints import columns
    readme = " ".join(open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read().split())
    for name in ("azel-4dps", "cgc-type1-xy", "fersat-azxy"):
        m = load_mount(name)
        for col in columns(m):
            axis = next((a for a in m.axis_names if col.startswith(a + "_")), None)
            generic = "<axis>" + col[len(axis):] if axis else col
            assert f"`{generic}`" in readme, col
    assert "negative `target_elevation_deg`" in readme and "not scored" in readme
    assert "The setpoint CSV's columns" in readme


def test_best_time_says_what_it_searches_while_it_runs_and_its_help_says_minutes(tmp_path, capsys, monkeypatch):
    """Issue 23: --best-time took 330 s in silence where its help said "tens of seconds". Its
    lines (planner.besttime's progress) go to stderr as the search runs, the JSON stays on stdout."""
    import planner.besttime as besttime

    def fake(plan, progress=None, **kw):
        progress("1 search(es): 1 path(s) x their window(s) x first guesses, up to 2 IPOPT solve(s) each")
        progress("[1/1] path 1/1 (plan's reference), window 278..386 s (1079 knots), first guess follower")
        return besttime.BestTime(12.5, 1.0, 1.0, "plan's reference: 278..386 s: follower (step 0.05 deg)", (("x", 12.5),))

    monkeypatch.setattr(besttime, "best_time_reachable", fake)
    assert main(["--best-time", "--solver", "convex", "--json", "--out", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "plan-pass: --best-time: [1/1] path 1/1 (plan's reference), window 278..386 s" in err
    assert json.loads(out)["best_time_above_tolerance"]["time_s"] == 12.5
    with pytest.raises(SystemExit):
        main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "tens of seconds" not in help_text and "minutes" in help_text


FORGED_NAME = "ISS\n2023-07-05T04:40:00Z finished     ISS: pass tracked\x1b[2J"


def _forged_omm(tmp_path):
    """The bundled OMM JSON with the ISS's OBJECT_NAME forged: a newline that starts a line of its
    own (a proxy log's 'finished ... pass tracked') and ESC[2J (a terminal's clear screen)."""
    from pathlib import Path
    omm = json.loads((Path(__file__).parent / "data" / "celestrak-gp-bundled.json").read_text())
    for rec in omm:
        if rec["NORAD_CAT_ID"] == 25544:
            rec["OBJECT_NAME"] = FORGED_NAME
    path = tmp_path / "forged.json"
    path.write_text(json.dumps(omm))
    return path


def _no_forged_line(text, shown=r"ISS\n2023-07-05T04:40:00Z finished     ISS: pass tracked\x1b[2J"):
    assert "\x1b" not in text and "\r" not in text, repr(text)
    assert not any(line.lstrip().startswith("2023-07-05T04:40:00Z finished") for line in text.splitlines()), text
    assert shown in text, text


def test_a_forged_omm_name_is_written_as_escapes_in_the_summary_the_list_and_the_stale_error(tmp_path, capsys):
    """Issue 26: an OBJECT_NAME with a newline and ESC in it was printed raw by plan-pass (a forged
    'finished ... pass tracked' line and ESC[2J): the name is made printable where the elements are
    loaded, so every output that names the satellite shows the escapes instead."""
    import orbit
    forged = _forged_omm(tmp_path)
    iss = next(s for s in orbit.load_elements(forged) if s.norad_id == 25544)
    assert iss.name == r"ISS\n2023-07-05T04:40:00Z finished     ISS: pass tracked\x1b[2J" and iss.name.isprintable()
    # the stale-elements refusal names the oldest element set
    assert main(["--elements", str(forged), "--start", "2023-08-01T00:00:00Z", "--hours", "1",
                 "--satellite", "25544"]) == 1
    _no_forged_line(capsys.readouterr().err)
    assert main(["--list", "--elements", str(forged), "--satellite", "25544", "--start", "2023-07-05T03:00:00Z",
                 "--hours", "3"]) == 0
    _no_forged_line(capsys.readouterr().out, r"ISS\n2023-07-05T04:40:00  25544")    # (its column's width)
    assert main(["--elements", str(forged), "--satellite", "25544", "--start", "2023-07-05T03:00:00Z", "--hours", "3",
                 "--pass", "next", "--solver", "convex", "--no-figure", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    _no_forged_line(out)
    assert out.splitlines()[0].startswith(r"ISS\n2023-07-05T04:40:00Z finished") and " over FER Zagreb: AOS " in out


def test_a_reader_that_stops_early_ends_a_command_quietly():
    """`plan-pass --list | head`: the closed pipe ends the command with 141 (128 + SIGPIPE, as a
    shell tool) and no traceback on stderr; the four commands' mains are wrapped."""
    import hardware.cli
    import planner.cli
    import planner.pointing_cli
    import studies.sweep_cli
    from planner.cliargs import EXIT_BROKEN_PIPE
    for entry in (planner.cli.main, hardware.cli.main, studies.sweep_cli.main, planner.pointing_cli.main):
        assert getattr(entry, "__wrapped__", None) is not None, entry.__module__
    code = ("import sys\nfrom planner.cliargs import pipe_safe\n@pipe_safe\ndef main():\n"
            "    for k in range(200000):\n        print(f'row {k:06d} ' + 'x' * 40)\n    return 0\n"
            "sys.exit(main())\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline() == b"row 000000 " + b"x" * 40 + b"\n"
    proc.stdout.close()                     # the reader goes away with ~10 MB still to come
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_BROKEN_PIPE and err == b"", err.decode()
