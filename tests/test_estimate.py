"""Estimation from the received power (hardware.estimate): the filter's pieces, then closed loops on the
simulator's receiver with known offsets, the filter against step-track, and no false lock."""

import math

import numpy as np
import pytest

import orbit
from hardware.clocks import SimClock
from hardware.estimate import (
    ALONG_GROWTH_KM_DAY,
    STATE_NAMES,
    Convergence,
    SignalUKF,
    StepTrack,
    conscan_fit,
    detect,
    orbital_speed_km_s,
    pass_geometry,
    prior_for_age,
    reading_sigma_db,
    run_closed_loop,
)
from hardware.link import LINK_PRESETS
from hardware.signal_source import UNIX_J2000_S, FileSignal, SimSignal, truth_propagator
from planner.limits import load_mount
from planner.mounts import pointing_error_deg
from planner.scan import conical_scan

FERSAT = LINK_PRESETS["fersat-x"]
MOUNTS = {"azel": load_mount("azel-4dps"), "xy": load_mount("cgc-type1-xy")}
SCAN = conical_scan(FERSAT.beamwidth_deg, 4.0)
WINDOW_S = 400.0          # AOS .. AOS + 400 s: acquisition, culmination (69 deg) and the way down
UPDATE_S = 1.0


@pytest.fixture(scope="module")
def stsat3(catalogue):
    """STSAT-3 over FER, 2023-07-04 15:02-15:15 UTC: a 600 km sun-synchronous pass to 69 deg."""
    return orbit.find_passes(catalogue.select(["39422"]), orbit.PRESET_STATIONS["fer-zagreb"],
                             "2023-07-04T14:55Z", "2023-07-04T15:30Z", 0.0)[0]


def test_prior_grows_with_the_elements_age_as_documented(capsys):
    fresh, old = prior_for_age(0.0), prior_for_age(10.0, speed_km_s=7.5)
    assert fresh.along_track_km == pytest.approx(1.0) and fresh.cross_track_km == pytest.approx(0.3)
    assert old.along_track_km == pytest.approx(math.hypot(1.0, 20.0))
    assert old.time_offset_s == pytest.approx(math.hypot(1.0, 20.0) / 7.5)       # 2.7 s for 10-day-old elements
    assert old.cross_track_km == pytest.approx(math.hypot(0.3, 2.0))
    assert old.time_offset_rate == pytest.approx(ALONG_GROWTH_KM_DAY / 86400 / 7.5)
    with pytest.raises(ValueError, match=r"the elements' age -1, expected 0\.\.30 days"):
        prior_for_age(-1)
    # a cold trial: 1e9 days gave a NaN filter and "plan-pass --time-offset +nan"; 100 days a false
    # solution blamed on the rotator. Beyond the prior's sourced range, refused with the flag's name
    from hardware.cli import main as track_main
    assert prior_for_age(30.0).age_days == 30.0
    for bad in ("1e9", "31", "nan", "-3"):
        with pytest.raises(SystemExit) as exc:
            track_main(["--signal", "sim://", "--element-age", bad])
        assert exc.value.code == 2
        assert f"argument --element-age: '{bad}', expected 0..30 days" in capsys.readouterr().err


def test_conscan_fit_recovers_the_offset_and_level_of_a_circle():
    t = np.linspace(0.0, 4.0, 201)[:-1]
    s = SCAN.offsets_deg(t)
    e = np.array([0.06, -0.03])
    k = 12.0 / FERSAT.beamwidth_deg ** 2
    z = -3.0 - k * np.sum((s - e) ** 2, axis=1)
    got, level, resid = conscan_fit(s, z, FERSAT.beamwidth_deg)
    assert np.allclose(got, e, atol=1e-12) and level == pytest.approx(-3.0, abs=1e-12) and resid < 1e-12


def test_meter_statistics_and_the_lock_detector():
    assert float(reading_sigma_db(-200.0, -100.0)) == pytest.approx(10 / math.log(10), rel=1e-6)  # no carrier
    assert float(reading_sigma_db(-100.0 + 40, -100.0)) == pytest.approx(4.343 * math.sqrt(2e-4), rel=1e-3)
    rng = np.random.default_rng(0)
    floor = -190.0
    noise = floor + 10 * np.log10(rng.exponential(1.0, 50))
    present, cn0 = detect(noise, floor, 50.0)
    assert not present
    carrier = floor + 10 * np.log10(np.abs(math.sqrt(10.0) + (rng.normal(0, math.sqrt(0.5), 50)
                                                             + 1j * rng.normal(0, math.sqrt(0.5), 50))) ** 2)
    present, cn0 = detect(carrier, floor, 50.0)
    assert present and cn0 == pytest.approx(10 * math.log10(10 * 50.0), abs=1.0)     # C/N0 = C/N x rate


@pytest.mark.parametrize("tau_s, cross_km, within_deg", [(0.5, 1.0, 1e-3), (2.0, -1.0, 1e-3), (5.0, 1.0, 0.03)])
def test_the_measurement_geometry_is_the_displaced_orbit(stsat3, tau_s, cross_km, within_deg):
    """The filter's corrected direction against the truth of orbit.OffsetPropagator: within 1e-3 deg to
    2 s along track, 0.03 deg at 5 s (the third order the Taylor terms leave out, largest at
    culmination). The look angle of t + tau (the Earth turned on by tau) is not it: off by ~0.03 deg
    a second, the size of the cross-track error the filter must see."""
    t = stsat3.aos_s + np.arange(30.0, stsat3.duration_s - 30.0, 10.0)
    truth = truth_propagator(stsat3, {"along_s": tau_s, "cross_km": cross_km})
    real = orbit.look_angles(truth, stsat3.station, t).los_enu
    geo = pass_geometry(stsat3, FERSAT, t)
    model = geo.satellite(np.array([tau_s]), np.array([cross_km]))[0]
    assert np.max(pointing_error_deg(model, real)) < within_deg
    naive = stsat3.look(t + tau_s - stsat3.aos_s).los_enu
    only_time = orbit.look_angles(truth_propagator(stsat3, {"along_s": tau_s}), stsat3.station, t).los_enu
    assert np.max(pointing_error_deg(naive, only_time)) > 0.01 * tau_s


def _sim(pass_, mount, along_s, cross_km, bias, cn0_shift_db, seed=1):
    truth = truth_propagator(pass_, {"along_s": along_s, "cross_km": cross_km})
    src = SimSignal(pass_, mount, FERSAT, lambda t: None, SimClock(pass_.aos_s), truth=truth, bias_deg=bias, seed=seed)
    return SimSignal(pass_, mount, FERSAT, lambda t: None, SimClock(pass_.aos_s), truth=truth, bias_deg=bias,
                     cn0_dbhz=src.link_cn0_dbhz + cn0_shift_db, seed=seed)


def _ukf(pass_, mount, src, age_days=5.0):
    prior = prior_for_age(age_days, speed_km_s=orbital_speed_km_s(pass_))
    return SignalUKF(pass_, mount, FERSAT, SCAN, prior, noise_floor_dbw=src.noise_floor_dbw)


def _open_loop_error_deg(pass_, mount, src, t):
    q = mount.inverse(pass_.look(t - pass_.aos_s).los_enu)
    return src.true_error_deg(t, q)


# (mount, along s, cross km, bias az/x and el/y deg, C/N0 relative to the link budget dB)
CASES = {
    "azel 0.5 s, 1 km, bias, budget C/N0": ("azel", 0.5, 1.0, (0.15, 0.15), 0.0),
    "azel 1 s, 1 km, bias, C/N0 -10 dB": ("azel", 1.0, 1.0, (0.15, -0.15), -10.0),
    "xy 2 s, 1 km, bias, budget C/N0": ("xy", 2.0, 1.0, (0.15, 0.15), 0.0),
    "xy 2 s, -1 km, bias, C/N0 -10 dB": ("xy", 2.0, -1.0, (-0.15, 0.15), -10.0),
    # behind the prediction: the satellite rises after the plan's AOS, the first batches are part noise
    "xy -1.4 s, -1 km, bias, budget C/N0": ("xy", -1.4, -1.0, (0.05, -0.15), 0.0),
}


@pytest.fixture(scope="module")
def runs(stsat3):
    out = {}
    for name, (mname, along, cross, bias, shift) in CASES.items():
        mount = MOUNTS[mname]
        t1 = stsat3.aos_s + WINDOW_S
        src = _sim(stsat3, mount, along, cross, bias, shift)
        ukf = _ukf(stsat3, mount, src)
        run = run_closed_loop(ukf, src, mount, FERSAT, stsat3.aos_s, t1, update_s=UPDATE_S, name="ukf")
        src2 = _sim(stsat3, mount, along, cross, bias, shift)
        step = StepTrack(stsat3, mount, FERSAT, noise_floor_dbw=src2.noise_floor_dbw)
        srun = run_closed_loop(step, src2, mount, FERSAT, stsat3.aos_s, t1, update_s=UPDATE_S, name="step-track")
        open_err = _open_loop_error_deg(stsat3, mount, src, run.t_s)
        out[name] = (ukf, run, step, srun, open_err, (along, cross, bias, shift))
    return out


@pytest.mark.slow                # the closed loops of the runs fixture: ~30 s together
@pytest.mark.parametrize("case", list(CASES))
def test_filter_recovers_the_known_offsets_within_three_sigma(runs, stsat3, case):
    ukf, run, *_, (along, cross, bias, shift) = runs[case]
    est = ukf.estimate()
    truth = {"time_offset_s": along, "cross_track_km": cross, "bias1_deg": bias[0], "bias2_deg": bias[1],
             "level_db": shift}
    for name, value in truth.items():
        got, sigma = est.value(name), est.sigma_of(name)
        assert abs(got - value) <= 3 * sigma, f"{case}: {name} = {got:.5f} +- {sigma:.5f}, truth {value}"
    # and at every update from its convergence on (Convergence: the pointing sigma now and over the rest of
    # the pass small, stable 10 s), not just at the end
    conv = Convergence(ukf)
    first = math.nan
    for e in ukf.history:
        if conv.check(e) == "" and not math.isfinite(first):
            first = e.t_s
        if math.isfinite(first):
            for name, value in truth.items():
                if name == "level_db":
                    continue
                got, sigma = e.value(name), e.sigma_of(name)
                assert abs(got - value) <= 3 * sigma, (f"{case}: at AOS + {e.t_s - stsat3.aos_s:.0f} s (converged at "
                                                       f"{first - stsat3.aos_s:.0f} s) {name} = {got:.5f} +- "
                                                       f"{sigma:.5f}, truth {value}")
    assert math.isfinite(first) and first - stsat3.aos_s < 300.0, first - stsat3.aos_s
    # and the sigmas are tight enough to mean something: 0.01 s along, 0.1 km across, 0.01 deg of bias
    assert est.sigma_of("time_offset_s") < 0.01 and est.sigma_of("cross_track_km") < 0.1
    assert max(est.sigma_of("bias1_deg"), est.sigma_of("bias2_deg")) < 0.01
    assert est.signal_present and ukf.updates > 0.9 * WINDOW_S / UPDATE_S


@pytest.mark.slow                # the closed loops of the runs fixture: ~30 s together
@pytest.mark.parametrize("case", list(CASES))
def test_filter_holds_the_satellite_within_a_tenth_of_a_degree_and_beats_step_track(runs, stsat3, case):
    ukf, run, step, srun, open_err, _ = runs[case]
    after = stsat3.aos_s + 60.0
    worst = run.worst_centre_error_deg(after)
    assert worst <= 0.1, f"{case}: the filter's worst true error {worst:.4f} deg"
    assert worst < srun.worst_centre_error_deg(after), case
    assert worst < float(np.max(open_err[run.t_s >= after])), case
    # the filter's own 3-sigma pointing uncertainty at the end covers its true error there
    assert run.centre_error_deg[-1] <= 3 * ukf.estimate().pointing_sigma_deg + 1e-3
    assert run.link_time_lost_s() <= srun.link_time_lost_s() + 1e-9


@pytest.mark.slow                # the closed loops of the runs fixture: ~30 s together
def test_a_recorded_series_replays_through_file_into_the_same_estimate(runs, stsat3, tmp_path):
    """The first case's power series written as '<unix time> <power dB>' lines and replayed with
    file:// into a fresh filter (with the joint angles the dish had): the same estimate."""
    ukf, run, *_ = runs["azel 0.5 s, 1 km, bias, budget C/N0"]
    path = tmp_path / "power.txt"
    path.write_text("".join(f"{t + UNIX_J2000_S:.6f} {p:.9f}\n" for t, p in zip(run.t_s, run.power_db)))
    clock = SimClock(stsat3.aos_s)
    src = FileSignal(path, clock)
    fresh = SignalUKF(stsat3, MOUNTS["azel"], FERSAT, SCAN, ukf.prior, noise_floor_dbw=ukf.noise_floor_dbw)
    since = -math.inf
    while clock.t < stsat3.aos_s + WINDOW_S - 1e-9:
        clock.t += UPDATE_S
        smp = src.samples(since)
        if len(smp):
            idx = np.searchsorted(run.t_s, smp.time_s - 1e-7)
            fresh.update(smp, run.q_deg[idx])
            since = float(smp.time_s[-1])
    a, b = fresh.estimate(), ukf.estimate()
    assert np.allclose(a.state, b.state, rtol=1e-5, atol=1e-6) and np.allclose(a.sigma, b.sigma, rtol=1e-4)


def test_no_signal_no_false_lock(stsat3):
    """C/N0 far below the threshold (0 dBHz against the budget's ~91): the detector never locks, the
    filter makes no measurement update and its estimate is the prior, unmoved, its sigmas no smaller."""
    mount = MOUNTS["xy"]
    src = _sim(stsat3, mount, 2.0, 1.0, (0.15, 0.15), 0.0)
    src = SimSignal(stsat3, mount, FERSAT, lambda t: None, SimClock(stsat3.aos_s), truth=src.truth,
                    bias_deg=(0.15, 0.15), cn0_dbhz=0.0, seed=5)
    ukf = _ukf(stsat3, mount, src)
    run_closed_loop(ukf, src, mount, FERSAT, stsat3.tca_s - 60.0, stsat3.tca_s + 60.0, update_s=UPDATE_S)
    est = ukf.estimate()
    assert ukf.updates == 0 and not est.signal_present and not ukf.level_acquired
    assert np.all(est.state == 0.0)
    assert np.all(est.sigma >= ukf.prior.sigmas() * (1 - 1e-12))
    assert "no signal" in est.note
    assert not any(h.signal_present for h in ukf.history)


@pytest.mark.slow                # the closed loops of the runs fixture: ~30 s together
def test_a_source_that_stops_leaves_the_last_estimate(runs):
    """After the signal, batches without a carrier move nothing but time (and process noise)."""
    done, run, *_ = runs["xy 2 s, 1 km, bias, budget C/N0"]
    ukf = SignalUKF(done.pass_, done.mount, FERSAT, SCAN, done.prior, noise_floor_dbw=done.noise_floor_dbw)
    ukf.x, ukf.P, ukf.t_s = done.x.copy(), done.P.copy(), done.t_s        # a copy: the fixture stays as it is
    ukf.level_acquired, ukf.updates, ukf.last_signal_s = True, done.updates, done.last_signal_s
    before = ukf.estimate()
    t = before.t_s + np.arange(1, 51) * 0.02
    quiet = ukf.noise_floor_dbw + 10 * np.log10(np.random.default_rng(9).exponential(1.0, t.size))
    from hardware.signal_source import Samples
    ukf.update(Samples(t, quiet), run.q_deg[-50:])
    after = ukf.estimate()
    assert not after.signal_present and after.updates == before.updates
    k = [STATE_NAMES.index(n) for n in ("time_offset_s", "cross_track_km", "bias1_deg", "bias2_deg", "level_db")]
    assert np.allclose(after.state[k], before.state[k], atol=1e-9)
    assert ukf.last_signal_s == pytest.approx(before.t_s)


def test_offset_propagator_moves_the_orbit_along_and_across(stsat3):
    t = stsat3.aos_s + np.linspace(0.0, stsat3.duration_s, 7)
    base = stsat3.propagator
    moved = orbit.OffsetPropagator(base, 1.5, -2.0).state_teme(t)
    ahead = base.state_teme(t + 1.5)
    d = moved.r_teme_km - ahead.r_teme_km
    h = np.cross(ahead.r_teme_km, ahead.v_teme_km_s)
    assert np.allclose(np.linalg.norm(d, axis=1), 2.0)
    assert np.allclose(np.einsum("ij,ij->i", d, h / np.linalg.norm(h, axis=1)[:, None]), -2.0)   # along -normal
    assert np.allclose(moved.v_teme_km_s, ahead.v_teme_km_s)
    with pytest.raises(ValueError, match="time_offset_s = nan"):
        orbit.OffsetPropagator(base, math.nan)


def test_the_filter_tracks_with_a_lissajous_scan_too(stsat3):
    """Gawronski's other pattern: the measurement model takes whatever the dish did, so the filter runs
    the same on a 1:2 Lissajous figure (X/Y, 1 s along, 1 km across, a bias)."""
    from planner.scan import lissajous_scan
    mount = MOUNTS["xy"]
    src = _sim(stsat3, mount, 1.0, 1.0, (0.15, -0.15), 0.0)
    prior = prior_for_age(5.0, speed_km_s=orbital_speed_km_s(stsat3))
    ukf = SignalUKF(stsat3, mount, FERSAT, lissajous_scan(FERSAT.beamwidth_deg, 4.0), prior,
                    noise_floor_dbw=src.noise_floor_dbw)
    run = run_closed_loop(ukf, src, mount, FERSAT, stsat3.aos_s, stsat3.aos_s + 300.0, update_s=UPDATE_S)
    est = ukf.estimate()
    for name, value in (("time_offset_s", 1.0), ("cross_track_km", 1.0), ("bias1_deg", 0.15), ("bias2_deg", -0.15)):
        assert abs(est.value(name) - value) <= 3 * est.sigma_of(name), name
    assert run.worst_centre_error_deg(stsat3.aos_s + 60.0) <= 0.01


def test_step_track_climbs_onto_a_constant_bias(stsat3):
    """The baseline does what it should where it can: with the orbit exact and only a 0.15 deg mount
    bias, its 0.05 deg steps bring the tracking centre from 0.15-0.2 deg off to within two steps."""
    mount = MOUNTS["xy"]
    src = _sim(stsat3, mount, 0.0, 0.0, (0.1, -0.1), 0.0)
    step = StepTrack(stsat3, mount, FERSAT, noise_floor_dbw=src.noise_floor_dbw)
    run = run_closed_loop(step, src, mount, FERSAT, stsat3.aos_s, stsat3.aos_s + 240.0, update_s=UPDATE_S)
    start = run.centre_error_deg[0]
    assert 0.1 < start < 0.2
    late = run.t_s >= stsat3.aos_s + 120.0
    assert np.max(run.centre_error_deg[late]) < 2 * step.opt.step_deg
    assert np.linalg.norm(step.offset) > 0.05                     # it moved, by whole steps
    assert np.allclose(step.offset / step.opt.step_deg, np.round(step.offset / step.opt.step_deg))
