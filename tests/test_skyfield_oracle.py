"""Skyfield (an independent implementation of SGP4 + IERS frames) as an oracle, used only here.

24 real satellites of the 2023-07-04 catalogue (a seeded sample of LEO objects), 3 days, two
stations (the FERSAT site at FER Zagreb and the paper's DNU station at Dnipro). Tolerances are the
issue's: azimuth and elevation 0.01 deg, range 0.1 km, AOS/LOS 1 s.
"""

import datetime as dt

import numpy as np
import pytest
from skyfield.api import EarthSatellite, load, wgs84

import orbit

START, DAYS = "2023-07-04T00:00:00", 3
TS = load.timescale(builtin=True)


def _sample(catalogue, n=24, seed=20230704):
    t0 = orbit.to_seconds(START)[0]
    leo = [s for s in catalogue if s.mean_motion_rev_day > 11.25 and abs(s.epoch_s - t0) < 2 * 86400]
    rng = np.random.default_rng(seed)
    return [leo[i] for i in sorted(rng.choice(len(leo), n, replace=False))]


def _sky_times(t_s):
    dts = orbit.from_seconds(t_s).astype("datetime64[us]").tolist()
    return TS.from_datetimes([d.replace(tzinfo=dt.timezone.utc) for d in dts])


def _unix(t_sky):
    return np.array([d.timestamp() for d in np.atleast_1d(t_sky.utc_datetime())])


def _unix_from_s(t_s):
    return orbit.from_seconds(t_s).astype("datetime64[us]").astype(np.int64) / 1e6


@pytest.fixture(scope="module")
def sats(catalogue):
    return _sample(catalogue)


@pytest.mark.parametrize("station_key", ["fer-zagreb", "dnipro-dnu"])
def test_look_angles_match_skyfield(sats, station_key):
    st = orbit.PRESET_STATIONS[station_key]
    topos = wgs84.latlon(st.latitude_deg, st.longitude_deg, elevation_m=st.height_m)
    t0 = orbit.to_seconds(START)[0]
    t = t0 + np.arange(0, DAYS * 86400, 97.0)
    tsky = _sky_times(t)
    dut1 = float(np.mean(tsky.dut1))
    worst = np.zeros(3)
    for sat in sats:
        mine = orbit.look_angles(orbit.propagator_for(sat), st, t, dut1_s=dut1)
        alt, az, dist = (EarthSatellite.from_satrec(sat.satrec, TS) - topos).at(tsky).altaz()
        up = alt.degrees > -2.0
        sel = up & (alt.degrees < 89.0)   # azimuth is undefined at the zenith
        daz = (mine.azimuth_deg - az.degrees + 180.0) % 360.0 - 180.0
        worst = np.maximum(worst, [np.max(np.abs(mine.elevation_deg - alt.degrees)[up], initial=0),
                                   np.max(np.abs(daz[sel]), initial=0),
                                   np.max(np.abs(mine.range_km - dist.km)[up], initial=0)])
    assert worst[0] < 0.01, f"elevation differs by {worst[0]:.5f} deg"
    assert worst[1] < 0.01, f"azimuth differs by {worst[1]:.5f} deg"
    assert worst[2] < 0.1, f"range differs by {worst[2]:.4f} km"


@pytest.mark.filterwarnings("ignore::orbit.StaleElementsWarning")
@pytest.mark.parametrize("station_key, min_el", [("fer-zagreb", 0.0), ("dnipro-dnu", 10.0)])
def test_same_passes_as_skyfield(sats, station_key, min_el):
    st = orbit.PRESET_STATIONS[station_key]
    topos = wgs84.latlon(st.latitude_deg, st.longitude_deg, elevation_m=st.height_m)
    t0 = orbit.to_seconds(START)[0]
    t1 = t0 + DAYS * 86400
    t_sky0, t_sky1 = _sky_times([t0, t1])
    dut1 = float(t_sky0.dut1)
    passes = orbit.find_passes(sats, st, START, orbit.from_seconds(t1)[0], min_el, dut1_s=dut1)
    n_compared = 0
    for sat in sats:
        times, events = EarthSatellite.from_satrec(sat.satrec, TS).find_events(topos, t_sky0, t_sky1,
                                                                             altitude_degrees=min_el)
        unix = _unix(times) if len(times) else np.empty(0)
        rises = [u for u, e in zip(unix, events) if e == 0]
        sets_ = [u for u, e in zip(unix, events) if e == 2]
        mine = [p for p in passes if p.satellite is sat]
        my_rises = [_unix_from_s(p.aos_s)[0] for p in mine if not p.starts_in_progress]
        my_sets = [_unix_from_s(p.los_s)[0] for p in mine if not p.ends_in_progress]
        assert len(my_rises) == len(rises), f"{sat.label()}: {len(my_rises)} rises, Skyfield {len(rises)}"
        assert len(my_sets) == len(sets_), f"{sat.label()}: {len(my_sets)} sets, Skyfield {len(sets_)}"
        if rises:
            assert np.max(np.abs(np.subtract(my_rises, rises))) < 1.0
        if sets_:
            assert np.max(np.abs(np.subtract(my_sets, sets_))) < 1.0
        n_compared += len(rises) + len(sets_)
    assert n_compared > 100    # the comparison is not vacuous
