"""Scans superposed on a plan: conical and Lissajous offsets, their radius from the beam, the joint
demand they add on a mount, and where along a plan they must pause.

A scan is a reference shape (a small motion of the beam about the direction it tracks), so it belongs
to the planner; the estimator that reads the received power while it runs is ``hardware.estimate``.

Offsets are in the local frame of the tracked direction, in degrees: **cross-elevation** (horizontal,
positive toward increasing azimuth) and **elevation** (positive up). For a direction ``u`` at azimuth
``az`` and elevation ``el`` the unit axes in East-North-Up are::

    x^ (cross-elevation) = (cos az, -sin az, 0)
    y^ (elevation)       = (-sin el sin az, -sin el cos az, cos el)

(undefined at the zenith itself, where the azimuth is; ``local_frame`` takes north as azimuth there).

* Conical scan (Gawronski & Craparo, "Three scanning techniques for Deep Space Network antennas to
  estimate spacecraft position", IPN Progress Report 42-147, 2001; "Antenna scanning techniques for
  estimation of spacecraft position", IEEE Aerospace Conference 2002): the beam circles the tracked
  direction at radius r and period T, offsets ``r (cos wt, sin wt)`` with ``w = 2 pi / T``.
* Lissajous scan (the same papers' comparison): harmonic motions of the two axes at different
  frequencies, ``r (sin(a w t), sin(b w t + phase))``, here with a whole-number ratio ``a:b`` (default
  1:2, a figure of eight) so that the pattern closes in one period T.

**Radius from the beam.** The Gaussian main lobe of ``hardware.link`` loses ``12 (theta / theta_3dB)^2``
dB at ``theta`` off boresight. On a conical scan centred on the satellite the beam is always ``r``
off, so the scan costs ``12 (r / theta_3dB)^2`` dB and the radius for a scan loss L is
``r = theta_3dB sqrt(L / 12)`` (0.2 dB: r = 0.129 theta_3dB, 0.138 deg for FERSAT's 1.07 deg X-band
beam). A Lissajous scan of the same ``r`` reaches ``r sqrt(2)`` off at its corners (twice the loss
there) and less elsewhere.

**Joint demand.** A small offset ``s`` (radians) of the beam moves the joints by ``M s``, with
``M = pinv(J) [x^ y^]`` (``J`` the mount's beam Jacobian at the joint angles, ``Mount.jacobian``):
the map is evaluated per plan sample and taken constant over one scan period (the scan is fast
against the pass, slow against the servo). For a conical scan joint i's rate is
``r w (-M_i1 sin wt + M_i2 cos wt)``, of amplitude ``r w |M_i|``; its acceleration ``r w^2 |M_i|``
and jerk ``r w^3 |M_i|``. For AZ/EL ``M = diag(1 / cos el, 1)``: **near the zenith a cross-elevation
offset costs 1 / cos(el) in azimuth** (at 80 deg elevation 5.8 times, at 87 deg 19 times), so
the scan that costs a few percent of the limits at low elevation exceeds them in the keyhole, where
the plan itself already uses them: there it must pause (``scan_pauses``). The linear map holds while
``r |M_i|`` stays small (a few degrees); closer to the singular direction the demand is unbounded
and the scan pauses anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .mounts import Mount

SCAN_KINDS = ("conical", "lissajous")
DEFAULT_SCAN_LOSS_DB = 0.2


def scan_loss_db(radius_deg: ArrayLike, beamwidth_deg: float) -> np.ndarray:
    """The loss of a conical scan centred on the satellite: ``12 (r / theta_3dB)^2`` dB (vectorised)."""
    _positive("beamwidth_deg", beamwidth_deg)
    return 12.0 * (np.asarray(radius_deg, float) / beamwidth_deg) ** 2


def radius_for_loss_deg(beamwidth_deg: float, loss_db: float = DEFAULT_SCAN_LOSS_DB) -> float:
    """The conical-scan radius that costs ``loss_db`` on the Gaussian beam: ``theta_3dB sqrt(L / 12)``."""
    _positive("beamwidth_deg", beamwidth_deg)
    _positive("loss_db", loss_db)
    return float(beamwidth_deg * math.sqrt(loss_db / 12.0))


def _positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r}, expected a finite number > 0")


@dataclass(frozen=True)
class Scan:
    """A periodic offset pattern about the tracked direction (see the module docstring).

    ``kind``: "conical" or "lissajous"; ``radius_deg``: the circle's radius, or each Lissajous axis's
    amplitude; ``period_s``: one full pattern; ``ratio``: the Lissajous frequencies (cross-elevation,
    elevation) in cycles per period; ``phase_deg``: the elevation motion's phase (Lissajous)."""

    kind: str
    radius_deg: float
    period_s: float
    ratio: tuple[int, int] = (1, 2)
    phase_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in SCAN_KINDS:
            raise ValueError(f"scan kind {self.kind!r}, expected one of {', '.join(SCAN_KINDS)}")
        _positive("radius_deg", self.radius_deg)
        _positive("period_s", self.period_s)
        a, b = self.ratio
        if not (isinstance(a, int) and isinstance(b, int) and a >= 1 and b >= 1 and a != b):
            raise ValueError(f"ratio = {self.ratio!r}, expected two different whole numbers >= 1 (cycles per period)")

    @property
    def omega_rad_s(self) -> float:
        return 2.0 * math.pi / self.period_s

    def _freqs(self) -> np.ndarray:
        w = self.omega_rad_s
        return np.array([w, w]) if self.kind == "conical" else w * np.array(self.ratio, float)

    def derivative_deg(self, t_s: ArrayLike, order: int = 0) -> np.ndarray:
        """The ``order``-th time derivative (0: the offsets) of (cross-elevation, elevation), (N, 2),
        deg / s^order, at times ``t_s`` (any origin: the pattern starts at t = 0)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        f = self._freqs()
        if self.kind == "conical":
            ph = np.stack([f[0] * t, f[1] * t - 0.5 * math.pi], axis=-1)       # (cos wt, sin wt)
        else:                                                                   # sin x = cos(x - pi / 2)
            ph = np.stack([f[0] * t, f[1] * t + math.radians(self.phase_deg)], axis=-1) - 0.5 * math.pi
        # d^k/dt^k cos(f t + p) = f^k cos(f t + p + k pi / 2)
        return self.radius_deg * f ** order * np.cos(ph + order * 0.5 * math.pi)

    def offsets_deg(self, t_s: ArrayLike) -> np.ndarray:
        """(cross-elevation, elevation) offsets (N, 2) in degrees."""
        return self.derivative_deg(t_s, 0)

    def peak_sky_deg(self) -> np.ndarray:
        """The pattern's peak offset, rate, acceleration and jerk on the sky (deg, deg/s, ...), (4,):
        for a circle ``r w^k`` exactly; for a Lissajous pattern the maximum over one period."""
        if self.kind == "conical":
            w = self.omega_rad_s
            return self.radius_deg * w ** np.arange(4)
        t = np.linspace(0.0, self.period_s, 4097)
        return np.array([float(np.max(np.hypot(*self.derivative_deg(t, k).T))) for k in range(4)])

    def loss_db(self, beamwidth_deg: float, t_s: ArrayLike) -> np.ndarray:
        """The scan's own loss at each time (the beam off by the offset), centred on the satellite."""
        return scan_loss_db(np.hypot(*self.offsets_deg(t_s).T), beamwidth_deg)


def conical_scan(beamwidth_deg: float, period_s: float, loss_db: float = DEFAULT_SCAN_LOSS_DB) -> Scan:
    """A conical scan whose radius costs ``loss_db`` on a beam of ``beamwidth_deg``."""
    return Scan("conical", radius_for_loss_deg(beamwidth_deg, loss_db), period_s)


def lissajous_scan(beamwidth_deg: float, period_s: float, loss_db: float = DEFAULT_SCAN_LOSS_DB,
                   ratio: tuple[int, int] = (1, 2), phase_deg: float = 0.0) -> Scan:
    """A Lissajous scan whose axis amplitude is the conical radius for ``loss_db``."""
    return Scan("lissajous", radius_for_loss_deg(beamwidth_deg, loss_db), period_s, ratio, phase_deg)


# ---- geometry of the offsets ------------------------------------------------------------------
def local_frame(los_enu: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Unit cross-elevation and elevation axes (N, 3) each, in ENU, at directions ``los_enu`` (N, 3)."""
    u = np.atleast_2d(np.asarray(los_enu, float))
    u = u / np.linalg.norm(u, axis=1)[:, None]
    az = np.arctan2(u[:, 0], u[:, 1])
    el = np.arcsin(np.clip(u[:, 2], -1.0, 1.0))
    x = np.stack([np.cos(az), -np.sin(az), np.zeros_like(az)], axis=-1)
    y = np.stack([-np.sin(el) * np.sin(az), -np.sin(el) * np.cos(az), np.cos(el)], axis=-1)
    return x, y


def offset_directions(los_enu: ArrayLike, offsets_deg: ArrayLike) -> np.ndarray:
    """Directions (N, 3) turned from ``los_enu`` (N, 3) by (cross-elevation, elevation) offsets (N, 2)
    in degrees: along the great circle toward ``x^ sx + y^ sy``, by ``|s|``."""
    u = np.atleast_2d(np.asarray(los_enu, float))
    u = u / np.linalg.norm(u, axis=1)[:, None]
    s = np.radians(np.broadcast_to(np.asarray(offsets_deg, float), (u.shape[0], 2)))
    x, y = local_frame(u)
    mag = np.hypot(s[:, 0], s[:, 1])
    safe = np.where(mag > 0, mag, 1.0)
    d = (x * s[:, :1] + y * s[:, 1:]) / safe[:, None]
    return np.cos(mag)[:, None] * u + np.sin(mag)[:, None] * d


def offsets_between_deg(los_enu: ArrayLike, directions_enu: ArrayLike) -> np.ndarray:
    """The (cross-elevation, elevation) offsets (N, 2), deg, that turn ``los_enu`` onto ``directions_enu``
    (the inverse of ``offset_directions``)."""
    u = np.atleast_2d(np.asarray(los_enu, float))
    u = u / np.linalg.norm(u, axis=1)[:, None]
    d = np.atleast_2d(np.asarray(directions_enu, float))
    d = d / np.linalg.norm(d, axis=1)[:, None]
    x, y = local_frame(u)
    c = np.einsum("ij,ij->i", u, d)
    t = d - c[:, None] * u
    n = np.linalg.norm(t, axis=1)
    ang = np.arctan2(n, c)
    safe = np.where(n > 0, n, 1.0)
    return np.degrees(ang[:, None] * np.stack([np.einsum("ij,ij->i", t, x), np.einsum("ij,ij->i", t, y)], -1)
                      / safe[:, None])


def joint_map(mount: Mount, q_deg: ArrayLike) -> np.ndarray:
    """Joint degrees per degree of (cross-elevation, elevation) offset, (N, n_axes, 2), at joint angles
    ``q_deg`` (N, n_axes): ``pinv(J) [x^ y^]`` (for AZ/EL, ``diag(1 / cos el, 1)``; for AZ/X/Y the
    minimum-norm split over the three joints)."""
    q = np.atleast_2d(np.asarray(q_deg, float))
    jac = mount.jacobian(q)                              # (N, 3, n) per radian
    beam = mount.forward(q)
    x, y = local_frame(beam)
    basis = np.stack([x, y], axis=-1)                    # (N, 3, 2)
    return np.linalg.pinv(jac) @ basis                   # radians per radian = degrees per degree


@dataclass(frozen=True)
class ScanDemand:
    """What a scan adds to each joint at each plan sample: peak |rate|, |acceleration| and |jerk|
    (N, n_axes), deg/s, deg/s^2, deg/s^3, and the peak joint excursion (deg)."""

    t_s: np.ndarray
    offset_deg: np.ndarray
    rate_deg_s: np.ndarray
    accel_deg_s2: np.ndarray
    jerk_deg_s3: np.ndarray

    def peak(self) -> dict[str, np.ndarray]:
        """The largest demand per axis over the samples (n_axes,) each."""
        return {"offset_deg": self.offset_deg.max(axis=0), "rate_deg_s": self.rate_deg_s.max(axis=0),
                "accel_deg_s2": self.accel_deg_s2.max(axis=0), "jerk_deg_s3": self.jerk_deg_s3.max(axis=0)}


def scan_demand(scan: Scan, mount: Mount, q_deg: ArrayLike, t_s: ArrayLike | None = None) -> ScanDemand:
    """The scan's peak joint demand at each of the joint angles ``q_deg`` (N, n_axes) (see the module
    docstring): conical ``r w^k |M_i|`` in closed form; Lissajous the maximum over one period of
    ``|M_i . s^(k)(t)|``."""
    m = joint_map(mount, q_deg)                          # (N, n, 2)
    n = m.shape[0]
    t = np.arange(n, dtype=float) if t_s is None else np.atleast_1d(np.asarray(t_s, float))
    if scan.kind == "conical":
        norm = np.linalg.norm(m, axis=-1)                # (N, n)
        w = scan.omega_rad_s
        out = [scan.radius_deg * w ** k * norm for k in range(4)]
    else:
        phase = np.linspace(0.0, scan.period_s, 1025)[:-1]
        out = []
        for k in range(4):
            s = scan.derivative_deg(phase, k)            # (P, 2)
            out.append(np.max(np.abs(np.einsum("nij,pj->nip", m, s)), axis=-1))
    return ScanDemand(t, out[0], out[1], out[2], out[3])


def scan_demand_toward(scan: Scan, mount: Mount, los_enu: ArrayLike, branch: str = "normal") -> ScanDemand:
    """``scan_demand`` with the mount pointed at directions ``los_enu`` (N, 3) (its inverse kinematics on
    ``branch``): the scan's peak joint rate, acceleration and jerk at a given direction."""
    return scan_demand(scan, mount, mount.inverse(np.atleast_2d(np.asarray(los_enu, float)), branch=branch))


def reserved_mount(mount: Mount, demand: ScanDemand | dict, *, name_suffix: str = " (scan reserved)") -> Mount:
    """The mount with a scan's peak demand taken from its rate, acceleration and jerk limits (so a
    plan made on it leaves room for the scan everywhere the demand was computed). Raises
    ValueError naming the axis when the scan alone uses a whole limit."""
    from dataclasses import replace
    peak = demand.peak() if isinstance(demand, ScanDemand) else demand
    axes = []
    for i, ax in enumerate(mount.axes):
        new = {}
        for key, lim in (("rate_deg_s", "max_rate_deg_s"), ("accel_deg_s2", "max_accel_deg_s2"),
                         ("jerk_deg_s3", "max_jerk_deg_s3")):
            left = getattr(ax, lim) - float(np.asarray(peak[key])[i])
            if not left > 0:
                raise ValueError(f"axis '{ax.name}': the scan needs {float(np.asarray(peak[key])[i]):.4g} of its "
                                 f"{lim} = {getattr(ax, lim):g}, expected less (a smaller radius or a longer period)")
            new[lim] = left
        axes.append(replace(ax, **new))
    return replace(mount, axes=tuple(axes), name=(mount.name or mount.type) + name_suffix)


@dataclass(frozen=True)
class ScanPauses:
    """Where a scan superposed on a plan would break a limit: ``paused`` (N,) per plan sample, the
    merged intervals ``(start_s, end_s)`` and, per interval, the first limit that is exceeded."""

    t_s: np.ndarray
    paused: np.ndarray
    intervals: tuple[tuple[float, float], ...]
    reasons: tuple[str, ...]

    @property
    def paused_s(self) -> float:
        return float(sum(b - a for a, b in self.intervals))

    def summary(self) -> str:
        if not self.intervals:
            return "the scan runs the whole plan inside the limits"
        parts = [f"{a:.1f}..{b:.1f} s ({why})" for (a, b), why in zip(self.intervals, self.reasons)]
        return f"the scan pauses {self.paused_s:.1f} s where the plan leaves no margin: " + "; ".join(parts)


def scan_pauses(scan: Scan, mount: Mount, t_s: ArrayLike, q_deg: ArrayLike, rate_deg_s: ArrayLike,
                accel_deg_s2: ArrayLike, jerk_deg_s3: ArrayLike | None = None, *, margin: float = 0.0) -> ScanPauses:
    """Where the plan's own demand plus the scan's exceeds a limit of ``mount`` (times ``1 - margin``):
    the scan must pause there. Arrays are the plan's (N,) times and (N, n_axes) joint motion; the jerk
    is differenced from the acceleration when not given. Pauses are widened by half a scan period
    each side (a scan stops and restarts at a whole circle, not mid-stroke)."""
    t = np.asarray(t_s, float)
    q = np.atleast_2d(np.asarray(q_deg, float))
    v = np.abs(np.atleast_2d(np.asarray(rate_deg_s, float)))
    a = np.atleast_2d(np.asarray(accel_deg_s2, float))
    j = (np.abs(np.gradient(a, t, axis=0)) if jerk_deg_s3 is None
         else np.abs(np.atleast_2d(np.asarray(jerk_deg_s3, float))))
    a = np.abs(a)
    d = scan_demand(scan, mount, q, t)
    keep = 1.0 - margin
    over = []
    for name, plan_x, scan_x, lim in (("rate", v, d.rate_deg_s, "max_rate_deg_s"),
                                      ("acceleration", a, d.accel_deg_s2, "max_accel_deg_s2"),
                                      ("jerk", j, d.jerk_deg_s3, "max_jerk_deg_s3")):
        limit = np.array([getattr(ax, lim) for ax in mount.axes]) * keep
        bad = (plan_x + scan_x) > limit[None, :]
        bad |= ~np.isfinite(scan_x)
        over.append((name, bad))
    paused = np.zeros(t.size, bool)
    for _, bad in over:
        paused |= bad.any(axis=1)
    core = paused.copy()
    if paused.any():                                      # widen by half a period each side
        half = 0.5 * scan.period_s
        tb = t[paused]
        lo = np.searchsorted(tb, t - half, side="left")
        hi = np.searchsorted(tb, t + half, side="right")
        paused = hi > lo
    intervals: list[tuple[float, float]] = []
    reasons: list[str] = []
    if paused.any():
        edges = np.flatnonzero(np.diff(np.r_[0, paused.astype(np.int8), 0]))
        for s, e in zip(edges[::2], edges[1::2]):
            intervals.append((float(t[s]), float(t[e - 1])))
            sel = slice(s, e)
            why = []
            for name, bad in over:
                hit = bad[sel] & core[sel, None]
                for i in np.flatnonzero(hit.any(axis=0)):
                    why.append(f"{mount.axes[i].name} {name}")
            reasons.append(", ".join(dict.fromkeys(why)) or "margin")
    return ScanPauses(t, paused, tuple(intervals), tuple(reasons))


def scan_pauses_for(plan: Any, scan: Scan, *, margin: float = 0.0) -> ScanPauses:
    """``scan_pauses`` on a ``planner.plan.Plan`` (its whole motion, pre-roll and braking included)."""
    return scan_pauses(scan, plan.mount, plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, margin=margin)


# ---- a scan reserved in a plan: its span, pauses and envelope ----------------------------------
RAMP_PERIODS = 2.0          # a scan fades in and out over this many of its periods


def _smoother(x: np.ndarray, order: int) -> np.ndarray:
    """The septic smoother step S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7 on [0, 1] (0 below, 1 above) and
    its ``order``-th derivative in x: its first three derivatives vanish at both ends, so an
    envelope made of it leaves the scan's rate, acceleration and jerk continuous."""
    c = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20]).deriv(order)
    xc = np.clip(x, 0.0, 1.0)
    out = c(xc)
    if order == 0:
        return np.where(x >= 1.0, 1.0, np.where(x <= 0.0, 0.0, out))
    return np.where((x > 0.0) & (x < 1.0), out, 0.0)


@dataclass(frozen=True)
class ScanPlan:
    """The scan a plan reserves room for, exactly as the live side superposes it: ``scan`` with its
    phase counted from AOS (t_s = 0), running from ``start_s`` to ``end_s`` (seconds from AOS) except
    in ``pauses`` ((start_s, end_s) each, with ``reasons``), faded in and out over ``ramp_s`` by the
    septic smoother step (offsets ``g(t) s(t)``, g = 0 before ``start_s``, in a pause and after
    ``end_s``, 1 ``ramp_s`` away from them). The fades lie outside the pauses, where the plan left
    room for them."""

    scan: Scan
    start_s: float
    end_s: float
    pauses: tuple[tuple[float, float], ...] = ()
    reasons: tuple[str, ...] = ()
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pauses", tuple((float(a), float(b)) for a, b in self.pauses))
        if not self.ramp_s:
            object.__setattr__(self, "ramp_s", RAMP_PERIODS * self.scan.period_s)
        if len(self.reasons) != len(self.pauses):
            object.__setattr__(self, "reasons", tuple(self.reasons) + ("",) * (len(self.pauses) - len(self.reasons)))
        if not self.end_s > self.start_s:
            raise ValueError(f"scan span {self.start_s}..{self.end_s} s, expected end_s > start_s")

    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the scan goes off (the starts of the off spans) and comes on (their ends)."""
        offs = [(-math.inf, self.start_s), *self.pauses, (self.end_s, math.inf)]
        return np.array([a for a, _ in offs]), np.array([b for _, b in offs])

    def envelope(self, t_s: ArrayLike, order: int = 0) -> np.ndarray:
        """g(t) (order 0) or its ``order``-th time derivative (1/s^order), (N,)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        goes_off, comes_on = self._edges()
        # the distance to the nearest off span, signed so that its rate is +1 after one and -1 before one
        after = t[:, None] - comes_on[None, :]          # > 0: after the span's end
        before = goes_off[None, :] - t[:, None]         # > 0: before the span's start
        inside = (after <= 0) & (before <= 0)
        d_after = np.where(after > 0, after, math.inf).min(axis=1)
        d_before = np.where(before > 0, before, math.inf).min(axis=1)
        off = inside.any(axis=1)
        rising = d_after <= d_before
        x = np.where(rising, d_after, d_before) / self.ramp_s
        sign = np.where(rising, 1.0, -1.0) ** order
        g = _smoother(x, order) * sign / self.ramp_s ** order
        return np.where(off, 0.0 if order else 0.0, g)

    def running(self, t_s: ArrayLike) -> np.ndarray:
        """Where the scan moves the beam at all (g > 0)."""
        return self.envelope(t_s) > 0.0

    def offsets_deg(self, t_s: ArrayLike, order: int = 0) -> np.ndarray:
        """The ``order``-th time derivative of the superposed offsets ``g(t) s(t)`` (cross-elevation,
        elevation), (N, 2), deg / s^order (Leibniz: sum over k of C(n, k) g^(n-k) s^(k))."""
        t = np.atleast_1d(np.asarray(t_s, float))
        out = np.zeros((t.size, 2))
        for k in range(order + 1):
            out += math.comb(order, k) * self.envelope(t, order - k)[:, None] * self.scan.derivative_deg(t, k)
        return out

    def sky_bound_deg(self, t_s: ArrayLike, order: int) -> np.ndarray:
        """A phase-free bound on ``|(g s)^(order)(t)|`` (N,): sum over k of C(n, k) |g^(n-k)| times the
        pattern's peak k-th derivative on the sky (``Scan.peak_sky_deg``)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        peak = self.scan.peak_sky_deg()
        out = np.zeros(t.size)
        for k in range(order + 1):
            out += math.comb(order, k) * np.abs(self.envelope(t, order - k)) * peak[k]
        return out

    @property
    def paused_s(self) -> float:
        return float(sum(b - a for a, b in self.pauses))

    def pause_lines(self) -> list[str]:
        """One line per pause, as the plan's notes and summary say them."""
        return [f"scan paused t={a:.1f}..{b:.1f} s" + (f" ({why})" if why else "")
                for (a, b), why in zip(self.pauses, self.reasons)]

    def summary(self) -> str:
        """The scan in one line: its shape, span and pauses."""
        s = self.scan
        shape = (f"conical r={s.radius_deg:.4f} deg" if s.kind == "conical" else
                 f"lissajous {s.ratio[0]}:{s.ratio[1]} amplitude {s.radius_deg:.4f} deg")
        paused = (f"paused {self.paused_s:.1f} s in {len(self.pauses)} span(s)" if self.pauses
                  else "never paused")
        return (f"{shape}, period {s.period_s:g} s, from {self.start_s:.1f} to {self.end_s:.1f} s after AOS "
                f"(faded over {self.ramp_s:g} s), {paused}")

    def to_dict(self) -> dict[str, Any]:
        """What a plan's sidecar carries (``from_dict`` reads it back)."""
        s = self.scan
        return {"kind": s.kind, "radius_deg": s.radius_deg, "period_s": s.period_s, "ratio": list(s.ratio),
                "phase_deg": s.phase_deg, "phase_origin": "AOS", "start_s": self.start_s, "end_s": self.end_s,
                "ramp_s": self.ramp_s, "envelope": "septic smoother step over ramp_s outside each off span",
                "pauses": [{"start_s": a, "end_s": b, "reason": why} for (a, b), why in zip(self.pauses, self.reasons)]}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> ScanPlan:
        scan = Scan(str(doc["kind"]), float(doc["radius_deg"]), float(doc["period_s"]),
                    _ratio(doc.get("ratio", (1, 2))), float(doc.get("phase_deg", 0.0)))
        pauses = [(float(p["start_s"]), float(p["end_s"])) for p in doc.get("pauses", [])]
        return cls(scan, float(doc["start_s"]), float(doc["end_s"]), tuple(pauses),
                   tuple(str(p.get("reason", "")) for p in doc.get("pauses", [])), float(doc["ramp_s"]))


def _map_spline(mount: Mount, t_s: np.ndarray, q_deg: np.ndarray) -> Any:
    """``joint_map`` along a motion, as a cubic spline in time (its derivatives: the map's rates)."""
    from scipy.interpolate import CubicSpline
    m = joint_map(mount, q_deg)                                    # (N, n, 2)
    return CubicSpline(t_s, m.reshape(m.shape[0], -1), axis=0)


def scan_joint_motion(mount: Mount, t_s: ArrayLike, q_deg: ArrayLike, plan: ScanPlan) -> np.ndarray:
    """The scan's joint offsets along a motion and their first three time derivatives, (4, N, n_axes):
    ``dq = M(q(t)) g(t) s(t)`` with ``M = joint_map`` splined in time (so its own rate counts: near the
    AZ/EL zenith 1 / cos(el) changes fast) and the derivatives by Leibniz's rule, exactly at the
    samples. What the live side adds to the plan's joints."""
    t = np.asarray(t_s, float)
    q = np.atleast_2d(np.asarray(q_deg, float))
    spl = _map_spline(mount, t, q)
    n = q.shape[1]
    maps = [spl(t, k).reshape(t.size, n, 2) for k in range(4)]
    offs = [plan.offsets_deg(t, k) for k in range(4)]
    out = np.zeros((4, t.size, n))
    for order in range(4):
        for k in range(order + 1):
            out[order] += math.comb(order, k) * np.einsum("nij,nj->ni", maps[order - k], offs[k])
    return out


def scan_joint_bound(mount: Mount, t_s: ArrayLike, q_deg: ArrayLike, plan: ScanPlan) -> np.ndarray:
    """A phase-free bound on the scan's joint rate, acceleration and jerk, (3, N, n_axes): sum over k of
    C(n, k) |M_i^(n-k)| ``sky_bound_deg(k)`` (Cauchy-Schwarz on each row of the map). What a plan
    reserves: it holds for any phase of the pattern, and for the radius scaled down."""
    t = np.asarray(t_s, float)
    q = np.atleast_2d(np.asarray(q_deg, float))
    spl = _map_spline(mount, t, q)
    n = q.shape[1]
    norms = [np.linalg.norm(spl(t, k).reshape(t.size, n, 2), axis=-1) for k in range(4)]
    sky = [plan.sky_bound_deg(t, k) for k in range(4)]
    out = np.zeros((3, t.size, n))
    for order in (1, 2, 3):
        for k in range(order + 1):
            out[order - 1] += math.comb(order, k) * norms[order - k] * sky[k][:, None]
    return out


_KINDS = (("rate", "max_rate_deg_s"), ("acceleration", "max_accel_deg_s2"), ("jerk", "max_jerk_deg_s3"))


@dataclass(frozen=True)
class ScanSum:
    """The plan's setpoints plus the scan's joint offsets: the summed joints, rates, accelerations
    (N, n) and the jerk per step (N - 1, n, the accelerations differenced, and the continuous jerk at
    both ends of the step: the worst); ``margin`` per (axis, kind): the least ``1 - |x| / limit`` over
    the samples."""

    t_s: np.ndarray
    q_deg: np.ndarray
    rate_deg_s: np.ndarray
    accel_deg_s2: np.ndarray
    jerk_deg_s3: np.ndarray
    bad: np.ndarray                         # (N,) a sample (or a step from it) beyond a limit
    margin: dict[tuple[str, str], float]
    reasons: tuple[tuple[np.ndarray, str], ...]
    running_margin: dict[tuple[str, str], float]   # the same over the samples where the scan moves the beam

    @property
    def worst_margin(self) -> float:
        return min(self.margin.values())

    def tightest_running(self) -> tuple[str, str, float]:
        """(axis, kind, margin) of the least margin where the scan runs."""
        (axis, kind), m = min(self.running_margin.items(), key=lambda kv: kv[1])
        return axis, kind, m


def scan_sum(plan: Any, scan_plan: ScanPlan, mount: Mount | None = None, *, rel_tol: float = 1e-9) -> ScanSum:
    """The sum the mount is commanded (a ``Plan``'s setpoints plus ``scan_joint_motion``) checked
    against ``mount``'s limits (default the plan's)."""
    m = plan.mount if mount is None else mount
    t, q = np.asarray(plan.t_s, float), np.asarray(plan.q_deg, float)
    d = scan_joint_motion(m, t, q, scan_plan)
    v = plan.rate_deg_s + d[1]
    a = plan.accel_deg_s2 + d[2]
    dt = np.diff(t)[:, None]
    j_plan = np.diff(plan.accel_deg_s2, axis=0) / dt
    jerk = np.maximum.reduce([np.abs(np.diff(a, axis=0) / dt), np.abs(j_plan + d[3][:-1]), np.abs(j_plan + d[3][1:])])
    bad = np.zeros(t.size, bool)
    margin: dict[tuple[str, str], float] = {}
    running_margin: dict[tuple[str, str], float] = {}
    runs = scan_plan.running(t)
    runs_step = runs[:-1] | runs[1:]
    reasons = []
    for i, ax in enumerate(m.axes):
        for (kind, key), x in zip(_KINDS, (v[:, i], a[:, i], jerk[:, i])):
            lim = getattr(ax, key)
            r = np.abs(x) / lim
            margin[(ax.name, kind)] = float(1.0 - r.max())
            sel = runs_step if kind == "jerk" else runs
            running_margin[(ax.name, kind)] = float(1.0 - r[sel].max()) if sel.any() else 1.0
            over = r > 1.0 + rel_tol
            if kind == "jerk":
                over = np.r_[over, False] | np.r_[False, over]
            bad |= over
            reasons.append((over, f"{ax.name} {kind}"))
    return ScanSum(t, q + d[0], v, a, jerk, bad, margin, tuple(reasons), running_margin)


def validate_scan_sum(plan: Any, scan_plan: ScanPlan, *, rel_tol: float = 1e-9) -> ScanSum:
    """``scan_sum``, raising ``LimitError`` (naming the axis, the kind and the time) where the sum breaks
    a limit: a plan that ships a scan never commands more than the mount can do."""
    from .errors import LimitError
    s = scan_sum(plan, scan_plan, rel_tol=rel_tol)
    if s.bad.any():
        for over, what in s.reasons:
            if over.any():
                k = int(np.flatnonzero(over)[0])
                raise LimitError(f"the plan plus its scan breaks the {what} limit at t={s.t_s[k]:.2f} s "
                                 f"(margin {s.worst_margin:+.4f})", sample=k)
    return s


def spans_of(t_s: np.ndarray, mask: np.ndarray, pad_s: float) -> list[tuple[float, float]]:
    """The merged (start, end) spans of ``mask`` on the times ``t_s``, each widened by ``pad_s``."""
    if not mask.any():
        return []
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    out: list[list[float]] = []
    for s, e in zip(edges[::2], edges[1::2]):
        a, b = float(t_s[s]) - pad_s, float(t_s[e - 1]) + pad_s
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def merge_spans(spans: list[tuple[float, float]], gap_s: float, lo: float, hi: float) -> list[tuple[float, float]]:
    """Spans merged where the gap between them is under ``gap_s`` (a scan cannot fade in and out
    again there), clipped to ``lo..hi``; a span within ``gap_s`` of an end is taken to it."""
    out: list[list[float]] = []
    for a, b in sorted(spans):
        a, b = max(a, lo), min(b, hi)
        if b < a:
            continue
        if a - lo < gap_s:
            a = lo
        if hi - b < gap_s:
            b = hi
        if out and a - out[-1][1] < gap_s:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


DEFAULT_PERIOD_S = 4.0      # the scan period the estimator's benchmark runs (hardware.estimate)


def scan_from_spec(text: str, beamwidth_deg: float, *, loss_db: float = DEFAULT_SCAN_LOSS_DB,
                   default_period_s: float = DEFAULT_PERIOD_S) -> Scan:
    """A scan from ``KIND[:RADIUS_DEG[:PERIOD_S]]`` (``plan-pass --scan``): ``conical``, ``lissajous``; the
    radius defaults to the one that costs ``loss_db`` on a beam of ``beamwidth_deg``
    (``radius_for_loss_deg``), the period to ``default_period_s``; an empty field takes its default
    (``conical::6``). Raises ValueError naming the value and what was expected."""
    parts = str(text).strip().split(":")
    kind = parts[0].strip().lower()
    if kind not in SCAN_KINDS or len(parts) > 3:
        raise ValueError(f"--scan {text!r}: expected KIND[:RADIUS_DEG[:PERIOD_S]] with KIND one of "
                         f"{', '.join(SCAN_KINDS)} (e.g. conical, conical:0.12, lissajous:0.1:6)")
    values = []
    for name, raw, default in (("RADIUS_DEG", parts[1] if len(parts) > 1 else "", None),
                               ("PERIOD_S", parts[2] if len(parts) > 2 else "", default_period_s)):
        if not raw.strip():
            values.append(radius_for_loss_deg(beamwidth_deg, loss_db) if default is None else float(default))
            continue
        try:
            x = float(raw)
        except ValueError:
            x = math.nan
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"--scan {text!r}: {name} {raw!r} is not a number > 0")
        values.append(x)
    return Scan(kind, values[0], values[1])


def _ratio(x: Any) -> tuple[int, int]:
    """A Lissajous frequency ratio as a sidecar writes it (a list of two integers)."""
    a, b = (int(v) for v in x)
    return a, b
