"""Estimating where the satellite really is from the received power: an unscented Kalman filter
over the orbit's along- and cross-track offsets and the mount's bias, and step-track as the baseline.

**Where this lives.** The filter reads received power (a measurement of the station: ``hardware``) and
models it with the dish's Gaussian beam of ``hardware.link``; it needs the pass's geometry (``orbit``)
and the mount's kinematics and the scan (``planner``). The house order is orbit -> planner ->
hardware, one way, so the module that uses all three is a hardware one; what the planner gets back
from it is plain data (a corrected line of sight, a time offset) for ``planner.replan``.

**State** (``STATE_NAMES``): the along-track time offset tau (s: the satellite is where the plan's
elements put it tau later), its rate (s/s), the cross-track offset c (km, along the orbit normal
``r x v``), its rate (km/s), the mount's bias on its two tracking joints (deg: AZ/EL azimuth and
elevation, X/Y and AZ/X/Y x and y; the dish points at the commanded angles plus the bias), and the
received level's offset from the link budget (dB: the budget's unknown losses, the satellite's real
transmitter). Process: constant rates, random walks on the rates, the bias and the level.

**Measurement model.** A sample at time t with the joints at q: the satellite's corrected direction
``u + tau u' + tau^2 u''/2 + c du/dc`` (the plan's line of sight and its derivatives in tau, taken in
inertial space: see :func:`pass_geometry`; ``du/dc = (n - (n.u) u) / range``, n the orbit normal in ENU), the
beam ``forward(q) + J(q) b`` (the bias through the mount's Jacobian), the angle theta between them, the
carrier ``P0(t) + level - 12 (theta / theta_3dB)^2`` (``P0`` the budget at the planned range, the loss
capped at the side-lobe floor) and the reading ``10 log10(C + N)`` over the meter's noise floor N. In
dB the Gaussian beam is quadratic in the pointing offset, and the offset nearly linear in the state:
the unscented transform (Julier & Uhlmann; the scaled form of Wan & van der Merwe, "The unscented
Kalman filter for nonlinear estimation", IEEE AS-SPCC 2000, with alpha, beta, kappa) carries a
quadratic exactly in mean and covariance, where an extended filter's linearisation does not. The
reading's scatter is ``4.343 sqrt(2 C N + N^2) / (C + N)`` dB (the meter of ``hardware.signal_source``),
plus ``model_sigma_db`` for what the model leaves out.

**Level acquisition.** The first half scan period (``UKFOptions.acquire_periods``) of samples with the
signal present is fitted by the conical-scan estimator of Gawronski & Craparo (IPN PR 42-147, 2001):
on a circle of radius r the dB reading is ``A - k |e|^2 - k r^2 + 2 k e.s`` (k = 12 / theta_3dB^2),
linear in (A', e), so one least-squares fit gives the offset e and the level A; the filter's level
starts there. The fit takes samples 10 dB above the noise floor only (a batch across the satellite's
rise is part noise) and is refused when it leaves more than 1 dB of residual or a level beyond three
prior sigmas; it then slides on by a batch. So the filter closes the loop from C/N0 >= 27 dBHz at 50
samples a second. (Half a circle determines the fit, as in their sliding window; a full one took 4 s at
AOS, where the 0.2 dB scan on top of the open-loop error cost link time on a thin margin; for the same
reason the scan runs at half its radius until the fit is made.)

**Lock detector (no false lock).** A batch updates the filter only when its mean linear power is above
the noise floor by ``detect_sigma`` standard deviations of a noise-only mean (``1 / sqrt(m)`` for m
samples of an exponential meter reading); otherwise only the time update runs, and the estimate stays
the prior (plus process noise). A source that goes quiet leaves the last estimate, and ``Estimate``
says how long it has been without signal.

**Priors from the elements' age** (:func:`prior_for_age`, sources in its docstring).

**The scan's size.** Half its radius until the level fit; then it shrinks as the filter converges (to
0.3 of it, 0.018 dB); and where the predicted link margin is thin (-0.2 .. 0.5 dB, the budget at the
corrected range plus the estimated level) to 0.05 of it: there a few hundredths of a dB decide
whether the link holds, while the rest of the pass has already told the filter where the satellite is.

**Step-track** (:class:`StepTrack`) is the hill-climb professional antenna control units run: step
one axis by a fixed amount, dwell, keep the step if the (range-corrected) power rose, else step
back and try the other way next time; alternate the axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from orbit.frames import teme_to_ecef
from planner.mounts import Mount, pointing_error_deg
from planner.scan import Scan, local_frame, offset_directions, offsets_between_deg

from .link import SIDE_LOBE_FLOOR_DB, Link
from .signal_source import Samples, SimSignal, pass_propagator

if TYPE_CHECKING:
    from orbit import Pass

STATE_NAMES = ("time_offset_s", "time_offset_rate", "cross_track_km", "cross_track_rate_km_s", "bias1_deg",
               "bias2_deg", "level_db")
N_STATE = len(STATE_NAMES)
DB = 10.0 / math.log(10.0)           # 4.343 dB per neper


# ---- priors -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Prior:
    """The filter's starting uncertainty (1 sigma) and its process noise (per sqrt(s))."""

    time_offset_s: float
    time_offset_rate: float
    cross_track_km: float
    cross_track_rate_km_s: float
    bias_deg: float
    level_db: float
    age_days: float = 0.0
    along_track_km: float = 0.0
    speed_km_s: float = 7.5
    q_bias_deg: float = 1e-5          # per sqrt(s): the bias is constant over a pass
    q_level_db: float = 0.02          # per sqrt(s): scintillation, transmitter drift

    def sigmas(self) -> np.ndarray:
        return np.array([self.time_offset_s, self.time_offset_rate, self.cross_track_km, self.cross_track_rate_km_s,
                         self.bias_deg, self.bias_deg, self.level_db])


# SGP4/TLE accuracy (1 sigma, LEO), the numbers behind prior_for_age:
ALONG_AT_EPOCH_KM = 1.0      # "on the order of 1 km within a few days of the epoch" (Kelso, "Validation of SGP4
                             # and IS-GPS-200D against GPS precision ephemerides", AAS 07-127, 2007); EUMETSAT's
                             # Metop TLEs: ~600 m RMS, 2 km max within their 7-day validity arc
ALONG_GROWTH_KM_DAY = 2.0    # along-track growth 0.5-2 km/day at 400-550 km under average solar activity, faster
                             # in storms (orbitvein.com, "TLE freshness and pass prediction"); 1-3 km/day is the
                             # usual figure for LEO: 2 km/day here
CROSS_AT_EPOCH_KM = 0.3      # cross-track and radial errors are about an order of magnitude below along-track
CROSS_GROWTH_KM_DAY = 0.2    # (same sources): a tenth of the along-track figures
MAX_AGE_DAYS = 30.0          # the linear growth above is sourced for elements days to weeks old; older ones
                             # (errors growing faster, hundreds of km) are refused rather than given a prior


def check_age_days(age_days: float | str, what: str = "element age") -> float:
    """``age_days`` as a float when it is a number of days in 0..MAX_AGE_DAYS, else ValueError naming
    ``what`` (e.g. "--element-age"), the value and the expectation."""
    try:
        age = float(age_days)
    except (TypeError, ValueError):
        age = math.nan
    if not (math.isfinite(age) and 0.0 <= age <= MAX_AGE_DAYS):
        raise ValueError(f"{what} {age_days!r}, expected 0..{MAX_AGE_DAYS:g} days (the filter's prior grows "
                         f"{ALONG_GROWTH_KM_DAY:g} km a day along track, sourced for elements up to weeks old; "
                         f"older elements: fetch fresh ones)")
    return age


def prior_for_age(age_days: float, *, speed_km_s: float = 7.5, bias_deg: float = 0.2,
                  level_db: float = 10.0) -> Prior:
    """The 1-sigma prior for elements ``age_days`` old: along-track ``sqrt(1^2 + (2 age)^2)`` km, as a
    time offset at the orbital ``speed_km_s``; cross-track ``sqrt(0.3^2 + (0.2 age)^2)`` km (constants
    above, with their sources); the rates are those growths per second; the bias and the level are
    the station's (an unsurveyed mount: 0.2 deg; a budget good to 10 dB)."""
    check_age_days(age_days, "the elements' age")
    along = math.hypot(ALONG_AT_EPOCH_KM, ALONG_GROWTH_KM_DAY * age_days)
    cross = math.hypot(CROSS_AT_EPOCH_KM, CROSS_GROWTH_KM_DAY * age_days)
    return Prior(time_offset_s=along / speed_km_s, time_offset_rate=ALONG_GROWTH_KM_DAY / 86400.0 / speed_km_s,
                 cross_track_km=cross, cross_track_rate_km_s=CROSS_GROWTH_KM_DAY / 86400.0, bias_deg=bias_deg,
                 level_db=level_db, age_days=float(age_days), along_track_km=along, speed_km_s=speed_km_s)


# ---- geometry ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Geometry:
    """The plan's line of sight at sample times: u, u', u'' (N, 3) (derivatives in tau), du/dc per km
    (N, 3) and its tau derivative, range (N,) and the budget's boresight power P0 (N,) dBW and its rate."""

    t_s: np.ndarray
    u: np.ndarray
    u_dot: np.ndarray
    u_ddot: np.ndarray
    du_dc: np.ndarray
    range_km: np.ndarray
    p0_dbw: np.ndarray
    p0_rate_db_s: np.ndarray      # dP0/dt: a time offset tau moves the range by tau * range rate
    du_dc_dtau: np.ndarray        # how du/dc changes with tau (the cross-track term at t + tau)

    def satellite(self, tau_s: np.ndarray, c_km: np.ndarray) -> np.ndarray:
        """Corrected directions: for state rows (S,) -> (S, N, 3); for per-sample values (S, N) likewise."""
        tau = np.asarray(tau_s, float)[..., None]
        c = np.asarray(c_km, float)[..., None]
        if tau.ndim == 2:
            tau, c = tau[:, None], c[:, None]
        d = self.u + tau * self.u_dot + 0.5 * tau * tau * self.u_ddot + c * (self.du_dc + tau * self.du_dc_dtau)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


TAU_STEP_S = 0.5        # the central-difference step of the along-track derivatives


def pass_geometry(pass_: Pass, link: Link, t_s: np.ndarray) -> Geometry:
    """The plan's geometry at UTC times (N,) (see :class:`Geometry`).

    The along-track derivatives are taken in inertial space: a satellite tau ahead is at the elements'
    TEME position of t + tau **at time t**, seen from the station where it is at t. That is not the
    look angle of t + tau: over tau the Earth (and the station) turns by ``omega_E tau``, 0.5 km of the
    satellite's ECEF position per second of tau at LEO, the size of a cross-track error. So u' and u''
    here are central differences (step ``TAU_STEP_S``) of the direction to ``R(t) r(t +- h)``, and
    the range rate that moves P0 likewise."""
    t = np.atleast_1d(np.asarray(t_s, float))
    n_t = t.size
    h = TAU_STEP_S
    la = pass_.look(t - pass_.aos_s)
    st = pass_propagator(pass_).state_teme(np.concatenate([t - h, t, t + h]))
    rot_t = np.tile(t, 3)
    r_ecef, _ = teme_to_ecef(st.r_teme_km, np.zeros_like(st.r_teme_km), rot_t, pass_.dut1_s)
    m = pass_.station.enu_rotation
    rho = (r_ecef - pass_.station.ecef_km) @ m.T
    rng = np.linalg.norm(rho, axis=1)
    uu = (rho / rng[:, None]).reshape(3, n_t, 3)
    ud = (uu[2] - uu[0]) / (2 * h)
    udd = (uu[2] - 2 * uu[1] + uu[0]) / h ** 2
    rng = rng.reshape(3, n_t)
    range_rate = (rng[2] - rng[0]) / (2 * h)
    h_teme = np.cross(st.r_teme_km, st.v_teme_km_s)
    h_ecef, _ = teme_to_ecef(h_teme, np.zeros_like(h_teme), rot_t, pass_.dut1_s)
    nrm = h_ecef @ m.T
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    uflat = uu.reshape(3 * n_t, 3)
    dc = ((nrm - np.einsum("ij,ij->i", nrm, uflat)[:, None] * uflat) / rng.reshape(-1)[:, None]).reshape(3, n_t, 3)
    u = la.los_enu
    du_dc = dc[1]
    du_dc_dtau = (dc[2] - dc[0]) / (2 * h)
    p0_rate = -20.0 / math.log(10.0) * range_rate / la.range_km
    return Geometry(t, u, ud, udd, du_dc, la.range_km, link.received_power_dbw(la.range_km, 0.0), p0_rate,
                    du_dc_dtau)


class GeometryCache:
    """``pass_geometry`` on the meter's sample grid (k / rate_hz), computed ``chunk_s`` at a time and kept:
    a filter asks for the same instants several times (to update, to aim, to report). Times off the
    grid are computed directly."""

    def __init__(self, pass_: Pass, link: Link, rate_hz: float, chunk_s: float = 30.0) -> None:
        self.pass_, self.link, self.rate_hz = pass_, link, float(rate_hz)
        self.chunk = max(1, int(round(chunk_s * rate_hz)))
        self._chunks: dict[int, Geometry] = {}

    def __call__(self, t_s: np.ndarray) -> Geometry:
        t = np.atleast_1d(np.asarray(t_s, float))
        k = np.round(t * self.rate_hz)
        if t.size == 0 or np.max(np.abs(t * self.rate_hz - k)) > 1e-3:     # 1e-3 of a sample: on the grid
            return pass_geometry(self.pass_, self.link, t)
        k = k.astype(np.int64)
        c = k // self.chunk
        parts = []
        for ci in np.unique(c):
            g = self._chunks.get(int(ci))
            if g is None:
                grid = (np.arange(self.chunk) + int(ci) * self.chunk) / self.rate_hz
                g = self._chunks[int(ci)] = pass_geometry(self.pass_, self.link, grid)
            parts.append((c == ci, k[c == ci] - int(ci) * self.chunk, g))
        out = {name: np.empty((t.size,) + getattr(parts[0][2], name).shape[1:]) for name in _GEO_FIELDS}
        for sel, idx, g in parts:
            for name in _GEO_FIELDS:
                out[name][sel] = getattr(g, name)[idx]
        out["t_s"] = t
        return Geometry(**out)


_GEO_FIELDS = ("u", "u_dot", "u_ddot", "du_dc", "range_km", "p0_dbw", "p0_rate_db_s", "du_dc_dtau")


def orbital_speed_km_s(pass_: Pass) -> float:
    st = pass_propagator(pass_).state_teme(np.array([pass_.tca_s]))
    return float(np.linalg.norm(st.v_teme_km_s[0]))


# ---- the tracker interface --------------------------------------------------------------------
@dataclass(frozen=True)
class Estimate:
    """An estimator's answer at ``t_s``: the state and its 1-sigma (``STATE_NAMES``; NaN where the
    estimator has no such term), whether the signal is held, and its estimated C/N0."""

    t_s: float
    state: np.ndarray
    sigma: np.ndarray
    signal_present: bool
    cn0_dbhz: float
    updates: int
    pointing_sigma_deg: float = math.nan
    note: str = ""
    cov: np.ndarray | None = None        # the filter's covariance (n, n); None for step-track

    def value(self, name: str) -> float:
        return float(self.state[STATE_NAMES.index(name)])

    def sigma_of(self, name: str) -> float:
        return float(self.sigma[STATE_NAMES.index(name)])


class Tracker(Protocol):
    """What a closed loop asks of an estimator (the filter and step-track alike)."""

    def aim(self, t_s: np.ndarray, with_probe: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Directions (N, 3) the beam should point to at UTC times (with the scan or step probe when
        ``with_probe``), and a joint correction (n_axes,) deg to add to the inverse kinematics."""
        ...

    def update(self, samples: Samples, q_deg: np.ndarray) -> None:
        """Take power samples and the joint angles (N, n_axes) the dish was at for them."""
        ...

    def estimate(self) -> Estimate:
        ...

    def corrected_los(self, t_s: np.ndarray) -> np.ndarray:
        """The satellite's line of sight (N, 3) as the estimator now believes it (for planner.replan)."""
        ...


# ---- the meter's statistics -------------------------------------------------------------------
def reading_sigma_db(carrier_dbw: np.ndarray, noise_floor_dbw: float) -> np.ndarray:
    """The scatter (dB) of a reading ``10 log10 |sqrt(C) + n|^2`` with noise power N: ``4.343 sqrt(2 C N +
    N^2) / (C + N)`` (tends to 4.34 sqrt(2 / SNR) at high SNR, 4.34 with no carrier)."""
    c = 10.0 ** (np.asarray(carrier_dbw, float) / 10.0)
    n = 10.0 ** (noise_floor_dbw / 10.0)
    return DB * np.sqrt(2.0 * c * n + n * n) / (c + n)


def detect(power_db: np.ndarray, noise_floor_dbw: float, rate_hz: float, detect_sigma: float = 5.0
           ) -> tuple[bool, float]:
    """Is a carrier present in these readings? Their mean linear power against the floor: present when
    above it by ``detect_sigma / sqrt(m)`` (a noise-only mean of m exponential readings scatters by
    1 / sqrt(m)). Returns (present, estimated C/N0 in dBHz, -inf when not above the floor)."""
    m = power_db.size
    if m == 0:
        return False, -math.inf
    ratio = float(np.mean(10.0 ** ((power_db - noise_floor_dbw) / 10.0)))
    snr = ratio - 1.0
    cn0 = 10.0 * math.log10(snr * rate_hz) if snr > 0 else -math.inf
    return bool(ratio > 1.0 + detect_sigma / math.sqrt(m)), cn0


def conscan_fit(offsets_deg: np.ndarray, power_db: np.ndarray, beamwidth_deg: float) -> tuple[np.ndarray, float, float]:
    """Gawronski's conical-scan estimate from one or more scan periods: readings ``z`` at scan offsets
    ``s`` (N, 2) fitted as ``A' + 2 k e.s`` (k = 12 / theta_3dB^2) by least squares; returns the
    offset e (2,) deg of the satellite from the scan centre, the boresight level ``A = A' + k (|e|^2 +
    mean |s|^2)`` (dB) and the residual RMS (dB)."""
    k = 12.0 / beamwidth_deg ** 2
    s = np.asarray(offsets_deg, float)
    a = np.c_[np.ones(s.shape[0]), 2.0 * k * s]
    sol, *_ = np.linalg.lstsq(a, power_db, rcond=None)
    e = sol[1:]
    level = float(sol[0] + k * (e @ e + np.mean(np.sum(s * s, axis=1))))
    resid = float(np.sqrt(np.mean((a @ sol - power_db) ** 2)))
    return e, level, resid


# ---- the unscented Kalman filter --------------------------------------------------------------
@dataclass
class UKFOptions:
    alpha: float = 0.5        # sigma-point spread (Wan & van der Merwe's scaled transform)
    beta: float = 2.0         # 2: optimal for a Gaussian prior
    kappa: float = 0.0
    model_sigma_db: float = 0.05
    detect_sigma: float = 5.0
    rate_hz: float = 50.0     # the meter's sample rate (its integration time is 1 / rate)
    # the scan shrinks as the filter converges: radius scale = clip(scan_sigmas * pointing sigma / radius,
    # min_scan_scale, 1) (at 0.3 the 0.2 dB scan costs 0.018 dB: the loss a marginal link notices)
    scan_sigmas: float = 12.0
    min_scan_scale: float = 0.3
    acquire_periods: float = 0.5   # the scan periods of signal the level fit takes before the first update
    thin_margin_db: float = 0.5      # where the predicted link margin is 0 .. this, the scan shrinks to
    thin_margin_below_db: float = 0.2  # (and this far below 0: the prediction's own error)
    thin_scan_scale: float = 0.05    # this (0.007 deg, 5e-4 dB): the loss there decides whether the link holds
    acquire_scan_scale: float = 0.5  # the scan's radius until then (0.05 dB: the open-loop error comes on top of it
                                     # at the horizon, where the margin is thinnest)


ACQUIRE_ABOVE_FLOOR_DB = 10.0     # the level fit takes samples this far above the noise floor (C/N0 >= 27 dBHz at 50 Hz)
ACQUIRE_MAX_RESIDUAL_DB = 1.0     # a fit that leaves more is not a carrier on a circle (noise, the rise, a blockage)
SIDE_LOBE_MARGIN_DB = 5.0         # a fitted level within this of the side-lobe floor (-30 dB) is refused: the beam may
                                  # sit on a side lobe (flat there, as on boresight), and the loop searches instead


class SignalUKF:
    """The unscented Kalman filter of the module docstring, tracking with ``scan`` superposed."""

    def __init__(self, pass_: Pass, mount: Mount, link: Link, scan: Scan, prior: Prior, *, noise_floor_dbw: float,
                 options: UKFOptions | None = None, t0_s: float | None = None) -> None:
        self.pass_, self.mount, self.link, self.scan, self.prior = pass_, mount, link, scan, prior
        self.noise_floor_dbw = float(noise_floor_dbw)
        self.opt = options or UKFOptions()
        self.x = np.zeros(N_STATE)
        self.P = np.diag(prior.sigmas() ** 2)
        self.t_s = float(pass_.aos_s if t0_s is None else t0_s)
        self.beamwidth_deg = link.beamwidth_deg
        self.k_db = 12.0 / self.beamwidth_deg ** 2
        n, a, b, kap = N_STATE, self.opt.alpha, self.opt.beta, self.opt.kappa
        self._lam = a * a * (n + kap) - n
        self.wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + self._lam)))
        self.wc = self.wm.copy()
        self.wm[0] = self._lam / (n + self._lam)
        self.wc[0] = self.wm[0] + (1.0 - a * a + b)
        self.level_acquired = False
        self.fits_refused = 0                # level fits refused (not a carrier on a circle, an implausible level)
        self.side_lobe_fits = 0              # of which at the side-lobe floor's level
        self._pending: list[tuple[Samples, np.ndarray]] = []
        self.updates = 0
        self.rejected = 0
        self.present = False
        self.cn0_dbhz = -math.inf
        self.last_signal_s: float | None = None
        self.history: list[Estimate] = []
        self.geometry = GeometryCache(pass_, link, self.opt.rate_hz)
        self.scan_scale = self.opt.acquire_scan_scale

    # -- the model --
    def _q(self, dt: float) -> np.ndarray:
        p = self.prior
        q = np.zeros(N_STATE)
        # the rates random-walk at their prior per day (they barely move in a pass), the bias and level as set
        q[1] = (p.time_offset_rate ** 2) / 86400.0
        q[3] = (p.cross_track_rate_km_s ** 2) / 86400.0
        q[4] = q[5] = p.q_bias_deg ** 2
        q[6] = p.q_level_db ** 2
        return np.diag(q * dt)

    def _f(self, x: np.ndarray, dt: float) -> np.ndarray:
        y = x.copy()
        y[..., 0] += x[..., 1] * dt
        y[..., 2] += x[..., 3] * dt
        return y

    def _sigma_points(self) -> np.ndarray:
        n = N_STATE
        m = (n + self._lam) * 0.5 * (self.P + self.P.T)
        try:
            root = np.linalg.cholesky(m)
        except np.linalg.LinAlgError:
            w, v = np.linalg.eigh(m)
            root = v * np.sqrt(np.maximum(w, 1e-18))
        return np.vstack([self.x, self.x + root.T, self.x - root.T])

    def _beam(self, q_deg: np.ndarray, bias: np.ndarray) -> np.ndarray:
        """Beam directions (S, N, 3) for bias rows (S, 2) at joint angles (N, n_axes)."""
        d = self.mount.forward(q_deg)
        jac = self.mount.jacobian(q_deg)[:, :, -2:]                   # per radian, the two tracking joints
        b = np.radians(bias)                                          # (S, 2)
        out = d[None] + np.einsum("nij,sj->sni", jac, b)
        return out / np.linalg.norm(out, axis=-1, keepdims=True)

    def _h(self, chi: np.ndarray, geo: Geometry, q_deg: np.ndarray, t_now: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted readings (S, N) dB and carriers (S, N) dBW for sigma points (S, n)."""
        back = geo.t_s - t_now                                        # <= 0
        tau = chi[:, :1] + chi[:, 1:2] * back[None]
        c = chi[:, 2:3] + chi[:, 3:4] * back[None]
        sat = geo.satellite(tau, c)                                   # (S, N, 3)
        beam = self._beam(q_deg, chi[:, 4:6])
        theta = pointing_error_deg(beam, sat)
        carrier = geo.p0_dbw[None] + tau * geo.p0_rate_db_s[None] + chi[:, 6:7] - np.minimum(self.k_db * theta ** 2, SIDE_LOBE_FLOOR_DB)
        n_w = 10.0 ** (self.noise_floor_dbw / 10.0)
        return 10.0 * np.log10(10.0 ** (carrier / 10.0) + n_w), carrier

    # -- the steps --
    def predict(self, t_s: float) -> None:
        dt = float(t_s) - self.t_s
        if dt <= 0:
            return
        self.x = self._f(self.x, dt)
        f = np.eye(N_STATE)
        f[0, 1] = f[2, 3] = dt
        self.P = f @ self.P @ f.T + self._q(dt)
        self.t_s = float(t_s)

    def update(self, samples: Samples, q_deg: np.ndarray) -> None:
        if len(samples) == 0:
            return
        q = np.atleast_2d(np.asarray(q_deg, float))
        t_last = float(samples.time_s[-1])
        present, cn0 = detect(samples.power_db, self.noise_floor_dbw, self.opt.rate_hz, self.opt.detect_sigma)
        self.predict(t_last)
        self.present, self.cn0_dbhz = present, cn0
        if present:
            self.last_signal_s = t_last
            if not self.level_acquired:
                self._pending.append((samples, q))
                span = float(self._pending[-1][0].time_s[-1] - self._pending[0][0].time_s[0])
                if span + 1.0 / self.opt.rate_hz >= self.opt.acquire_periods * self.scan.period_s - 1e-9:
                    self._acquire_level()
            else:
                self._measure(samples, q)
        elif not self.level_acquired:
            self._pending.clear()                        # acquisition needs a contiguous period with signal
        self._record()

    def _acquire_level(self) -> None:
        """Gawronski's fit over the pending samples; on samples ``ACQUIRE_ABOVE_FLOOR_DB`` over the noise
        floor only (a batch that straddles the satellite's rise is part noise), kept when its residual is
        that of a carrier and its level plausible, else the oldest pending batch is dropped and the fit
        waits for the next."""
        t = np.concatenate([s.time_s for s, _ in self._pending])
        z = np.concatenate([s.power_db for s, _ in self._pending])
        q = np.concatenate([qq for _, qq in self._pending])
        strong = z > self.noise_floor_dbw + ACQUIRE_ABOVE_FLOOR_DB
        need = 0.8 * self.opt.acquire_periods * self.scan.period_s * self.opt.rate_hz
        if strong.sum() < need:
            self._pending.pop(0)
            return
        t, z, q = t[strong], z[strong], q[strong]
        geo = self.geometry(t)
        # offsets of the dish from the current estimate's scan centre, in the beam's frame
        centre, _ = self.aim(t, with_probe=False)
        beam = self._beam(q, self.x[None, 4:6])[0]
        s = offsets_between_deg(centre, beam)
        _, level, resid = conscan_fit(s, z - geo.p0_dbw, self.beamwidth_deg)
        # a level at the side-lobe floor (within SIDE_LOBE_MARGIN_DB) is a flat side lobe as much as the main lobe's
        if not (math.isfinite(level) and abs(level) <= 3.0 * self.prior.level_db and resid <= ACQUIRE_MAX_RESIDUAL_DB
                and level > SIDE_LOBE_MARGIN_DB - SIDE_LOBE_FLOOR_DB):
            self.fits_refused += 1
            if math.isfinite(level) and level <= SIDE_LOBE_MARGIN_DB - SIDE_LOBE_FLOOR_DB:
                self.side_lobe_fits += 1                 # the beam on a side lobe: the loop searches at once
            self._pending.pop(0)
            return
        self.x[6] = level
        self.P[6, :] = self.P[:, 6] = 0.0
        self.P[6, 6] = 1.0 ** 2
        self.level_acquired = True
        pending, self._pending = self._pending, []
        for smp, qq in pending:
            self._measure(smp, qq)

    def _measure(self, samples: Samples, q: np.ndarray) -> None:
        geo = self.geometry(samples.time_s)
        chi = self._sigma_points()
        z_pts, carrier = self._h(chi, geo, q, self.t_s)
        z_hat = self.wm @ z_pts
        dz = z_pts - z_hat
        dx = chi - self.x
        r = reading_sigma_db(carrier[0], self.noise_floor_dbw) ** 2 + self.opt.model_sigma_db ** 2
        s = (dz.T * self.wc) @ dz + np.diag(r)
        pxz = (dx.T * self.wc) @ dz
        innov = samples.power_db - z_hat
        try:
            k = np.linalg.solve(s, pxz.T).T
            nis = float(innov @ np.linalg.solve(s, innov))
        except np.linalg.LinAlgError:
            self.rejected += 1
            return
        m = innov.size
        if nis > m + 6.0 * math.sqrt(2.0 * m) + 20.0:       # chi-square(m) far tail: not this model (the horizon, a
            self.rejected += 1                              # blockage, interference): the batch is not used
            return
        self.x = self.x + k @ innov
        self.P = self.P - k @ s @ k.T
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1

    # -- the answers --
    def pointing_jacobian(self, t_s: float) -> np.ndarray:
        """d(the satellite's offset from the beam, (cross-el, el) deg) / d(state) at one time: (2, n)
        (linear: u' and du/dc for the orbit terms, the mount's Jacobian for the bias)."""
        geo = self.geometry(np.array([self.t_s if t_s is None else t_s]))
        x, y = local_frame(geo.u)
        basis = np.vstack([x, y])                                        # (2, 3)
        q = self.mount.inverse(geo.u)
        jac = self.mount.jacobian(q)[0][:, -2:]                          # (3, 2) per radian
        out = np.zeros((2, N_STATE))
        out[:, 0] = np.degrees(basis @ geo.u_dot[0])
        out[:, 2] = np.degrees(basis @ geo.du_dc[0])
        out[:, 4:6] = -(basis @ jac)                                     # deg per deg
        return out

    def pointing_jacobians(self, t_s: np.ndarray) -> np.ndarray:
        """:meth:`pointing_jacobian` at several times (N, 2, n), from the plan's geometry there (computed
        afresh: for a few coarse times over the pass)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        geo = pass_geometry(self.pass_, self.link, t)
        x, y = local_frame(geo.u)
        basis = np.stack([x, y], axis=1)                                 # (N, 2, 3)
        jac = self.mount.jacobian(self.mount.inverse(geo.u))[:, :, -2:]  # (N, 3, 2)
        out = np.zeros((t.size, 2, N_STATE))
        out[:, :, 0] = np.degrees(np.einsum("nij,nj->ni", basis, geo.u_dot))
        out[:, :, 2] = np.degrees(np.einsum("nij,nj->ni", basis, geo.du_dc))
        out[:, :, 4:6] = -np.einsum("nij,njk->nik", basis, jac)
        return out

    def estimate(self) -> Estimate:
        return self.history[-1] if self.history else self._snapshot()

    def _snapshot(self) -> Estimate:
        jac = self.pointing_jacobian(self.t_s)
        cov = jac @ self.P @ jac.T
        ps = float(math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
        return Estimate(self.t_s, self.x.copy(), np.sqrt(np.maximum(np.diag(self.P), 0.0)), self.present,
                        self.cn0_dbhz, self.updates, ps,
                        "" if self.present else "no signal: the estimate is held (the prior until a signal is found)",
                        self.P.copy())

    def _record(self) -> None:
        snap = self._snapshot()
        self.history.append(snap)
        if self.level_acquired and self.present and math.isfinite(snap.pointing_sigma_deg):
            self.scan_scale = float(np.clip(self.opt.scan_sigmas * snap.pointing_sigma_deg / self.scan.radius_deg,
                                            self.opt.min_scan_scale, 1.0))

    def corrected_los(self, t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, float))
        geo = self.geometry(t)
        back = t - self.t_s
        return geo.satellite(np.array([self.x[0] + self.x[1] * back]), np.array([self.x[2] + self.x[3] * back]))[0]

    def aim(self, t_s: np.ndarray, with_probe: bool = True) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t_s, float))
        los = self.corrected_los(t)
        if with_probe:
            los = offset_directions(los, self.scan_scales(t)[:, None] * self.scan.offsets_deg(t - self.pass_.aos_s))
        corr = np.zeros(self.mount.n_axes)
        corr[-2:] = -self.x[4:6]
        return los, corr

    def scan_scales(self, t_s: np.ndarray) -> np.ndarray:
        """The scan's radius scale at each time (N,): ``scan_scale`` (half until the level fit, then as
        the filter converges), cut to ``thin_scan_scale`` where the predicted margin (the budget's at
        the corrected range plus the estimated level) lies in -``thin_margin_below_db`` ..
        ``thin_margin_db``: there any loss decides whether the link holds, while well below 0 it is lost
        anyway and above it the scan is free."""
        t = np.atleast_1d(np.asarray(t_s, float))
        out = np.full(t.size, self.scan_scale)
        if self.level_acquired:
            geo = self.geometry(t)
            margin = self.link.margin_db(geo.range_km, 0.0) + self.x[0] * geo.p0_rate_db_s + self.x[6]
            thin = (margin >= -self.opt.thin_margin_below_db) & (margin < self.opt.thin_margin_db)
            out[thin] = np.minimum(out[thin], self.opt.thin_scan_scale)
        return out


# ---- convergence ------------------------------------------------------------------------------
CONVERGED_SIGMA_DEG = 0.01       # the filter's 1-sigma pointing uncertainty now, a tenth of the 0.1 deg target
CONVERGED_PASS_SIGMA_DEG = 0.1   # ... and over the rest of the pass within the 0.1 deg target (a tenth of the beam)
CONVERGED_HOLD_S = 10.0          # both held this long, the estimate moving less than 3 of its sigmas: converged
PASS_SIGMA_STEP_S = 10.0         # the rest of the pass sampled this often for its pointing sigma


class Convergence:
    """When is the filter's estimate usable? :meth:`check` on each estimate in turn ('' when converged,
    else why not): the level fitted, no acquisition search, the pointing sigma now at most
    ``CONVERGED_SIGMA_DEG``, and over the rest of the pass at most ``CONVERGED_PASS_SIGMA_DEG`` (the
    covariance mapped through the geometry every ``PASS_SIGMA_STEP_S`` to LOS: an along-track sigma
    of 2 s is 0.01 deg at the horizon and 1.4 deg at culmination, so the sigma now says little of
    the estimate's use later), both held ``CONVERGED_HOLD_S`` with the orbit and bias terms moving
    less than 3 sigmas (theirs when the hold began) meanwhile (stable). ``converged_s``: from when it has held
    (NaN while it does not)."""

    def __init__(self, ukf: SignalUKF) -> None:
        self.ukf = ukf
        t = np.arange(ukf.pass_.aos_s, ukf.pass_.los_s, PASS_SIGMA_STEP_S)
        self._t = np.append(t, ukf.pass_.los_s)
        self._jac = ukf.pointing_jacobians(self._t)
        self._hold: tuple[float, np.ndarray, np.ndarray] | None = None     # since when, its state and sigma
        self.converged_s = math.nan

    def pass_sigma_deg(self, est: Estimate) -> float:
        """The worst 1-sigma pointing uncertainty from ``est.t_s`` to LOS."""
        cov_x = est.cov if est.cov is not None else np.diag(est.sigma ** 2)
        k = max(0, int(np.searchsorted(self._t, est.t_s)) - 1)
        cov = np.einsum("nij,jk,nlk->nil", self._jac[k:], cov_x, self._jac[k:])     # (N, 2, 2)
        tr, det = cov[:, 0, 0] + cov[:, 1, 1], cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
        top = 0.5 * tr + np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
        return float(math.sqrt(max(float(np.max(top)), 0.0)))

    def check(self, est: Estimate, searching: bool = False) -> str:
        why = ""
        if not self.ukf.level_acquired:
            why = "no level fit"
        elif searching:
            why = "searching"
        elif not est.pointing_sigma_deg <= CONVERGED_SIGMA_DEG:
            why = f"pointing sigma {est.pointing_sigma_deg:.3f} deg > {CONVERGED_SIGMA_DEG:g}"
        else:
            ps = self.pass_sigma_deg(est)
            if not ps <= CONVERGED_PASS_SIGMA_DEG:
                why = (f"pointing sigma over the rest of the pass {ps:.3f} deg > {CONVERGED_PASS_SIGMA_DEG:.3f}: "
                       f"along track ± {est.sigma_of('time_offset_s'):.3f} s")
        terms = [0, 2, 4, 5]
        if why:
            self._hold = None
        elif self._hold is None or np.any(np.abs(est.state[terms] - self._hold[1][terms]) > 3.0 * self._hold[2][terms]):
            self._hold = (est.t_s, est.state.copy(), est.sigma.copy())
        if not why and est.t_s - self._hold[0] < CONVERGED_HOLD_S - 1e-6:   # type: ignore[index]
            why = f"not yet stable for {CONVERGED_HOLD_S:g} s"
        if why:
            self.converged_s = math.nan
        elif not math.isfinite(self.converged_s):
            self.converged_s = est.t_s
        return why


# ---- step-track -------------------------------------------------------------------------------
@dataclass
class StepTrackOptions:
    step_deg: float = 0.05           # the step (about 0.05 of the beam: ~0.03 dB at the peak)
    dwell_s: float = 1.0             # each position is measured this long
    detect_sigma: float = 5.0
    rate_hz: float = 50.0


class StepTrack:
    """Step-track (see the module docstring), on (cross-elevation, elevation) offsets from the plan's
    line of sight. Power is compared after removing the budget's range term (P0), as an ACU's AGC
    comparison over a dwell would see the slow range change otherwise."""

    def __init__(self, pass_: Pass, mount: Mount, link: Link, *, noise_floor_dbw: float,
                 options: StepTrackOptions | None = None, t0_s: float | None = None) -> None:
        self.pass_, self.mount, self.link = pass_, mount, link
        self.noise_floor_dbw = float(noise_floor_dbw)
        self.opt = options or StepTrackOptions()
        self.offset = np.zeros(2)            # the best position found
        self.t_s = float(pass_.aos_s if t0_s is None else t0_s)
        self._axis = 0
        self._dir = np.array([1.0, 1.0])
        self._probing = False                # dwelling at offset + step?
        self._dwell_start = self.t_s
        self._acc: list[float] = []
        self._ref_db: float | None = None    # the mean (range-corrected) power at the best position
        self.updates = 0
        self.present = False
        self.cn0_dbhz = -math.inf
        self.history: list[Estimate] = []
        self.geometry = GeometryCache(pass_, link, self.opt.rate_hz)

    def _probe(self) -> np.ndarray:
        p = self.offset.copy()
        if self._probing:
            p[self._axis] += self._dir[self._axis] * self.opt.step_deg
        return p

    def aim(self, t_s: np.ndarray, with_probe: bool = True) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t_s, float))
        u = self.geometry(t).u
        off = self._probe() if with_probe else self.offset
        return offset_directions(u, np.broadcast_to(off, (t.size, 2))), np.zeros(self.mount.n_axes)

    def corrected_los(self, t_s: np.ndarray) -> np.ndarray:
        return self.aim(t_s, with_probe=False)[0]

    def update(self, samples: Samples, q_deg: np.ndarray) -> None:
        if len(samples) == 0:
            return
        present, cn0 = detect(samples.power_db, self.noise_floor_dbw, self.opt.rate_hz, self.opt.detect_sigma)
        self.present, self.cn0_dbhz = present, cn0
        self.t_s = float(samples.time_s[-1])
        if present:
            p0 = self.geometry(samples.time_s).p0_dbw
            self._acc.extend((samples.power_db - p0).tolist())
        if self.t_s - self._dwell_start >= self.opt.dwell_s - 1e-9:
            self._decide()
            self._dwell_start = self.t_s
            self._acc = []
        self.updates += 1
        self.history.append(self.estimate())

    def _decide(self) -> None:
        if not self._acc:                    # no signal in this dwell: hold, start over
            self._probing = False
            self._ref_db = None
            return
        mean = float(np.mean(self._acc))
        if not self._probing:
            self._ref_db = mean
            self._probing = True
            return
        if self._ref_db is not None and mean > self._ref_db:
            self.offset[self._axis] += self._dir[self._axis] * self.opt.step_deg     # keep the step
            self._ref_db = mean
        else:
            self._dir[self._axis] *= -1.0                                             # back, the other way next
            self._probing = False                                                     # measure the best again
        self._axis = 1 - self._axis

    def estimate(self) -> Estimate:
        st = np.full(N_STATE, np.nan)
        return Estimate(self.t_s, st, st.copy(), self.present, self.cn0_dbhz, self.updates, math.nan,
                        f"step-track offset ({self.offset[0]:+.3f}, {self.offset[1]:+.3f}) deg")


# ---- a closed loop on the simulator's receiver ------------------------------------------------
@dataclass
class LoopRun:
    """A closed-loop run: per sample the time, the commanded joints, the reading, the true error of
    the dish's beam (with the scan or step) and of the tracking centre (without it), and the
    estimator's snapshots."""

    name: str
    t_s: np.ndarray
    q_deg: np.ndarray
    power_db: np.ndarray
    beam_error_deg: np.ndarray
    centre_error_deg: np.ndarray
    margin_db: np.ndarray
    ideal_margin_db: np.ndarray          # the margin with the beam on the satellite (-inf below the true horizon)
    estimates: list = field(default_factory=list)

    def worst_centre_error_deg(self, after_s: float) -> float:
        k = self.t_s >= after_s
        return float(np.max(self.centre_error_deg[k])) if k.any() else math.nan

    def link_time_below_rate_s(self) -> float:
        """Seconds the link was below its bit rate, for whatever reason (range, a weak carrier, pointing)."""
        dt = np.gradient(self.t_s) if self.t_s.size > 1 else np.ones(1)
        return float(np.sum(dt[self.margin_db < 0]))

    def link_time_lost_s(self) -> float:
        """Seconds the link was below its bit rate where perfect pointing would have held it: what the
        pointing (scan or step included) cost."""
        dt = np.gradient(self.t_s) if self.t_s.size > 1 else np.ones(1)
        return float(np.sum(dt[(self.margin_db < 0) & (self.ideal_margin_db >= 0)]))


def run_closed_loop(tracker: Tracker, source: SimSignal, mount: Mount, link: Link, t0_s: float, t1_s: float, *,
                    update_s: float = 0.5, name: str = "") -> LoopRun:
    """Close the loop in simulated time on a :class:`hardware.signal_source.SimSignal` (the dish taken to
    follow its commands exactly: the estimator alone is under test): every ``update_s`` the tracker
    aims, the dish points there, the receiver's samples of that interval go back to the tracker."""
    from .clocks import SimClock
    clock = SimClock(t0_s)
    source.clock = clock
    source.opened_s = t0_s
    current: dict[str, Any] = {}

    def pointing(t: np.ndarray) -> np.ndarray:
        return current["q"][np.searchsorted(current["t"], t - 1e-9)]

    source.pointing = pointing
    rate = source.rate_hz
    ts, qs, ps, be, ce, mg, ideal = [], [], [], [], [], [], []
    t = t0_s
    while t < t1_s - 1e-9:
        t_end = min(t + update_s, t1_s)
        k0, k1 = int(math.floor(t * rate)) + 1, int(math.floor(t_end * rate + 1e-9))
        grid = np.arange(k0, k1 + 1, dtype=float) / rate
        if grid.size == 0:
            t = t_end
            continue
        d, corr = tracker.aim(grid, with_probe=True)
        q = mount.inverse(d) + corr
        dc, corr_c = tracker.aim(grid, with_probe=False)
        qc = mount.inverse(dc) + corr_c
        current["t"], current["q"] = grid, q
        clock.t = t_end
        smp = source.samples(t)
        tracker.update(smp, pointing(smp.time_s))
        la = source.truth_look(grid)
        err = source.true_error_deg(grid, q, la)
        ts.append(grid)
        qs.append(q)
        ps.append(smp.power_db)
        be.append(err)
        ce.append(source.true_error_deg(grid, qc, la))
        up = la.geometric_elevation_deg > 0.0               # below the true horizon there is no link for anyone
        mg.append(np.where(up, link.margin_db(la.range_km, err) + source.carrier_shift_db, -np.inf))
        ideal.append(np.where(up, link.margin_db(la.range_km, 0.0) + source.carrier_shift_db, -np.inf))
        t = t_end
    return LoopRun(name, np.concatenate(ts), np.concatenate(qs), np.concatenate(ps), np.concatenate(be),
                   np.concatenate(ce), np.concatenate(mg), np.concatenate(ideal), list(getattr(tracker, "history", [])))
