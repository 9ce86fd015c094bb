"""Issue 27, operations: the pass filter by maximum elevation, the sweep config's validation, and
logging with -v/-q on every command."""

import importlib
import json
import logging
import os
import subprocess
import sys
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest

from hardware.cli import main as track_main
from planner import cliargs
from planner.cli import main as plan_main
from planner.passlist import PassListRequest, filter_by_max_elevation, list_passes
from planner.pointing_cli import main as fit_main
from studies import sweep
from studies.sweep import SweepConfig, load_config
from studies.sweep_cli import main as sweep_main

# --- --min-elevation (the mask: trims) and --min-max-elevation (a filter) -----------------------

def test_min_max_elevation_filters_whole_passes_and_min_elevation_still_trims():
    everything = list_passes(PassListRequest(hours=24.0)).passes
    high = list_passes(PassListRequest(hours=24.0, min_max_elevation_deg=30.0)).passes
    masked = list_passes(PassListRequest(hours=24.0, min_elevation_deg=30.0)).passes
    assert any(p.max_elevation_deg < 30.0 for p in everything) and high   # the filter has work to do
    assert all(p.max_elevation_deg >= 30.0 for p in high)
    key = {(p.satellite.name, round(p.tca_s)): p for p in everything}
    for p in high:                       # the same passes, whole: AOS and LOS at the 0 deg mask
        whole = key[(p.satellite.name, round(p.tca_s))]
        assert (p.aos_s, p.los_s) == (whole.aos_s, whole.los_s)
    assert len(high) == sum(p.max_elevation_deg >= 30.0 for p in everything)
    # the mask (unchanged) trims: each masked pass is shorter than its whole pass, and starts later
    assert len(masked) == len(high)
    for p in masked:
        whole = key[(p.satellite.name, round(p.tca_s))]
        assert p.aos_s > whole.aos_s + 10.0 and p.los_s < whole.los_s - 10.0


def test_filter_by_max_elevation_none_keeps_all():
    passes = list_passes(PassListRequest(hours=6.0)).passes
    assert filter_by_max_elevation(passes, None) == passes
    assert filter_by_max_elevation(passes, 90.0) == [p for p in passes if p.max_elevation_deg >= 90.0]


def test_min_max_elevation_on_the_command_line(capsys):
    assert plan_main(["--list", "--json", "--min-max-elevation", "45"]) == 0
    passes = json.loads(capsys.readouterr().out)
    assert passes and all(p["max_elevation_deg"] >= 45.0 for p in passes)
    with pytest.raises(SystemExit) as exc:
        plan_main(["--list", "--min-max-elevation", "95"])
    assert exc.value.code == 2 and "'95' is not an elevation in -90..90 deg" in capsys.readouterr().err


def test_min_max_elevation_request_is_checked():
    with pytest.raises(ValueError, match=r"min_max_elevation_deg = 'high', expected -90..90 deg"):
        PassListRequest(min_max_elevation_deg="high")   # type: ignore[arg-type]


def test_help_says_which_trims_and_which_filters(capsys):
    with pytest.raises(SystemExit):
        plan_main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--min-max-elevation DEG" in out and "culminate at least DEG high" in out
    assert "the elevation mask in degrees" in out and "trimmed" in out


# --- the sweep config file, validated as the mount and station files are ------------------------

def _load(tmp_path, text):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return load_config(path)


@pytest.mark.parametrize("text, message", [
    ('days = "two"\n', "days = 'two', expected a number"),
    ("days = true\n", "days = True, expected a number"),
    ("passes_per_unit = 2.5\n", "passes_per_unit = 2.5, expected an integer"),
    ("seed = \"1\"\n", "seed = '1', expected an integer"),
    ("rates_deg_s = 4\n", "rates_deg_s = 4, expected a non-empty list of numbers or a range"),
    ('rates_deg_s = [2, "x"]\n', "rates_deg_s = [2, 'x'], expected a non-empty list of numbers"),
    ("betas_deg = {start = 0, stop = 90}\n", "expected a list of numbers or a range {start = A, stop = B, step = C}"),
    ("betas_deg = {start = 0, stop = 90, stpe = 5}\n", "unknown key 'stpe' (nearest: 'step')"),
    ("betas_deg = {start = 0, stop = 90, step = 0}\n", "expected a range of numbers with step > 0"),
    ('mounts = "xy"\n', "mounts = 'xy', expected a non-empty list of mount kinds"),
    ('mounts = ["x/y"]\n', "mounts: 'x/y' is not a mount kind (nearest: 'xy')"),
    ('scenario = "fersat"\n', "scenario = 'fersat', expected one of ['catalogue-sso', 'fersat-sso', 'paper'] "
                              "(nearest: 'fersat-sso')"),
    ("scenario = 3\n", "scenario = 3, expected one of"),
    ('link = "fersat"\n', "link = 'fersat', expected one of ['fersat-x', 'souza-2012', 'none']"),
    ("start = 2023-07-04T00:00:00Z\n", "start = datetime.datetime(2023, 7, 4"),
    ('start = "yesterday"\n', "start = 'yesterday', expected an ISO-8601 UTC time"),
    ("tolerance_deg = -0.1\n", "tolerance_deg = -0.1, expected a number > 0"),
    ("days = 1\nbetas = [0]\n", "unknown keys ['betas'] ('betas': nearest 'betas_deg')"),
    ("days = \n", "not valid TOML"),
])
def test_a_bad_sweep_config_names_the_key_the_value_and_the_expectation(tmp_path, text, message):
    with pytest.raises(ValueError) as exc:
        _load(tmp_path, text)
    assert str(exc.value).startswith(str(tmp_path / "grid.toml") + ": ") and message in str(exc.value)


def test_a_good_sweep_config_loads_with_its_types(tmp_path):
    cfg = _load(tmp_path, 'days = 1\nrates_deg_s = [2, 3]\nbetas_deg = {start = 0, stop = 90, step = 45}\n'
                          'mounts = ["xy", "azel-flip"]\nlink = "none"\nseed = 3\nrate_hz = 4\n')
    assert cfg.days == 1.0 and isinstance(cfg.days, float) and cfg.rates_deg_s == (2.0, 3.0)
    assert cfg.betas_deg == (0.0, 45.0, 90.0) and cfg.mounts == ("xy", "azel-flip")
    assert cfg.link is None and cfg.seed == 3 and cfg.rate_hz == 4.0


def test_every_sweep_config_key_has_a_check():
    checked = (set(sweep._FLOATS) | set(sweep._INTS) | set(sweep._FLOAT_LISTS) | set(sweep._STRINGS)
               | {"mounts", "start"})
    assert checked == {f.name for f in fields(SweepConfig)}


def test_sweep_passes_reports_a_bad_config_in_one_line(tmp_path, capsys):
    path = tmp_path / "grid.toml"
    path.write_text('rates_deg_s = "fast"\n')
    assert sweep_main(["--config", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sweep-passes: error: ") and "rates_deg_s = 'fast'" in err


# --- logging: one logger per package, -v/-q on every command ------------------------------------

@pytest.fixture(autouse=True)
def _package_loggers_restored():
    """Each test leaves the package loggers as it found them (a command's main() installs a handler)."""
    saved = {n: (logging.getLogger(n).level, list(logging.getLogger(n).handlers)) for n in cliargs.PACKAGES}
    yield
    for n, (level, handlers) in saved.items():
        logging.getLogger(n).setLevel(level)
        logging.getLogger(n).handlers[:] = handlers


def _console_scripts() -> dict:
    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    return doc["project"]["scripts"]


def _main_of(target: str):
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def test_every_console_command_has_verbose_and_quiet(capsys):
    scripts = _console_scripts()
    assert {"plan-pass", "track-pass", "sweep-passes", "fit-pointing"} <= set(scripts)
    for name, target in scripts.items():
        with pytest.raises(SystemExit) as exc:
            _main_of(target)(["--help"])
        out = capsys.readouterr().out
        assert exc.value.code == 0 and "-v, --verbose" in out and "-q, --quiet" in out, name
        with pytest.raises(SystemExit) as exc:                # one or the other, not both
            _main_of(target)(["-v", "-q"])
        assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err, name


def test_each_package_has_one_logger_and_modules_log_under_it():
    import hardware.cli
    import orbit.passes
    import planner.cli
    import planner.job
    import planner.passlist
    import planner.pointing_cli
    import studies.sweep
    import studies.sweep_cli
    for name in cliargs.PACKAGES:                       # silent unless a program configures logging
        assert any(isinstance(h, logging.NullHandler) for h in logging.getLogger(name).handlers), name
    for module in (orbit.passes, planner.cli, planner.job, planner.passlist, planner.pointing_cli, hardware.cli,
                   studies.sweep, studies.sweep_cli):
        assert module._log.name == module.__name__ and module.__name__.split(".")[0] in cliargs.PACKAGES


def test_start_logging_levels_and_format(capsys):
    log = logging.getLogger("planner.somewhere")
    for verbosity, shown in ((0, ["info", "warning"]), (1, ["debug", "info", "warning"]), (-1, ["warning"])):
        cliargs.start_logging("cmd", verbosity)
        log.debug("d")
        log.info("info line")
        log.warning("warning: w")
        err = capsys.readouterr().err
        lines = err.splitlines()
        expected = {"debug": "cmd: debug: planner.somewhere: d", "info": "cmd: info line", "warning": "cmd: warning: w"}
        assert lines == [expected[k] for k in shown], (verbosity, err)
    cliargs.start_logging("cmd", 0)
    cliargs.start_logging("cmd", 0)                      # again: the handler replaced, not doubled
    logging.getLogger("orbit").info("once")
    assert capsys.readouterr().err == "cmd: once\n"


def _plan(tmp_path, *flags):
    return plan_main(["--solver", "convex", "--no-figure", "--out", str(tmp_path), *flags])


def test_plan_pass_default_quiet_and_verbose_lines(tmp_path, capsys):
    assert _plan(tmp_path / "a") == 0
    default = capsys.readouterr()
    assert default.err.startswith("plan-pass: searching passes and planning (a few seconds)...\n")
    assert "debug:" not in default.err
    assert _plan(tmp_path / "q", "-q") == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out.replace(str(tmp_path / "q"), "X") == default.out.replace(
        str(tmp_path / "a"), "X").replace(_planned_in(default.out), _planned_in(quiet.out))
    assert _plan(tmp_path / "v", "-v") == 0
    verbose = capsys.readouterr().err
    assert "plan-pass: searching passes and planning" in verbose
    assert "plan-pass: debug: orbit.passes: pass search: 7 satellite(s) over FER Zagreb" in verbose
    assert "plan-pass: debug: planner.job: chose " in verbose and "solver convex" in verbose
    assert "plan-pass: debug: planner.job: window " in verbose and " knots, convex " in verbose
    assert "plan-pass: debug: planner.job: planned in " in verbose


def _planned_in(out: str) -> str:
    """The summary's timing (it differs from run to run)."""
    import re
    return re.search(r"planned in [0-9.]+ s", out).group(0)


def test_plan_pass_quiet_keeps_warnings_and_errors(tmp_path, capsys):
    mixed = tmp_path / "mixed.tle"
    mixed.write_text("NOAA 15\n1 25338U 98030A   23185.69417131  .00000239  00000+0  11765-3 0  9998\n"
                     "2 25338  98.6045 214.4507 0009144 261.5486  98.4658 14.26346062307754\n"
                     "ISS\n1 25544U 98067A   23186.10968024 -.00120065  00000+0 -21640-2 0  9991\n"
                     "2 25544  51.6388 239.6867 0000584  94.6274 310.4783 15.49533251404577\n")
    argv = ["--list", "--elements", str(mixed), "--skip-bad", "--start", "2023-07-04T00:00:00Z", "--hours", "2"]
    assert plan_main(argv + ["-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err.startswith("plan-pass: skipped bad entry: ") and "checksum" in quiet.err
    assert quiet.err.count("\n") == 1 and "Passes over FER Zagreb" in quiet.out
    assert plan_main(argv) == 0
    assert capsys.readouterr().err == quiet.err            # a warning is a warning by default too
    assert plan_main(["-q", "--station", "45.8,400"]) == 1
    assert capsys.readouterr().err == ("plan-pass: error: station '45.8000,400.0000': longitude_deg = 400.0, "
                                       "expected a number in -180..360\n")


def test_fit_pointing_quiet_leaves_the_table_and_drops_the_note(tmp_path, capsys):
    import numpy as np
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0, 360, 40), rng.uniform(5, 85, 40)])
    rows = ["azimuth_deg,elevation_deg,offset_azimuth_deg,offset_elevation_deg"]
    rows += [f"{a:.4f},{e:.4f},{0.1 / np.cos(np.radians(e)) + rng.normal(0, 0.003):.6f},"
             f"{-0.05 + rng.normal(0, 0.003):.6f}" for a, e in q]
    offsets = tmp_path / "offsets.csv"
    offsets.write_text("\n".join(rows) + "\n")
    argv = [str(offsets), "--mount", "azel-4dps", "--terms", "ia_deg,ie_deg", "--out", str(tmp_path / "m.toml")]
    assert fit_main(argv) == 0
    default = capsys.readouterr()
    assert default.err == f"fit-pointing: wrote {tmp_path / 'm.toml'}\n" and "[pointing_model]" in default.out
    assert fit_main(argv + ["-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out == default.out


def test_track_pass_quiet_keeps_the_refusal(tmp_path, capsys):
    plan = tmp_path / "x.setpoints.csv"
    plan.write_text("not a plan\n")
    assert track_main([str(plan), "--rotator", "rotctld://127.0.0.1:4533", "--speedup", "0", "-q"]) == 2
    assert capsys.readouterr().err == ("track-pass: usage: --speedup needs --rotator sim://, or rotctld:// with --now "
                                       "and --anchor and a speed-up > 0 (a rehearsal against python -m "
                                       "hardware.simulator rotctld run with the same --now, --anchor and --speedup); a "
                                       "real rotator does not speed up\n")


def test_sweep_passes_verbose_says_its_units_and_quiet_says_nothing_but_the_result(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('days = 0.3\nmounts = ["azel"]\nbetas_deg = [0]\nrates_deg_s = [4]\nlink = "none"\n')
    argv = ["--config", str(cfg), "--workers", "1"]
    assert sweep_main(argv + ["--out", str(tmp_path / "v"), "-v"]) == 0
    verbose = capsys.readouterr()
    assert "sweep-passes: debug: studies.sweep: sweep: 1 cells (1 to do), 1 units of work (1 to do)" in verbose.err
    assert "sweep-passes: debug: studies.sweep: unit " in verbose.err and " done (1 of 1, " in verbose.err
    assert sweep_main(argv + ["--out", str(tmp_path / "q"), "-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out.splitlines()[-1].startswith(f"wrote {tmp_path / 'q' / 'sweep.csv'} (1 cells)")


@pytest.mark.parametrize("module, argv, said", [
    ("planner.cli", ["--station", "45.8,400", "-q"], "plan-pass: error: station '45.8000,400.0000': longitude_deg"),
    ("studies.sweep_cli", ["--config", "missing-file.toml"], "sweep-passes: error: [Errno 2]"),
    ("hardware.cli", ["--rotator", "sim://"], "track-pass: usage: give a setpoint file or --plan"),
])
def test_python_dash_m_logs_as_the_console_script_does(module, argv, said):
    """Under python -m the module is __main__: its lines must still reach the package's logger."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", module, *argv], env=env, capture_output=True, text=True,
                          cwd=root, timeout=60)
    assert proc.returncode in (1, 2) and proc.stderr.startswith(said), proc.stderr
    assert proc.stderr.count("\n") == 1
