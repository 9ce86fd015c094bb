"""The on-off plan's sidecar as a live run and an operator read it: the 1 Hz planned error keeps the
schedule's peaks, and the summary's pre-position times are the schedule's own first row."""

import csv
import json
from datetime import datetime, timedelta

import numpy as np

from planner.cli import main as plan_main
from planner.job import error_envelope


def _utc(s):
    return datetime.fromisoformat(s.replace("Z", "+00:00"))


def test_error_envelope_is_the_worst_within_the_half_width():
    t = np.arange(0.0, 10.0, 0.25)
    err = np.mod(t, 1.3)                                  # a sawtooth with peaks between whole seconds
    at = np.arange(0.0, 10.0, 1.0)
    env = error_envelope(t, err, at, 1.0)
    expected = [max(e for x, e in zip(t, err) if abs(x - a) <= 1.0) for a in at]
    assert np.array_equal(env, expected)
    assert np.all(env >= np.interp(at, t, err))


def test_schedule_sidecar_keeps_the_peak_error_and_the_preposition_times_of_its_first_row(tmp_path):
    assert plan_main(["--mount", "g5500-gs232b", "--satellite", "25544", "--out", str(tmp_path)]) == 0
    path = next(tmp_path.glob("*.schedule.csv"))
    rows = list(csv.DictReader(open(path)))
    side = json.loads(path.with_name(path.name.replace(".schedule.csv", ".plan.json")).read_text())
    worst_row = max(float(r["planned_max_error_deg"]) for r in rows)
    # the 1 Hz table a live run takes its tolerance from: sampled, it missed the keyhole peak
    # (2.67 against 2.93 deg on this pass); the envelope keeps it
    assert max(side["line_of_sight"]["planned_worst_error_deg"]) >= worst_row - 1e-6
    s = side["summary"]
    assert abs(s["plan"]["max_error_deg"] - worst_row) < 1e-4
    pre = s["preposition"]
    assert rows[0]["event"] == "preposition"
    # the slew starts when the pre-position command is sent and ends before AOS
    assert abs((_utc(pre["start_utc"]) - _utc(rows[0]["time_utc"])).total_seconds()) <= 0.05
    on_target = _utc(pre["start_utc"]) + timedelta(seconds=pre["duration_s"])
    assert abs((_utc(pre["on_target_utc"]) - on_target).total_seconds()) <= 0.1
    assert _utc(pre["on_target_utc"]) < _utc(s["aos"])
    assert "CasADi" not in s["best_time_above_tolerance"]["how"]


def test_a_corrupt_schedule_cell_is_named_with_its_column_and_value(tmp_path):
    import shutil

    import pytest

    from planner.schedule_file import read_schedule
    assert plan_main(["--mount", "g5500-gs232b", "--satellite", "25544", "--out", str(tmp_path)]) == 0
    path = next(tmp_path.glob("*.schedule.csv"))
    lines = path.read_text().splitlines()
    side = path.with_name(path.name.replace(".schedule.csv", ".plan.json"))
    for col, bad, expected in [("elevation_target_deg", "1x.0", "expected a number"),
                               ("azimuth_start", "2", "expected 0 or 1")]:
        k = lines[0].split(",").index(col)
        cells = lines[4].split(",")
        cells[k] = bad
        broken = tmp_path / "b" / path.name
        broken.parent.mkdir(exist_ok=True)
        broken.write_text("\n".join(lines[:4] + [",".join(cells)] + lines[5:]) + "\n")
        shutil.copy(side, broken.with_name(side.name))
        with pytest.raises(ValueError, match=f"row 5: {col} is '{bad}', {expected}"):
            read_schedule(broken)


def test_a_slow_spid_spends_the_keyhole_bound_only_around_the_keyhole(tmp_path):
    """SPID at 1.5 deg/s on the default ISS pass (85.7 deg): the keyhole needs about 17.6 deg. The
    raise used to grow (at 4 x the floor, below what the keyhole needs) to the whole pass: 17.5 deg
    off from AOS, 652 of 654 s above the 1 deg tolerance, longer than every baseline's. Now it is
    spent around the keyhole: the start and the end of the pass are within the tolerance."""
    import numpy as np

    from planner.schedule_file import read_schedule
    assert plan_main(["--mount", "spid-rot2prog", "--satellite", "25544", "--out", str(tmp_path)]) == 0
    path = next(tmp_path.glob("*.schedule.csv"))
    s = json.loads(path.with_name(path.name.replace(".schedule.csv", ".plan.json")).read_text())["summary"]
    plan, base = s["plan"], s["baselines"]
    assert s["braking_s"] == 0.0          # the schedule's grid ends a sample before LOS: no braking (was -0.01)
    assert plan["max_error_deg"] <= 0.5 * min(base["gpredict"]["max_error_deg"], base["satnogs"]["max_error_deg"])
    assert plan["time_above_tolerance_s"] < min(b["time_above_tolerance_s"] for b in base.values()) + 60.0
    t, _, _, planned = read_schedule(path).line_of_sight()
    tol = plan["tolerance_deg"]
    assert np.all(planned[(t >= 10) & (t <= 120)] <= tol + 1e-9)       # the first two minutes
    assert np.all(planned[t >= t[-1] - 120] <= tol + 1e-9)              # the last two
