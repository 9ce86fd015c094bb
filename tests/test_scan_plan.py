"""A plan with a scan reserved (planner.scanplan), its pauses, the sum checked independently
(tests/validator.py), plan-pass --scan and --time-offset, the corrections file."""

import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import orbit
from hardware.link import LINK_PRESETS
from orbit.synthetic import CircularPass
from planner import LimitError, load_mount, read_setpoints
from planner.corrections import COLUMNS, parse_time_offset, time_offset_from_file, write_corrections
from planner.plan import PlanOptions, plan_pass
from planner.scan import Scan, ScanPlan, conical_scan, scan_from_spec, scan_sum, validate_scan_sum
from planner.setpoints import mount_to_dict

from validator import check, check_scan_sum, scan_room_core

warnings.filterwarnings("ignore", message="Solution may be inaccurate")
AZEL = load_mount("azel-4dps")
BEAM = LINK_PRESETS["fersat-x"].beamwidth_deg


def checked(plan):
    """The plan's rows inside the limits, and the rows plus the scan (by the validator's own scan,
    geometry and differences) too; the library's figures the same."""
    md = mount_to_dict(plan.mount)
    check(md, plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, plan.los_enu, plan.error_deg)
    doc = plan.scan_plan.to_dict()
    margins, dq, *_ = check_scan_sum(md, plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, doc)
    lib = scan_sum(plan, plan.scan_plan)
    assert np.max(np.abs(lib.q_deg - plan.q_deg - dq)) < 1e-6          # the same joint offsets
    for key, m in margins.items():
        assert m >= 0.0 and abs(m - lib.running_margin[key]) < 1e-3, (key, m, lib.running_margin[key])
    return margins


@pytest.fixture(scope="module")
def iss_pass(catalogue):
    passes = orbit.find_passes(catalogue.select(["25544"]), orbit.PRESET_STATIONS["fer-zagreb"],
                               "2023-07-05T04:00", "2023-07-05T05:00", 0.0)
    return max(passes, key=lambda p: p.max_elevation_deg)      # 85.7 deg: the azimuth keyhole


@pytest.fixture(scope="module")
def iss_scanned(iss_pass):
    return plan_pass(iss_pass, AZEL, PlanOptions(scan=conical_scan(BEAM, 4.0)))


def test_keyhole_pass_with_the_scan_keeps_the_sum_inside_every_limit_and_pauses_at_the_keyhole(iss_pass, iss_scanned):
    plan = iss_scanned
    margins = checked(plan)
    sp = plan.scan_plan
    # one pause, over the keyhole, said in the notes; elsewhere the scan runs with room to spare
    assert len(sp.pauses) == 1
    (a, b), = sp.pauses
    assert 300.0 < a < 315.0 and 340.0 < b < 356.0 and "azimuth axis's whole rate" in sp.reasons[0]
    assert any(n.startswith(f"scan paused t={a:.1f}..{b:.1f} s (keyhole: the plan needs the azimuth") for n in plan.notes)
    assert min(margins.values()) > 0.5
    # the keyhole plan is not starved: within 1.5 % of the worst error without the scan (4.894 against
    # 4.857 deg: the reservation at the keyhole window's edges, outside the pause)
    bare = plan_pass(iss_pass, AZEL, PlanOptions())
    assert plan.metrics()["max_error_deg"] <= bare.metrics()["max_error_deg"] * 1.015
    # without its pause the scan breaks the azimuth rate: the sum unfaded, checked independently
    with pytest.raises(AssertionError, match="azimuth rate"):
        check_scan_sum(mount_to_dict(plan.mount), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2,
                       sp.to_dict(), faded=False)


def test_the_pause_is_exactly_where_the_plan_leaves_no_room_widened_by_half_a_period(iss_scanned):
    plan = iss_scanned
    sp = plan.scan_plan
    core = scan_room_core(mount_to_dict(plan.mount), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2,
                          sp.to_dict())
    core &= (plan.t_s >= 0) & (plan.t_s <= plan.pass_.duration_s)
    t = plan.t_s[core]
    (a, b), = sp.pauses
    half, step = 0.5 * sp.scan.period_s, 1.0 / plan.options.rate_hz     # (step: one controller sample)
    # the pause is set on the plan made first (the whole limits), the final plan's differs from it at the
    # keyhole by tenths of a second: the core inside the pause, its edges within half a period + 0.5 s
    assert a < t.min() and t.max() < b
    assert abs(a - (t.min() - half)) <= 0.5 and abs(b - (t.max() + half)) <= 0.5
    # and nowhere else: the scan runs (its fade aside) over the rest of the pass
    runs = sp.envelope(plan.t_s) == 1.0
    inside = (plan.t_s >= 0) & (plan.t_s <= plan.pass_.duration_s)
    assert np.sum(inside & ~runs) * step < (b - a) + 4 * sp.ramp_s + 1.0


def test_a_sum_that_breaks_a_limit_is_refused(iss_scanned):
    plan = iss_scanned
    no_pause = ScanPlan(plan.scan_plan.scan, 0.0, plan.pass_.duration_s)
    with pytest.raises(LimitError, match="azimuth rate limit at t=3"):
        validate_scan_sum(plan, no_pause)
    assert validate_scan_sum(plan, plan.scan_plan).worst_margin >= 0.0


def test_the_sidecar_carries_the_scan_and_the_file_rows_pass_the_validator(tmp_path, iss_pass, iss_scanned):
    from planner.job import PlanJob, write_outputs
    job = PlanJob(iss_scanned, iss_pass, 1, iss_scanned.notes, scan_link="fersat-x")
    csv_path, json_path = write_outputs(job, tmp_path, figure=False)
    table = read_setpoints(csv_path)
    doc = table.metadata["scan"]
    assert doc == json.loads(json.dumps(iss_scanned.scan_plan.to_dict()))
    assert ScanPlan.from_dict(doc) == iss_scanned.scan_plan
    check_scan_sum(table.metadata["mount"], table.t_s, table.q_deg, table.rate_deg_s, table.accel_deg_s2, doc)
    summary = table.metadata["summary"]["scan"]
    assert summary["loss"]["radius_loss_db"] == pytest.approx(0.2, abs=1e-4)
    assert summary["pause_lines"] == iss_scanned.scan_plan.pause_lines()


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["conical", "lissajous"]), radius=st.floats(0.03, 0.3), period=st.floats(2.0, 12.0),
       cpa=st.floats(5.0, 400.0), altitude=st.floats(450.0, 900.0))
def test_property_random_scans_and_passes_keep_the_sum_inside_the_limits(kind, radius, period, cpa, altitude):
    p = CircularPass(altitude, cpa, 10.0, 5.0)
    plan = plan_pass(p, AZEL, PlanOptions(solver="convex", scan=Scan(kind, radius, period)))
    checked(plan)
    sp = plan.scan_plan
    # every pause holds samples where the scan, running, would break a limit
    core = scan_room_core(mount_to_dict(plan.mount), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2,
                          sp.to_dict())
    for a, b in sp.pauses:
        assert core[(plan.t_s >= a) & (plan.t_s <= b)].any() or "fades" in " ".join(sp.reasons)


def test_scan_spec_defaults_and_refusals():
    s = scan_from_spec("conical", BEAM)
    assert s.radius_deg == pytest.approx(BEAM * math.sqrt(0.2 / 12)) and s.period_s == 4.0
    assert scan_from_spec("lissajous:0.1:6", BEAM) == Scan("lissajous", 0.1, 6.0)
    assert scan_from_spec("conical::6", BEAM).period_s == 6.0
    for bad, words in (("spiral", "KIND one of"), ("conical:-1", "RADIUS_DEG '-1'"), ("conical:0.1:x", "PERIOD_S 'x'"),
                       ("conical:1:2:3", "expected KIND")):
        with pytest.raises(ValueError, match=words):
            scan_from_spec(bad, BEAM)


def test_on_off_mounts_and_start_states_refuse_a_scan(iss_pass):
    with pytest.raises(ValueError, match="on-off controller"):
        plan_pass(iss_pass, load_mount("souza-2012-onoff"), PlanOptions(scan=conical_scan(BEAM, 4.0)))


# ---- --time-offset ------------------------------------------------------------------------------
def test_shifted_look_angles_are_the_unshifted_ones_s_later_up_to_the_earth_rotation_term(iss_pass):
    from orbit.frames import EARTH_ROTATION_RAD_S, gmst_rad, teme_to_ecef
    base = iss_pass.propagator
    st_ = iss_pass.station
    for shift in (0.5, 2.0, -5.0):
        moved = orbit.OffsetPropagator(base, shift)
        t = iss_pass.aos_s + np.linspace(0.0, iss_pass.duration_s, 57)
        a = orbit.look_angles(moved, st_, t)
        b = orbit.look_angles(base, st_, t + shift)
        # closed form: the shifted satellite at t is the unshifted one at t + S turned with the Earth by
        # the sidereal angle over S (its ECEF position rotated about the pole)
        s = base.state_teme(t + shift)
        r, v = teme_to_ecef(s.r_teme_km, s.v_teme_km_s, t + shift)
        ang = gmst_rad(t + shift) - gmst_rad(t)
        c, sn = np.cos(ang), np.sin(ang)
        rot = np.column_stack([c * r[:, 0] - sn * r[:, 1], sn * r[:, 0] + c * r[:, 1], r[:, 2]])
        exact = st_.look(t, rot, v)
        assert np.max(np.abs(a.azimuth_deg - exact.azimuth_deg)) < 1e-6
        assert np.max(np.abs(a.elevation_deg - exact.elevation_deg)) < 1e-6
        # the difference from "S later" is the Earth's turn: w S times the satellite's distance from the pole
        # axis, over the range (the module docstring's 0.5 km per second)
        el_a, el_b = np.radians(a.elevation_deg), np.radians(b.elevation_deg)
        az_a, az_b = np.radians(a.azimuth_deg), np.radians(b.azimuth_deg)
        ua = np.column_stack([np.cos(el_a) * np.sin(az_a), np.cos(el_a) * np.cos(az_a), np.sin(el_a)])
        ub = np.column_stack([np.cos(el_b) * np.sin(az_b), np.cos(el_b) * np.cos(az_b), np.sin(el_b)])
        d = np.degrees(np.arccos(np.clip(np.sum(ua * ub, axis=1), -1, 1)))
        bound = np.degrees(EARTH_ROTATION_RAD_S * abs(shift) * np.hypot(r[:, 0], r[:, 1]) / b.range_km)
        assert np.all(d <= bound * 1.001 + 1e-9) and np.max(d) > 0.2 * np.max(bound)


def _corrections(path, rows, norad=25544):
    out = [{"time_utc": f"2023-07-05T04:2{k}:00Z", "t_s": 60.0 * k, "along_track_s": tau, "along_track_sigma_s": 0.01,
            "cross_track_km": 0.9, "cross_track_sigma_km": 0.05, "bias1_deg": 0.1, "bias1_sigma_deg": 0.01,
            "bias2_deg": -0.1, "bias2_sigma_deg": 0.01, "level_db": 0.0, "converged": conv}
           for k, (tau, conv) in enumerate(rows)]
    return write_corrections(path, out, {"norad_id": norad, "satellite": "ISS (ZARYA)"})


def test_corrections_file_gives_the_last_converged_along_track_offset(tmp_path):
    f = _corrections(tmp_path / "x.corrections.csv", [(0.0, False), (1.2, True), (1.25, True), (9.0, False)])
    assert f.read_text().splitlines()[2] == ",".join(COLUMNS)
    off = time_offset_from_file(f, 25544)
    assert off.along_track_s == 1.25 and off.sigma_s == 0.01 and off.cross_track_km == 0.9
    with pytest.raises(ValueError, match="is for NORAD 25544, the plan is for 39422"):
        time_offset_from_file(f, 39422)
    with pytest.raises(ValueError, match="no converged row"):
        time_offset_from_file(_corrections(tmp_path / "y.csv", [(1.0, False)]))
    bad = tmp_path / "z.csv"
    bad.write_text(f.read_text().replace("1.25,", "soon,"))
    with pytest.raises(ValueError, match="along_track_s = 'soon', expected a number"):
        time_offset_from_file(bad)
    assert parse_time_offset("0.5").along_track_s == 0.5
    with pytest.raises(ValueError, match="within"):
        parse_time_offset("1e4")


def test_plan_pass_with_scan_and_a_corrections_file(tmp_path, capsys):
    from planner.cli import main
    f = _corrections(tmp_path / "ISS.corrections.csv", [(1.5, True)])
    rc = main(["--scan", "conical::5", "--time-offset", str(f), "--json", "--no-figure", "--out", str(tmp_path),
               "--solver", "convex", "--satellite", "25544", "--pass", "keyhole"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["time_offset"]["along_track_s"] == 1.5 and s["time_offset"]["source"] == "corrections file ISS.corrections.csv"
    from planner.cli import format_summary  # the file's cross-track estimate is said not applied
    assert "    (the file's cross-track estimate, +0.900 km, is not applied: a plan shifts the elements along " \
           "track only)" in format_summary(s)
    assert s["scan"]["period_s"] == 5.0 and s["scan"]["loss"]["radius_loss_db"] == pytest.approx(0.2, abs=1e-4)
    assert s["scan"]["pause_lines"] and s["scan"]["sum_margin"]["margin"] >= 0.0
    meta = json.loads(next(tmp_path.glob("*.plan.json")).read_text())
    assert meta["time_offset"]["along_track_s"] == 1.5 and meta["scan"]["pauses"]
