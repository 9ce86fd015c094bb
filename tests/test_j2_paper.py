"""The paper's secular-J2 model (Souza et al. 2012, eqs 1-7) against closed forms and Table 2."""

import math

import numpy as np

import orbit
from orbit.propagators import perifocal_to_inertial
from studies.paper_2012_passes import ELEMENTS, PAPER_TABLE_2, compute


def paper_sat():
    return orbit.load_elements(ELEMENTS).satellites[0]


def test_circular_orbit_keeps_its_radius_and_speed():
    sat = paper_sat()
    prop = orbit.J2Propagator(sat)
    st = prop.state_teme(sat.epoch_s + np.linspace(0, 86400, 1000))
    h, mu = 5.28e4, orbit.J2Propagator.MU
    r = np.linalg.norm(st.r_teme_km, axis=1)
    assert np.max(np.abs(r - h ** 2 / mu)) < 0.02         # km: e = 1e-6 moves r by 7 m
    assert np.max(np.abs(np.linalg.norm(st.v_teme_km_s, axis=1) - mu / h)) < 1e-5
    # the angular momentum vector is h and normal to r and v
    hv = np.cross(st.r_teme_km, st.v_teme_km_s)
    assert np.max(np.abs(np.linalg.norm(hv, axis=1) - h)) < 0.1


def test_node_regresses_at_the_eq1_rate():
    sat = paper_sat()
    prop = orbit.J2Propagator(sat)
    mu, re, j2 = 398600.0, 6378.0, 1.08263e-3
    a = 5.28e4 ** 2 / mu
    rate = -1.5 * math.sqrt(mu) * j2 * re ** 2 / a ** 3.5 * math.cos(math.radians(98))   # eq 1, e ~ 0
    # 98 deg at ~616 km is near sun-synchronous: +0.98 deg/day
    assert 0.9 < math.degrees(rate) * 86400 < 1.1
    st = prop.state_teme(sat.epoch_s + np.array([0.0, 86400.0]))
    hv = np.cross(st.r_teme_km, st.v_teme_km_s)
    node = np.degrees(np.arctan2(hv[:, 0], -hv[:, 1]))
    assert abs((node[1] - node[0]) - math.degrees(rate) * 86400) < 1e-6


def test_standard_q_is_a_rotation_and_the_printed_one_is_not():
    rng = np.random.default_rng(1)
    o, i, w = rng.uniform(0, 2 * np.pi, (3, 50))
    q = perifocal_to_inertial(o, i, w)
    assert np.allclose(q @ np.swapaxes(q, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(q), 1.0)
    # eq 7 as printed: (1,2) uses sin(w) for cos(w), (3,3) uses cos(w) for cos(i)
    so, co, si, ci, sw, cw = np.sin(o), np.cos(o), np.sin(i), np.cos(i), np.sin(w), np.cos(w)
    printed = np.stack([np.stack([-so * ci * sw + co * cw, -so * ci * sw - co * sw, so * si], -1),
                        np.stack([co * ci * sw + so * cw, co * ci * cw - so * sw, -co * si], -1),
                        np.stack([si * sw, si * cw, cw], -1)], -2)
    assert not np.allclose(printed @ np.swapaxes(printed, 1, 2), np.eye(3), atol=1e-3)


def test_euler_stepping_matches_the_closed_form_for_a_circle():
    sat = paper_sat()
    prop = orbit.J2Propagator(sat, step_s=5.0)
    n = (398600.0 ** 2 / 5.28e4 ** 3)     # eq 3 with e ~ 0, rad/s
    t = np.array([0.0, 2.5, 5.0, 3600.0, 3602.5])
    st = prop.state_teme(sat.epoch_s + t)
    # argument of latitude from the node, in the orbit plane: n t plus the (slow) perigee drift
    hv = np.cross(st.r_teme_km, st.v_teme_km_s)
    node = np.cross([0, 0, 1.0], hv)
    node /= np.linalg.norm(node, axis=1)[:, None]
    u = np.arctan2(np.einsum("ij,ij->i", np.cross(node, st.r_teme_km), hv / np.linalg.norm(hv, axis=1)[:, None]),
                   np.einsum("ij,ij->i", node, st.r_teme_km))
    argp_rate = prop._argp_rate
    expected = np.mod(n * t + argp_rate * t + np.pi, 2 * np.pi) - np.pi
    # e = 1e-6 makes the true anomaly lead or lag the mean one by up to 2e = 2e-6 rad
    assert np.max(np.abs(np.mod(u - expected + np.pi, 2 * np.pi) - np.pi)) < 2.5e-6


def test_table_2_passes_are_reproduced_in_time():
    """Our reading of Table 1 (epoch UTC, RAAN from the equinox) gives all four Table 2 passes with
    AOS 45-290 s earlier (the paper's model details are incomplete: see studies/paper_2012_passes)."""
    passes, _, _ = compute()
    for aos, _, az, _, _ in PAPER_TABLE_2:
        t = orbit.to_seconds(aos)[0]
        best = min(passes, key=lambda p: abs(p.aos_s - t))
        assert abs(best.aos_s - t) < 300.0
