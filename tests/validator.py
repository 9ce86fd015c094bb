"""An independent check of setpoints, written apart from the planner's own constraint code:
closed-form forward kinematics per mount type (with a beam offset), limits, jerk, continuity, the
planned error, and (``check_pre_roll``) the rows of a running start before AOS."""

from __future__ import annotations

import numpy as np


def _beam_home(mount_doc: dict) -> np.ndarray:
    """The beam at zero joint angles in the frame of the last joint: the reflector axis (north for
    AZ/EL, up for X/Y) tilted by beam_offset_deg toward the way the last joint moves it
    (direction 0) or sideways (direction 90)."""
    d = np.radians(mount_doc.get("beam_offset_deg", 0.0))
    phi = np.radians(mount_doc.get("beam_offset_direction_deg", 0.0))
    if mount_doc["type"] == "azel":
        home, along = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    else:
        home, along = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    side = np.cross(home, along)
    return np.cos(d) * home + np.sin(d) * (np.cos(phi) * along + np.sin(phi) * side)


def boresight(mount_doc: dict, q_deg: np.ndarray) -> np.ndarray:
    """Beam direction in ENU from the mount's description (with its beam offset), written out by
    hand: elementary rotations applied to the home beam, last joint first."""
    q = np.radians(np.atleast_2d(q_deg))
    a, b, c = np.broadcast_to(_beam_home(mount_doc), (q.shape[0], 3)).T
    kind = mount_doc["type"]
    if kind == "azel":
        pm = {k: np.radians(v) for k, v in mount_doc.get("pointing_model", {}).items()}
        if pm:
            return _azel_with_pointing_model(pm, q, a, b, c)
        az, el = q[:, 0], q[:, 1]
        # elevation: about the east axis, lifting north toward up
        a, b, c = a, b * np.cos(el) - c * np.sin(el), b * np.sin(el) + c * np.cos(el)
        # azimuth: about -up, north toward east
        return np.column_stack([a * np.cos(az) + b * np.sin(az), -a * np.sin(az) + b * np.cos(az), c])
    if kind == "xy":
        alpha = np.full(q.shape[0], np.radians(mount_doc["x_axis_azimuth_deg"]))
        x, y = q[:, 0], q[:, 1]
    else:
        alpha, x, y = q[:, 0], q[:, 1], q[:, 2]
    # Y: about the mount's y axis, up toward +x; X: about -x, up toward +y
    a, b, c = a * np.cos(y) + c * np.sin(y), b, -a * np.sin(y) + c * np.cos(y)
    a, b, c = a, b * np.cos(x) + c * np.sin(x), -b * np.sin(x) + c * np.cos(x)
    xh = np.column_stack([np.sin(alpha), np.cos(alpha), np.zeros_like(alpha)])
    yh = np.column_stack([-np.cos(alpha), np.sin(alpha), np.zeros_like(alpha)])
    zh = np.array([0.0, 0.0, 1.0])
    return a[:, None] * xh + b[:, None] * yh + c[:, None] * zh


def _azel_with_pointing_model(pm: dict, q: np.ndarray, a, b, c) -> np.ndarray:
    """An AZ/EL mount's beam with its [pointing_model] (radians), from the terms' definitions in
    planner/pointing.py, written out as elementary rotations: the beam turned toward +azimuth by
    CA; the elevation joint at el + IE - TF cos(el); the elevation axis turned about north by NPAE
    (the zenith beam toward east); the azimuth joint at az + IA; the azimuth axis's top leaning
    west by AW, then north by AN."""
    g = lambda k: pm.get(k, 0.0)                               # noqa: E731
    az, el = q[:, 0] + g("ia_deg"), q[:, 1] + g("ie_deg") - g("tf_deg") * np.cos(q[:, 1])
    ca, npae, an, aw = g("ca_deg"), g("npae_deg"), g("an_deg"), g("aw_deg")
    a, b = a * np.cos(ca) + b * np.sin(ca), -a * np.sin(ca) + b * np.cos(ca)      # north toward east
    a, b, c = a, b * np.cos(el) - c * np.sin(el), b * np.sin(el) + c * np.cos(el)
    a, c = a * np.cos(npae) + c * np.sin(npae), -a * np.sin(npae) + c * np.cos(npae)   # up toward east
    a, b = a * np.cos(az) + b * np.sin(az), -a * np.sin(az) + b * np.cos(az)
    a, c = a * np.cos(aw) - c * np.sin(aw), a * np.sin(aw) + c * np.cos(aw)       # up toward west
    b, c = b * np.cos(an) + c * np.sin(an), -b * np.sin(an) + c * np.cos(an)      # up toward north
    return np.column_stack([a, b, c])


def angle_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


def check(mount_doc: dict, t, q, v, a, los_enu, planned_error_deg, *, rel=1e-6, error_tol_deg=1e-6):
    """Raise AssertionError with the first problem found; return the recomputed error."""
    t, q, v, a = (np.asarray(x, float) for x in (t, q, v, a))
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a)), "non-finite setpoint"
    dt = np.diff(t)
    assert np.all(dt > 0), f"time not increasing at row {int(np.argmin(dt)) + 1}"
    names = list(mount_doc["axes"])
    for i, name in enumerate(names):
        lim = mount_doc["axes"][name]
        lo, hi = lim["min_deg"], lim["max_deg"]
        assert q[:, i].min() >= lo - rel * max(1, abs(lo)), f"{name} below {lo}: {q[:, i].min()}"
        assert q[:, i].max() <= hi + rel * max(1, abs(hi)), f"{name} above {hi}: {q[:, i].max()}"
        assert np.abs(v[:, i]).max() <= lim["max_rate_deg_s"] * (1 + rel), f"{name} rate {np.abs(v[:, i]).max()}"
        assert np.abs(a[:, i]).max() <= lim["max_accel_deg_s2"] * (1 + rel), f"{name} accel {np.abs(a[:, i]).max()}"
        jerk = np.abs(np.diff(a[:, i])) / dt
        assert jerk.max() <= lim["max_jerk_deg_s3"] * (1 + rel), f"{name} jerk {jerk.max()} at row {jerk.argmax()}"
        # continuity: position and rate follow from the previous row within the jerk allowance
        j = lim["max_jerk_deg_s3"]
        dq = np.abs(np.diff(q[:, i]) - v[:-1, i] * dt - a[:-1, i] * dt ** 2 / 2)
        assert np.all(dq <= j * dt ** 3 / 6 * 1.001 + 1e-6), f"{name} position jump {dq.max()} at row {dq.argmax()}"
        dv = np.abs(np.diff(v[:, i]) - a[:-1, i] * dt)
        assert np.all(dv <= j * dt ** 2 / 2 * 1.001 + 1e-6), f"{name} rate jump {dv.max()} at row {dv.argmax()}"
    err = angle_deg(boresight(mount_doc, q), los_enu)
    worst = np.max(np.abs(err - planned_error_deg))
    assert worst <= error_tol_deg, f"planned error differs from the recomputed one by {worst} deg"
    return err


def check_pre_roll(t, v, a, los_enu, *, rest_tol=1e-9):
    """A running start: the rows before AOS (t < 0) begin at rest (the pre-positioned state the
    slew from park ends in) and carry the line of sight below the horizon as their target; the
    last row (after LOS) is at rest again."""
    t, v, a, los_enu = (np.asarray(x, float) for x in (t, v, a, los_enu))
    assert t[0] < 0, f"the setpoints start at t = {t[0]} s, expected a pre-roll before AOS"
    assert np.max(np.abs(v[0])) <= rest_tol and np.max(np.abs(a[0])) <= rest_tol, \
        f"the first row is not at rest: rate {v[0]}, acceleration {a[0]}"
    assert np.max(np.abs(v[-1])) <= 1e-6 and np.max(np.abs(a[-1])) <= 1e-6, \
        f"the last row is not at rest: rate {v[-1]}, acceleration {a[-1]}"
    pre = t < -1e-9
    elevation_deg = np.degrees(np.arcsin(np.clip(los_enu[pre, 2], -1, 1)))
    # before AOS the satellite is below the horizon (or the pass's mask): its elevation rises to AOS
    assert np.all(np.diff(elevation_deg) > -1e-6), "the pre-roll targets do not rise toward AOS"


# ---- a scan superposed on the setpoints ---------------------------------------------------------
def _fade(x):
    """The scan's fade, 35x^4 - 84x^5 + 70x^6 - 20x^7 on [0, 1], written out here."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 4 * (35.0 - 84.0 * x + 70.0 * x ** 2 - 20.0 * x ** 3)


def scan_offsets_deg(scan_doc: dict, t_s, *, faded: bool = True) -> np.ndarray:
    """(cross-elevation, elevation) offsets (N, 2), deg, of a sidecar's ``scan`` at seconds from AOS:
    conical r (cos wt, sin wt), Lissajous r (sin(a wt), sin(b wt + phase)), times the fade (0 off the
    scan's span and in its pauses, rising over ramp_s away from them)."""
    t = np.atleast_1d(np.asarray(t_s, float))
    r, w = scan_doc["radius_deg"], 2.0 * np.pi / scan_doc["period_s"]
    if scan_doc["kind"] == "conical":
        s = r * np.column_stack([np.cos(w * t), np.sin(w * t)])
    else:
        fa, fb = scan_doc["ratio"]
        s = r * np.column_stack([np.sin(fa * w * t), np.sin(fb * w * t + np.radians(scan_doc["phase_deg"]))])
    if not faded:
        return s
    off = [(-np.inf, scan_doc["start_s"])] + [(p["start_s"], p["end_s"]) for p in scan_doc["pauses"]] + \
          [(scan_doc["end_s"], np.inf)]
    dist = np.full(t.size, np.inf)
    for a, b in off:
        dist = np.minimum(dist, np.where(t < a, a - t, np.where(t > b, t - b, 0.0)))
    return _fade(dist / scan_doc["ramp_s"])[:, None] * s


def _frame(u):
    az = np.arctan2(u[:, 0], u[:, 1])
    el = np.arcsin(np.clip(u[:, 2], -1, 1))
    x = np.column_stack([np.cos(az), -np.sin(az), np.zeros_like(az)])
    y = np.column_stack([-np.sin(el) * np.sin(az), -np.sin(el) * np.cos(az), np.cos(el)])
    return x, y


def scan_joint_offsets_deg(mount_doc: dict, q_deg, offsets_deg) -> np.ndarray:
    """The joint offsets (N, n) that turn the beam by small (cross-elevation, elevation) offsets: the
    least-norm solution of J dq = x^ sx + y^ sy, with J the numerical Jacobian of ``boresight``."""
    q = np.atleast_2d(np.asarray(q_deg, float))
    u = boresight(mount_doc, q)
    x, y = _frame(u)
    s = np.radians(np.asarray(offsets_deg, float))
    want = x * s[:, :1] + y * s[:, 1:]
    h = 1e-4
    cols = []
    for i in range(q.shape[1]):
        e = np.zeros(q.shape[1])
        e[i] = h
        cols.append((boresight(mount_doc, q + e) - boresight(mount_doc, q - e)) / np.radians(2 * h))
    jac = np.stack(cols, axis=-1)                                   # (N, 3, n) per radian
    return np.degrees(np.einsum("nij,nj->ni", np.linalg.pinv(jac), want))


def check_scan_sum(mount_doc: dict, t, q, v, a, scan_doc: dict, *, rel=1e-6, step_s=4e-3, faded=True):
    """The setpoints plus the scan (``scan_doc``, the sidecar's ``scan``) inside every rate,
    acceleration and jerk limit. The sum's derivatives at each row by five-point differences over
    +-2 ``step_s`` of the joint offsets along the setpoints' own cubic (each side with its step's
    jerk); the jerk per step from the summed accelerations and from the continuous jerk at both
    ends. Returns {(axis, kind): least margin 1 - |x| / limit where the scan moves the beam}, the
    offsets (N, n) at the rows, and the rows' summed rate, acceleration (N, n) and jerk (N - 1, n)."""
    t, q, v, a = (np.asarray(x, float) for x in (t, q, v, a))
    dt = np.diff(t)
    jstep = np.diff(a, axis=0) / dt[:, None]
    j_after, j_before = np.r_[jstep, jstep[-1:]], np.r_[jstep[:1], jstep]
    taus = step_s * np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    d = []
    for tau in taus:
        j = j_after if tau >= 0 else j_before
        qt = q + v * tau + a * tau ** 2 / 2 + j * tau ** 3 / 6
        d.append(scan_joint_offsets_deg(mount_doc, qt, scan_offsets_deg(scan_doc, t + tau, faded=faded)))
    m2, m1, z, p1, p2 = d
    h = step_s
    d1 = (m2 - 8 * m1 + 8 * p1 - p2) / (12 * h)
    d2 = (-m2 + 16 * m1 - 30 * z + 16 * p1 - p2) / (12 * h * h)
    d3 = (-m2 + 2 * m1 - 2 * p1 + p2) / (2 * h ** 3)
    rate, acc = v + d1, a + d2
    jerk = np.maximum.reduce([np.abs(np.diff(acc, axis=0)) / dt[:, None], np.abs(jstep + d3[:-1]),
                              np.abs(jstep + d3[1:])])
    runs = np.abs(scan_offsets_deg(scan_doc, t, faded=faded)).max(axis=1) > 0
    margins = {}
    for i, name in enumerate(mount_doc["axes"]):
        lim = mount_doc["axes"][name]
        for kind, x, key, sel in (("rate", rate[:, i], "max_rate_deg_s", runs),
                                  ("acceleration", acc[:, i], "max_accel_deg_s2", runs),
                                  ("jerk", jerk[:, i], "max_jerk_deg_s3", runs[:-1] | runs[1:])):
            r = np.abs(x) / lim[key]
            worst = int(np.argmax(r))
            assert r[worst] <= 1 + rel, f"{name} {kind} {np.abs(x)[worst]:.6g} beyond {lim[key]:g} at row {worst}"
            margins[(name, kind)] = float(1 - r[sel].max()) if sel.any() else 1.0
    return margins, z, rate, acc, jerk


def scan_room_core(mount_doc: dict, t, q, v, a, scan_doc: dict) -> np.ndarray:
    """Where the setpoints leave no room for the scan running unfaded, by its phase-free peak (a
    circle's r w^k on each joint through the offset map's row norm; a Lissajous pattern's peak over
    a period): (N,) bool, any axis, rate or acceleration or jerk."""
    t, q, v, a = (np.asarray(x, float) for x in (t, q, v, a))
    ph = np.linspace(0.0, scan_doc["period_s"], 2049)
    w = 2.0 * np.pi / scan_doc["period_s"]
    # the pattern's k-th derivative: each harmonic times its (frequency)^k, its phase on by k pi/2
    if scan_doc["kind"] == "conical":
        peaks = [scan_doc["radius_deg"] * w ** k for k in (1, 2, 3)]
    else:
        fa, fb = scan_doc["ratio"]
        r, phase = scan_doc["radius_deg"], np.radians(scan_doc["phase_deg"])
        peaks = [float(np.max(np.hypot(r * (fa * w) ** k * np.sin(fa * w * ph + k * np.pi / 2),
                                       r * (fb * w) ** k * np.sin(fb * w * ph + phase + k * np.pi / 2))))
                 for k in (1, 2, 3)]
    unit = np.zeros((q.shape[0], 2))
    m = np.stack([scan_joint_offsets_deg(mount_doc, q, unit + e) for e in (np.array([1.0, 0.0]), np.array([0.0, 1.0]))],
                 axis=-1)                                           # (N, n, 2) joint deg per offset deg
    norm = np.linalg.norm(m, axis=-1)
    dt = np.diff(t)
    jerk = np.abs(np.diff(a, axis=0)) / dt[:, None]
    jerk = np.maximum(np.r_[jerk, jerk[-1:]], np.r_[jerk[:1], jerk])
    core = np.zeros(t.size, bool)
    for i, name in enumerate(mount_doc["axes"]):
        lim = mount_doc["axes"][name]
        core |= np.abs(v[:, i]) + norm[:, i] * peaks[0] > lim["max_rate_deg_s"]
        core |= np.abs(a[:, i]) + norm[:, i] * peaks[1] > lim["max_accel_deg_s2"]
        core |= jerk[:, i] + norm[:, i] * peaks[2] > lim["max_jerk_deg_s3"]
    return core
