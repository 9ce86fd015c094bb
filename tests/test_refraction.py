"""Refraction (issue 25): the apparent elevation the antenna points at.

References: ITU-R P.834-9's published coefficients (equations 9 and 14, typed here again from the
Recommendation, not imported), Skyfield's Bennett implementation (``skyfield.earthlib``) for the
optical option, and Skyfield's geometric look angles (an independent SGP4 and frames) for the
setpoint file's apparent targets. Tolerances in degrees and seconds.
"""

import csv
import datetime as dt
import json

import numpy as np
import pytest
from skyfield import earthlib
from skyfield.api import EarthSatellite, load, wgs84

import orbit
from orbit.refraction import Refraction, bennett_deg, p834_lowest_elevation_deg

TS = load.timescale(builtin=True)
ZAGREB = dict(name="FER Zagreb", latitude_deg=45.8010, longitude_deg=15.9710, height_m=160.0)


def _p834_eq14_deg(theta0_deg, h_km):
    """ITU-R P.834-9 equation (14): tau_fs(h, theta0) in degrees, theta0 the free-space elevation."""
    t = np.asarray(theta0_deg, float)
    return 1.0 / (1.728 + 0.5411 * t + 0.03723 * t ** 2 + h_km * (0.1815 + 0.06272 * t + 0.01138 * t ** 2)
                  + h_km ** 2 * (0.01727 + 0.008288 * t))


def _p834_eq9_deg(theta_deg, h_km):
    """ITU-R P.834-9 equation (9): tau(h, theta) in degrees, theta the apparent elevation."""
    t = np.asarray(theta_deg, float)
    return 1.0 / (1.314 + 0.6437 * t + 0.02869 * t ** 2 + h_km * (0.2305 + 0.09428 * t + 0.01096 * t ** 2)
                  + 0.008583 * h_km ** 2)


def _p834_model_deg(theta0_deg, h_km):
    """The documented model above the grazing ray: equation (14) times the zenith fade sqrt(1 - sin^8)."""
    t = np.asarray(theta0_deg, float)
    return _p834_eq14_deg(t, h_km) * np.sqrt(1.0 - np.sin(np.radians(np.clip(t, 0.0, 90.0))) ** 8)


def _toml(tmp_path, name="st", **keys):
    path = tmp_path / f"{name}.toml"
    path.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in {**ZAGREB, **keys}.items()))
    return path


# -- the models against their references ----------------------------------------------------

@pytest.mark.parametrize("height_m", [0.0, 160.0, 1000.0, 3000.0])
def test_p834_values_at_the_elevations_it_is_fitted_for(height_m):
    theta0 = np.array([0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0])
    mine = Refraction("itu-r-p834").correction_deg(theta0, height_m)
    assert np.max(np.abs(mine - _p834_eq14_deg(theta0, height_m / 1000.0))) < 1e-5
    # the two published fits (from the geometric and from the apparent elevation) describe one
    # bending: each coefficient set checks the other's transcription
    assert np.max(np.abs(_p834_eq9_deg(theta0 + mine, height_m / 1000.0) - mine)) < 0.012


def _ray_traced_offset_deg(apparent_deg, height_km, target_altitude_km):
    """(apparent - geometric elevation, geometric elevation) in deg of a target at an altitude, by
    tracing the ray through P.453's reference atmosphere (refractivity 315 exp(-h / 7.35 km)) over
    a spherical Earth of 6370 km (P.834's): Bouguer's invariant n r cos(elevation) along the ray."""
    from scipy.integrate import quad
    n = lambda h: 1.0 + 315e-6 * np.exp(-h / 7.35)
    r0, rs = 6370.0 + height_km, 6370.0 + target_altitude_km
    c = n(height_km) * r0 * np.cos(np.radians(apparent_deg))
    # the central angle the ray sweeps, with r = r0 + u^2 (no singularity at a horizontal start)
    dphi = lambda u: 2 * u * c / ((r0 + u * u) * np.sqrt(max((n(height_km + u * u) * (r0 + u * u)) ** 2 - c * c,
                                                                1e-300)))
    phi = quad(dphi, 0.0, np.sqrt(rs - r0), limit=500, epsabs=1e-14)[0]
    geometric = np.degrees(np.arctan2(rs * np.cos(phi) - r0, rs * np.sin(phi)))
    return apparent_deg - geometric, geometric


@pytest.mark.parametrize("target_altitude_km, tolerance_deg", [(500.0, 0.035), (36000.0, 0.012)])
def test_p834_against_a_ray_traced_reference_atmosphere(target_altitude_km, tolerance_deg):
    """Physics apart from the fit: P.834 fits the bending of a ray from beyond the atmosphere; a LEO
    satellite at the horizon sees 0.03 deg less of it (the bent path's parallax at 2,500 km)."""
    for apparent in (0.0, 0.5, 1.0, 2.0, 5.0, 10.0):
        offset, geometric = _ray_traced_offset_deg(apparent, 0.16, target_altitude_km)
        model = float(Refraction("itu-r-p834").correction_deg(geometric, 160.0))
        assert abs(model - offset) < tolerance_deg, (apparent, model, offset)


def test_p834_at_the_issues_figures_for_fer_zagreb():
    r = Refraction("itu-r-p834").correction_deg(np.array([0.0, 10.0]), 160.0)
    assert r[0] == pytest.approx(0.569, abs=5e-4) and r[1] == pytest.approx(0.0895, abs=5e-4)


@pytest.mark.parametrize("pressure_hpa, temperature_c", [(1010.0, 10.0), (850.0, -10.0), (1030.0, 30.0)])
def test_bennett_against_skyfield(pressure_hpa, temperature_c):
    apparent = np.linspace(-1.0, 89.9, 400)
    sky = earthlib.refraction(apparent, temperature_c, pressure_hpa)
    mine = bennett_deg(apparent, pressure_hpa, temperature_c)
    # Skyfield rounds Meeus's factor 283 / 1010 to 0.28: 7e-4 of the refraction
    assert np.max(np.abs(mine - sky)) < 1e-3 and np.max(np.abs(mine - sky) / np.maximum(sky, 1e-3)) < 1e-3
    geometric = np.linspace(-1.4, 89.8, 400)
    geometric = geometric[earthlib.refract(geometric, temperature_c, pressure_hpa) >= -1.0]
    model = Refraction("bennett", pressure_hpa, temperature_c)
    assert np.max(np.abs(model.apparent_elevation_deg(geometric, 160.0)
                         - earthlib.refract(geometric, temperature_c, pressure_hpa))) < 1e-3


def test_bennett_defaults_to_the_standard_atmosphere_at_the_station_height():
    p, t = Refraction("bennett").surface(1500.0)
    assert p == pytest.approx(845.6, abs=0.1) and t == pytest.approx(5.25, abs=1e-9)
    assert Refraction("bennett", pressure_hpa=900.0).surface(1500.0) == (900.0, pytest.approx(5.25))


@pytest.mark.parametrize("model", ["itu-r-p834", "bennett"])
@pytest.mark.parametrize("height_m", [-400.0, 0.0, 160.0, 1500.0, 3000.0])
def test_apparent_elevation_rises_with_the_geometric_never_faster_and_is_finite(model, height_m):
    """What the pass search's rate bound and the planner's derivatives rely on, over the whole sky."""
    e = np.linspace(-90.0, 90.0, 180_001)
    a = Refraction(model).apparent_elevation_deg(e, height_m)
    slope = np.diff(a) / np.diff(e)
    assert np.all(np.isfinite(a)) and np.all(a <= 90.0)
    assert slope.min() > 0.2 and slope.max() < 1.0 + 1e-6
    assert np.all(Refraction(model).correction_deg(e, height_m) >= 0.0)
    coarse = e[::50]
    back = Refraction(model).geometric_elevation_deg(Refraction(model).apparent_elevation_deg(coarse, height_m), height_m)
    assert np.max(np.abs(back - coarse)) < 1e-8


def test_line_of_sight_stays_smooth_through_the_zenith():
    """The shift vanishes at the zenith, so a pass through it has no jump in its apparent direction."""
    st = orbit.Station("z", 45.8, 15.97, 160.0, refraction=Refraction("itu-r-p834"))
    az = np.radians(np.array([0.0, 180.0, 90.0, 270.0]))
    el = np.radians(90.0 - 1e-4)
    enu = np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.full(4, np.sin(el))]) * 800.0
    r = enu @ st.enu_rotation + st.ecef_km
    la = st.look(np.zeros(4), r, np.zeros_like(r))
    # 2e-4 deg apart geometrically (opposite sides of the zenith); apparent, no further apart
    sep = np.degrees(np.arccos(np.clip(la.los_enu[0] @ la.los_enu[1], -1, 1)))
    assert sep < 2e-4 + 1e-6 and np.all(la.elevation_deg <= 90.0)


# -- station files ---------------------------------------------------------------------------

def test_station_files_take_refraction_and_default_to_none(tmp_path):
    assert orbit.load_station_file(_toml(tmp_path)).refraction == Refraction()
    st = orbit.load_station_file(_toml(tmp_path, refraction="bennett", pressure_hpa=990.0, temperature_c=5.0))
    assert st.refraction == Refraction("bennett", 990.0, 5.0)
    assert "refraction bennett (990.0 hPa, 5.0 C)" in st.position_text()
    assert orbit.station_from_text(str(_toml(tmp_path, refraction="itu-r-p834"))).refraction.model == "itu-r-p834"
    assert all(not s.refraction.on for s in orbit.PRESET_STATIONS.values())


@pytest.mark.parametrize("keys, quoted", [
    (dict(refraction="itu-r-p835"), ["refraction = 'itu-r-p835'", "'itu-r-p834', 'bennett', 'none'"]),
    (dict(refraction=834), ["refraction = 834", "expected one of"]),
    (dict(refraction="bennett", pressure_hpa=-5.0), ["pressure_hpa = -5.0", "hPa in 1..1100"]),
    (dict(refraction="bennett", temperature_c=120), ["temperature_c = 120", "-90..60"]),
    (dict(refraction="bennett", pressure_hpa="1013"), ["pressure_hpa = '1013'", "expected a number"]),
    (dict(refraction="itu-r-p834", pressure_hpa=1000.0), ["pressure_hpa = 1000.0", "takes no pressure_hpa",
                                                          "bennett takes pressure_hpa, temperature_c"]),
    (dict(refraction="bennett", relative_humidity_pct=60), ["relative_humidity_pct = 60", "no refraction model"]),
    (dict(refraction="itu-r-p834", height_m=4200.0), ["height_m = 4200.0", "at most 3000 m", "'bennett'"]),
    (dict(refraktion="bennett"), ["unknown key(s) ['refraktion']"]),
])
def test_bad_refraction_in_a_station_file_is_refused_naming_the_value(tmp_path, keys, quoted):
    path = _toml(tmp_path, **keys)
    with pytest.raises(ValueError) as exc:
        orbit.load_station_file(path)
    assert str(path) in str(exc.value)
    for text in quoted:
        assert text in str(exc.value), (text, str(exc.value))


def test_plan_pass_refuses_a_bad_station_file_with_exit_1(tmp_path, capsys):
    from planner.cli import main
    path = _toml(tmp_path, refraction="bennett", pressure_hpa=-1013.25)
    assert main(["--station", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "pressure_hpa = -1013.25" in err and "expected a number of hPa" in err


# -- the pass search -------------------------------------------------------------------------

@pytest.mark.filterwarnings("ignore::orbit.StaleElementsWarning")
def test_pass_search_finds_aos_and_los_on_the_apparent_elevation(catalogue, tmp_path):
    sats = [s for s in catalogue if s.name.strip() in ("ISS (ZARYA)", "NOAA 19", "NOAA 15")]
    on = orbit.load_station_file(_toml(tmp_path, refraction="itu-r-p834"))
    off = orbit.load_station_file(_toml(tmp_path, name="off"))
    start, end = "2023-07-04T00:00:00", "2023-07-05T00:00:00"
    p_on, p_off = (orbit.find_passes(sats, st, start, end, 0.0) for st in (on, off))
    inner = lambda ps: [p for p in ps if not p.starts_in_progress and not p.ends_in_progress]
    p_on, p_off = inner(p_on), inner(p_off)
    assert len(p_on) >= len(p_off) >= 6
    n = 0
    for g in p_off:
        a = next(p for p in p_on if p.satellite is g.satellite and p.aos_s <= g.tca_s <= p.los_s)
        la = a.look(np.array([0.0, a.duration_s]))
        assert np.max(np.abs(la.elevation_deg)) < 1e-3                      # apparent 0 at AOS and LOS
        assert np.all(np.abs(la.geometric_elevation_deg + 0.726) < 0.01)   # the radio horizon, geometric
        assert 10.0 < g.aos_s - a.aos_s < 40.0 and 10.0 < a.los_s - g.los_s < 40.0
        assert abs(a.tca_s - g.tca_s) < 0.05                               # culmination: the same instant
        shift = a.max_elevation_deg - g.max_elevation_deg
        assert shift == pytest.approx(float(_p834_model_deg(g.max_elevation_deg, 0.16)), abs=2e-3)
        n += 1
    assert n == len(p_off)


# -- the plan and its files ------------------------------------------------------------------

@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """A keyhole pass of the bundled example for the X/Y mount, over FER Zagreb with P.834."""
    from planner.job import PlanRequest, run_plan, write_outputs
    from planner.plan import PlanOptions
    tmp = tmp_path_factory.mktemp("refraction")
    station = _toml(tmp, refraction="itu-r-p834")
    job = run_plan(PlanRequest(station=str(station), mount="cgc-type1-xy", options=PlanOptions(solver="convex")))
    files = write_outputs(job, tmp / "out", ("csv", "tdm"))
    return job, files


def _sky_times(time_utc):
    dts = [dt.datetime.fromisoformat(t.replace("Z", "+00:00")) for t in time_utc]
    return TS.from_datetimes(dts)


def test_setpoint_targets_are_skyfields_geometric_elevation_plus_the_correction(planned):
    """The independent check of the issue: at every row of the CSV (pre-roll and braking rows too)."""
    job, files = planned
    _check_against_skyfield(job, files[0])


def test_the_check_holds_near_the_zenith_too_with_the_earth_rotation_skyfield_uses(tmp_path):
    """The bundled example's first keyhole pass for the default AZ/EL mount: the ISS at 85.7 deg,
    down to 420 km away, where the geometry is the most sensitive (0.01 deg per 70 m). Skyfield's
    builtin timescale turns the Earth by UT1 (DUT1 = -0.032 s then), which orbit takes from
    ``dut1_s`` (0 unless given: a 6 m shift of the station, 0.0014 deg of line of sight at that
    range, which is orbit.frames' documented neglect, not the refraction's): given the same DUT1, the
    CSV is within 0.001 deg of Skyfield plus the model at every row."""
    from planner.job import PlanRequest, run_plan, write_outputs
    from planner.plan import PlanOptions
    station = _toml(tmp_path, refraction="itu-r-p834")
    first = run_plan(PlanRequest(station=str(station), options=PlanOptions(solver="convex")))
    assert first.pass_.max_elevation_deg > 80.0
    dut1_s = float(_sky_times([orbit.isoformat(first.pass_.tca_s, 3)]).dut1[0])
    job = run_plan(PlanRequest(station=str(station), dut1_s=dut1_s, options=PlanOptions(solver="convex")))
    assert job.pass_.satellite.name == first.pass_.satellite.name and abs(job.pass_.aos_s - first.pass_.aos_s) < 1.0
    _check_against_skyfield(job, write_outputs(job, tmp_path / "out", ("csv",))[0])


def _check_against_skyfield(job, setpoints_csv):
    with open(setpoints_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    st = job.pass_.station
    sat = EarthSatellite.from_satrec(job.pass_.satellite.satrec, TS)
    topos = wgs84.latlon(st.latitude_deg, st.longitude_deg, elevation_m=st.height_m)
    alt, az, _ = (sat - topos).at(_sky_times([r["time_utc"] for r in rows])).altaz()
    apparent = np.array([float(r["target_elevation_deg"]) for r in rows])
    geometric = np.array([float(r["target_geometric_elevation_deg"]) for r in rows])
    assert alt.degrees.min() > p834_lowest_elevation_deg(0.16)[1]      # every row within the published fit
    expected = alt.degrees + _p834_model_deg(alt.degrees, 0.16)
    assert np.max(np.abs(apparent - expected)) < 1e-3
    assert np.max(np.abs(geometric - alt.degrees)) < 1e-3
    azimuth = np.array([float(r["target_azimuth_deg"]) for r in rows])
    # an azimuth difference is cos(elevation) times as large on the sky: compared there (near the
    # zenith the azimuth of the same direction swings fast)
    d_az = (azimuth - az.degrees + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(d_az * np.cos(np.radians(alt.degrees)))) < 1e-3
    assert len(rows) > 1000 and np.max(apparent - geometric) > 0.5        # the horizon rows are in it


def test_the_plan_tracks_the_apparent_target_and_its_summary_says_so(planned):
    from planner.cli import format_summary
    job, files = planned
    s = job.summary()
    r = s["refraction"]
    assert r["model"] == "itu-r-p834" and r["aos_shift_deg"] == pytest.approx(0.726, abs=2e-3)
    assert 10.0 < r["aos_earlier_s"] < 40.0 and 10.0 < r["los_later_s"] < 40.0
    line = next(ln for ln in format_summary(s).splitlines() if "refraction" in ln)
    assert line.startswith(f"  refraction itu-r-p834: +{r['aos_shift_deg']:.3f} deg at AOS")
    assert f"AOS {r['aos_earlier_s']:.1f} s earlier" in line
    # the planned beam points at the apparent line of sight: its error is counted against it
    plan = job.plan
    u = job.pass_.los_enu(plan.t_s)
    assert np.allclose(plan.los_enu, u, atol=1e-12)
    beam = plan.mount.forward(plan.q_deg)
    err = np.degrees(np.arccos(np.clip(np.sum(beam * u, axis=1), -1, 1)))
    assert np.max(np.abs(err - plan.error_deg)) < 1e-5        # (arccos near 0: 2e-6 deg of round-off)
    meta = json.loads(files[1].read_text())
    assert meta["station"]["refraction"] == {"model": "itu-r-p834"} and meta["format_version"] == 2
    tdm = next(f for f in files if f.suffix == ".tdm").read_text()
    assert "COMMENT angles apparent: the beam points along the refracted ray (refraction itu-r-p834" in tdm   # X/Y: XEYN


def test_an_xy_keyhole_plan_with_refraction_is_as_good_at_1_s_knots_as_at_half_that(tmp_path):
    """SwissCube's pass of the bundled example on cgc-type1-xy with P.834 (its keyhole near LOS):
    the plan's worst error is counted at the controller rate, its windows' solvers see it at their
    knots. At 1 s knots the window at LOS left the line of sight between knots where the mount
    starts braking before LOS (0.0740 deg at 10 Hz, 0.0631 at the knots): the window whose knots miss
    the plan's worst error is solved again at finer knots, so the default plan is within 2 % of the
    plan at 0.5 s knots, and its worst error is within KNOT_GAP of its window's worst at the knots."""
    from planner.job import PlanRequest, run_plan
    from planner.plan import PlanOptions
    from planner.windows import FINEST_KNOT_S, KNOT_GAP
    station = str(_toml(tmp_path, refraction="itu-r-p834"))
    plans = {h: run_plan(PlanRequest(station=station, mount="cgc-type1-xy", options=PlanOptions(knot_spacing_s=h))).plan
             for h in (1.0, 0.5)}
    coarse, fine = plans[1.0], plans[0.5]
    assert coarse.pass_.satellite.name.strip() == "SWISSCUBE" and coarse.pass_.station.refraction.on
    worst = [float(p.metrics()["max_error_deg"]) for p in (coarse, fine)]
    assert worst[0] <= worst[1] * 1.02, (worst, coarse.notes)
    ins = coarse.in_pass
    k = int(np.argmax(np.where(ins, coarse.error_deg, -np.inf)))
    w = next(w for w in coarse.windows if w.start_s - 1e-9 <= coarse.t_s[k] <= w.end_s + 1e-9)
    spacing = (w.end_s - w.start_s) / (w.knots - 1)
    assert spacing < 1.0 - 1e-9 and any("solved again at 0.5 s knots" in n for n in coarse.notes), coarse.notes
    assert (spacing <= FINEST_KNOT_S + 1e-9 or
            worst[0] <= w.max_error_deg + max(KNOT_GAP * w.max_error_deg, 0.01 * coarse.options.tolerance_deg))


def test_the_reader_takes_new_files_and_those_without_the_geometric_column(planned, tmp_path):
    from planner.setpoints import columns_v1, read_setpoints
    job, files = planned
    new = read_setpoints(files[0])
    assert new.target_geometric_elevation_deg is not None
    assert np.max(new.target_elevation_deg - new.target_geometric_elevation_deg) > 0.5
    with open(files[0], newline="") as f:
        rows = list(csv.DictReader(f))
    old = tmp_path / "old.setpoints.csv"
    with open(old, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns_v1(job.plan.mount), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (tmp_path / "old.plan.json").write_text(files[1].read_text())
    table = read_setpoints(old)
    assert np.array_equal(table.target_elevation_deg, new.target_elevation_deg)
    assert np.array_equal(table.target_geometric_elevation_deg, table.target_elevation_deg)
    assert np.array_equal(table.q_deg, new.q_deg) and np.array_equal(table.planned_error_deg, new.planned_error_deg)


# -- sweeps ----------------------------------------------------------------------------------

def test_a_sweep_follows_the_refraction_of_its_station():
    from studies.sweep import SweepConfig, scenario_los, scenario_passes
    plain, bent = (scenario_passes(SweepConfig(days=0.5, refraction=r)) for r in ("none", "itu-r-p834"))
    assert len(bent) >= len(plain) >= 2
    for g in plain:
        a = next(p for p in bent if p.aos_s <= g.tca_s <= p.los_s)
        assert 10.0 < g.aos_s - a.aos_s < 40.0 and a.station.refraction.model == "itu-r-p834"
    t, u, _, _ = scenario_los(SweepConfig(days=0.5, refraction="itu-r-p834"))[0]
    assert np.degrees(np.arcsin(u[0, 2])) == pytest.approx(0.0, abs=1e-3)     # the radio horizon at AOS
    with pytest.raises(ValueError, match="refraction = 'itu-r-834', expected one of 'itu-r-p834'"):
        SweepConfig(refraction="itu-r-834")


# -- the proxy: clients think geometrically ----------------------------------------------------

def test_the_proxy_raises_a_clients_command_to_the_apparent_elevation_and_answers_geometrically(tmp_path):
    from hardware.drivers import open_rotator
    from hardware.live import RealClock
    from hardware.proxy import Proxy, ProxyLog, ProxyOptions
    from hardware.simulator import RotatorModel, RotctldServer
    from planner.limits import load_mount
    station = orbit.load_station_file(_toml(tmp_path, refraction="itu-r-p834"))
    mount = load_mount("azel-4dps")
    apparent = 1.0 + float(_p834_model_deg(1.0, 0.16))
    model = RotatorModel([4.0, 4.0], [10.0, 10.0], start_deg=(100.0, apparent))     # at rest there
    sim = RotctldServer(model, travel_deg=(-180.0, 540.0, 0.0, 90.0))
    rot = open_rotator(f"rotctld://127.0.0.1:{sim.port}", mount=mount, timeout_s=2.0)
    clock = RealClock()
    log = ProxyLog(tmp_path / "proxy.log", clock)
    try:
        proxy = Proxy(rot, mount, orbit.load_elements(orbit.bundled_elements_path()).satellites, station,
                      clock=clock, log=log, options=ProxyOptions(identify=False))
        proxy.set_pos(100.0, 1.0)
        assert list(model.target) == pytest.approx([100.0, apparent], abs=1e-6)
        assert any(f"P 100.00 1.00 (apparent elevation {apparent:.2f}: refraction itu-r-p834)" in x
                   for x in log.of("pass-through"))
        assert proxy.get_pos() == pytest.approx((100.0, 1.0), abs=1e-4)        # the read-back, geometric
        # a client parked at its (geometric) AOS azimuth follows the apparent pass being driven
        from hardware.identify import ClientCommand, Identification
        _, _, [(g, a)] = _parked_offset_passes(tmp_path, 1)
        proxy.current = Identification(a.satellite, a, 0.0, 1, "pre-AOS")
        assert proxy._consistent(ClientCommand(g.aos_s - 20.0, g.aos_azimuth_deg, 0.0))
        assert not proxy._consistent(ClientCommand(g.aos_s - 20.0, g.aos_azimuth_deg + 5.0, 0.0))
    finally:
        rot.close()
        sim.close()
        log.close()


def _parked_offset_passes(tmp_path, n):
    """(geometric pass, the same pass over the refracting station) for n passes whose apparent AOS
    azimuth is more than 2.5 deg off the geometric one, where a tracker parks."""
    sats = orbit.load_elements(orbit.bundled_elements_path()).satellites
    on = orbit.load_station_file(_toml(tmp_path, refraction="itu-r-p834"))
    off = orbit.load_station_file(_toml(tmp_path, name="off"))
    start, end = "2023-07-04T00:00:00", "2023-07-06T00:00:00"
    apparent = [p for p in orbit.find_passes(sats, on, start, end) if not p.starts_in_progress]
    wrapped = lambda d: (d + 180.0) % 360.0 - 180.0
    out = []
    for g in orbit.find_passes(sats, off, start, end):
        a = next((p for p in apparent if p.satellite is g.satellite and p.aos_s <= g.tca_s <= p.los_s), None)
        if not g.starts_in_progress and a is not None and abs(wrapped(a.aos_azimuth_deg - g.aos_azimuth_deg)) > 2.5:
            out.append((g, a))
    assert len(out) >= n
    return sats, on, out[:n]


@pytest.mark.filterwarnings("ignore::orbit.StaleElementsWarning")
def test_a_tracker_parked_at_its_geometric_aos_azimuth_identifies_the_apparent_pass(tmp_path):
    from hardware.identify import ClientCommand, PassIdentifier
    sats, on, pairs = _parked_offset_passes(tmp_path, 3)
    for g, a in pairs:
        ident = PassIdentifier(sats, on).add(ClientCommand(g.aos_s - 20.0, g.aos_azimuth_deg, 0.0))
        assert ident is not None and ident.how == "pre-AOS" and ident.pass_.aos_s == pytest.approx(a.aos_s, abs=0.05)
        assert ident.residual_deg < 0.2 and ident.pass_.station.refraction.model == "itu-r-p834"
