"""Closed-loop tracking in the live run: the received signal read each cycle, the estimator fed with
it and the dish's read-backs, its corrected line of sight re-aiming the commands, the scan superposed,
the corrections logged (issue 24, the live part).

A :class:`ClosedLoop` is the ``aim`` a :class:`hardware.session.TrackSession` consults: ``command(t, q)``
turns each of the plan's commands into the corrected one, ``observe(t, q)`` takes each read-back (and,
once a second, reads the source and updates the estimator), ``error_deg(t, q)`` scores a read-back
against the satellite as the estimator now believes it. Without an aim the session runs as before.

**How the commands are corrected: a joint correction, not a re-plan.** For a command of the plan at
time t with joints q (the plan's own motion, which at a keyhole already departs from the line of
sight), the correction is the difference of the mount's exact inverse kinematics at the corrected
line of sight and at the plan's predicted one (each axis wrapped; ``pinv(J)`` at q of the sky offset,
``planner.scan.joint_map``, for AZ/X/Y), plus the estimator's joint correction (minus the estimated
mount bias); the scan's small offsets are added through ``pinv(J)``. ``planner.replan`` on a corrected pass is not used, because (1) a setpoint file
carries no Plan to re-plan (``track-pass FILE`` is the common case; only ``--plan`` has one), (2) the
correction is small (a few degrees) and smooth against the pass, and (3) a re-plan a second
(0.05-0.13 s each, bench_replan) competes with the 10 Hz loop on the same core. **The sum is checked**
per command: the change of the (centre) correction is limited to the rate the axis has left beyond
the plan's own rate and the scan's peak demand (90 % of the limit), so plan + correction + scan never
asks more than an axis's rate; where the plan leaves no margin (the keyhole) the correction holds
still, and the commanded joints are clipped to the travel. **A step of the filter's wanted correction**
(each update moves the estimate; the first by 0.25-0.3 deg) enters by a septic smoother-step ramp
sized from the step and the rate, acceleration and jerk left (:meth:`ClosedLoop.command`): a step
sent in one row is read as a rate by a program-track controller, which overshoots.

**The scan**: a plan made with ``plan-pass --scan`` carries its ``ScanPlan`` (the sidecar's ``scan``),
and the loop flies exactly that (``planner.scan.scan_joint_motion`` along the plan's rows: phase from
AOS, fades, pauses), at the filter's radius scale (<= 1, rate-limited). Without one (the plan reserved
no room for a scan, said once) the loop's own conical scan of 0.2 dB runs from AOS to LOS except where
``planner.scan.scan_pauses`` says the plan's demand plus the scan's exceeds a limit; the pauses, and
their reasons, are said in the log when the loop starts.

**The acquisition search** (:class:`AlongTrackSearch`): when the filter has not fitted the signal's
level by ``search_after_s`` after AOS (the beam misses the satellite: no carrier, or only side lobes;
a loop started mid-pass gives the fit ``search_after_s`` from its first command, unless no carrier is
detected or a fit came out at the side-lobe floor),
the tracking centre steps through along-track time offsets 0, +d, -d, +2d, -2d, ... out to the prior's
3 sigma (a raster in the one coordinate the elements' age makes large; cross-track and the bias are a
tenth of it), dwelling ``dwell_s`` at each, with d the along-track time that moves the line of sight by
half a beamwidth at the moment (``|du/dtau|`` of the geometry: 8 s near the horizon, 0.7 s at 69 deg).
The filter is not fed while it searches; after a sweep the offset with the highest range-corrected
mean power (among dwells with a carrier detected) becomes the filter's along-track mean, with sigma d,
and the filter takes over (its level fit there, then its updates); no carrier in a sweep: sweep again,
up to ``SEARCH_SWEEPS``, then back on the prediction (no signal: no correction beyond the prior).

**Noise floor** (udp://, file://: the unit of the meter is not known): the median linear power of the
samples before the pass's AOS (at least 50) over ln 2 (the mean of exponential noise readings, robust to
the carrier of a satellite that rises before the plan's AOS) is taken as the floor, and the readings are shifted so
that it matches the link budget's floor ``k T_sys rate``: the level the filter then estimates is the
carrier against the budget. Without such samples the budget's floor is used and said.

**A silent source** (no sample for ``silent_after_s`` after AOS) is said once; the estimate is held
(the last good one) and the commands keep its correction; a source that comes back is said too.

**Output**: ``<stem>.corrections.csv`` (``planner.corrections``' format: its header lines and columns,
then ``EXTRA_COLUMNS``; NaN where an estimator has no such term) a row per update, opened with its
first row (a start refused before leaves none), and the final line (:meth:`ClosedLoop.final_line`):
the offsets with 1 sigma, when the filter converged (``hardware.estimate.Convergence``: usable, its
pointing sigma small now and over the rest of the pass, stable, from then on), and, only then, the
along-track offset as ``plan-pass --time-offset S`` for the next plan of the same satellite (else why
not).

**The update off the loop's thread** (:meth:`ClosedLoop._post`): posted at the row's read-back, run
once that row's command is on the wire (the session's ``sent()`` hook), on a worker thread with a
real-time clock (a member of a ``LockstepClock``: deterministic rehearsals), inline on ``SimClock``
without speedup; the commands meanwhile use the last block of corrections.
"""

from __future__ import annotations

import csv
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

import orbit
from planner.mounts import Mount, pointing_error_deg
from planner.scan import (
    Scan,
    ScanPauses,
    ScanPlan,
    conical_scan,
    joint_map,
    offsets_between_deg,
    scan_joint_bound,
    scan_joint_motion,
    scan_pauses,
)

from .clocks import SimClock
from .estimate import (
    _GEO_FIELDS,
    CONVERGED_HOLD_S,
    CONVERGED_PASS_SIGMA_DEG,
    CONVERGED_SIGMA_DEG,
    Convergence,
    Geometry,
    GeometryCache,
    Prior,
    SignalUKF,
    StepTrack,
    StepTrackOptions,
    UKFOptions,
    detect,
    orbital_speed_km_s,
    prior_for_age,
)
from .link import K_BOLTZMANN, LINK_PRESETS, Link
from .signal_source import FileSignal, Samples, SignalSource, SimSignal, UdpSignal, open_signal

if TYPE_CHECKING:
    from orbit import Pass
    from planner.setpoints import SetpointTable

TRACKERS = ("filter", "step", "none")
RATE_SHARE = 0.9                 # plan + scan + correction kept under this share of an axis's rate
FLOOR_MIN_SAMPLES = 50
SEARCH_SWEEPS = 3                # sweeps without a carrier before the search gives up
SCALE_RATE_PER_S = 0.5           # the scan's radius scale moves at most this fast (0 -> 0.5 in 1 s): no step in it
RAMP_MAX_S = 30.0                # a correction's ramp never longer (where no rate is left the clip holds it still)
# the septic smoother step's peak first, second and third derivatives on [0, 1]: a ramp of D over T has
# its peak rate 2.1875 D / T, acceleration 7.513 D / T^2 and jerk 52.5 D / T^3
_S = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
_S_PEAK = (2.1875, 7.513188402473277, 52.5)


EXTRA_COLUMNS = ("level_sigma_db", "pointing_sigma_deg", "signal", "cn0_dbhz", "note")


def correction_columns(mount: Mount | None = None) -> list[str]:
    """The corrections log's columns: ``planner.corrections.COLUMNS`` (what ``plan-pass --time-offset
    FILE`` reads), then ``EXTRA_COLUMNS``."""
    from planner.corrections import COLUMNS
    return list(COLUMNS) + list(EXTRA_COLUMNS)


def corrections_path(track_log: Path) -> Path:
    """``<stem>.corrections.csv`` beside the track log ``<stem>.track.csv`` (any other name: its stem)."""
    name = track_log.name
    stem = name[:-len(".track.csv")] if name.endswith(".track.csv") else track_log.stem
    return track_log.with_name(f"{stem}.corrections.csv")


def pass_from_metadata(meta: dict) -> Pass:
    """The plan's pass from its sidecar (``elements.text``, ``station``, ``pass.aos``): found again
    by ``orbit.find_passes`` around the recorded AOS. ValueError naming what is missing."""
    from orbit.refraction import Refraction
    from orbit.station import Station
    try:
        text, st, aos_text = meta["elements"]["text"], meta["station"], meta["pass"]["aos"]
    except (KeyError, TypeError):
        raise ValueError("the plan's sidecar (.plan.json) has no elements text, station or pass AOS: "
                         "closed-loop tracking needs them (plan it again with plan-pass)") from None
    refr = st.get("refraction") or {}
    station = Station(st.get("name", "station"), float(st["latitude_deg"]), float(st["longitude_deg"]),
                      float(st.get("height_m", 0.0)),
                      refraction=Refraction(refr.get("model", "none"), refr.get("pressure_hpa"),
                                            refr.get("temperature_c")))
    name = str((meta.get("elements") or {}).get("name") or "").strip()
    if name and text.lstrip().startswith("1 "):       # a two-line text: its name from the sidecar (not "NORAD n")
        text = f"{name}\n{text.strip()}"
    cat = orbit.load_elements(text)
    aos = float(orbit.to_seconds([aos_text])[0])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        passes = orbit.find_passes(list(cat)[:1], station, orbit.isoformat(aos - 900.0, 0),
                                   orbit.isoformat(aos + 3600.0, 0), 0.0)
    if not passes:
        raise ValueError(f"the plan's pass (AOS {aos_text}) is not found again from its sidecar's elements")
    best = min(passes, key=lambda p: abs(p.aos_s - aos))
    if abs(best.aos_s - aos) > 60.0:
        raise ValueError(f"the plan's pass (AOS {aos_text}) is not found again from its sidecar's elements "
                         f"(nearest AOS {orbit.isoformat(best.aos_s, 1)})")
    return best


def element_age_days(pass_: Pass) -> float:
    """The elements' age at the pass: |AOS - epoch| in days."""
    epoch = float(orbit.to_seconds([pass_.satellite.epoch_iso])[0])
    return abs(pass_.aos_s - epoch) / 86400.0


class InterpGeometry(GeometryCache):
    """``GeometryCache`` whose times off the meter's grid are interpolated linearly between the two
    grid samples about them (a command's or a read-back's time; the grid is 1 / rate apart, 20 ms at
    50 Hz, where the line of sight's curvature leaves under 1e-6 deg), instead of computed afresh:
    the loop asks the geometry at every command and read-back (10 Hz), and a fresh ``pass_geometry``
    (SGP4 three times, the frames) each time took most of a pass's run time."""

    def __call__(self, t_s: np.ndarray) -> Geometry:
        t = np.atleast_1d(np.asarray(t_s, float))
        kf = t * self.rate_hz
        if t.size == 0 or np.max(np.abs(kf - np.round(kf))) <= 1e-3:
            return super().__call__(t)
        k0 = np.floor(kf)
        w = (kf - k0)[:, None]
        a = super().__call__(k0 / self.rate_hz)
        b = super().__call__((k0 + 1.0) / self.rate_hz)
        out = {}
        for name in _GEO_FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            ww = w if x.ndim == 2 else w[:, 0]
            out[name] = (1.0 - ww) * x + ww * y
        out["u"] = out["u"] / np.linalg.norm(out["u"], axis=1, keepdims=True)
        return Geometry(t_s=t, **out)


@dataclass(frozen=True)
class _Block:
    """The corrections at a few seconds of the plan's rows (UTC ``t``): the centre's joint correction
    wanted, the scan's joint offsets at radius scale 1 (``scan_q``, (N, n)) and their phase-free peak
    joint rate, acceleration and jerk (``scan_bound``, (3, N, n)), the radius scale the estimator wants
    (``scale``, (N,)), the plan's rates, accelerations and jerks, the centre's direction."""

    t: np.ndarray
    want: np.ndarray
    scan_q: np.ndarray
    scan_bound: np.ndarray
    scale: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray
    centre: np.ndarray


@dataclass(frozen=True)
class _Ramp:
    """A step of the wanted correction (``delta``, per axis, at UTC ``t0``) taken in over ``dur_s`` by the
    septic smoother step: what is still to come at t is ``delta (1 - S((t - t0) / dur_s))``."""

    t0: float
    delta: np.ndarray
    dur_s: float

    def left(self, utc: float) -> np.ndarray:
        x = min(max((utc - self.t0) / self.dur_s, 0.0), 1.0)
        return self.delta * (1.0 - float(_S(x)))

    def peaks(self) -> np.ndarray:
        """Its peak |rate|, |acceleration|, |jerk| per axis, (3, n)."""
        d = np.abs(self.delta)
        return np.array([_S_PEAK[k] * d / self.dur_s ** (k + 1) for k in range(3)])


@dataclass
class AlongTrackSearch:
    """The acquisition raster in along-track time (see the module docstring)."""

    limit_s: float                   # the prior's 3 sigma
    dwell_s: float = 2.0             # per offset: the first half slews and settles, the second is measured
    k: int = 0                       # the index of the offset in the sweep
    started_s: float = math.nan
    point_start_s: float = math.nan
    tau_s: float = 0.0
    step_s: float = math.nan
    sweeps: int = 0
    found: list[tuple[float, float]] = field(default_factory=list)    # (tau, mean range-corrected dB) this sweep

    @staticmethod
    def offset(k: int, step_s: float) -> float:
        """0, +d, -d, +2d, -2d, ..."""
        n = (k + 1) // 2
        return n * step_s * (1.0 if k % 2 else -1.0) if k else 0.0


class ClosedLoop:
    """The session's aim (see the module docstring).

    ``pass_``: the plan's pass; ``table``: its setpoints (the plan's rates, for the sum's check, and
    the scan's pauses); ``source``: an open signal source (a :class:`SimSignal` is given the read-backs
    as the dish's position); ``tracker``: "filter", "step" or "none" (open loop: the source is read and
    logged, the commands go out as planned); ``prior``: default from the elements' age."""

    def __init__(self, pass_: Pass, table: SetpointTable, link: Link, source: SignalSource, *,
                 tracker: str = "filter", scan: Scan | None = None, prior: Prior | None = None,
                 corrections: Path | None = None, say: Callable[[str], None] | None = None,
                 update_s: float = 1.0, silent_after_s: float = 10.0, search_after_s: float = 6.0,
                 search: bool = True, noise_floor_dbw: float | None = None, clock: Any = None) -> None:
        if tracker not in TRACKERS:
            raise ValueError(f"tracker {tracker!r}, expected one of {', '.join(TRACKERS)}")
        from .report import plan_epoch_s
        self.pass_, self.table, self.link, self.source = pass_, table, link, source
        self.mount: Mount = table.mount
        self.epoch = plan_epoch_s(table)
        self.kind = tracker
        # the plan's reserved scan (plan-pass --scan: the sidecar's "scan", ScanPlan.to_dict) is flown as
        # it is; without one (or with ``scan`` given) the loop's own conical scan, paused by scan_pauses
        doc = (table.metadata or {}).get("scan") if scan is None else None
        self.scan_plan: ScanPlan | None = ScanPlan.from_dict(doc) if isinstance(doc, dict) else None
        self.scan = self.scan_plan.scan if self.scan_plan is not None else (scan or conical_scan(link.beamwidth_deg,
                                                                                                  4.0))
        self.prior = prior or prior_for_age(element_age_days(pass_), speed_km_s=orbital_speed_km_s(pass_))
        self.update_s, self.silent_after_s, self.search_after_s = float(update_s), float(silent_after_s), \
            float(search_after_s)
        self.notes: list[str] = []
        self._say = say
        self.rate_hz = float(getattr(source, "rate_hz", 50.0))
        self.budget_floor_dbw = 10.0 * math.log10(K_BOLTZMANN * link.noise_temperature_k * self.rate_hz)
        if isinstance(source, SimSignal):
            source.pointing = self._pointing
            self.floor_dbw: float | None = source.noise_floor_dbw
            self.floor_shift_db = 0.0
        elif noise_floor_dbw is not None:
            self.floor_dbw, self.floor_shift_db = float(noise_floor_dbw), 0.0
        else:
            self.floor_dbw, self.floor_shift_db = None, 0.0      # estimated before AOS (or the budget's at AOS)
        self.tracker: SignalUKF | StepTrack | None = None
        self.geometry = InterpGeometry(pass_, link, self.rate_hz)
        self._rb_t: list[float] = []      # read-backs: UTC, joints
        self._rb_q: list[np.ndarray] = []
        # the update off the loop's thread (see _post): a worker on real-time clocks and the lockstep
        # one (a member of it); inline on a SimClock without speedup and without a clock
        self.clock = clock
        self._lock = threading.RLock()          # the estimator's state: the update, a block made on a miss
        self._rb_lock = threading.Lock()        # the read-backs: appended by the loop, read by the update
        self._job = threading.Event()
        self._job_utc = math.nan
        self._held = False
        self._stopping = False
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None
        self.threaded = clock is not None and not (isinstance(clock, SimClock) and not math.isfinite(clock.speedup))
        self._pending: list[Samples] = []
        self._pre_aos: list[np.ndarray] = []
        self._since = -math.inf
        self._first_cmd = math.nan        # UTC of the first command in the pass (a loop joined mid-pass)
        self._refused_before = 0          # side-lobe level fits before it (the dish pre-positioned, not tracking)
        self._last_update = -math.inf
        self._silent_said = False
        self._corr_q: np.ndarray | None = None      # the centre's joint correction last applied
        self._corr_t = -math.inf
        self._ramps: list[_Ramp] = []               # the wanted correction's steps, being taken in smoothly
        self._want_blk: _Block | None = None        # the block the last command's wanted correction came from
        self.scan_scale = 0.0                       # the scan's radius scale last applied (rate-limited)
        self.ramps_made = 0
        self._slew_end = -math.inf                  # UTC when the last ramp made has been taken in
        self.clipped_commands = 0                   # commands where the rate left cut the ramp short
        self._search: AlongTrackSearch | None = None
        self._blk: _Block | None = None
        self._searched = not search or tracker != "filter"
        self.search_note = ""
        self.converged_s = math.nan       # UTC from which the filter stayed converged (_convergence)
        self.not_converged_why = "no estimate"
        self._conv: Convergence | None = None
        self.rows = 0
        self.worst_rate_share = 0.0
        if self.scan_plan is not None:
            sp = self.scan_plan
            # exactly what the planner reserved and the validator checked: M(q(t)) g(t) s(t) along the
            # plan's rows (phase from AOS, the fades, the pauses), and its phase-free bound
            self._plan_scan = scan_joint_motion(self.mount, table.t_s, table.q_deg, sp)
            self._plan_bound = scan_joint_bound(self.mount, table.t_s, table.q_deg, sp)
            inside = np.zeros(table.t_s.size, bool)
            for p0, p1 in sp.pauses:
                inside |= (table.t_s >= p0) & (table.t_s <= p1)
            pauses = ScanPauses(table.t_s, inside, sp.pauses, sp.reasons)
        else:
            pauses = scan_pauses(self.scan, self.mount, table.t_s, table.q_deg, table.rate_deg_s,
                                 table.accel_deg_s2, margin=1.0 - RATE_SHARE)
        self.pauses = pauses
        self._paused_t = table.t_s[pauses.paused] if pauses.paused.any() else np.empty(0)
        self._jerk = (np.gradient(table.accel_deg_s2, table.t_s, axis=0) if table.t_s.size > 2
                      else np.zeros_like(table.accel_deg_s2))
        self._vmax = np.array([a.max_rate_deg_s for a in self.mount.axes], float)
        self._amax = np.array([a.max_accel_deg_s2 for a in self.mount.axes], float)
        self._jmax = np.array([a.max_jerk_deg_s3 for a in self.mount.axes], float)
        self._lo = np.array([a.min_deg for a in self.mount.axes], float)
        self._hi = np.array([a.max_deg for a in self.mount.axes], float)
        self._scan_rate = np.zeros(self.mount.n_axes)
        self.corrections_file = corrections
        self._csv: Any = None
        self._fh: Any = None
        if corrections is not None and Path(corrections).exists():       # refused before anything moves
            raise FileExistsError(17, f"the corrections log {corrections} exists (an earlier run's): move it away",
                                  str(corrections))
        if tracker != "none":
            self.say(f"closed loop: {self.describe()}; {self._pause_text()}")
        else:
            self.say(f"closed loop: open loop (--tracker none): the signal {source.url} is read and logged, "
                     f"the commands go out as planned")

    # ---- text --------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        self.notes.append(text)
        if self._say is not None:
            self._say(text)

    def describe(self) -> str:
        p = self.prior
        what = ("the unscented Kalman filter" if self.kind == "filter" else
                f"step-track ({StepTrackOptions.step_deg:g} deg steps, {StepTrackOptions.dwell_s:g} s dwell)")
        scan = (f"; {self.scan.kind} scan r = {self.scan.radius_deg:.3f} deg, {self.scan.period_s:g} s"
                + (" (the plan's)" if self.scan_plan is not None else " (the loop's own)")
                if self.kind == "filter" else "")
        return (f"{what} on {self.source.url}{scan}; prior for {p.age_days:.1f}-day-old elements: along track "
                f"{p.time_offset_s:.2f} s ({p.along_track_km:.1f} km), cross track {p.cross_track_km:.2f} km, bias "
                f"{p.bias_deg:g} deg; corrections once every {self.update_s:g} s as a joint correction "
                f"(pinv(J) of the sky offset, rate-checked against the plan's)")

    def _pause_text(self) -> str:
        """The scan said once when the loop starts: the plan's reserved one (flown as planned, with its
        pauses and their reasons) or, for a plan made without ``--scan``, the loop's own."""
        if self.kind != "filter":
            return "no scan"
        sc = self.scan
        shape = (f"conical r={sc.radius_deg:.4f} deg T={sc.period_s:g} s" if sc.kind == "conical" else
                 f"lissajous {sc.ratio[0]}:{sc.ratio[1]} amplitude {sc.radius_deg:.4f} deg T={sc.period_s:g} s")
        parts = [f"paused t={a:.1f}..{b:.1f} s: {why or 'margin'}"
                 for (a, b), why in zip(self.pauses.intervals, self.pauses.reasons)]
        if self.scan_plan is not None:
            sp = self.scan_plan
            return (f"scan: the plan's {shape} (phase from AOS, t={sp.start_s:.1f}..{sp.end_s:.1f} s, faded over "
                    f"{sp.ramp_s:g} s; the sum the planner reserved and validated), "
                    + ("; ".join(parts) if parts else "never paused")
                    + "; at the estimator's radius scale (<= 1)")
        own = (f"scan: the plan reserved no room for it (planned without plan-pass --scan): the loop runs its own "
               f"{shape}, checked per command against the plan's rates, ")
        if not parts:
            return own + "inside the limits the whole pass"
        return (own + f"{self.pauses.paused_s:.1f} s paused where the plan leaves it no margin: " + "; ".join(parts))

    # ---- the dish -----------------------------------------------------------------------------
    def _pointing(self, t_s: np.ndarray) -> np.ndarray:
        """The dish's joints at UTC times, interpolated between the read-backs (held beyond them)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        with self._rb_lock:
            if not self._rb_t:
                return np.tile(self.table.q_deg[0], (t.size, 1))
            rt = np.asarray(self._rb_t)
            rq = np.asarray(self._rb_q)
        return np.stack([np.interp(t, rt, rq[:, i]) for i in range(rq.shape[1])], axis=-1)

    def _bias(self) -> np.ndarray:
        b = np.zeros(self.mount.n_axes)
        if isinstance(self.tracker, SignalUKF):
            b[-2:] = self.tracker.x[4:6]
        return b

    def _in_pass(self, utc: float) -> bool:
        return self.pass_.aos_s <= utc <= self.pass_.los_s

    def _ensure_tracker(self) -> None:
        if self.tracker is not None or self.kind == "none":
            return
        floor = self.floor_dbw if self.floor_dbw is not None else self.budget_floor_dbw
        if self.kind == "filter":
            self.tracker = SignalUKF(self.pass_, self.mount, self.link, self.scan, self.prior, noise_floor_dbw=floor,
                                     options=UKFOptions(rate_hz=self.rate_hz))
        else:
            self.tracker = StepTrack(self.pass_, self.mount, self.link, noise_floor_dbw=floor,
                                     options=StepTrackOptions(rate_hz=self.rate_hz))
        self.tracker.geometry = self.geometry          # one cache, interpolated off the meter's grid

    def centre_direction(self, utc: np.ndarray) -> np.ndarray:
        """Where the tracking centre is steered (N, 3): the estimator's corrected line of sight, or
        during the search its along-track hypothesis; the plan's line of sight open loop."""
        t = np.atleast_1d(np.asarray(utc, float))
        if self._search is not None:
            return self.geometry(t).satellite(np.array([self._search.tau_s]), np.array([0.0]))[0]
        if self.tracker is None:
            return self.geometry(t).u
        return self.tracker.corrected_los(t)

    # ---- the session's hook --------------------------------------------------------------------
    def _block(self, utc: float) -> _Block:
        """The corrections of the plan's rows about ``utc`` (the next two updates' worth), vectorised:
        remade after each update (the estimate moved) or when a command falls outside it."""
        blk = self._blk
        if blk is not None and blk.t[0] - 1e-6 <= utc <= blk.t[-1] + 1e-6:
            return blk
        with self._lock:                # (a miss: the first command, or one beyond the block's 2.5 s)
            self._blk = blk = self._make_block(utc)
        return blk

    def _make_block(self, utc: float) -> _Block:
        self._ensure_tracker()
        assert self.tracker is not None
        rows = self.epoch + self.table.t_s
        lo = int(np.searchsorted(rows, utc - 0.5))
        hi = int(np.searchsorted(rows, utc + 2.0 * self.update_s + 0.5))
        lo, hi = max(0, min(lo, rows.size - 2)), max(min(hi, rows.size), lo + 2)
        t = rows[lo:hi]
        q = self.table.q_deg[lo:hi]
        u_pred = self.geometry(t).u
        centre = self.centre_direction(t)
        m = joint_map(self.mount, q)                                    # (N, n, 2) deg per deg
        want = self._centre_joints(q, u_pred, centre, m)
        n = self.mount.n_axes
        scan_q = np.zeros((t.size, n))
        bound = np.zeros((3, t.size, n))
        scale = np.zeros(t.size)
        if self._search is None:
            _, corr = self.tracker.aim(t[:1], with_probe=False)
            want = want + corr
            if isinstance(self.tracker, SignalUKF):
                scale = self.tracker.scan_scales(t)          # the estimator's radius scale (<= 1)
                if self.scan_plan is not None:               # the plan's: M(q) g s along its rows, exactly
                    scan_q = self._plan_scan[0, lo:hi]
                    bound = self._plan_bound[:, lo:hi]
                else:                                        # the loop's own, about the corrected centre
                    sky = self.scan.offsets_deg(t - self.pass_.aos_s)
                    sky[self._paused_mask(t - self.epoch)] = 0.0
                    scan_q = np.einsum("nij,nj->ni", m, sky)
                    norm = np.linalg.norm(m, axis=-1)
                    peak = self.scan.peak_sky_deg()
                    bound = np.stack([peak[k] * norm for k in (1, 2, 3)])
                    bound[:, self._paused_mask(t - self.epoch)] = 0.0
            else:                                            # step-track's probe, as it steps
                d_probe, _ = self.tracker.aim(t, with_probe=True)
                scan_q = np.einsum("nij,nj->ni", m, offsets_between_deg(centre, d_probe))
                scale = np.ones(t.size)
        return _Block(t, want, scan_q, bound, scale, self.table.rate_deg_s[lo:hi],
                      self.table.accel_deg_s2[lo:hi], self._jerk[lo:hi], centre)

    def _centre_joints(self, q: np.ndarray, u_pred: np.ndarray, centre: np.ndarray, m: np.ndarray) -> np.ndarray:
        """The joint correction that moves the beam from the plan's predicted line of sight to the
        corrected one (N, n_axes): the difference of the two exact inverse kinematics (each axis
        wrapped to +-180 deg), so the plan's own departure from the line of sight (a keyhole) is kept;
        ``pinv(J)`` of the sky offset (``m``) where there is no closed form (AZ/X/Y) or it fails. The
        linear map alone was 0.34 deg off for a 5 s offset on AZ/EL at 69 deg (3.5 deg of correction,
        over which 1 / cos(el) changes by 15 %)."""
        lin = np.einsum("nij,nj->ni", m, offsets_between_deg(u_pred, centre))
        if self.mount.type == "azxy":
            return lin
        try:
            d = self.mount.inverse(centre) - self.mount.inverse(u_pred)
        except (ValueError, FloatingPointError):
            return lin
        d = (d + 180.0) % 360.0 - 180.0
        ok = np.all(np.isfinite(d), axis=1)
        return np.where(ok[:, None], d, lin)

    def _paused_mask(self, t_s: np.ndarray) -> np.ndarray:
        if self._paused_t.size == 0:
            return np.zeros(np.shape(t_s), bool)
        step = float(np.median(np.diff(self.table.t_s))) if self.table.t_s.size > 1 else 1.0
        i = np.clip(np.searchsorted(self._paused_t, t_s), 1, self._paused_t.size - 1)
        near = np.minimum(np.abs(self._paused_t[i - 1] - t_s), np.abs(self._paused_t[i] - t_s))
        if self._paused_t.size == 1:
            near = np.abs(self._paused_t[0] - t_s)
        return near <= step + 1e-9

    def command(self, t_s: float, q_deg: Sequence[float]) -> list[float]:
        """The plan's command at plan time ``t_s`` (joints ``q_deg``), corrected and with the scan.

        The filter's wanted correction steps at each update (the estimate moved); each step is taken in by a
        septic smoother-step ramp (:class:`_Ramp`) whose length is sized from the step and the rate,
        acceleration and jerk the plan, the scan and the ramps still running leave (``RATE_SHARE`` of
        each limit): a step sent as it is (0.25 deg in one 0.2 s row) read as a rate by a program-track
        controller overshoots (step-track, the baseline, moves its kept steps as before: rate-clipped
        only). The scan's radius scale moves at most ``SCALE_RATE_PER_S``. What goes out is
        ``q + correction + scale * scan``, the correction never moving faster than the rate left."""
        q = np.asarray(q_deg, float)
        utc = self.epoch + float(t_s)
        if self.kind == "none" or not self._in_pass(utc):
            return [float(x) for x in q]
        if not math.isfinite(self._first_cmd):
            self._first_cmd = utc
            self._refused_before = int(getattr(self.tracker, "side_lobe_fits", 0))     # (the pre-position's)
        blk = self._block(utc)
        j = int(np.clip(np.searchsorted(blk.t, utc - 1e-6), 0, blk.t.size - 1))
        n = self.mount.n_axes
        if self._corr_q is None:
            self._corr_q, self._corr_t = np.zeros(n), utc
        dt = max(utc - self._corr_t, 0.0)
        # the scan's radius scale, rate-limited (no step: the search's end, the level fit, a thin margin)
        if self.kind == "filter":
            ahead = blk.scale[j:] + SCALE_RATE_PER_S * np.abs(blk.t[j:] - utc)    # meet a cut ahead in time
            want_scale = min(float(blk.scale[j]), float(np.min(ahead)))
            self.scan_scale = float(np.clip(want_scale, self.scan_scale - SCALE_RATE_PER_S * dt,
                                            self.scan_scale + SCALE_RATE_PER_S * dt))
            scale_rate = SCALE_RATE_PER_S
        else:
            self.scan_scale, scale_rate = 1.0, 0.0
        if blk is not self._want_blk and self.kind == "filter":
            self._new_want(blk, j, utc)      # (step-track, the baseline, moves its steps as an ACU does)
        self._ramps = [r for r in self._ramps if utc < r.t0 + r.dur_s]
        target = blk.want[j] - sum((r.left(utc) for r in self._ramps), np.zeros(n))
        rate_plan = np.abs(blk.rate[j])
        scan_rate = self.scan_scale * blk.scan_bound[0, j] + scale_rate * np.abs(blk.scan_q[j])
        left = np.maximum(RATE_SHARE * self._vmax - rate_plan - scan_rate, 0.0)
        step = np.clip(target - self._corr_q, -left * dt, left * dt)
        if np.any(np.abs(step - (target - self._corr_q)) > 1e-9):
            self.clipped_commands += 1
        self._corr_q = self._corr_q + step
        self._corr_t = utc
        self.worst_rate_share = max(self.worst_rate_share, float(np.max((rate_plan + scan_rate) / self._vmax)))
        out = np.clip(q + self._corr_q + self.scan_scale * blk.scan_q[j], self._lo, self._hi)
        return [float(x) for x in out]

    def _new_want(self, blk: _Block, j: int, utc: float) -> None:
        """A new block: the step of the wanted correction at ``utc`` (the new block's against the
        previous one's there) becomes a ramp, sized so that its peak rate, acceleration and jerk fit in
        what the plan, the scan and the running ramps leave of ``RATE_SHARE`` of each limit over the block."""
        old = self._want_blk
        self._want_blk = blk
        if old is None:
            before = self._corr_q if self._corr_q is not None else np.zeros(self.mount.n_axes)
        else:
            before = np.array([np.interp(utc, old.t, old.want[:, i]) for i in range(old.want.shape[1])])
        delta = blk.want[j] - before
        if not np.any(np.abs(delta) > 1e-9):
            return
        s = max(self.scan_scale, float(np.max(blk.scale[j:])))
        running = sum((r.peaks() for r in self._ramps if utc < r.t0 + r.dur_s), np.zeros((3, self.mount.n_axes)))
        own = (np.abs(blk.rate[j:]), np.abs(blk.accel[j:]), np.abs(blk.jerk[j:]))
        dur = 1e-3
        for k, lim in enumerate((self._vmax, self._amax, self._jmax)):
            room = RATE_SHARE * lim - np.max(own[k] + s * blk.scan_bound[k, j:], axis=0) - running[k]
            d = np.abs(delta)
            need = d > 1e-9
            if np.any(need & (room <= 0)):
                dur = RAMP_MAX_S
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                t_k = np.where(need, (_S_PEAK[k] * d / np.maximum(room, 1e-12)) ** (1.0 / (k + 1)), 0.0)
            dur = max(dur, float(np.max(t_k)))
        self._ramps.append(_Ramp(utc, delta, min(dur, RAMP_MAX_S)))
        self._slew_end = max(self._slew_end, utc + min(dur, RAMP_MAX_S))
        self.ramps_made += 1

    def error_deg(self, t_s: float, q_deg: Sequence[float]) -> float:
        """A read-back's error against the satellite as the estimator believes it (the beam at the
        joints plus the estimated bias, against the tracking centre); NaN open loop (the session then
        scores against the plan's line of sight, as without an aim)."""
        if self.kind == "none" or self.tracker is None:
            return math.nan
        utc = self.epoch + float(t_s)
        q = np.asarray(q_deg, float)[None] + self._bias()
        blk = self._blk
        if blk is not None and blk.t[0] <= utc <= blk.t[-1]:
            j = int(np.clip(np.searchsorted(blk.t, utc), 1, blk.t.size - 1))
            w = (utc - blk.t[j - 1]) / max(blk.t[j] - blk.t[j - 1], 1e-9)
            c = (1.0 - w) * blk.centre[j - 1] + w * blk.centre[j]
            centre = (c / np.linalg.norm(c))[None]
        else:
            centre = self.centre_direction(np.array([utc]))
        return float(pointing_error_deg(self.mount.forward(q), centre)[0])

    def observe(self, t_s: float, q_deg: Sequence[float]) -> None:
        """A read-back at plan time ``t_s``; once every ``update_s``: the update posted (``_post``)."""
        utc = self.epoch + float(t_s)
        if self._held:                  # (a caller without the sent() hook: the update posted a row ago runs now)
            self.sent()
        with self._rb_lock:
            if self._rb_t and utc <= self._rb_t[-1]:
                return
            self._rb_t.append(utc)
            self._rb_q.append(np.asarray(q_deg, float)[:self.mount.n_axes].copy())
            if len(self._rb_t) > 4000:                 # the last few minutes are plenty for the interpolation
                del self._rb_t[:1000], self._rb_q[:1000]
        if utc - self._last_update >= self.update_s - 1e-9:
            self._last_update = utc
            self._post(utc)

    # ---- the update off the loop's thread -------------------------------------------------------
    def _post(self, utc: float) -> None:
        """The update due at ``utc``, with the corrections' next block made after it (``_refresh``), held
        until the row's command is on the wire (``sent``): then handed to the worker when ``threaded``
        (the loop goes on sending with the last block, and takes the new one at its first command after
        the worker has made it: the update, 7-20 ms of CPU, 5x that on a loaded host, no longer delays a
        command), else done there. On a ``LockstepClock`` the worker is a member of the clock: time
        stands still while it computes, so a rehearsal's commands take the new block at the same row as
        inline, whatever the host's load."""
        self._job_utc = utc
        self._held = True           # run when this row's command is on the wire (``sent``), or at the next read-back
        if not self.threaded:
            return
        if self._worker_error is not None:
            raise RuntimeError(f"the closed loop's update failed: {self._worker_error!r}") from self._worker_error
        if self._worker is None:
            from .clocks import attach_to
            self._worker = attach_to(self.clock, threading.Thread(target=self._work, name="closed-loop update",
                                                                  daemon=True))
            self._worker.start()

    def sent(self) -> None:
        """The session's command is on the wire: an update posted before it (at the row's read-back) starts
        now, on the worker (threaded) or here, so that it delays neither that command nor, taking the
        CPU, its write; either way the next command is the first to take the new block."""
        if self._held:
            self._held = False
            if self.threaded:
                self._job.set()
            else:
                self._refresh(self._job_utc)

    def _work(self) -> None:
        from .clocks import wait_on
        while not self._stopping:
            if not wait_on(self.clock, self._job, 3600.0):
                continue
            self._job.clear()
            if self._stopping:
                return
            try:
                self._refresh(self._job_utc)
            except BaseException as exc:          # said by the loop at its next update
                self._worker_error = exc
                return

    def _refresh(self, utc: float) -> None:
        """The update, then (if it moved the estimate) the block of the corrections about ``utc`` made
        and published in one assignment: a command reads ``_blk`` once."""
        with self._lock:
            if self.update(utc):
                self._blk = self._make_block(utc)

    def _stop_worker(self) -> None:
        w = self._worker
        if w is not None:
            self._stopping = True
            self._job.set()
            if w is not threading.current_thread():
                w.join(10.0)
            self._worker = None

    # ---- the update -----------------------------------------------------------------------------
    def update(self, now: float) -> bool:
        """The source read, the estimator updated; True when the estimate (or the search) may have moved,
        so the corrections' block is to be made again."""
        got = self.source.samples(self._since)
        if len(got):
            self._since = float(got.time_s[-1])
            if self._silent_said:
                self._silent_said = False
                self.say(f"signal {self.source.url}: samples again at t={now - self.epoch:.1f} s")
            self._pending.append(got)
        elif now > self.pass_.aos_s + self.silent_after_s and self.source.silent_for_s(now) > self.silent_after_s \
                and not self._silent_said:
            self._silent_said = True
            held = ("the last good estimate is kept, the commands keep its correction"
                    if self.tracker is not None and self.tracker.updates else
                    "there has been no estimate yet (no samples in the pass): the commands stay on the plan")
            self.say(f"signal {self.source.url}: silent for {self.source.silent_for_s(now):.1f} s at "
                     f"t={now - self.epoch:.1f} s (AOS + {now - self.pass_.aos_s:.0f} s): {held}")
        if not self._pending:
            if self._in_pass(now):
                self._row(now, "no samples")
            return False
        smp = Samples(np.concatenate([s.time_s for s in self._pending]),
                      np.concatenate([s.power_db for s in self._pending]))
        with self._rb_lock:
            last_rb = self._rb_t[-1]
        use = smp.time_s <= last_rb + 1e-9
        keep = ~use
        self._pending = [Samples(smp.time_s[keep], smp.power_db[keep])] if keep.any() else []
        smp = Samples(smp.time_s[use], smp.power_db[use])
        if self.floor_dbw is None:
            pre = smp.time_s < self.pass_.aos_s - 1.0
            if pre.any():
                self._pre_aos.append(smp.power_db[pre])
            if sum(a.size for a in self._pre_aos) >= FLOOR_MIN_SAMPLES and now >= self.pass_.aos_s - 1.0:
                p = np.concatenate(self._pre_aos)
                # the median of the exponential noise readings is ln 2 of their mean: robust to a
                # carrier in some of them (a satellite ahead of its elements rises before the plan's AOS)
                floor = 10.0 * math.log10(float(np.median(10.0 ** (p / 10.0))) / math.log(2.0))
                self.floor_dbw, self.floor_shift_db = self.budget_floor_dbw, self.budget_floor_dbw - floor
                self.say(f"signal {self.source.url}: noise floor {floor:.2f} dB from {p.size} samples before AOS; "
                         f"readings shifted by {self.floor_shift_db:+.2f} dB onto the budget's floor "
                         f"{self.budget_floor_dbw:.2f} dBW")
            elif now >= self.pass_.aos_s - 1.0:
                self.floor_dbw = self.budget_floor_dbw
                self.say(f"signal {self.source.url}: fewer than {FLOOR_MIN_SAMPLES} samples before AOS: the noise "
                         f"floor is taken as the budget's, {self.budget_floor_dbw:.2f} dBW (readings in dBW)")
            else:
                return False
        if self.floor_shift_db:
            smp = Samples(smp.time_s, smp.power_db + self.floor_shift_db)
        smp = Samples(smp.time_s[smp.time_s >= self.pass_.aos_s - 5.0], smp.power_db[smp.time_s >= self.pass_.aos_s
                                                                                      - 5.0])
        if not len(smp) or self.kind == "none":
            if self._in_pass(now):
                self._row(now, "")
            return False
        self._ensure_tracker()
        assert self.tracker is not None
        q = self._pointing(smp.time_s)
        if self._searching(now, smp):
            self._row(now, f"search tau {self._search.tau_s:+.2f} s" if self._search is not None else self.search_note)
            return True
        self.tracker.update(smp, q)
        self._row(now, "")
        return True

    def _searching(self, now: float, smp: Samples) -> bool:
        """The acquisition search (see the module docstring): True while it holds the loop."""
        ukf = self.tracker
        if self._searched or not isinstance(ukf, SignalUKF):
            return False
        if ukf.level_acquired:
            self._searched = True
            return False
        if self._search is None:
            # search_after_s from AOS; a loop joined mid-pass (the proxy's drive of a pass identified under
            # way) first gives the level fit search_after_s from its first command, unless the beam plainly
            # misses: no carrier in the batch, or a fit refused for a level at the side-lobe floor
            if now < self.pass_.aos_s + self.search_after_s:
                return False
            joined = self._first_cmd if math.isfinite(self._first_cmd) else now
            if now < joined + self.search_after_s and ukf.side_lobe_fits <= self._refused_before and \
                    detect(smp.power_db, ukf.noise_floor_dbw, self.rate_hz)[0]:
                return False
            self._search = AlongTrackSearch(limit_s=3.0 * float(math.sqrt(ukf.P[0, 0])))
            self._search.started_s = self._search.point_start_s = now
            self._search.step_s = self._step_s(now)
            self.say(f"acquisition: no level fit {now - self.pass_.aos_s:.0f} s after AOS (the beam misses the "
                     f"satellite): searching along track over +-{self._search.limit_s:.1f} s (the prior's 3 sigma) "
                     f"in steps of {self._search.step_s:.2f} s (half a beamwidth), {self._search.dwell_s:g} s each")
            return True
        s = self._search
        # measured once the centre has slewed there (the ramp's end) and half a dwell has passed; a long
        # slew (the raster's +nd -> -nd) lengthens the dwell so that half of it is still measured
        half = max(s.point_start_s + 0.5 * s.dwell_s, self._slew_end)
        late = smp.time_s >= half
        if late.any():
            present, _ = detect(smp.power_db[late], ukf.noise_floor_dbw, self.rate_hz)
            if present:
                p0 = self.geometry(smp.time_s[late]).p0_dbw
                lin = 10.0 ** (smp.power_db[late] / 10.0) - 10.0 ** (ukf.noise_floor_dbw / 10.0)
                carrier = np.where(lin > 0, 10.0 * np.log10(np.maximum(lin, 1e-300)), -np.inf)
                s.found.append((s.tau_s, float(np.mean(np.maximum(carrier - p0, -200.0)))))
        if now < max(s.point_start_s + s.dwell_s, self._slew_end + 0.5 * s.dwell_s) - 1e-9:
            return True
        # next offset
        s.k += 1
        s.step_s = self._step_s(now)
        nxt = s.offset(s.k, s.step_s)
        if abs(nxt) > s.limit_s + 1e-9 and abs(s.offset(s.k + 1, s.step_s)) > s.limit_s + 1e-9:
            s.sweeps += 1
            if s.found:
                tau, level = max(s.found, key=lambda f: f[1])
                ukf.x[0] = tau
                ukf.P[0, :] = ukf.P[:, 0] = 0.0
                ukf.P[0, 0] = s.step_s ** 2
                ukf._pending.clear()
                return self._end_search(f"acquisition: found at along-track {tau:+.2f} s after "
                                        f"{now - s.started_s:.0f} s of search ({s.sweeps} sweep(s), {len(s.found)} "
                                        f"offsets with a carrier); the filter takes over from there", True)
            if s.sweeps >= SEARCH_SWEEPS:          # no carrier anywhere: back on the prediction, no false lock
                return self._end_search(f"acquisition: no carrier in {s.sweeps} sweeps over +-{s.limit_s:.1f} s "
                                        f"({now - s.started_s:.0f} s): back on the prediction (the filter's prior); "
                                        f"the filter locks if a carrier comes into the beam", False)
            s.k, s.found = 0, []
            nxt = 0.0
        elif abs(nxt) > s.limit_s + 1e-9:
            s.k += 1
            nxt = s.offset(s.k, s.step_s)
        s.tau_s = nxt
        s.point_start_s = now
        return True


    def _end_search(self, note: str, found: bool) -> bool:
        """The acquisition search ends (found, or given up): said once, never started again."""
        self.search_note = note
        self.say(note)
        self._search = None
        self._searched = True
        return found
    def _step_s(self, now: float) -> float:
        g = self.geometry(np.array([now]))
        rate = float(np.degrees(np.linalg.norm(g.u_dot[0])))          # deg of line of sight per s of tau
        return float(np.clip(0.5 * self.link.beamwidth_deg / max(rate, 1e-6), 0.1, 10.0))

    # ---- the record -------------------------------------------------------------------------------
    def _row(self, now: float, note: str) -> None:
        est = self.tracker.estimate() if self.tracker is not None else None
        conv = False
        if isinstance(self.tracker, SignalUKF) and est is not None:
            if self._conv is None:
                self._conv = Convergence(self.tracker)
            self.not_converged_why = self._conv.check(est, searching=self._search is not None)
            conv = not self.not_converged_why
            if conv and not math.isfinite(self.converged_s):
                self.converged_s = now
            elif not conv:
                self.converged_s = math.nan
        self.rows += 1
        if self.corrections_file is None:
            return
        if self._csv is None:          # opened with its first row (a start refused later leaves no file)
            self._open_corrections()

        def f(x: float, fmt: str = ".9g") -> str:         # planner.corrections reads every value as a number
            return format(float(x), fmt)
        if est is not None and isinstance(self.tracker, SignalUKF):
            x, s = est.state, est.sigma
            vals = [f(x[0]), f(s[0]), f(x[2]), f(s[2]), f(x[4]), f(s[4]), f(x[5]), f(s[5]), f(x[6])]
            extra = [f(s[6]), f(est.pointing_sigma_deg)]
        else:
            vals, extra = [f(math.nan)] * 9, [f(math.nan)] * 2
        present = est.signal_present if est is not None else False
        cn0 = est.cn0_dbhz if est is not None else math.nan
        note = note or (est.note if est is not None and isinstance(self.tracker, StepTrack) else "")
        if self.kind == "filter" and not note and bool(self._paused_mask(np.array([now - self.epoch]))[0]):
            note = "scan paused (the plan leaves no margin)"
        self._csv.writerow([orbit.isoformat(now, 3), f"{now - self.epoch:.3f}", *vals, int(conv), *extra,
                            int(bool(present)), f(cn0, ".4g"), note])
        self._fh.flush()

    def _open_corrections(self) -> None:
        assert self.corrections_file is not None
        self._fh = open(self.corrections_file, "x", newline="")
        a, b = self.mount.axis_names[-2:]
        sat = self.pass_.satellite
        for key, value in (("norad_id", sat.norad_id), ("satellite", sat.name.strip()),
                           ("elements_epoch", sat.epoch_iso), ("aos", orbit.isoformat(self.pass_.aos_s, 3)),
                           ("mount", f"{self.mount.name or self.mount.type} (bias1 = {a}, bias2 = {b})"),
                           ("estimator", {"filter": "unscented Kalman filter", "step": "step-track",
                                          "none": "none (open loop)"}[self.kind]),
                           ("source", self.source.url)):
            self._fh.write(f"# {key} = {value}\n")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(correction_columns(self.mount))

    def close(self) -> None:
        self._stop_worker()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.source.close()

    def final_line(self) -> str:
        """The offsets with 1 sigma, the convergence time, and the along-track offset for the next plan."""
        with self._lock:               # (not while the worker updates)
            return self._final_line()

    def _final_line(self) -> str:
        where = f" ({self.corrections_file})" if self.corrections_file is not None else ""
        if self.kind == "none":
            return f"closed loop: open loop, no estimate{where}"
        if self.tracker is None:
            return (f"closed loop ({'filter' if self.kind == 'filter' else 'step-track'}): no estimate (no samples "
                    f"in the pass reached it before the run ended){where}")
        if isinstance(self.tracker, StepTrack):
            return (f"closed loop (step-track): {self.tracker.estimate().note}; step-track estimates no orbit offset"
                    f"{where}")
        e = self.tracker.estimate()
        if not self.tracker.updates:
            return (f"closed loop (filter): no signal locked ({self.tracker.updates} updates): the estimate is the "
                    f"prior, along track {e.value('time_offset_s'):+.3f} ± {e.sigma_of('time_offset_s'):.3f} s; "
                    f"no correction was made beyond it{where}")
        a, b = self.mount.axis_names[-2:]
        tau = e.value("time_offset_s")
        sat = f"{self.pass_.satellite.name.strip()} (NORAD {self.pass_.satellite.norad_id})"
        if math.isfinite(self.converged_s):
            conv = (f"converged {self.converged_s - self.pass_.aos_s:.1f} s after AOS (pointing sigma <= "
                    f"{CONVERGED_SIGMA_DEG:g} deg, <= {CONVERGED_PASS_SIGMA_DEG:.3f} deg over the rest of the pass, "
                    f"stable {CONVERGED_HOLD_S:g} s, from then on); the next plan of {sat}: plan-pass --time-offset "
                    f"{tau:+.3f}")
        else:
            conv = (f"not converged at the end ({self.not_converged_why}): no time offset offered for the next plan "
                    f"(an unconverged along-track estimate would move it off rather than on)")
        return (f"closed loop (filter): along track {tau:+.3f} ± {e.sigma_of('time_offset_s'):.3f} s, cross track "
                f"{e.value('cross_track_km'):+.3f} ± {e.sigma_of('cross_track_km'):.3f} km, bias {a} "
                f"{e.value('bias1_deg'):+.4f} ± {e.sigma_of('bias1_deg'):.4f} deg, {b} {e.value('bias2_deg'):+.4f} ± "
                f"{e.sigma_of('bias2_deg'):.4f} deg, level {e.value('level_db'):+.2f} ± {e.sigma_of('level_db'):.2f} dB;"
                f" {conv}{where}")


def open_closed_loop(url: str, table: SetpointTable, *, link: Link | str = "fersat-x", tracker: str = "filter",
                     clock: Any = None, corrections: Path | None = None, say: Callable[[str], None] | None = None,
                     age_days: float | None = None, pass_: Pass | None = None, source: SignalSource | None = None,
                     **kw: Any) -> ClosedLoop:
    """The aim for ``track-pass --signal URL``: the plan's pass from its sidecar, the source opened
    (``sim://`` given the read-backs as the dish's position), the prior for the elements' age
    (``age_days``, default from the pass). ``source``: one already open (the proxy's udp:// source,
    bound once for its life) instead of opening ``url``. Raises the source's SignalError (a
    malformed URL) or a ValueError (a sidecar without the pass) before anything moves."""
    ln = LINK_PRESETS[link] if isinstance(link, str) else link
    p = pass_ or pass_from_metadata(table.metadata)
    # sim://'s dish position: the read-backs, once the ClosedLoop holds them (it sets source.pointing)
    src = source if source is not None else open_signal(url, clock=clock, pass_=p, mount=table.mount, link=ln,
                                                        pointing=lambda t: np.empty((0, 2)))
    prior = None
    if age_days is not None:
        prior = prior_for_age(age_days, speed_km_s=orbital_speed_km_s(p))
    try:
        aim = ClosedLoop(p, table, ln, src, tracker=tracker, prior=prior, corrections=corrections, say=say,
                         clock=clock, **kw)
    except BaseException:
        src.close()
        raise
    return aim


__all__ = ["ClosedLoop", "AlongTrackSearch", "TRACKERS", "CONVERGED_SIGMA_DEG", "correction_columns",
           "corrections_path", "pass_from_metadata", "open_closed_loop", "element_age_days", "FileSignal",
           "UdpSignal"]
