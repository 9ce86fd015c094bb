"""Received-signal sources for closed-loop tracking: one interface, three URLs.

Every source answers ``samples(since_s)``: the power samples it has with a time after ``since_s``
(UTC seconds since J2000, the plan's clock), as a :class:`Samples` of arrays ``time_s`` and
``power_db``. It never blocks: a source with nothing new returns an empty Samples, and
``silent_for_s(now_s)`` / ``check_alive(now_s, max_silence_s)`` say how long it has been quiet (a
silent source is reported, never waited on). Opened by :func:`open_signal`:

* ``sim://?truth=FILE&bias=AZ,EL&cn0=DBHZ`` (the simulator's receiver, :class:`SimSignal`): the
  received power of ``hardware.link``'s budget along the pass, through the dish's Gaussian beam at the
  **true** pointing error (between where the dish really points and where the satellite really is),
  with the noise of a power meter at the pass's C/N0. Query keys, all optional:

  - ``truth=FILE``: elements of the "real" orbit (the same NORAD id is taken from the file; a file
    of one satellite is taken as it is); default the plan's own elements;
  - ``along=S``, ``cross=KM``: the truth displaced along the track by S seconds (ahead when
    positive) and across it by KM km (``orbit.OffsetPropagator``); default 0;
  - ``bias=AZ,EL``: a mount pointing bias in degrees on the two tracking joints (AZ/EL: azimuth and
    elevation; X/Y and AZ/X/Y: x and y): the dish is at the read-back angles plus the bias; default none;
  - ``cn0=DBHZ``: the boresight C/N0 at culmination (the pass's shortest range), the carrier then
    following the budget's range dependence; default the link budget's own;
  - ``rate=HZ`` (samples per second, default 50; one sample integrates 1 / rate s) and ``seed=N``
    (the noise, default 0).

  The power meter reads ``|sqrt(C) + n|^2`` with complex Gaussian noise ``n`` of power ``N0 / T``
  (``N0 = k T_sys``, ``T`` the integration time), in dBW: at a high C/N0 the reading scatters by
  ``4.34 sqrt(2 / (C/N0 T))`` dB about the carrier, with no carrier it is the noise floor
  ``10 log10(N0 / T)`` and its exponential scatter. Below the horizon (true elevation < 0) there is no carrier.

* ``udp://127.0.0.1:PORT`` (:class:`UdpSignal`): datagrams of text lines ``<time> <power dB>``,
  time as ISO 8601 UTC (``2023-07-04T16:50:00.25Z``) or Unix seconds (``1688489400.25``); power in
  any dB unit the meter has (the estimator fits its own level). Port 0 binds a free one
  (``source.port``). A minimal sender, one line a datagram, e.g. from a GNU Radio probe or an SDR
  power meter::

      import socket, time
      s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
      while True:
          power_db = read_power_db()          # your meter
          s.sendto(f"{time.time():.3f} {power_db:.2f}\\n".encode(), ("127.0.0.1", 5005))
          time.sleep(0.02)

  or from a shell: ``echo "$(date +%s.%N) -120.5" | nc -u -w0 127.0.0.1 5005``.

* ``file://PATH`` (:class:`FileSignal`): such lines from a file (blank lines and ``#`` comments
  skipped), replayed against the plan's clock: ``samples`` returns those whose time has come.

A malformed line in a file raises :class:`SignalFormatError` naming the source, the line number and
the text, and what was expected, when the file is opened (before anything moves); a malformed URL or
query, :class:`SignalURLError` likewise. A malformed datagram mid-pass (any sender can reach a UDP
port) is skipped, its good lines kept, and said (the first at once, then a count at most once a
minute, ``UdpSignal.on_malformed``): it never ends a pass.
"""

from __future__ import annotations

import logging
import math
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from orbit import OffsetPropagator, Propagator, load_elements, look_angles, propagator_for
from orbit.timescale import to_seconds
from planner.mounts import Mount, pointing_error_deg

from .clocks import RealClock
from .link import K_BOLTZMANN, Link

if TYPE_CHECKING:
    from orbit import LookAngles, Pass

_log = logging.getLogger(__name__)

UNIX_J2000_S = RealClock.UNIX_J2000_S
LINE_FORMAT = "'<ISO-8601 UTC or Unix seconds> <power dB>'"


class SignalError(RuntimeError):
    """A signal source that cannot be opened or read."""


class SignalURLError(SignalError, ValueError):
    """A --signal URL or query value that does not parse."""


class SignalFormatError(SignalError, ValueError):
    """A sample line that does not parse."""


class SignalSilentError(SignalError):
    """A source that has delivered nothing for longer than allowed."""


@dataclass(frozen=True)
class Samples:
    """Power samples: ``time_s`` (N,) UTC seconds since J2000, ``power_db`` (N,)."""

    time_s: np.ndarray
    power_db: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.size)

    @staticmethod
    def empty() -> "Samples":
        return Samples(np.empty(0), np.empty(0))


def parse_time_s(text: str) -> float:
    """A sample's time: Unix seconds (a plain number) or ISO 8601 UTC, to seconds since J2000."""
    try:
        return float(text) - UNIX_J2000_S
    except ValueError:
        pass
    return float(to_seconds(text)[0])


def parse_line(line: str, *, where: str) -> tuple[float, float] | None:
    """One ``<time> <power dB>`` line; None for a blank line or a comment. ``where`` names the line in
    the error (source and line number)."""
    text = line.split("#", 1)[0].strip()
    if not text:
        return None
    parts = text.split()
    if len(parts) != 2:
        raise SignalFormatError(f"{where}: {line.strip()!r} has {len(parts)} field(s), expected {LINE_FORMAT}")
    try:
        t = parse_time_s(parts[0])
    except (ValueError, TypeError) as exc:
        raise SignalFormatError(f"{where}: time {parts[0]!r} is neither Unix seconds nor ISO 8601 UTC ({exc}); "
                                f"expected {LINE_FORMAT}") from None
    try:
        p = float(parts[1])
    except ValueError:
        p = math.nan
    if not (math.isfinite(t) and math.isfinite(p)):
        bad = parts[0] if not math.isfinite(t) else parts[1]
        raise SignalFormatError(f"{where}: {bad!r} is not a finite number; expected {LINE_FORMAT}")
    return t, p


def pass_propagator(pass_: Pass) -> Propagator:
    """The propagator of a pass (its elements: the prediction), or a ValueError naming the satellite."""
    if pass_.propagator is None:
        raise ValueError(f"the pass of {pass_.satellite.label()} has no propagator (made by orbit.find_passes, "
                         f"a pass has one)")
    return pass_.propagator


class SignalSource:
    """The interface (see the module docstring): ``samples(since_s)``, ``silent_for_s(now_s)``,
    ``check_alive(now_s, max_silence_s)``, ``close()``."""

    url: str = ""

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self.opened_s = float(clock.now())
        self.last_sample_s: float | None = None

    def samples(self, since_s: float) -> Samples:
        raise NotImplementedError

    def _delivered(self, out: Samples) -> Samples:
        if len(out):
            last = float(out.time_s[-1])
            self.last_sample_s = last if self.last_sample_s is None else max(self.last_sample_s, last)
        return out

    def silent_for_s(self, now_s: float | None = None) -> float:
        """Seconds since the last sample delivered (since opening when none was)."""
        now = float(self.clock.now() if now_s is None else now_s)
        return now - (self.opened_s if self.last_sample_s is None else self.last_sample_s)

    def check_alive(self, now_s: float | None, max_silence_s: float) -> None:
        """Raise :class:`SignalSilentError` when the source has been quiet for more than ``max_silence_s``."""
        quiet = self.silent_for_s(now_s)
        if quiet > max_silence_s:
            what = "no sample since it was opened" if self.last_sample_s is None else "no sample"
            raise SignalSilentError(f"signal {self.url}: {what} for {quiet:.1f} s (more than {max_silence_s:g} s); "
                                    f"is the sender running and sending {LINE_FORMAT} lines?")

    def close(self) -> None:
        pass

    def __enter__(self) -> "SignalSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FileSignal(SignalSource):
    """``file://PATH``: the lines of a file, replayed against the clock (read and checked at open)."""

    def __init__(self, path: str | Path, clock: Any) -> None:
        super().__init__(clock)
        self.path = Path(path)
        self.url = f"file://{self.path}"
        if not self.path.is_file():
            raise SignalURLError(f"signal {self.url}: no such file (expected a file of {LINE_FORMAT} lines)")
        rows = []
        for k, line in enumerate(self.path.read_text().splitlines(), 1):
            got = parse_line(line, where=f"signal {self.url} line {k}")
            if got is not None:
                rows.append(got)
        if not rows:
            raise SignalFormatError(f"signal {self.url}: no sample lines, expected {LINE_FORMAT} lines")
        arr = np.array(rows, float)
        order = np.argsort(arr[:, 0], kind="stable")
        self._t, self._p = arr[order, 0], arr[order, 1]

    def samples(self, since_s: float) -> Samples:
        now = self.clock.now()
        lo = np.searchsorted(self._t, since_s, side="right")
        hi = np.searchsorted(self._t, now, side="right")
        return self._delivered(Samples(self._t[lo:hi].copy(), self._p[lo:hi].copy()))

    @property
    def span_s(self) -> tuple[float, float]:
        return float(self._t[0]), float(self._t[-1])


class UdpSignal(SignalSource):
    """``udp://HOST:PORT``: datagrams of sample lines, read without blocking. A malformed line is
    skipped and counted (``malformed``) and said to ``on_malformed`` (default: a warning in the log):
    the first at once, then at most one line a minute with the count."""

    SAY_EVERY_S = 60.0

    def __init__(self, host: str, port: int, clock: Any, on_malformed: Callable[[str], None] | None = None) -> None:
        super().__init__(clock)
        self.on_malformed: Callable[[str], None] = on_malformed or _log.warning
        self.malformed = 0
        self._malformed_said = 0
        self._malformed_said_s = -math.inf
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise SignalURLError(f"signal udp://{host}:{port}: cannot bind ({exc})") from None
        self._sock.setblocking(False)
        self.host, self.port = host, int(self._sock.getsockname()[1])
        self.url = f"udp://{host}:{self.port}"
        self._t: list[float] = []
        self._p: list[float] = []
        self.datagrams = 0

    def _drain(self) -> None:
        while True:
            try:
                data = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            self.datagrams += 1
            text = data.decode("utf-8", errors="replace")
            for line in text.splitlines():
                try:
                    got = parse_line(line, where=f"signal {self.url} datagram {self.datagrams}")
                except SignalFormatError as exc:
                    self._skipped(exc)
                    continue
                if got is not None:
                    self._t.append(got[0])
                    self._p.append(got[1])

    def _skipped(self, exc: SignalFormatError) -> None:
        self.malformed += 1
        now = float(self.clock.now())
        if self._malformed_said and now - self._malformed_said_s < self.SAY_EVERY_S:
            return
        more = self.malformed - self._malformed_said - 1
        since = f" ({more} more since the last said)" if self._malformed_said and more else ""
        self.on_malformed(f"{exc}: skipped, the pass goes on ({self.malformed} malformed line(s) so far{since}; "
                          f"said at most once a minute)")
        self._malformed_said, self._malformed_said_s = self.malformed, now

    def samples(self, since_s: float) -> Samples:
        """Everything received with a time after ``since_s`` (malformed lines skipped and said)."""
        self._drain()
        t, p = np.array(self._t, float), np.array(self._p, float)
        keep = t > since_s
        order = np.argsort(t[keep], kind="stable")
        out = Samples(t[keep][order], p[keep][order])
        # what was returned is dropped from the buffer (a later, older line is returned once too)
        self._t, self._p = [], []
        return self._delivered(out)

    def close(self) -> None:
        self._sock.close()


class SimSignal(SignalSource):
    """``sim://``: the simulator's receiver (see the module docstring).

    ``pass_``: the plan's pass (its station, its elements: the prediction); ``pointing(t_s)``: the
    dish's read-back joint angles (N, n_axes) at UTC times (N,), from the simulated rotator;
    ``truth``: the propagator of the real orbit (default the pass's own)."""

    def __init__(self, pass_: Pass, mount: Mount, link: Link, pointing: Callable[[np.ndarray], np.ndarray], clock: Any, *,
                 truth: Propagator | None = None, bias_deg: tuple[float, float] = (0.0, 0.0),
                 cn0_dbhz: float | None = None, rate_hz: float = 50.0, seed: int = 0, url: str = "sim://") -> None:
        super().__init__(clock)
        if not rate_hz > 0:
            raise SignalURLError(f"signal {url}: rate = {rate_hz!r}, expected samples per second > 0")
        self.url = url
        self.pass_ = pass_
        self.mount = mount
        self.link = link
        self.pointing = pointing
        self.truth = truth if truth is not None else pass_propagator(pass_)
        self.bias_deg = (float(bias_deg[0]), float(bias_deg[1]))
        self.rate_hz = float(rate_hz)
        self._rng = np.random.default_rng(seed)
        self.n0_dbw_hz = 10.0 * math.log10(K_BOLTZMANN * link.noise_temperature_k)
        self.noise_floor_dbw = self.n0_dbw_hz + 10.0 * math.log10(self.rate_hz)
        tca = look_angles(self.truth, pass_.station, np.array([pass_.tca_s]), pass_.dut1_s)
        self.link_cn0_dbhz = float(link.received_power_dbw(tca.range_km, 0.0)[0]) - self.n0_dbw_hz
        self.cn0_dbhz = self.link_cn0_dbhz if cn0_dbhz is None else float(cn0_dbhz)
        self.carrier_shift_db = self.cn0_dbhz - self.link_cn0_dbhz
        self._next_k: int | None = None

    def bias_joint_deg(self) -> np.ndarray:
        """The bias as a joint-angle offset (n_axes,): on the two tracking joints (the last two)."""
        b = np.zeros(self.mount.n_axes)
        b[-2:] = self.bias_deg
        return b

    def truth_look(self, t_s: np.ndarray) -> LookAngles:
        """Where the satellite really is (``orbit.LookAngles``) at UTC times."""
        return look_angles(self.truth, self.pass_.station, np.asarray(t_s, float), self.pass_.dut1_s)

    def true_error_deg(self, t_s: np.ndarray, q_deg: np.ndarray, look: LookAngles | None = None) -> np.ndarray:
        """The true pointing error (deg) of the dish at read-back angles ``q_deg`` (N, n_axes) (``look``:
        ``truth_look(t_s)`` when the caller has it)."""
        beam = self.mount.forward(np.atleast_2d(q_deg) + self.bias_joint_deg())
        return pointing_error_deg(beam, (self.truth_look(t_s) if look is None else look).los_enu)

    def carrier_dbw(self, t_s: np.ndarray, q_deg: np.ndarray) -> np.ndarray:
        """The carrier power (dBW, -inf below the horizon) through the beam at the true error."""
        la = self.truth_look(t_s)
        beam = self.mount.forward(np.atleast_2d(q_deg) + self.bias_joint_deg())
        err = pointing_error_deg(beam, la.los_enu)
        c = self.link.received_power_dbw(la.range_km, err) + self.carrier_shift_db
        return np.where(la.geometric_elevation_deg > 0.0, c, -np.inf)

    def power_at(self, t_s: np.ndarray, q_deg: np.ndarray) -> np.ndarray:
        """Power-meter readings (dBW) at UTC times with the dish at read-back angles ``q_deg``."""
        t = np.atleast_1d(np.asarray(t_s, float))
        c_w = 10.0 ** (self.carrier_dbw(t, q_deg) / 10.0)
        n_w = 10.0 ** (self.noise_floor_dbw / 10.0)
        noise = self._rng.normal(0.0, math.sqrt(n_w / 2.0), (t.size, 2))
        reading = (np.sqrt(c_w) + noise[:, 0]) ** 2 + noise[:, 1] ** 2
        return 10.0 * np.log10(reading)

    def samples(self, since_s: float) -> Samples:
        """The samples on the ``rate`` grid after ``since_s`` (and after opening) up to the clock's now."""
        now = float(self.clock.now())
        start = max(float(since_s), self.opened_s - 1.0 / self.rate_hz)
        k0 = int(math.floor(start * self.rate_hz)) + 1
        k1 = int(math.floor(now * self.rate_hz + 1e-9))
        if k1 < k0:
            return Samples.empty()
        t = np.arange(k0, k1 + 1, dtype=float) / self.rate_hz
        q = np.atleast_2d(np.asarray(self.pointing(t), float))
        return self._delivered(Samples(t, self.power_at(t, q)))


SIM_KEYS = ("truth", "along", "cross", "bias", "cn0", "rate", "seed")


def _number(url: str, key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise SignalURLError(f"signal {url}: {key}={text!r} is not a number")
    return v


def sim_options(url: str) -> dict:
    """The query of a ``sim://`` URL, checked: {truth, along_s, cross_km, bias_deg, cn0_dbhz, rate_hz, seed}."""
    parts = urlsplit(url)
    if parts.scheme != "sim" or parts.netloc or parts.path not in ("", "/"):
        raise SignalURLError(f"signal {url!r}: expected sim://?truth=FILE&bias=AZ,EL&cn0=DBHZ (all optional)")
    try:
        pairs = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise SignalURLError(f"signal {url}: query {parts.query!r} is not key=value pairs joined by &") from None
    out: dict = {"truth": None, "along_s": 0.0, "cross_km": 0.0, "bias_deg": (0.0, 0.0), "cn0_dbhz": None,
                 "rate_hz": 50.0, "seed": 0}
    seen = set()
    for key, value in pairs:
        if key not in SIM_KEYS:
            raise SignalURLError(f"signal {url}: unknown key {key!r}, expected one of {', '.join(SIM_KEYS)}")
        if key in seen:
            raise SignalURLError(f"signal {url}: {key} is given twice")
        seen.add(key)
        if key == "truth":
            if not value:
                raise SignalURLError(f"signal {url}: truth= needs an elements file")
            out["truth"] = value
        elif key == "bias":
            bits = value.split(",")
            if len(bits) != 2:
                raise SignalURLError(f"signal {url}: bias={value!r}, expected AZ,EL in degrees (two numbers)")
            out["bias_deg"] = (_number(url, "bias", bits[0]), _number(url, "bias", bits[1]))
        elif key == "seed":
            if not value.isdigit():
                raise SignalURLError(f"signal {url}: seed={value!r}, expected a whole number >= 0")
            out["seed"] = int(value)
        else:
            v = _number(url, key, value)
            if key == "rate" and not v > 0:
                raise SignalURLError(f"signal {url}: rate={value!r}, expected samples per second > 0")
            out[{"along": "along_s", "cross": "cross_km", "cn0": "cn0_dbhz", "rate": "rate_hz"}[key]] = v
    return out


def truth_propagator(pass_: Pass, options: dict) -> Propagator:
    """The real orbit of a ``sim://`` query: the truth file's elements of the plan's satellite (by
    its NORAD id) or the plan's own, displaced by ``along_s`` and ``cross_km``. A file that cannot be
    read, or holds no elements of that satellite (another satellite's are refused: flying them would
    score the plan against the wrong spacecraft), raises SignalURLError naming it."""
    base = pass_propagator(pass_)
    if options.get("truth"):
        path = options["truth"]
        try:
            cat = load_elements(path)
        except (OSError, ValueError) as exc:
            raise SignalURLError(f"signal truth={path}: {exc} (expected an elements file of the plan's satellite, "
                                 f"NORAD {pass_.satellite.norad_id})") from None
        sats = list(cat)
        same = [s for s in sats if s.norad_id == pass_.satellite.norad_id]
        if not same:
            names = ", ".join(f"{s.name.strip()} ({s.norad_id})" for s in sats[:3]) + (", ..." if len(sats) > 3 else "")
            raise SignalURLError(f"signal truth={path}: no elements of the plan's satellite "
                                 f"{pass_.satellite.name.strip()} (NORAD {pass_.satellite.norad_id}) among its "
                                 f"{len(sats)} set(s) ({names}); expected that satellite's elements (the 'real' "
                                 f"orbit of the same spacecraft)")
        base = propagator_for(same[0])
    if options.get("along_s") or options.get("cross_km"):
        base = OffsetPropagator(base, options.get("along_s", 0.0), options.get("cross_km", 0.0))
    return base


def truth_offset_text(pass_: Pass, truth: Propagator) -> str:
    """How far the truth is from the plan's elements at the pass's culmination: the angle between
    the two lines of sight (deg) and that angle over the line of sight's rate there (the along-track
    seconds it is worth). What a simulator run says first, so that a wrong truth shows at once."""
    t = np.array([pass_.tca_s - 0.5, pass_.tca_s, pass_.tca_s + 0.5])
    plan = look_angles(pass_propagator(pass_), pass_.station, t).los_enu
    real = look_angles(truth, pass_.station, t[1:2]).los_enu
    off_deg = float(pointing_error_deg(plan[1:2], real)[0])
    rate_deg_s = float(pointing_error_deg(plan[0:1], plan[2:3])[0])
    worth = f", about {off_deg / rate_deg_s:.1f} s of its motion" if rate_deg_s > 0 else ""
    return f"the truth is {off_deg:.3f} deg from the plan's line of sight at culmination{worth}"


def parse_signal_url(url: str) -> tuple[str, Any]:
    """A signal URL checked without opening anything: ("file", PATH), ("udp", (HOST, PORT)) or
    ("sim", its query's options, :func:`sim_options`); SignalURLError naming what is expected."""
    if not isinstance(url, str) or "://" not in url:
        raise SignalURLError(f"signal {url!r}: expected sim://..., udp://127.0.0.1:PORT or file://PATH")
    scheme = url.split("://", 1)[0].lower()
    if scheme == "file":
        path = url.split("://", 1)[1]
        if not path:
            raise SignalURLError(f"signal {url!r}: expected file://PATH")
        return scheme, path
    if scheme == "udp":
        parts = urlsplit(url)
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or parts.path not in ("", "/") or parts.query:
            raise SignalURLError(f"signal {url!r}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:5005; port 0 "
                                 f"picks a free one)")
        return scheme, (parts.hostname, port)
    if scheme == "sim":
        return scheme, sim_options(url)
    raise SignalURLError(f"signal {url!r}: scheme {scheme!r}, expected sim, udp or file")


def open_signal(url: str, *, clock: Any = None, pass_: Pass | None = None, mount: Mount | None = None, link: Link | None = None,
                pointing: Callable[[np.ndarray], np.ndarray] | None = None) -> SignalSource:
    """The source a ``--signal`` URL names (see the module docstring). ``sim://`` needs the pass, the
    mount, the link and the dish's read-back ``pointing``."""
    clock = clock or RealClock()
    scheme, where = parse_signal_url(url)
    if scheme == "file":
        return FileSignal(where, clock)
    if scheme == "udp":
        host, port = where
        return UdpSignal(host, port, clock)
    if scheme == "sim":
        opts = where
        missing = [n for n, v in (("pass_", pass_), ("mount", mount), ("link", link), ("pointing", pointing))
                   if v is None]
        if missing:
            raise SignalURLError(f"signal {url}: the simulator's receiver needs {', '.join(missing)}")
        assert pass_ is not None and mount is not None and link is not None and pointing is not None
        return SimSignal(pass_, mount, link, pointing, clock, truth=truth_propagator(pass_, opts),
                         bias_deg=opts["bias_deg"], cn0_dbhz=opts["cn0_dbhz"], rate_hz=opts["rate_hz"],
                         seed=opts["seed"], url=url)
    raise AssertionError(scheme)                  # (parse_signal_url knows no other)
