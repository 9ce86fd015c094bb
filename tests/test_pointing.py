"""The pointing model (planner.pointing) in the kinematics, and its fit from measured offsets
(planner.pointing_fit, fit-pointing)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import planner
from planner.errors import MountFileError, PointingFitError
from planner.limits import load_mount, mount_from_dict
from planner.mounts import Mount, pointing_error_deg
from planner.pointing import TERMS, PointingModel
from planner.pointing_cli import main as fit_main
from planner.pointing_fit import fit_pointing, model_offsets_deg, read_offsets

PRESETS = ("yaesu-g5500", "cgc-type1-xy", "fersat-azxy")


def _with_model(name: str, seed: int, size_deg: float = 0.3) -> tuple[Mount, Mount]:
    """(the plain preset, the preset with a random model of every term of its type, |term| <= size)."""
    m0 = load_mount(name)
    if m0.type == "xy":
        m0 = m0.with_x_axis_azimuth(30.0)
    rng = np.random.default_rng(seed)
    terms = {t: float(rng.uniform(-size_deg, size_deg)) for t in TERMS[m0.type]}
    return m0, replace(m0, pointing_model=PointingModel.from_terms(m0.type, terms))


def _sky(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u[:, 2] = np.abs(u[:, 2]) + 0.05
    return u / np.linalg.norm(u, axis=1)[:, None]


# ---------------------------------------------------------------- the model in the kinematics

@pytest.mark.parametrize("name", PRESETS)
def test_forward_of_inverse_is_the_line_of_sight_with_a_model_on(name):
    """The inverse gives the commanded joints that put the beam on the direction: forward (where
    the beam really points) of them is the direction, on both branches, to 1e-9 deg; and they are
    not the plain mount's joints (the model moves them by about its terms)."""
    m0, m = _with_model(name, 1)
    u = _sky(400, 2)
    kw = {"azimuth_deg": np.random.default_rng(3).uniform(-180, 180, len(u))} if m.type == "azxy" else {}
    for branch in m.branches():
        q = m.inverse(u, branch, **kw)
        ok = np.all(np.isfinite(q), axis=1)
        assert ok.mean() > 0.99, (branch, ok.mean())          # only a cap round the primary axis is out of reach
        assert np.max(pointing_error_deg(m.forward(q[ok]), u[ok])) < 1e-9
        plain_err = pointing_error_deg(m0.forward(q[ok]), u[ok])
        assert 0.01 < np.median(plain_err) < 1.5, np.median(plain_err)


@pytest.mark.parametrize("name", PRESETS)
def test_jacobian_rates_and_the_optimiser_chain_agree_with_forward_under_a_model(name):
    """J against central differences of forward; J q'' + bias against the second difference of
    the beam along q(t) = q0 + v t + a t^2 / 2 (so the sag's curvature is in it); the scalar
    chain the NLP differentiates against forward."""
    _, m = _with_model(name, 4)
    rng = np.random.default_rng(5)
    lo = np.array([max(a.min_deg, -80.0) for a in m.axes])
    q = rng.uniform(lo, lo + 160.0, size=(60, m.n_axes))
    if m.type == "azel":
        q[:, 1] = rng.uniform(3.0, 87.0, 60)
    h = 1e-5
    numeric = np.stack([(m.forward(q + h * e) - m.forward(q - h * e)) / (2 * math.radians(h))
                        for e in np.eye(m.n_axes)], axis=-1)
    assert np.max(np.abs(m.jacobian(q) - numeric)) < 1e-8
    v, a, dt = rng.normal(0, 3, q.shape), rng.normal(0, 1, q.shape), 1e-3
    beam = lambda t: m.forward(q + v * t + a * t * t / 2)          # noqa: E731
    second = (beam(dt) - 2 * beam(0.0) + beam(-dt)) / dt ** 2
    model = np.einsum("nij,nj->ni", m.jacobian(q), np.radians(a)) + m._bias_accel(np.radians(q), np.radians(v))
    assert np.max(np.abs(second - model)) < 1e-7 * max(1.0, float(np.max(np.abs(second))))
    scalar = np.array([m.forward_scalar(list(np.radians(row)), np.sin, np.cos) for row in q])
    assert np.max(np.abs(scalar - m.forward(q))) < 1e-15


def test_the_validators_hand_written_azel_model_is_the_chain():
    """tests/validator.py writes an AZ/EL mount's model out as elementary rotations from the terms'
    definitions (with a beam offset too): the same beam as the chain, to 1e-15."""
    from planner.setpoints import mount_to_dict

    from validator import boresight
    rng = np.random.default_rng(9)
    q = np.column_stack([rng.uniform(0, 450, 200), rng.uniform(0, 180, 200)])
    m0 = load_mount("yaesu-g5500")
    for m in (m0, Mount(m0.type, m0.axes, 0.0, 2.0, 30.0, "offset")):
        terms = {t: float(rng.uniform(-0.3, 0.3)) for t in TERMS["azel"]}
        mm = replace(m, pointing_model=PointingModel.from_terms("azel", terms))
        assert np.max(np.abs(boresight(mount_to_dict(mm), q) - mm.forward(q))) < 1e-15
        assert np.max(np.abs(boresight(mount_to_dict(m), q) - mm.forward(q))) > 1e-3


def _sky_offsets(m0: Mount, name: str, value_deg: float, q: np.ndarray) -> np.ndarray:
    return model_offsets_deg(m0, PointingModel.from_terms(m0.type, {name: value_deg}), q) / value_deg


def test_each_term_moves_the_beam_as_the_standard_formulation_says():
    """Each term alone (0.01 deg) against the first-order offsets planner.pointing states (the
    TPOINT / VLBI Field System terms, dX = dA cos E and dY on the sky), to 1e-3 of the term."""
    rng = np.random.default_rng(6)
    azel = load_mount("azel-4dps")
    q = np.column_stack([rng.uniform(-180, 180, 40), rng.uniform(2, 88, 40)])
    A, E = np.radians(q[:, 0]), np.radians(q[:, 1])
    zero = np.zeros_like(A)
    expect = {"ia_deg": (np.cos(E), zero), "ie_deg": (zero, zero + 1), "ca_deg": (zero + 1, zero),
              "npae_deg": (np.sin(E), zero), "an_deg": (-np.sin(A) * np.sin(E), -np.cos(A)),
              "aw_deg": (-np.cos(A) * np.sin(E), np.sin(A)), "tf_deg": (zero, -np.cos(E))}
    for name, (dx, dy) in expect.items():
        got = _sky_offsets(azel, name, 0.01, q)
        assert np.max(np.abs(got - np.column_stack([dx, dy]))) < 1e-3, name
    xy = load_mount("cgc-type1-xy").with_x_axis_azimuth(30.0)
    q = rng.uniform(-70, 70, size=(40, 2))
    X, Y = np.radians(q[:, 0]), np.radians(q[:, 1])
    zero = np.zeros_like(X)
    expect = {"ix_deg": (np.cos(Y), zero), "iy_deg": (zero, zero + 1), "cx_deg": (zero + 1, zero),
              "npxy_deg": (np.sin(Y), zero), "xe_deg": (-np.sin(X) * np.sin(Y), -np.cos(X)),
              "xa_deg": (-np.cos(X) * np.sin(Y), np.sin(X))}
    for name, (dx, dy) in expect.items():
        got = _sky_offsets(xy, name, 0.01, q)
        assert np.max(np.abs(got - np.column_stack([dx, dy]))) < 1e-3, name


# the plain mounts' results before the pointing model existed (commit 38d30d1), pasted: the
# inverse of (0.3, 0.5, 0.8) and the rates and accelerations there, for a mount of each type with
# a 3 deg beam offset at 40 deg
BEFORE = {
    "yaesu-g5500": ([27.689593763538443, 51.65839471209364], [1.7781850476326444, 0.7257758045214053],
                    [0.15395337209360788, -0.11944777670086207]),
    "cgc-type1-xy": ([-10.255383635169345, 33.05254951023603], [-1.0533236039072444, -0.957412067868272],
                     [-0.06236505203562455, 0.0677987306556502]),
    "fersat-azxy": ([30.0, -3.088031057323518, 33.80588762954922], [0.0, -1.2957900089325536, -0.7475773260152403],
                    [0.0, -0.04121900287712813, 0.07591339628055023]),
}


@pytest.mark.parametrize("name", PRESETS)
def test_no_model_leaves_the_kinematics_bit_for_bit_as_before(name):
    """Without a [pointing_model] table (or with one whose terms are all zero) the mount is the
    plain one: the inverse, rates and accelerations equal, bit for bit, the values pasted from
    before the model existed."""
    m0 = load_mount(name)
    m = Mount(m0.type, m0.axes, m0.x_axis_azimuth_deg + 20.0, 3.0, 40.0, "v")
    doc = {"type": m.type, "x_axis_azimuth_deg": m.x_axis_azimuth_deg, "beam_offset_deg": 3.0,
           "beam_offset_direction_deg": 40.0, "name": "v",
           "axes": {a.name: {"min_deg": a.min_deg, "max_deg": a.max_deg, "max_rate_deg_s": a.max_rate_deg_s,
                             "max_accel_deg_s2": a.max_accel_deg_s2, "max_jerk_deg_s3": a.max_jerk_deg_s3}
                    for a in m.axes}}
    zeros = mount_from_dict(dict(doc, pointing_model={t: 0.0 for t in TERMS[m.type]}))
    assert zeros.pointing_model is None and mount_from_dict(doc).pointing_model is None
    u = np.array([[0.3, 0.5, 0.8], [-0.2, 0.1, 0.97], [0.9, -0.3, 0.1]])
    kw = {"azimuth_deg": np.array([30.0, 100.0, -60.0])} if m.type == "azxy" else {}
    for mount in (m, zeros):
        q = mount.inverse(u, "normal", **kw)
        rate, accel = mount.rates(q, np.array([[0.01, -0.02, 0.005]] * 3), np.array([[0.001, 0.0, -0.002]] * 3))
        assert (q[0].tolist(), rate[0].tolist(), accel[0].tolist()) == BEFORE[name]


# ---------------------------------------------------------------- mount files

def _azel_doc(**extra: object) -> dict:
    axis = {"min_deg": -180.0, "max_deg": 540.0, "max_rate_deg_s": 4.0, "max_accel_deg_s2": 10.0, "max_jerk_deg_s3": 40.0}
    return dict({"type": "azel", "axes": {"azimuth": dict(axis), "elevation": dict(axis, min_deg=0.0, max_deg=90.0)}},
                **extra)


def test_a_pointing_model_table_loads_and_travels_with_the_plan_sidecar():
    m = mount_from_dict(_azel_doc(pointing_model={"ia_deg": 0.05, "tf_deg": 0.02}))
    assert m.pointing_model == PointingModel.from_terms("azel", {"ia_deg": 0.05, "tf_deg": 0.02})
    from planner.setpoints import mount_to_dict
    assert mount_from_dict(mount_to_dict(m)) == m


@pytest.mark.parametrize("table, key, said", [
    ({"npea_deg": 0.01}, "pointing_model.npea_deg", "did you mean 'npae_deg'?"),
    ({"iadeg": 0.01}, "pointing_model.iadeg", "did you mean 'ia_deg'?"),
    ({"ix_deg": 0.01}, "pointing_model.ix_deg", "'ix_deg' is a term of xy and azxy mounts, not of a azel one"),
    ({"ie_deg": "0.01"}, "pointing_model.ie_deg", "ie_deg = '0.01', expected a finite number of degrees"),
    ({"ca_deg": 12.0}, "pointing_model.ca_deg", "ca_deg = 12.0 deg, expected within +-10 deg"),
])
def test_a_bad_key_or_value_in_the_pointing_model_is_refused_naming_it(table, key, said):
    with pytest.raises(MountFileError) as info:
        mount_from_dict(_azel_doc(pointing_model=table), source="m.toml")
    assert info.value.key == key and said in str(info.value) and str(info.value).startswith("m.toml: ")


# ---------------------------------------------------------------- the fit

SIX = {"ia_deg": 0.12, "ie_deg": -0.08, "ca_deg": 0.05, "npae_deg": -0.03, "an_deg": 0.02, "aw_deg": -0.04}
NOISE_DEG = 0.005


def _rows(seed: int, n: int = 60, mount: Mount | None = None, terms: dict | None = None):
    """n rows over the sky (azimuth 0..360, elevation 5..85) with the offsets of known terms plus
    Gaussian noise of NOISE_DEG per offset."""
    mount = mount or load_mount("azel-4dps")
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(0, 360, n), rng.uniform(5, 85, n)])
    truth = PointingModel.from_terms("azel", terms or SIX)
    return mount, q, model_offsets_deg(mount, truth, q) + rng.normal(0, NOISE_DEG, (n, 2))


def test_six_known_terms_are_recovered_from_60_noisy_offsets_within_their_stated_uncertainty():
    """What a stated 1-sigma must mean, over 100 seeded draws of 60 rows: 68 % of the recovered
    terms within 1 sigma of the truth (binomial spread about +-2 % on 600), 99.7 % within 3 sigma.
    One draw (seed 0) in detail: the residual at the noise, and the six errors jointly within the
    stated covariance (chi-square of 6 degrees of freedom below its 99.9 % point, 22.46; seed 0 holds
    14.6, a 1-in-40 draw: its aw_deg is 3.0 sigma off; the seed is left as it came). All six inside
    1 sigma at once happens in about one draw in ten when the sigmas are right, so a single seed
    showing it would be a picked one: the 100 draws are the test of "within the stated 1-sigma"."""
    names = tuple(SIX)
    truth = np.array([SIX[t] for t in names])
    z = []
    for seed in range(100):
        f = fit_pointing(*_rows(seed), names)
        z.append((np.array(f.values_deg) - truth) / np.array(f.sigma_deg))
    z = np.abs(np.array(z))
    assert 0.64 < np.mean(z < 1.0) < 0.72, np.mean(z < 1.0)
    assert np.mean(z < 3.0) > 0.99
    mount, q, y = _rows(0)
    fit = fit_pointing(mount, q, y, names)
    assert fit.terms == names and fit.n_rows == 60
    assert 0.8 * NOISE_DEG < fit.rms_after_deg < 1.2 * NOISE_DEG and fit.rms_before_deg > 10 * NOISE_DEG
    assert np.allclose(np.diag(fit.correlation), 1.0) and np.allclose(fit.correlation, fit.correlation.T)
    err = np.array(fit.values_deg) - truth
    cov = fit.correlation * np.outer(fit.sigma_deg, fit.sigma_deg)
    assert err @ np.linalg.solve(cov, err) < 22.46, fit.toml()
    assert fit.model == PointingModel.from_terms("azel", dict(zip(names, fit.values_deg)))


def test_a_fit_of_six_terms_from_three_rows_is_refused_naming_the_problem():
    mount, q, y = _rows(1, n=3)
    with pytest.raises(PointingFitError, match=r"3 rows \(6 offsets\) for 6 terms \(ia_deg, ie_deg, ca_deg, npae_deg, "
                                               r"an_deg, aw_deg\): too few") as info:
        fit_pointing(mount, q, y, tuple(SIX))
    assert info.value.terms == tuple(SIX)


def test_terms_the_rows_cannot_tell_apart_are_refused_naming_them():
    """All rows at one elevation: IA cos E, CA and NPAE sin E are then three constants in the
    cross-elevation offset, and only their sum is measured. Rows at two elevations: three
    functions of E sampled at two values, still one combination unseen. Elevation spread over
    5..85 but only 2 deg wide: a correlation beyond 0.999."""
    mount, q, y = _rows(2)
    flat = q.copy()
    flat[:, 1] = 40.0
    with pytest.raises(PointingFitError, match="terms .* are degenerate on these rows") as info:
        fit_pointing(mount, flat, y, tuple(SIX))
    assert set(info.value.terms) == {"ia_deg", "ca_deg", "npae_deg"}
    narrow = q.copy()
    narrow[:, 1] = 40.0 + np.linspace(0.0, 2.0, len(q))
    with pytest.raises(PointingFitError, match=r"are correlated [+-]0\.99\d+ on these rows") as info:
        fit_pointing(mount, narrow, y, tuple(SIX))
    assert len(info.value.terms) == 2 and set(info.value.terms) <= {"ia_deg", "ca_deg", "npae_deg"}


def test_xy_and_azxy_models_are_recovered_and_one_turntable_azimuth_is_not_enough():
    """X/Y: all six terms from 60 rows. AZ/X/Y: all eight from rows at four turntable azimuths;
    at one azimuth the turntable's tilt cannot be told from the X axis's own tilt and index."""
    m0, m = _with_model("cgc-type1-xy", 7, size_deg=0.2)
    rng = np.random.default_rng(8)
    q = rng.uniform(-75, 75, size=(60, 2))
    y = model_offsets_deg(m0, m.pointing_model, q) + rng.normal(0, NOISE_DEG, (60, 2))
    fit = fit_pointing(m0, q, y)
    assert fit.terms == TERMS["xy"]
    assert np.all(np.abs(np.array(fit.values_deg) - np.array(m.pointing_model.values_deg))
                  < 4 * np.array(fit.sigma_deg)), fit.toml()
    m0, m = _with_model("fersat-azxy", 10, size_deg=0.2)
    turntable = rng.choice([0.0, 50.0, 100.0, 150.0], 80)
    q = np.column_stack([turntable, rng.uniform(-70, 70, 80), rng.uniform(-70, 70, 80)])
    y = model_offsets_deg(m0, m.pointing_model, q) + rng.normal(0, NOISE_DEG, (80, 2))
    fit = fit_pointing(m0, q, y)
    assert fit.terms == TERMS["azxy"]
    assert np.all(np.abs(np.array(fit.values_deg) - np.array(m.pointing_model.values_deg))
                  < 4 * np.array(fit.sigma_deg)), fit.toml()
    q[:, 0] = 50.0
    with pytest.raises(PointingFitError, match="degenerate on these rows.*several turntable azimuths") as info:
        fit_pointing(m0, q, y)
    assert {"an_deg", "aw_deg"} <= set(info.value.terms)


# ---------------------------------------------------------------- fit-pointing

def _write_offsets(path: Path, q: np.ndarray, y: np.ndarray) -> Path:
    lines = ["# a sun scan, one row per peak", "azimuth_deg,elevation_deg,offset_azimuth_deg,offset_elevation_deg,power_db"]
    lines += [f"{a:.6f},{e:.6f},{dx:.7f},{dy:.7f},-3.0" for (a, e), (dx, dy) in zip(q, y)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_fit_pointing_prints_a_table_that_pastes_into_the_mount_file(tmp_path, capsys):
    _, q, y = _rows(0)
    csv_path = _write_offsets(tmp_path / "offsets.csv", q, y)
    out = tmp_path / "model.toml"
    assert fit_main([str(csv_path), "--mount", "azel-4dps", "--terms", ",".join(SIX), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text == out.read_text() and "# 1-sigma uncertainties" in text and "ia_deg   =  0.1" in text
    table = tomllib.loads(text)["pointing_model"]
    assert set(table) == set(SIX)
    preset = (Path(planner.__file__).parent / "presets" / "azel-4dps.toml").read_text()
    mount_file = tmp_path / "mine.toml"
    mount_file.write_text(preset + "\n" + text)
    mine = load_mount(str(mount_file))
    assert mine.pointing_model is not None
    assert all(abs(mine.pointing_model.terms()[t] - v) < 1e-6 for t, v in table.items())
    # the same rows through the library: the file holds them, and the printed values are the fit's
    rows = read_offsets(csv_path, load_mount("azel-4dps"))
    assert np.allclose(rows.q_deg, q, atol=1e-6) and np.allclose(rows.offset_deg, y, atol=1e-7)
    fit = fit_pointing(load_mount("azel-4dps"), rows.q_deg, rows.offset_deg, tuple(SIX))
    assert all(abs(table[t] - v) < 1e-6 for t, v in zip(fit.terms, fit.values_deg))


def test_fit_pointing_refuses_too_few_rows_and_a_missing_column_with_exit_1(tmp_path, capsys):
    _, q, y = _rows(1, n=3)
    csv_path = _write_offsets(tmp_path / "few.csv", q, y)
    assert fit_main([str(csv_path), "--mount", "azel-4dps", "--terms", ",".join(SIX)]) == 1
    assert "3 rows (6 offsets) for 6 terms" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("azimuth_deg,elevation_deg,offset_az_deg,offset_elevation_deg\n10,20,0.1,0.1\n")
    assert fit_main([str(bad), "--mount", "azel-4dps"]) == 1
    assert "column 'offset_azimuth_deg' is missing" in capsys.readouterr().err
    # a joint angle the mount cannot reach (a cold trial: elevation 95 was fitted without a word)
    rows = ["azimuth_deg,elevation_deg,offset_azimuth_deg,offset_elevation_deg"] + \
        [f"{a:.4f},{e:.4f},{oa:.6f},{oe:.6f}" for (a, e), (oa, oe) in zip(q, y)]
    rows[2] = "10.0,95.0,0.01,0.02"
    far = tmp_path / "far.csv"
    far.write_text("\n".join(rows) + "\n")
    assert fit_main([str(far), "--mount", "azel-4dps"]) == 1
    assert "far.csv row 3: elevation_deg = 95, outside the travel 0..90 deg of elevation" in capsys.readouterr().err


def test_offset_rows_by_time_take_the_joints_from_the_setpoints_flown(tmp_path):
    """time_utc rows: the joint angles are the setpoint file's at that time (linear between rows)."""
    from planner.setpoints import write_setpoints
    mount = load_mount("azel-4dps")
    t = np.arange(0.0, 10.01, 1.0)
    q = np.column_stack([100.0 + 0.5 * t, 30.0 + 0.2 * t])
    v = np.tile([0.5, 0.2], (len(t), 1))
    times = [f"2023-07-04T12:00:{int(s):02d}Z" for s in t]
    sp = write_setpoints(tmp_path / "p.setpoints.csv", mount, times, t, q, v, np.zeros_like(q),
                         np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t)), {})
    off = tmp_path / "off.csv"
    off.write_text("time_utc,offset_azimuth_deg,offset_elevation_deg\n2023-07-04T12:00:02.5Z,0.01,-0.02\n")
    rows = read_offsets(off, mount, sp)
    assert np.allclose(rows.q_deg, [[101.25, 30.5]], atol=1e-9) and np.allclose(rows.offset_deg, [[0.01, -0.02]])
    late = tmp_path / "late.csv"
    late.write_text("time_utc,offset_azimuth_deg,offset_elevation_deg\n2023-07-04T12:01:00Z,0.01,-0.02\n")
    with pytest.raises(ValueError, match="row 2: time_utc 2023-07-04T12:01:00Z is outside the setpoints"):
        read_offsets(late, mount, sp)
    with pytest.raises(ValueError, match="need the setpoint file that was flown"):
        read_offsets(off, mount)


def test_a_plan_on_a_mount_with_a_model_points_the_real_beam_and_its_files_carry_the_model(tmp_path):
    """The zenith pass (ground track 0.5 km from the station) on an AZ/EL mount with index, tilt
    and sag terms: the plan's errors are those of the real beam (forward with the model), its
    keyhole error about the plain mount's; the same joint angles on the plain mount would point off by
    about the terms; the setpoint file's sidecar brings the model back."""
    from orbit.synthetic import CircularPass
    from planner.plan import PlanOptions, plan_pass
    from planner.setpoints import write_setpoints
    zenith = CircularPass(500.0, 0.5, 10.0, 5.0)
    plain = mount_from_dict(_azel_doc())
    m = replace(plain, pointing_model=PointingModel.from_terms(
        "azel", {"ia_deg": 0.05, "ie_deg": -0.03, "an_deg": 0.02, "aw_deg": -0.01, "tf_deg": 0.03}))
    opts = PlanOptions(solver="convex")
    plan, ref = plan_pass(zenith, m, opts), plan_pass(zenith, plain, opts)
    assert plan.status == "ok" and plan.mount == m
    real = pointing_error_deg(m.forward(plan.q_deg), plan.los_enu)
    assert np.max(np.abs(real - plan.error_deg)) < 1e-6
    from planner.setpoints import mount_to_dict

    from validator import check  # its own AZ/EL model, written out by hand: limits and errors
    check(mount_to_dict(m), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, plan.los_enu, plan.error_deg)
    inside = (plan.t_s >= 0) & (plan.t_s <= zenith.duration_s)
    # the keyhole's worst error (about 7 deg here) grows as the track passes nearer the azimuth axis,
    # which the tilt moves by hundredths of a degree: within a few per cent of the plain mount's
    worst_plain = np.max(ref.error_deg[(ref.t_s >= 0) & (ref.t_s <= zenith.duration_s)])
    assert 0.95 * worst_plain < np.max(real[inside]) < 1.05 * worst_plain
    assert np.median(pointing_error_deg(plain.forward(plan.q_deg), plan.los_enu)[inside]) > 0.02
    n, t_s = len(plan.t_s), plan.t_s - plan.t_s[0]
    times = [f"{np.datetime64('2023-07-04T12:00:00') + np.timedelta64(int(round(t * 1e3)), 'ms')}Z" for t in t_s]
    path = write_setpoints(tmp_path / "z.setpoints.csv", m, times, t_s, plan.q_deg, plan.rate_deg_s,
                           plan.accel_deg_s2, np.zeros(n), np.zeros(n), plan.error_deg, {})
    assert planner.read_setpoints(path).mount.pointing_model == m.pointing_model


def test_a_pass_the_model_takes_beyond_the_travel_is_refused_naming_the_model():
    """A cold trial: a fitted table pasted into an X/Y mount (index terms of 0.08 deg) made the pass that
    LOSes on its X axis at 0 deg leave the +-90 deg travel, and the refusal did not say why. It names
    the [pointing_model], the size of its terms and the remedies; without the model it plans."""
    import pytest

    from orbit import PRESET_STATIONS, bundled_elements_path, find_passes, load_elements
    from planner.errors import LimitError
    from planner.plan import PlanOptions
    from planner.strategy import choose_strategies, travel_hint

    m0 = load_mount("cgc-type1-xy")
    m = replace(m0, pointing_model=PointingModel.from_terms("xy", {"ix_deg": 0.08, "iy_deg": -0.08}))
    assert travel_hint(m0) == "" and "[pointing_model] (terms up to 0.08 deg" in travel_hint(m)
    cat = load_elements(bundled_elements_path())
    p = max(find_passes(cat.select(["35932"]), PRESET_STATIONS["fer-zagreb"], "2023-07-05T05:30", "2023-07-05T06:30",
                        0.0), key=lambda q: q.max_elevation_deg)          # SwissCube: LOS at the X axis
    assert choose_strategies(p, m0, PlanOptions(solver="convex"))         # the plain mount holds the pass
    with pytest.raises(LimitError, match=r"with its \[pointing_model\] \(terms up to 0.08 deg.*--min-elevation 1"):
        choose_strategies(p, m, PlanOptions(solver="convex"))


def test_the_plan_summary_names_the_pointing_model_it_planned_with(tmp_path, capsys):
    """plan-pass on a mount file with a [pointing_model]: the printed summary and the JSON name its
    non-zero terms (an operator reading the summary knows the setpoints are not the plain mount's);
    the preset without one says nothing of a model."""
    import json

    from planner.cli import main as plan_main
    from planner.limits import PRESETS
    mount = tmp_path / "azel-model.toml"
    mount.write_text((PRESETS / "azel-4dps.toml").read_text() + "\n[pointing_model]\nia_deg = 0.05\nie_deg = -0.03\n")
    args = ["--solver", "convex", "--pass", "next", "--hours", "6", "--no-figure"]
    assert plan_main(["--out", str(tmp_path / "a"), "--mount", str(mount), *args]) == 0
    assert "  pointing model IA +0.0500, IE -0.0300 deg: the setpoints are the joint angles that point the real " \
           "beam" in capsys.readouterr().out
    assert plan_main(["--out", str(tmp_path / "b"), "--mount", str(mount), "--json", *args]) == 0
    assert json.loads(capsys.readouterr().out)["pointing_model"] == {"ia_deg": 0.05, "ie_deg": -0.03}
    assert plan_main(["--out", str(tmp_path / "c"), "--mount", "azel-4dps", *args]) == 0
    assert "pointing model" not in capsys.readouterr().out
