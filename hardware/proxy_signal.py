"""The closed loop in the proxy (``track-pass --serve --signal URL``, issue 24): one signal source
for the proxy's life, a :class:`hardware.closed_loop.ClosedLoop` for each drive.

What each URL means in the proxy:

* ``udp://HOST:PORT``: the port is bound once, when the proxy starts (a port that cannot be bound
  is refused before anything listens), and read for the proxy's whole life: a thread drains it
  every second between drives too, and the last ``KEEP_S`` of samples are kept, so the samples
  received before a pass's AOS are that pass's noise floor (``hardware.closed_loop``: the median of
  at least 50 before AOS) even when the pass is identified late. Each drive reads the same samples
  through its own view (:class:`SharedUdpSignal`); a drive's end does not close the port. A
  malformed datagram is logged (the ``error`` event, a line a minute) and skipped; it never ends a
  drive.
* ``sim://?...``: the simulator's receiver opened afresh for each drive, on that drive's pass (the
  truth file's satellite of that pass's NORAD id, or the pass's own elements, displaced by the
  query), the dish's position its read-backs: a rehearsal of the loop in the proxy.
* ``file://PATH``: the lines read and checked once, at start; each drive replays those whose time has
  come on the proxy's clock (a recording replayed with ``--now``).

Each drive gets its own loop: its own filter, its prior from that pass's elements' age (or
``--element-age`` for every pass), ``<stem>.corrections.csv`` beside its track log, the loop's
notes logged as ``closed-loop`` lines and its final line (:meth:`ClosedLoop.final_line`) at the
drive's end. A pass-through (no drive) never consults the signal: no estimate, no correction.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .clocks import attach_to, wait_on
from .closed_loop import TRACKERS, ClosedLoop, corrections_path, open_closed_loop
from .estimate import check_age_days
from .link import LINK_PRESETS
from .signal_source import (
    FileSignal,
    Samples,
    SignalError,
    SignalSource,
    SignalURLError,
    UdpSignal,
    open_signal,
    parse_signal_url,
    sim_options,
)

if TYPE_CHECKING:
    from orbit import Pass
    from planner.setpoints import SetpointTable

KEEP_S = 900.0          # clock seconds of udp samples kept between drives (a pass's noise floor; a pass is 10-15 min)
DRAIN_S = 1.0           # how often the udp port is drained between drives (clock seconds)


def check_signal(url: str, tracker: str | None = None, element_age_days: float | None = None) -> None:
    """The proxy's --signal, --tracker and --element-age checked without opening anything
    (SignalURLError / ValueError naming the value and what is expected)."""
    if tracker is not None and tracker not in TRACKERS:
        raise ValueError(f"tracker = {tracker!r}, expected one of {', '.join(TRACKERS)}")
    if element_age_days is not None:
        check_age_days(element_age_days, "element_age_days")
    parse_signal_url(url)


class SharedUdpSignal(SignalSource):
    """The proxy's one ``udp://`` source: drained into a buffer of the last ``keep_s`` (clock
    seconds), each drive's loop reading it through ``samples(since_s)``; ``close()`` (a drive's
    loop closing its source) leaves the port open, ``release()`` closes it. Malformed lines are
    skipped by the UdpSignal and said to ``on_error`` (its ``on_malformed``)."""

    def __init__(self, udp: UdpSignal, *, keep_s: float = KEEP_S,
                 on_error: Callable[[str], None] | None = None) -> None:
        super().__init__(udp.clock)
        self.udp = udp
        self.url = udp.url
        self.port = udp.port
        self.keep_s = float(keep_s)
        if on_error is not None:
            udp.on_malformed = on_error
        self._lock = threading.Lock()
        self._t: deque[np.ndarray] = deque()
        self._p: deque[np.ndarray] = deque()
        self.received = 0

    def drain(self) -> None:
        """What has arrived, into the buffer (malformed lines skipped and said by the UdpSignal)."""
        with self._lock:
            got = self.udp.samples(-math.inf)
            if len(got):
                self._t.append(got.time_s)
                self._p.append(got.power_db)
                self.received += len(got)
                self.last_sample_s = self.udp.last_sample_s
            floor = float(self.clock.now()) - self.keep_s
            while self._t and (not self._t[0].size or self._t[0][0] < floor):     # each batch is in time order
                k = int(np.searchsorted(self._t[0], floor))
                if k >= self._t[0].size:
                    self._t.popleft()
                    self._p.popleft()
                else:
                    self._t[0], self._p[0] = self._t[0][k:], self._p[0][k:]

    def samples(self, since_s: float) -> Samples:
        self.drain()
        with self._lock:
            if not self._t:
                return Samples.empty()
            t, p = np.concatenate(list(self._t)), np.concatenate(list(self._p))
        keep = t > since_s
        order = np.argsort(t[keep], kind="stable")
        return Samples(t[keep][order], p[keep][order])

    def close(self) -> None:
        """A drive's loop is done with it: the port stays bound for the next drive."""

    def release(self) -> None:
        self.udp.close()


class ProxySignal:
    """The proxy's closed loop (see the module docstring): ``url`` checked and (udp://, file://)
    opened now, so a bad one is refused before the proxy listens; :meth:`start` the udp drain,
    :meth:`loop_for` a drive's loop, :meth:`close` at the proxy's end."""

    def __init__(self, url: str, clock: Any, *, tracker: str = "filter", element_age_days: float | None = None,
                 link: str = "fersat-x", on_error: Callable[[str], None] | None = None) -> None:
        check_signal(url, tracker, element_age_days)
        self.url, self.clock, self.tracker = url, clock, tracker
        self.element_age_days = element_age_days
        self.link = LINK_PRESETS[link]
        self.scheme = url.split("://", 1)[0].lower()
        self.source: SignalSource | None = None
        if self.scheme == "udp":
            udp = open_signal(url, clock=clock)
            assert isinstance(udp, UdpSignal)
            self.source = SharedUdpSignal(udp, on_error=on_error)
        elif self.scheme == "file":
            self.source = open_signal(url, clock=clock)
        else:
            truth = sim_options(url)["truth"]
            if truth:
                import orbit
                try:
                    orbit.load_elements(truth)
                except (OSError, ValueError) as exc:
                    raise SignalURLError(f"signal {url}: truth={truth}: {exc}") from None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None

    def describe(self) -> str:
        what = {"udp": f"udp port {getattr(self.source, 'port', '?')} bound for the proxy's life",
                "file": f"{self.url} replayed on the proxy's clock",
                "sim": "the simulator's receiver opened on each drive's pass"}[self.scheme]
        age = (f"{self.element_age_days:g}-day-old elements" if self.element_age_days is not None
               else "each pass's elements' age")
        return f"closed loop on {self.url} ({what}): tracker {self.tracker}, prior for {age}"

    def start(self) -> None:
        """The udp port drained every ``DRAIN_S`` between drives (a thread on the clock)."""
        if isinstance(self.source, SharedUdpSignal) and self._thread is None:
            self._thread = attach_to(self.clock, threading.Thread(target=self._drain, daemon=True,
                                                                  name="proxy-signal"))
            self._thread.start()

    def _drain(self) -> None:
        src = self.source
        assert isinstance(src, SharedUdpSignal)
        while not wait_on(self.clock, self._closing, DRAIN_S):
            try:
                src.drain()
            except OSError:
                return

    def loop_for(self, pass_: Pass, table: SetpointTable, track_log: Path,
                 say: Callable[[str], None] | None = None) -> ClosedLoop:
        """A drive's loop: its filter, its prior, ``<stem>.corrections.csv`` beside ``track_log``.
        SignalError or ValueError when it cannot be made for this pass (a truth file without its
        satellite, a plan without a pass): the caller drives the pass open loop."""
        if isinstance(self.source, FileSignal):       # a drive's silence counts from its own start
            self.source.opened_s, self.source.last_sample_s = float(self.clock.now()), None
        return open_closed_loop(self.url, table, link=self.link, tracker=self.tracker, clock=self.clock,
                                corrections=corrections_path(track_log), say=say, age_days=self.element_age_days,
                                pass_=pass_, source=self.source)

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if isinstance(self.source, SharedUdpSignal):
            self.source.release()
        elif self.source is not None:
            self.source.close()


__all__ = ["ProxySignal", "SharedUdpSignal", "check_signal", "KEEP_S", "SignalError"]
