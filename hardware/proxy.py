"""A rotctld-compatible proxy: Gpredict, the SatNOGS client or ``rotctl -m 2`` connect to it as
to Hamlib's rotctld; it stands in front of the real rotator and gives their passes this
project's plans.

* Every ``P az el`` is matched against the predicted az/el of every satellite in the elements
  over the station (``hardware.identify``); ``--satellite`` names it instead. Until a pass is
  identified, commands are passed through as a plain rotctld would, with the mount's travel
  checked (``RPRT -1`` outside; nothing is sent).
* Once identified, the pass is planned and driven by a live session
  (``hardware.session.TrackSession``: its checks, then its phases). Before AOS, with time to
  pre-position, that is the whole pass's plan (``planner.plan_pass``; passes about to start are
  planned ahead), pre-positioned for AOS. Otherwise (identified under way, a switch of satellite,
  a dish too far from the plan's start) the session is given the plan itself and starts from the
  dish's measured, moving state: the live side's one recovery path (``hardware.recovery``: a
  ``planner.replan`` of the plan at hand from that state, spliced in at once), which it also
  takes after every fault of the run; each recovery is logged as it happens (``recovered``).
  The client's further ``P`` are acknowledged and checked against the pass's track
  (``hardware.identify``: ahead or behind in time, so Gpredict's leading targets stay on it): two
  in a row off it end the drive (the client switched satellite or points by hand) and
  identification starts again; a session stopped as "not following" is run again from the
  measured state, ``max_replans`` times.
* With the station's refraction on (a station file's ``refraction``, ``orbit.refraction``) the
  plans point at the apparent line of sight, while a client's az/el are geometric, as Gpredict
  and SatNOGS compute them: identification compares them with geometric predictions, a
  passed-through ``P`` is raised to its apparent elevation before it goes to the rotator, and
  ``p`` answers the read-back's geometric elevation, so the client sees its own target again.
* ``p`` answers the real read-back, mapped to az/el through the mount's forward kinematics;
  ``S`` stops (and ends the drive), ``K`` parks, ``\\dump_state`` reports the travel in az/el
  terms. One client controls; others are served read-only (``RPRT -9`` to motion commands) until
  the controlling client leaves or is silent (no line at all, ``p`` included) for
  ``idle_timeout_s`` (``--idle-timeout``), when the next to send a motion command takes control.
  A controller that disconnects mid-pass leaves the pass to finish (``stop_on_disconnect``: stop).
* Every connection and decision goes to a flushed log (``ProxyLog``); each session also writes
  the live loop's CSV log next to it.
* With ``signal`` (``--signal URL``, ``hardware.proxy_signal``) each drive gets its own closed loop
  (the session's ``aim``): its corrections file beside its track log, its final line logged at its end.

``hardware.service.serve(config)`` runs it as ``track-pass --serve`` does (its config, signals and elements).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Sequence, TextIO, TypeVar

import numpy as np

import orbit
from orbit.elements import printable   # one piece of code for it: the satellites' names are made printable there
from planner.errors import LimitError, SolverError
from planner.mounts import Mount
from planner.plan import Plan, PlanOptions, plan_pass
from planner.setpoints import SetpointTable

from .errors import ConnectionLostError, RotatorError
from .checks import Refused
from .clocks import Clock, RealClock, attach_to, link_timer, wait_on
from .drivers import Rotator, RotatorInfo
from .closed_loop import ClosedLoop
from .identify import ClientCommand, Identification, PassIdentifier, client_aos
from .proxy_signal import ProxySignal, SignalError
from .recovery import table_from_plan
from .report import TrackResult, next_free_log, wrapped_deg
from .session import (EXIT_NOT_ARRIVED, EXIT_NOT_FOLLOWING, EXIT_NOT_TRACKED, Checked, Phase, StatusCallback, TrackOptions,
                      TrackSession)
from .rotctl_protocol import (RIG_EINVAL, RIG_EIO, RIG_ENAVAIL, Backend, Peer, RotctlError, Session,
                              Travel)

T = TypeVar("T")

UNIX_J2000_S = 946_728_000.0


# ---- clocks -----------------------------------------------------------------------------------

class Preempted(Exception):
    """The drive was ended from outside (client stop, switch, drift, disconnect, shutdown)."""


class _PreemptibleClock:
    """The proxy's clock as the live loop sees it: a sleep ends at once, raising Preempted, when
    the drive is preempted."""

    def __init__(self, base: Clock, event: threading.Event) -> None:
        self.base = base
        self.event = event

    def now(self) -> float:
        return self.base.now()

    def sleep(self, dt: float) -> None:
        if self.event.is_set():
            raise Preempted()
        if dt > 0 and wait_on(self.base, self.event, dt):
            raise Preempted()


# ---- log ----------------------------------------------------------------------------------------

RATE_LIMITED = ("absorbed", "pass-through", "refused", "error")   # per-command events: a line a minute at most
# the console's level of each event through the logger (track-pass -q keeps WARNING and above)
_WARNINGS = ("drive-refused", "accept", "idle", "reload", "end-drive", "switch")
_ERRORS = ("drive-failed", "plan-failed")
_console = logging.getLogger("hardware.proxy")
RATE_WINDOW_S = 60.0
MAX_KINDS = 16           # kinds of rate-limited line counted apart (beyond: one count per event)
# what differs between repeats: quoted text (a repr, its escapes too), numbers
_REPEATS = re.compile(r"'(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\"|[-+]?\d+(?:\.\d+)?")


class ProxyLog:
    """One line per connection and decision, flushed at once: rehearsal UTC, event, text.

    Every line is escaped (``printable``). The per-command events (``RATE_LIMITED``) are written at
    most once a minute (clock seconds) for each kind of line (the text with its quoted parts and
    numbers left out): the first of a minute is written, the rest counted, and the count goes on
    the next one written ("[41 more absorbed lines like it since ... not written]") or, at close,
    on a line of its own. ``events`` (``of``) keeps every event in memory, the last
    ``MAX_EVENTS``. A log file that cannot be written is said once on the console, which goes on."""

    MAX_EVENTS = 20000

    def __init__(self, path: Path | None, clock: Clock, echo: TextIO | None = None, *,
                 console: logging.Logger | None = None) -> None:
        self.path = Path(path) if path else None
        self.clock = clock
        self.echo = echo              # a stream: each line printed there as well ("track-pass: ...")
        self.console = console        # or a logger: each line at its event's level (-v/-q apply)
        self.events: deque[tuple[float, str, str]] = deque(maxlen=self.MAX_EVENTS)
        self._lock = threading.Lock()
        self._fh: TextIO | None = None
        self._windows: dict[tuple[str, str], list[float]] = {}     # (event, kind) -> [window start, not written]
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", buffering=1)

    def __call__(self, event: str, text: str) -> None:
        event, text = printable(event), printable(text)
        with self._lock:
            t = self.clock.now()          # read under the lock: the lines are written in the order of their times
            self.events.append((t, event, text))
            if event in RATE_LIMITED:
                key = (event, _REPEATS.sub("#", text)[:80])
                if len(self._windows) > MAX_KINDS and key not in self._windows:
                    key = (event, "")             # too many kinds of line: one count for the event
                w = self._windows.get(key)
                if w is not None and t < w[0] + RATE_WINDOW_S:
                    w[1] += 1
                    return
                if w is not None and w[1]:
                    text += f" [{w[1]} more {event} lines like it since {orbit.isoformat(w[0], 0)} not written]"
                self._windows[key] = [t, 0]
            self._write(t, event, text)

    def _write(self, t: float, event: str, text: str) -> None:
        line = f"{orbit.isoformat(t, 3)} {event:<12} {text}"
        if self._fh is not None:
            try:
                self._fh.write(line + "\n")
                self._fh.flush()
            except OSError as exc:
                self._fh = None
                self._say(logging.ERROR, f"cannot write the log {self.path}: {exc.strerror or exc}; logging on the "
                                         f"console only from now on")
        self._say(logging.ERROR if event in _ERRORS else logging.WARNING if event in _WARNINGS else logging.INFO,
                  line)

    def _say(self, level: int, text: str) -> None:
        if self.echo is not None:
            print(f"track-pass: {text}", file=self.echo, flush=True)
        if self.console is not None:
            self.console.log(level, "%s", text)

    def of(self, event: str) -> list[str]:
        with self._lock:
            return [text for _, e, text in self.events if e == event]

    def close(self) -> None:
        with self._lock:
            for (event, _), (t0, n) in self._windows.items():
                if n:
                    self._write(self.clock.now(), event, f"[{n} more {event} lines like it since "
                                                         f"{orbit.isoformat(t0, 0)} not written]")
            self._windows.clear()
            if self._fh is not None:
                try:
                    self._fh.close()
                except OSError:
                    pass
                self._fh = None


# ---- the rotator, shared by the sessions and the drive ------------------------------------------

class RotatorLink:
    """The rotator behind one lock (sessions and the drive thread share it), remembering the last
    read-back. Everything else is the driver's (``min_interval_s``, ``t``, ``reconnect`` ...).

    A call that loses the connection (``ConnectionLostError``) marks the link lost and starts
    reconnecting beside the callers, with the backoff of ``track-pass`` (``TrackOptions.backoff_s``,
    clock seconds); after that gives up, every later call tries once more before it is made (a
    client's next command reconnects; so does any call made while it is lost). ``on_event(kind,
    text)`` is told of each loss and reconnect."""

    def __init__(self, rotator: Rotator, *, backoff_s: tuple[float, ...] | None = None, clock: Clock | None = None,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        self._rot = rotator
        self._lock = threading.RLock()
        self.last_q: list[float] | None = None
        self.last_t = -math.inf
        self.backoff_s = tuple(TrackOptions().backoff_s if backoff_s is None else backoff_s)
        self.clock: Clock = clock or RealClock()
        self.on_event = on_event or (lambda kind, text: None)
        self.lost: str | None = None              # why the connection is down; None while it is up
        self._closed = threading.Event()
        self._backoff: threading.Thread | None = None

    def __getattr__(self, name: str) -> object:
        return getattr(self._rot, name)

    def _do(self, fn: Callable[..., T], *args: object) -> T:
        with self._lock:
            if self.lost is not None:
                self._reconnect_once("a command")
            try:
                return fn(*args)
            except ConnectionLostError as exc:
                self._mark_lost(exc)
                raise

    def _mark_lost(self, exc: Exception) -> None:
        if self.lost is not None:
            return
        self.lost = str(exc)
        waits = ", ".join(f"{w:g}" for w in self.backoff_s)
        self.on_event("link", f"lost the rotator: {exc}; reconnecting after {waits} s")
        self._backoff = attach_to(self.clock, threading.Thread(target=self._reconnect_with_backoff, daemon=True,
                                                               name="proxy-reconnect"))
        self._backoff.start()

    def _reconnect_with_backoff(self) -> None:
        for k, wait in enumerate(self.backoff_s):
            if wait_on(self.clock, self._closed, wait):
                return
            with self._lock:
                if self.lost is None:             # a caller (the drive's session) reconnected it meanwhile
                    return
                try:
                    self._rot_reconnect()
                except ConnectionLostError:
                    continue
                self.lost = None
            self.on_event("link", f"reconnected to the rotator (attempt {k + 1})")
            return
        self.on_event("link", f"the rotator is still unreachable after {len(self.backoff_s)} attempts "
                              f"({sum(self.backoff_s):g} s): {self.lost}; trying again on every command")

    def _rot_reconnect(self) -> None:
        """The driver's own reconnect (rotctld's); a driver without one raises AttributeError."""
        if not hasattr(self._rot, "reconnect"):
            raise AttributeError(f"{type(self._rot).__name__!r} object has no attribute 'reconnect'")
        self._rot.reconnect()

    def _reconnect_once(self, why: str) -> None:
        try:
            self._rot_reconnect()
        except ConnectionLostError as exc:
            raise ConnectionLostError(f"the rotator is unreachable ({exc}); lost earlier: {self.lost}") from None
        self.lost = None
        self.on_event("link", f"reconnected to the rotator (on {why})")

    def set_position(self, q_deg: Sequence[float]) -> None:
        self._do(self._rot.set_position, q_deg)

    def read_joints(self, q_hint: Sequence[float] | None = None) -> list[float]:
        q = self._do(self._rot.read_joints, q_hint)
        self.last_q, self.last_t = list(q), link_timer(self.clock)()
        return q

    def stop(self) -> None:
        self._do(self._rot.stop)

    def park(self) -> None:
        self._do(self._rot.park)

    def close(self) -> None:
        self.halt()
        with self._lock:
            self._rot.close()

    def halt(self) -> None:
        """No more reconnecting beside the callers (shutdown)."""
        self._closed.set()

    def describe(self) -> RotatorInfo:
        return self._do(self._rot.describe)

    def reconnect(self) -> None:
        """The session's reconnect (its own backoff): a no-op when the link is up again."""
        with self._lock:
            if self.lost is None and self._backoff is not None:
                return
            self._reconnect_once("the drive's retry")


class _GatedLink:
    """The link as one drive sees it: once the drive is preempted, nothing more it sends reaches
    the rotator (the check is made under the link's lock, so a client's S that took the lock
    after preempting is never followed by a stale setpoint)."""

    def __init__(self, link: RotatorLink, preempt: threading.Event) -> None:
        self._link = link
        self._preempt = preempt

    def __getattr__(self, name: str) -> object:
        return getattr(self._link, name)

    def _gated(self, fn: Callable[..., T], *args: object) -> T:
        with self._link._lock:
            if self._preempt.is_set():
                raise Preempted()
            return fn(*args)

    def set_position(self, q_deg: Sequence[float]) -> None:
        self._gated(self._link.set_position, q_deg)

    def read_joints(self, q_hint: Sequence[float] | None = None) -> list[float]:
        return self._gated(self._link.read_joints, q_hint)

    def stop(self) -> None:
        self._gated(self._link.stop)

    def park(self) -> None:
        self._gated(self._link.park)

    def describe(self) -> RotatorInfo:
        return self._gated(self._link.describe)

    def reconnect(self) -> None:
        self._gated(self._link.reconnect)


def rotator_travel(rotator: RotatorLink | Rotator) -> Travel | None:
    """The travel the rotator reports in az/el fields (``describe()``: rotctld's ``\\dump_state``,
    a serial controller's known model), or None when it takes the mount's joints or does not say."""
    info = rotator.describe()
    if info.fields != "azel" or info.travel_deg is None:
        return None
    (lo_az, hi_az), (lo_el, hi_el) = info.travel_deg
    return Travel(lo_az, hi_az, lo_el, hi_el)


# ---- mount geometry in the client's terms -------------------------------------------------------

def azel_of(mount: Mount, q_deg: Sequence[float]) -> tuple[float, float]:
    """Where the joints point, as the client's (azimuth 0..360, elevation). For an AZ/EL mount
    without a flip the joint azimuth is returned as it is (as rotctld does)."""
    q = np.asarray(q_deg, float)[:mount.n_axes]
    if mount.type == "azel" and q[1] <= 90.0 and not mount.beam_offset_deg and mount.pointing_model is None:
        return float(q[0]), float(q[1])
    b = mount.forward(q[None, :])[0]
    return (float(np.degrees(np.arctan2(b[0], b[1])) % 360.0),
            float(np.degrees(np.arcsin(np.clip(b[2], -1.0, 1.0)))))


def joints_for(mount: Mount, az_deg: float, el_deg: float, q_now: Sequence[float] | None = None) -> list[float]:
    """Joint angles that point at (az, el), as a plain rotctld in front of this mount would send
    them: AZ/EL unchanged; X/Y and AZ/X/Y, and an AZ/EL mount with a pointing model, by inverse
    kinematics (the branch inside the travel, the turntable where it is). LimitError when no
    branch fits the travel."""
    if mount.type == "azel" and mount.pointing_model is None:
        q = [float(az_deg), float(el_deg)]
        _check(mount, q, az_deg, el_deg)
        return q
    u = orbit.frames.enu_from_azimuth_elevation(np.array([az_deg]), np.array([el_deg]))
    turntable = None
    if mount.type == "azxy":
        ax = mount.axes[0]
        turntable = float(q_now[0]) if q_now is not None else min(max(0.0, ax.min_deg), ax.max_deg)
    first: LimitError | None = None
    for branch in ("normal", "flip"):
        q = [float(x) for x in mount.inverse(u, branch, turntable)[0]]
        if mount.type == "azel":        # the whole turn of the azimuth inside the travel, nearest the client's
            ax = mount.axes[0]
            turns = [k for k in range(-2, 3) if ax.min_deg <= q[0] + 360.0 * k <= ax.max_deg] or [0]
            q[0] += 360.0 * min(turns, key=lambda k: abs(q[0] + 360.0 * k - az_deg))
        try:
            _check(mount, q, az_deg, el_deg)
            return q
        except LimitError as exc:
            first = first or exc
    assert first is not None           # both branches were tried, each raised
    raise first


def _check(mount: Mount, q: Sequence[float], az_deg: float, el_deg: float) -> None:
    for value, ax in zip(q, mount.axes):
        if not (math.isfinite(value) and ax.min_deg - 1e-9 <= value <= ax.max_deg + 1e-9):
            raise LimitError(f"az {az_deg:g}, el {el_deg:g} deg needs {ax.name} = {value:.3f} deg, outside the "
                             f"travel {ax.min_deg:g}..{ax.max_deg:g} deg; not sent", axis=ax.name, value_deg=value)


def travel_in_azel(mount: Mount, rotator_travel: Travel | None = None) -> Travel:
    """The travel as ``\\dump_state`` reports it to an az/el client."""
    if mount.type == "azel":
        az, el = mount.axes
        lo_az, hi_az = az.min_deg, az.max_deg
        lo_el, hi_el = max(el.min_deg, -90.0), min(el.max_deg, 90.0)
        if rotator_travel is not None and not mount.protocol_axes:
            lo_az, hi_az = max(lo_az, rotator_travel.min_az_deg), min(hi_az, rotator_travel.max_az_deg)
            lo_el, hi_el = max(lo_el, rotator_travel.min_el_deg), min(hi_el, rotator_travel.max_el_deg)
        return Travel(lo_az, hi_az, lo_el, hi_el, model=2)
    # X/Y, AZ/X/Y: every azimuth, in any of the conventions clients use (0..360, -180..180,
    # 0..450); elevation from the lowest reachable at some azimuth (the bounding box: a client
    # that checks limits itself, as rotctl -m 2 does, must not refuse a reachable direction; the
    # unreachable ones inside it are refused by the proxy, with RPRT -1)
    lowest = 90.0
    for el in np.arange(-10.0, 90.01, 0.5):
        if any(_reachable(mount, az, el) for az in np.arange(0.0, 360.0, 5.0)):
            lowest = float(el)
            break
    return Travel(-180.0, 540.0, lowest, 90.0, model=2)


def _reachable(mount: Mount, az_deg: float, el_deg: float) -> bool:
    try:
        joints_for(mount, az_deg, el_deg)
        return True
    except LimitError:
        return False


# ---- the proxy ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Consistency:
    """``Proxy._consistent``'s answer: truthy when the command follows the pass; ``text`` says how
    near it is (its residual to the track and where), for the log."""
    ok: bool
    text: str

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class ProxyOptions:
    satellite: str | None = None              # name or NORAD number: skip identification
    identify: bool = True                     # False: a plain rotctld (pass-through only), the baseline
    preplan: bool = True                      # plan the passes about to start before the client asks
    stop_on_disconnect: bool = False
    max_residual_deg: float = 1.0             # identification threshold: a command's residual to the track
    mismatches_to_switch: int = 2             # commands in a row off the tracked pass that end its drive
    max_replans: int = 3                      # a session stopped as not following is planned again this often
    idle_timeout_s: float = 60.0              # a controller silent this long (clock s) loses control to the next

    readback_max_age_s: float = 0.3           # a 'p' older than this asks the rotator
    plan_options: PlanOptions = field(default_factory=PlanOptions)
    # a drive's session: an outage of the rotator is survived (it goes on reconnecting until LOS,
    # the time without read-backs counted as unknown in the finished line), as a proxy left running must
    track_options: TrackOptions = field(default_factory=lambda: TrackOptions(reconnect_until_los=True))

    def __post_init__(self) -> None:
        if not (math.isfinite(self.idle_timeout_s) and self.idle_timeout_s > 0):
            raise ValueError(f"idle_timeout_s = {self.idle_timeout_s!r}: expected a finite number of seconds > 0")


# a reconfigure's (identifier, the --satellite in its elements, options), applied when no drive is on
_Elements = tuple[PassIdentifier, orbit.Satellite | None, ProxyOptions]


class Proxy(Backend):
    """The controller behind the sessions (the rotctld backend) and the drive thread."""

    def __init__(self, rotator: Rotator | RotatorLink, mount: Mount, satellites: Iterable[orbit.Satellite],
                 station: orbit.Station, *, clock: Clock, log: ProxyLog, options: ProxyOptions | None = None,
                 track_dir: Path | None = None, dut1_s: float = 0.0, signal: ProxySignal | None = None) -> None:
        if getattr(mount, "controller", None) is not None:
            raise ValueError(f"mount {mount.name!r} has an on-off controller ([controller] kind = \"on-off\"): "
                             f"the proxy streams 10 Hz setpoints, which would start and stop its motors all the "
                             f"time; plan a command schedule with plan-pass and run it with track-pass instead")
        self.opt = options or ProxyOptions()
        self.link = rotator if isinstance(rotator, RotatorLink) else \
            RotatorLink(rotator, backoff_s=self.opt.track_options.backoff_s, clock=clock, on_event=log)
        try:
            info = self.link.describe()
        except RotatorError as exc:
            raise RotatorError(f"cannot ask the rotator what it is: {exc}") from None
        if info.fields == "azel" and mount.type != "azel" and not mount.protocol_axes:
            raise ValueError(f"the mount is {mount.type} ({mount.name!r}) but {info.description} takes azimuth and "
                             f"elevation: give the mount's [protocol] table (which joint goes in which field) in its "
                             f"TOML, as for track-pass")
        self.mount = mount
        self.clock = clock
        self.log = log
        self.track_dir = Path(track_dir) if track_dir else None
        self.signal = signal                      # --signal: a closed loop per drive (hardware.proxy_signal)
        self._aims: dict[int, ClosedLoop] = {}    # each drive's loop, by its generation (its thread's)
        self._dut1_s = dut1_s
        self.identifier, self.named = self._identifier_for(satellites, station, self.opt)
        self._pending: _Elements | None = None        # (identifier, named, options) of a reconfigure, until idle
        self.rotator_travel = rotator_travel(self.link)
        self.travel = travel_in_azel(mount, self.rotator_travel)
        self.state = "pass-through"
        self.current: Identification | None = None
        self.results: list[tuple[Identification, TrackResult]] = []
        self._lock = threading.RLock()
        self._generation = 0
        self._preempt = threading.Event()
        self._drive_thread: threading.Thread | None = None
        self._mismatches = 0
        self._replans = 0
        self._passing = False                     # planning with no plan at hand: the client's commands go through
        self._owed_error: int | None = None       # RPRT code the client is told once, after a drive failed
        self._session: TrackSession | None = None
        self._table: SetpointTable | None = None
        self.controller: Session | None = None    # the controlling Session
        self._heard_s = 0.0                       # clock time of the controller's last line (or of its connect)
        self._spoke = False                       # the controller has sent a line since it took control
        self._plans: dict[tuple[int | None, float], Plan] = {}     # (NORAD, AOS s) -> Plan
        self._refused: set[tuple[int | None, int]] = set()    # passes the live session refused: passed through
        self._closing = threading.Event()
        self._shutdown_exit: int | None = None     # a drive cut by the proxy's own stop: its signal's code
        self._preplanner: threading.Thread | None = None
        self._start_preplanner()

    def _identifier_for(self, satellites: Iterable[orbit.Satellite], station: orbit.Station,
                        options: ProxyOptions) -> tuple[PassIdentifier, orbit.Satellite | None]:
        """The identifier of these elements over the station, and the ``--satellite`` in them
        (KeyError when it is not)."""
        identifier = PassIdentifier(satellites, station, max_residual_deg=options.max_residual_deg,
                                    dut1_s=self._dut1_s)
        named = None
        if options.satellite is not None:
            key = str(options.satellite).strip().lower()
            hits = [s for s in identifier.satellites
                    if (key.isdigit() and s.norad_id == int(key)) or s.name.strip().lower() == key]
            if not hits:
                raise KeyError(f"--satellite {options.satellite!r} is not in the elements")
            named = hits[0]
        return identifier, named

    def _start_preplanner(self) -> None:
        """The pre-planning thread, unless it runs (or pre-planning is off, or the elements are too many)."""
        if self._preplanner is not None and self._preplanner.is_alive():
            return
        if self.opt.preplan and self.opt.identify and (self.named is not None
                                 or len(self.identifier.satellites) <= self.identifier.pre_aos_max_satellites):
            self._preplanner = attach_to(self.clock, threading.Thread(target=self._preplan, daemon=True,
                                                                      name="proxy-preplan"))
            self._preplanner.start()

    def reconfigure(self, satellites: Iterable[orbit.Satellite], station: orbit.Station, options: ProxyOptions) -> str:
        """Serve other elements, station or options (a reload, a refresh): checked now (KeyError,
        ValueError as at start; the proxy keeps what it has), applied at once when no pass is being
        driven, else when its drive ends (it keeps the elements it was planned with). What was done,
        for the log."""
        identifier, named = self._identifier_for(satellites, station, options)
        with self._lock:
            self._pending = (identifier, named, options)
            if self.state in ("planning", "tracking") and self.current is not None:
                return (f"applied when the drive of {self.current.satellite.name.strip()} ends (it keeps the "
                        f"elements it was planned with)")
            self._apply_pending()
        return "applied"

    def _apply_pending(self) -> None:
        """A reconfigure's elements, station and options in place (under the lock, no drive on)."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        self.identifier, self.named, self.opt = pending
        self._plans.clear()                       # plans of the elements replaced
        if self.state not in ("planning", "tracking"):
            self._start_preplanner()

    # -- sessions --------------------------------------------------------------------------------
    def session_for(self, peer: Peer, n_open: int) -> Session:
        with self._lock:
            who = f"{peer[0]}:{peer[1]}"
            if self.controller is None:
                s = Session(self, strict=True, on_event=lambda k, t: self.log(k, f"{who}: {t}"))
                self.controller = s
                self._heard_s, self._spoke = self.clock.now(), False
                self.log("connect", f"client {who} controls the rotator")
            else:
                s = Session(self, strict=True, read_only=True, on_event=lambda k, t: self.log(k, f"{who}: {t}"))
                self.log("connect", f"client {who} served read-only (another client controls the rotator)")
            s.peer = who
            return s

    def heard(self, session: Session) -> None:
        if session is self.controller:
            with self._lock:
                self._heard_s, self._spoke = self.clock.now(), True

    def claim(self, session: Session) -> bool:
        """A read-only client's motion command once no client controls, or the controller has been
        silent for ``idle_timeout_s``: it takes control (the silent one is served read-only)."""
        with self._lock:
            now = self.clock.now()
            if self.controller is not None:
                silent_s = now - self._heard_s
                if silent_s < self.opt.idle_timeout_s:
                    return False
                old = self.controller
                old.read_only = True
                self.log("idle", f"client {old.peer} loses control after {silent_s:.1f} s silent ("
                                 + ("its last line at " if self._spoke else "nothing sent since it connected at ")
                                 + f"{orbit.isoformat(self._heard_s, 1)}; --idle-timeout "
                                   f"{self.opt.idle_timeout_s:g} s): served read-only from now on")
                why = f"{old.peer} was silent"
            else:
                why = "the controlling client left"
            self.controller = session
            self._heard_s, self._spoke = now, True
            self.log("connect", f"client {session.peer} now controls the rotator ({why})")
            return True

    def on_disconnect(self, peer: Peer, session: Session) -> None:
        with self._lock:
            if session is not self.controller:
                self.log("disconnect", f"read-only client {session.peer} left")
                return
            self.controller = None
            if self._closing.is_set():           # the proxy's own stop closed the connection
                self.log("disconnect", f"controller {session.peer} disconnected: the proxy is stopping")
            elif self.state in ("planning", "tracking"):
                if self.opt.stop_on_disconnect:
                    self.log("disconnect", f"controller {session.peer} left mid-pass: stopping "
                                           f"(--stop-on-disconnect)")
                    self._end_drive("controller disconnected")
                    self._safe(self.link.stop, "stop")
                else:
                    self.log("disconnect", f"controller {session.peer} left mid-pass: finishing the pass of "
                                           f"{self._tracked().satellite.name.strip()}")
            else:
                self.log("disconnect", f"controller {session.peer} left")

    # -- the protocol backend ----------------------------------------------------------------------
    def set_pos(self, az_deg: float, el_deg: float) -> None:
        t = self.clock.now()
        cmd = ClientCommand(t, float(az_deg), float(el_deg))
        if not self.travel.contains(az_deg, el_deg):
            raise RotctlError(RIG_EINVAL, f"outside the travel in az/el "    # logged once, with the peer
                                          f"{self.travel.min_az_deg:g}..{self.travel.max_az_deg:g} / "
                                          f"{self.travel.min_el_deg:g}..{self.travel.max_el_deg:g} deg; not sent")
        with self._lock:
            if self._pending is not None and self.state not in ("planning", "tracking"):
                self._apply_pending()
                self.log("reload", "the reloaded elements and options are in use now (the drive has ended)")
            fit = self._consistent(cmd) if self.state in ("planning", "tracking") else None
            on_pass = bool(fit)
            if fit is not None and on_pass:
                self._mismatches = 0
                self.identifier.add(cmd)
                passing = self._passing
                if not passing:
                    self.log("absorbed", f"P {az_deg:.2f} {el_deg:.2f}: on the "
                                         f"{self._tracked().satellite.name.strip()} "
                                         f"pass ({fit.text}; {self.state}); the plan drives the rotator")
        if on_pass:
            if passing:                   # no plan at hand yet: the client's commands drive meanwhile
                self._pass_through(az_deg, el_deg, planning=True)
            return
        with self._lock:
            if self.state in ("planning", "tracking"):
                assert fit is not None        # only set_pos starts a drive, and the controller's come one at a time
                self._mismatches += 1
                if self._mismatches < self.opt.mismatches_to_switch:
                    self.identifier.add(cmd)
                    self.log("absorbed", f"P {az_deg:.2f} {el_deg:.2f}: off the "
                                         f"{self._tracked().satellite.name.strip()} pass ({fit.text}, more than "
                                         f"{self.opt.max_residual_deg:g} deg; {self._mismatches} in a row)")
                    return
                self.log("switch", f"{self._mismatches} commands in a row off the "
                                   f"{self._tracked().satellite.name.strip()} pass "
                                   f"(the last P {az_deg:.2f} {el_deg:.2f}: "
                                   f"{fit.text}, more than {self.opt.max_residual_deg:g} deg): ending its drive, "
                                   f"identifying again")
                keep = list(self.identifier.commands)[-(self._mismatches - 1):] if self._mismatches > 1 else []
                self._end_drive("client switched")
                self.identifier.clear()
                for c in keep:
                    self.identifier.commands.append(c)
            ident = self.identifier.add(cmd) if self.opt.identify else None
            if ident is None and self.opt.identify and self.named is not None:
                ident = self.identifier.named(self.named, t)
            if ident is not None and self.named is not None and ident.satellite is not self.named:
                ident = self.identifier.named(self.named, t)      # --satellite overrides the match
            start = ident is not None and self.state == "pass-through" and self._key(ident.pass_) not in self._refused
            try:
                self._pass_through(az_deg, el_deg, planning=start)
            finally:                      # then the drive (which stops the rotator to plan from its read-back)
                if start and ident is not None:
                    self._start(ident)

    def _consistent(self, cmd: ClientCommand) -> "Consistency":
        """Does the command follow the pass being driven: is it on or near the pass's track (ahead
        of or behind the satellite in time, ``PassIdentifier.fit``), within ``max_residual_deg``?
        (Always, when --satellite names it; before AOS, a command at the horizon when it is at the
        client's AOS azimuth.) Truthy when it does; ``text`` says by how much, for the log."""
        current = self._tracked()
        if self.named is not None and current.satellite is self.named:
            return Consistency(True, "named by --satellite")
        p = current.pass_
        aos_s, aos_az = client_aos(p)                 # the client's AOS: geometric (as p's when no refraction)
        if cmd.t_s < aos_s and cmd.elevation_deg <= self.identifier.horizon_deg:
            d = abs(float(wrapped_deg(aos_az - cmd.azimuth_deg)))
            return Consistency(d <= self.identifier.aos_azimuth_deg, f"{d:.2f} deg from its AOS azimuth")
        if cmd.t_s > p.los_s:
            return Consistency(False, "after its LOS")
        fit = self.identifier.fit(current.satellite, cmd)
        return Consistency(fit.residual_deg <= self.opt.max_residual_deg, fit.describe())

    def _pass_through(self, az_deg: float, el_deg: float, planning: bool = False) -> None:
        station = self.identifier.station
        el_to = float(station.apparent_elevation_deg(el_deg))          # the client's el is geometric
        try:
            q = joints_for(self.mount, az_deg, el_to, self.link.last_q)
        except LimitError as exc:
            raise RotctlError(RIG_EINVAL, str(exc)) from None
        try:
            self.link.set_position(q)
        except LimitError as exc:
            raise RotctlError(RIG_EINVAL, str(exc)) from None
        except RotatorError as exc:
            self.log("error", f"P {az_deg:g} {el_deg:g}: the rotator failed: {exc}")
            raise RotctlError(RIG_EIO) from None
        bent = (f" (apparent elevation {el_to:.2f}: refraction {station.refraction.model})"
                if station.refraction.on else "")
        self.log("pass-through", f"P {az_deg:.2f} {el_deg:.2f}{bent} -> joints {_fmt_q(q)}"
                                 + (" (planning)" if planning or self.state == "planning" else ""))

    def get_pos(self) -> tuple[float, float]:
        q = self.link.last_q
        if q is None or link_timer(self.clock)() - self.link.last_t > self.opt.readback_max_age_s:
            try:
                q = self.link.read_joints(q)
            except RotatorError as exc:
                self.log("error", f"p: no read-back from the rotator: {exc}")
                raise RotctlError(RIG_EIO) from None
        az, el = azel_of(self.mount, q)
        return az, float(self.identifier.station.geometric_elevation_deg(el))   # the client thinks geometrically

    def stop(self) -> None:
        with self._lock:
            self.log("stop", "client S: ending any drive, stopping the rotator")
            self._end_drive("client stop")
            self.identifier.clear()
        self._call(self.link.stop, "stop")

    def park(self) -> None:
        with self._lock:
            self.log("park", "client K: ending any drive, parking the rotator")
            self._end_drive("client park")
            self.identifier.clear()
        if getattr(self.link, "can_park", None) is False:      # GS-232B, Rot2Prog: no park of their own
            self.log("error", f"park: {getattr(self.link, 'name', 'the rotator')} has no park command of its own")
            raise RotctlError(RIG_ENAVAIL, "the rotator has no park command of its own")
        self._call(self.link.park, "park")

    def move(self, direction: int, speed: int) -> None:
        raise RotctlError(RIG_ENAVAIL, "the proxy's rotator drivers have no move; use P")

    def get_info(self) -> str:
        """A one-line status short enough for Hamlib's client (netrotctl keeps 64 characters)."""
        with self._lock:
            if self.current is None or self.state == "pass-through":
                return "keyhole-planner proxy: pass-through"
            return f"keyhole-planner: {self.state} {self.current.satellite.name.strip()[:24]}"

    def dump_state(self) -> Travel:
        return self.travel

    def dump_caps(self) -> str:
        t = self.travel
        name = self.mount.name or self.mount.type
        return (f"Caps dump for model:\t2\nModel name:\t\tkeyhole-planner proxy ({name})\n"
                f"Rot type:\t\tAz-El\nMin Azimuth:\t\t{t.min_az_deg:.2f}\nMax Azimuth:\t\t{t.max_az_deg:.2f}\n"
                f"Min Elevation:\t\t{t.min_el_deg:.2f}\nMax Elevation:\t\t{t.max_el_deg:.2f}\n"
                f"Can Stop:\tY\nCan Park:\tY\n")

    def status(self) -> str:
        with self._lock:
            if self.current is None or self.state == "pass-through":
                return "pass-through (no pass identified)"
            return f"{self.state} {self.current.describe()}"

    # -- drive ---------------------------------------------------------------------------------------
    def _start(self, ident: Identification) -> None:
        self._end_drive("new identification")
        self.current = ident
        self._mismatches = 0
        self._replans = 0
        self.state = "planning"
        self.log("identified", ident.describe())
        self._generation += 1
        self._preempt = threading.Event()
        gen, ev = self._generation, self._preempt
        self._drive_thread = attach_to(self.clock, threading.Thread(target=self._drive_guarded, args=(ident, gen, ev),
                                                                    daemon=True, name="proxy-drive"))
        self._drive_thread.start()

    def _end_drive(self, why: str) -> None:
        if self.state in ("planning", "tracking"):
            self.log("end-drive", f"{why}: the drive of {self._tracked().satellite.name.strip()} ends")
        self._preempt.set()
        self._generation += 1
        self.state = "pass-through"

    def _tracked(self) -> Identification:
        """The pass being driven (set whenever the state is planning or tracking)."""
        assert self.current is not None, "no pass is being driven"
        return self.current

    @staticmethod
    def _key(pass_: orbit.Pass) -> tuple[int | None, int]:
        return pass_.satellite.norad_id, int(round(pass_.aos_s))

    def _cached_plan(self, pass_: orbit.Pass) -> Plan | None:
        """The whole pass's plan if it was already made (pre-planned), else None."""
        for (norad, aos), plan in list(self._plans.items()):
            if norad == pass_.satellite.norad_id and abs(aos - pass_.aos_s) < 1.0:
                return plan
        return None

    def _plan(self, pass_: orbit.Pass) -> tuple[Plan, float, str]:
        """The plan of ``pass_``: from the pre-planner's cache, else planned now (one plan at a time:
        the planner's compiled problems are shared). (plan, seconds it took, 'pre-planned' or '')."""
        with _PLAN_LOCK:
            for (norad, aos), plan in self._plans.items():
                if norad == pass_.satellite.norad_id and abs(aos - pass_.aos_s) < 1.0:
                    return plan, 0.0, "pre-planned"
            t0 = time.perf_counter()
            made = plan_pass(pass_, self.mount, self.opt.plan_options)
            assert isinstance(made, Plan), "an on-off mount's schedule (refused when the proxy was made)"
            self._plans[(pass_.satellite.norad_id, pass_.aos_s)] = made
            return made, time.perf_counter() - t0, ""

    def _preplan(self) -> None:
        """Plan the passes starting within the identifier's lead time ahead of the client (element
        sets of at most ``pre_aos_max_satellites``, or the --satellite), so a pass identified at its
        AOS is driven at once. Not while a pass is being tracked: a plan takes a second of CPU that
        the loop's 10 Hz timing needs."""
        while not self._closing.is_set():
            now = self.clock.now()
            identifier, named = self.identifier, self.named     # one set of elements a round (a reload swaps them)
            sats = [named] if named is not None else identifier.satellites
            age_d = min(abs(now - s.epoch_s) for s in sats) / 86400.0
            if age_d > 7.0:
                self.log("pre-planned", f"nothing: the elements are {age_d:.0f} days or more from now "
                                        f"(identification still works; plans are made when a pass is identified)")
                return
            try:
                if named is not None:
                    found = [p for p in [identifier.pass_at(named, now)] if p is not None]
                else:
                    found = identifier.passes_around(now)
                for p in found:
                    if self._closing.is_set():
                        return
                    if self.state in ("planning", "tracking"):
                        break                   # planning takes the CPU the loop's timing needs: not now
                    if abs(p.aos_s - p.satellite.epoch_s) > 7 * 86400.0:
                        continue                # stale elements: identification may still match, no pre-plan
                    if not (now - 1.0 <= p.aos_s <= now + identifier.lead_s) or p.starts_in_progress \
                            or p.ends_in_progress or any(k[0] == p.satellite.norad_id and abs(k[1] - p.aos_s) < 1.0
                                                         for k in self._plans):
                        continue
                    plan, took, _ = self._plan(p)
                    self.log("pre-planned", f"{p.satellite.name.strip()} AOS {orbit.isoformat(p.aos_s, 0)}: planned "
                                            f"worst error {plan.metrics()['max_error_deg']:.3f} deg ({took:.1f} s)")
            except (LimitError, ValueError) as exc:
                self.log("plan-failed", f"pre-planning: {exc}")
            wait_on(self.clock, self._closing, 30.0)

    def _drive(self, ident: Identification, gen: int, preempt: threading.Event) -> None:
        """Plan the pass and run it as a live session (``hardware.session``) with the plan at hand.

        The whole pass's plan (pre-planned, or planned now while the client's commands are passed
        through); before AOS, with time to pre-position, pre-positioned for it; otherwise (under
        way, a take-over, a switch of satellite, a dish too far from the plan's start) the session
        starts from the dish's measured, moving state: its one recovery path, a re-plan of the plan
        at hand from that state spliced in at once (``planner.replan``, tens of milliseconds), as
        after every fault of the run. A session stopped as not following (or not arrived) is run
        again, ``max_replans`` times."""
        name = ident.satellite.name.strip()
        options = replace(self.opt.track_options, late=True)
        whole = self._cached_plan(ident.pass_)
        if whole is None:                     # no plan at hand: the client's commands go through meanwhile
            self._passing = True
            try:
                whole, took, how = self._plan(ident.pass_)
            except (LimitError, ValueError, SolverError) as exc:
                self._drop_drive(gen, "plan-failed", f"{name}: {exc}; passing the client's commands through")
                return
            finally:
                self._passing = False
            self._log_planned(name, whole, took, how)
        else:
            self._log_planned(name, whole, 0.0, "pre-planned")
        lost: list[TrackResult] = []     # the sessions of this drive stopped before its last one
        aim = None                       # --signal: the drive's closed loop, kept over its sessions
        while True:
            with self._lock:
                if gen != self._generation or preempt.is_set():
                    return
                self.state = "tracking"
            table = table_from_plan(whole, None, self.link.last_q)
            track_log = self._track_log_path(ident)
            if self.signal is not None and aim is None:
                aim = self._loop_for(ident, table, track_log)
                if aim is not None:
                    self._aims[gen] = aim
            session = TrackSession(table, _GatedLink(self.link, preempt), track_log,
                                   clock=self.clock, options=options, status=self._status_cb(gen, preempt),
                                   plan=whole, aim=aim)
            self._table, self._session = table, session
            try:
                checked = session.check()
            except Refused as exc:
                with self._lock:
                    self._refused.add(self._key(ident.pass_))
                    self.log("drive-refused", f"{name}: {exc}; this pass is passed through from now on")
                    if gen == self._generation:
                        self.state = "pass-through"
                return
            except Preempted:
                return
            except RotatorError as exc:
                self._drop_drive(gen, "drive-failed", f"{name}: {exc}")
                return
            self.log("drive", f"{name}: " + self._drive_text(checked))
            try:
                res = self._run(session, preempt)
            except Preempted:
                if session.log is not None:
                    session.log.close()
                # a drive ended from outside (a stop, a switch, a disconnect, a take-over) still says
                # what it measured up to then
                res = session.ended_from_outside("the drive was ended before LOS (the line before says why)",
                                                 self._shutdown_exit or EXIT_NOT_TRACKED)
                if lost:
                    res = _with_earlier_sessions(res, lost)
                self.results.append((ident, res))
                self._log_finished(name, res, session)
                return                           # anything else: _drive_guarded stops the rotator, says so
            with self._lock:
                if gen != self._generation:
                    return
                if res.exit_code in (EXIT_NOT_FOLLOWING, EXIT_NOT_ARRIVED) and self._replans < self.opt.max_replans:
                    self._replans += 1
                    lost.append(res)
                    self.log("replan", f"{res.reason}: the session again from the measured state "
                                       f"({self._replans} of {self.opt.max_replans})")
                    continue
                if lost:
                    res = _with_earlier_sessions(res, lost)
                self.results.append((ident, res))
                self._log_finished(name, res, session)
                self.state = "pass-through"
                self.current = None
                self.identifier.clear()
                return

    def _log_finished(self, name: str, res: TrackResult, session: TrackSession) -> None:
        """A drive's last line: its exit code (track-pass's, as if it had run alone: EXIT_CODES), what it
        measured, its log."""
        self.log("finished", f"{name}: exit {res.exit_code}, {res.summary()}; log {session.log_path}")

    def _drive_guarded(self, ident: Identification, gen: int, preempt: threading.Event) -> None:
        """The drive thread's target: ``_drive``, with whatever it lets out caught (``_drive_failed``)."""
        try:
            self._drive(ident, gen, preempt)
        except Preempted:
            pass
        except Exception as exc:
            self._drive_failed(ident, gen, exc)
        finally:
            aim = self._aims.pop(gen, None)
            if aim is not None:              # the drive's closed loop: its final line, its log closed
                self.log("closed-loop", f"{ident.satellite.name.strip()}: {aim.final_line()}")
                aim.close()

    def _loop_for(self, ident: Identification, table: SetpointTable, track_log: Path) -> ClosedLoop | None:
        """The drive's closed loop (``--signal``), or None (said) when it cannot be made for this pass."""
        assert self.signal is not None
        name = ident.satellite.name.strip()
        try:
            return self.signal.loop_for(ident.pass_, table, track_log,
                                        say=lambda text: self.log("closed-loop", f"{name}: {text}"))
        except (SignalError, ValueError) as exc:
            self.log("closed-loop", f"{name}: no closed loop for this pass ({exc}): driven open loop")
            return None

    def _drive_failed(self, ident: Identification, gen: int, exc: BaseException) -> None:
        """A drive ended by an exception: unless a newer drive has begun, it is ended (nothing more
        of it reaches the rotator), the rotator stopped, the proxy back to pass-through and the
        controlling client owed ``RPRT -6`` on its next command; logged either way (event
        ``drive-failed``: what failed, and whether the stop reached the rotator)."""
        name = ident.satellite.name.strip()
        session = self._session
        if session is not None and session.log is not None:
            try:
                session.log.close()
            except OSError:
                pass
        with self._lock:
            current = gen == self._generation
            if current:
                self._preempt.set()
                self._generation += 1
                self.state = "pass-through"
                self._passing = False
                self._owed_error = RIG_EIO
        what = describe_failure(exc)
        if not current:
            self.log("drive-failed", f"{name}: {what} (a newer drive had begun: left to it)")
            return
        stopped = self.stop_rotator()
        self.log("drive-failed", f"{name}: {what}; {stopped}; passing the client's commands through (the client "
                                 f"is answered RPRT -{RIG_EIO} once, on its next command)")

    def owed_error(self, session: Session) -> int | None:
        """The error code owed to ``session`` (the controller, or any client while none controls)
        after a drive failed: given once, then forgotten."""
        with self._lock:
            if self._owed_error is None or (self.controller is not None and session is not self.controller):
                return None
            code, self._owed_error = self._owed_error, None
            return code

    def _drop_drive(self, gen: int, kind: str, text: str) -> None:
        """Log why the drive ends and, unless a newer drive has begun, pass the client's commands through."""
        with self._lock:
            self.log(kind, text)
            if gen == self._generation:
                self.state = "pass-through"

    def _log_planned(self, name: str, plan: Plan, took: float, how: str | None) -> None:
        self.log("planned", f"{name}: {plan.strategy.describe()}, planned worst error "
                            f"{plan.metrics()['max_error_deg']:.3f} deg, {len(plan.windows)} reshaped "
                            f"window(s), status {plan.status}, " + (how if how else f"{took:.1f} s to plan"))

    @staticmethod
    def _drive_text(checked: Checked) -> str:
        if checked.late:
            return (f"starting from the dish's measured state (the slew from "
                    f"({', '.join(f'{v:.1f}' for v in checked.start_joints_deg)}) deg to the plan's start needs "
                    f"{checked.slew_s:.1f} s, {max(checked.motion_start_utc_s - checked.now_utc_s, 0.0):.1f} s were "
                    f"left before motion at {orbit.isoformat(checked.motion_start_utc_s, 1)}): the plan at hand "
                    f"re-planned from it")
        return (f"pre-positioning at {orbit.isoformat(checked.preposition_utc_s, 1)} for motion at "
                f"{orbit.isoformat(checked.motion_start_utc_s, 1)}")

    def _run(self, session: TrackSession, preempt: threading.Event) -> TrackResult:
        """The session stepped until done, sleeping on the clock; Preempted (nothing more is sent)
        as soon as the drive is preempted."""
        clock = _PreemptibleClock(self.clock, preempt)
        said, name = 0, session.table.metadata.get("satellite", "").strip()
        while session.phase is not Phase.DONE:
            wait = session.due_utc_s() - self.clock.now()
            if wait > 0:
                clock.sleep(min(wait, 0.5))
                continue
            if preempt.is_set():
                raise Preempted()
            session.step()
            notes = session.result.notes
            for note in notes[said:]:        # each recovery as it happens
                if note.startswith(_RECOVERY_NOTES):
                    self.log("recovered", f"{name}: {note}")
            said = len(notes)
        if session.log is not None:
            session.log.close()
        return session.result

    def _track_log_path(self, ident: Identification) -> Path:
        """The drive's track CSV, created now under the next free number (exclusively: two proxies
        logging into one folder never choose the same); OSError (naming the path) if it cannot be."""
        base = self.track_dir or (self.log.path.parent if self.log.path else Path("."))
        stem = "".join(ch if ch.isalnum() else "-" for ch in ident.satellite.name.strip()).strip("-")
        aos = orbit.isoformat(ident.pass_.aos_s, 0).replace(":", "").replace("-", "")
        return next_free_log(base / f"proxy_{stem}_{aos}_1.track.csv", create=True,
                             numbered=lambda n: base / f"proxy_{stem}_{aos}_{n}.track.csv")

    def _status_cb(self, gen: int, preempt: threading.Event) -> StatusCallback:
        def status(t_rel: float, err: float, meas: Sequence[float]) -> None:
            if preempt.is_set() or gen != self._generation:
                raise Preempted()
        return status

    # -- helpers ---------------------------------------------------------------------------------
    def _call(self, fn: Callable[[], None], what: str) -> None:
        try:
            fn()
        except RotatorError as exc:
            self.log("error", f"{what}: the rotator failed: {exc}")
            raise RotctlError(RIG_EIO) from None

    def _safe(self, fn: Callable[[], None], what: str) -> None:
        try:
            fn()
        except RotatorError as exc:
            self.log("error", f"{what}: the rotator failed: {exc}")

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait (real seconds) for the current drive to finish; True if it did."""
        th = self._drive_thread
        if th is not None:
            th.join(timeout_s)
            return not th.is_alive()
        return True

    def stop_rotator(self) -> str:
        """Stop the rotator (reconnecting once first if the link was lost); what happened, for the log:
        "rotator stopped", or why it could not be."""
        try:
            self.link.stop()
        except RotatorError as exc:
            return f"the rotator could not be stopped: {exc}"
        return "rotator stopped"

    def stopping(self) -> None:
        """The proxy's stop has begun (before its server closes the clients' connections: a client
        cut off then is not said to have left mid-pass)."""
        self._closing.set()

    def shutdown(self, why: str = "proxy shutting down", drive_exit: int | None = None) -> None:
        """Stop: the drive under way ended (its result's exit code ``drive_exit`` when given, the
        proxy's Ctrl-C or SIGTERM, else 6: not tracked), the threads joined."""
        self._shutdown_exit = drive_exit
        self._closing.set()
        self.link.halt()
        with self._lock:
            self._end_drive(why)
        for th in (self._drive_thread, self._preplanner):
            if th is not None:
                th.join(5.0)


_PLAN_LOCK = threading.Lock()
_RECOVERY_NOTES = ("late start at", "fell behind", "reconnected at", "drifted")   # TrackSession._recover's notes


def describe_failure(exc: BaseException) -> str:
    """An exception as one log phrase: a file that could not be written names its path and the OS
    error; anything else its type and message."""
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"cannot write {exc.filename}: {exc.strerror or exc}"
    return f"{type(exc).__name__}: {exc}"


def _fmt_q(q: Iterable[float]) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in q) + ")"


def _with_earlier_sessions(res: TrackResult, earlier: list[TrackResult]) -> TrackResult:
    """The drive's result when sessions before its last one were stopped (not following, not
    arrived) and the drive went on from the measured state: the worst measured over all of them, the
    time above and unknown added, and never 'tracked' (a stop before LOS is never exit 0): the last
    session's own claim (from its landing) stays in the reason, after what the earlier ones lost."""
    from dataclasses import replace

    from .session import EXIT_NOT_TRACKED, EXIT_OK
    worst = max((r.max_measured_error_deg for r in [*earlier, res] if r.max_measured_error_deg == r.max_measured_error_deg),
                default=float("nan"))
    said = "; ".join(f"session {k + 1} stopped: {r.reason}" for k, r in enumerate(earlier))
    head = "not tracked: an earlier session of this drive was stopped" if res.exit_code == EXIT_OK else res.reason
    return replace(res, exit_code=EXIT_NOT_TRACKED if res.exit_code == EXIT_OK else res.exit_code, tracked=False,
                   reason=f"{head} ({said}); the last session: {res.reason}",
                   max_measured_error_deg=worst, joined_late_t_s=earlier[0].joined_late_t_s,   # measured from the first
                   seconds_above_tolerance_s=res.seconds_above_tolerance_s + sum(r.seconds_above_tolerance_s for r in earlier),
                   seconds_unknown_s=res.seconds_unknown_s + sum(r.seconds_unknown_s for r in earlier))
