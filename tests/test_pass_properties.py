"""Properties of the pass search over seeded random satellites, stations and windows."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import orbit

T0 = orbit.to_seconds("2023-07-04T00:00:00")[0]


@pytest.fixture(scope="module")
def leo(catalogue):
    return [s for s in catalogue if s.mean_motion_rev_day > 11.25]


cases = st.fixed_dictionaries({
    "sat": st.integers(0, 7330), "lat": st.floats(-75, 75), "lon": st.floats(-180, 180),
    "start_h": st.floats(0, 48), "hours": st.floats(2, 14), "min_el": st.sampled_from([0.0, 5.0, 10.0, 30.0]),
})


def _search(sat, station, start, hours, min_el, step=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", orbit.StaleElementsWarning)
        return orbit.find_passes(sat, station, orbit.from_seconds(start)[0], orbit.from_seconds(start + hours * 3600)[0],
                                 min_el, coarse_step_s=step)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=cases)
def test_events_are_ordered_and_sit_on_the_threshold(leo, case):
    sat = leo[case["sat"] % len(leo)]
    station = orbit.Station("random", case["lat"], case["lon"], 0.0)
    start = T0 + case["start_h"] * 3600
    passes = _search(sat, station, start, case["hours"], case["min_el"])
    for a, b in zip(passes, passes[1:]):
        assert a.los_s < b.aos_s
    for p in passes:
        assert p.aos_s <= p.tca_s <= p.los_s
        assert p.max_elevation_deg >= case["min_el"] - 1e-6
        ends = p.look([0.0, p.duration_s])
        for k, clipped in ((0, p.starts_in_progress), (1, p.ends_in_progress)):
            if not clipped:
                # 0.01 s of time tolerance at < 2 deg/s of elevation rate
                assert abs(ends.elevation_deg[k] - case["min_el"]) < 0.02
        if not (p.starts_in_progress or p.ends_in_progress):
            assert p.aos_s < p.tca_s < p.los_s
            inside = p.look(p.sample_times_s(1.0))
            assert np.max(inside.elevation_deg) <= p.max_elevation_deg + 1e-6
            assert np.all(np.isfinite(inside.los_enu))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=cases, step=st.sampled_from([30.0, 300.0, 1800.0, 5400.0]))
def test_no_pass_is_missed_whatever_the_coarse_step(leo, case, step):
    sat = leo[case["sat"] % len(leo)]
    station = orbit.Station("random", case["lat"], case["lon"], 0.0)
    start = T0 + case["start_h"] * 3600
    a = _search(sat, station, start, case["hours"], case["min_el"], step=60.0)
    b = _search(sat, station, start, case["hours"], case["min_el"], step=step)
    assert len(a) == len(b)
    for pa, pb in zip(a, b):
        assert abs(pa.aos_s - pb.aos_s) < 0.02 and abs(pa.los_s - pb.los_s) < 0.02
    # brute force: every 1 s sample above the threshold lies inside a found pass
    t = start + np.arange(0.0, case["hours"] * 3600, 1.0)
    el = orbit.look_angles(orbit.propagator_for(sat), station, t).elevation_deg
    above = t[el > case["min_el"] + 1e-3]
    covered = np.zeros(above.size, bool)
    for p in b:
        covered |= (above >= p.aos_s - 0.02) & (above <= p.los_s + 0.02)
    assert covered.all()


def test_grazing_pass_is_found_with_a_huge_step(leo):
    # a pass that barely clears the threshold, found first with a fine search
    sat = next(s for s in leo if s.norad_id == 25544)
    station = orbit.PRESET_STATIONS["fer-zagreb"]
    fine = _search(sat, station, T0, 24, 0.0, step=30.0)
    low = min(fine, key=lambda p: p.max_elevation_deg)
    threshold = low.max_elevation_deg - 0.05      # clears it by 0.05 deg for a few seconds
    found = _search(sat, station, low.tca_s - 3 * 3600, 6, threshold, step=3 * 3600.0)
    assert any(abs(p.tca_s - low.tca_s) < 1.0 for p in found)


def test_horizon_mask_moves_aos_and_los():
    cat = orbit.load_elements(orbit.bundled_elements_path())
    plain = orbit.Station("plain", 45.8010, 15.9710, 160.0)
    mask = orbit.HorizonMask((0.0, 90.0, 180.0, 270.0), (10.0, 2.0, 10.0, 2.0))
    masked = orbit.Station("masked", 45.8010, 15.9710, 160.0, mask)
    a = orbit.find_passes(cat, plain, "2023-07-05T00:00", "2023-07-05T12:00", 0.0)
    b = orbit.find_passes(cat, masked, "2023-07-05T00:00", "2023-07-05T12:00", 0.0)
    assert 0 < len(b) <= len(a)
    for p in b:
        ends = p.look([0.0, p.duration_s])
        need = masked.min_elevation_deg_at(ends.azimuth_deg, 0.0)
        assert np.all(np.abs(ends.elevation_deg - need) < 0.05)
