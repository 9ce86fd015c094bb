"""A simulated rotator: per-axis rate and acceleration limits, servo lag, resolution, and
injectable faults (``RotatorModel``), or an on-off controller with fixed speeds, dead band,
resolution and a motor-start counter (``OnOffRotatorModel``); usable in process (``sim://``),
as a rotctld-compatible TCP server (any Hamlib client, Gpredict included, can drive it) and as a
GS-232B, EasyComm II or Rot2Prog device on a serial port or pty.

Time comes from an injected clock (``time.monotonic`` by default; a test passes its own and
advances it, so a pass runs in simulated time).
"""

from __future__ import annotations

import math
import os
import re
import select
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike

from .rotctl_protocol import RIG_EINVAL, Backend, RotctlError, RotctlServer, Session, Travel

if TYPE_CHECKING:
    from planner.controller import OnOffController


@dataclass
class Faults:
    stalled_axes: set[int] = field(default_factory=set)   # axis indices that do not move
    drop_replies: bool = False                        # read, act, but never answer
    reply_delay_s: float = 0.0                        # answer late (past a client's timeout)
    garbage: bytes = b""                              # sent before the next reply

    def apply(self, reply: bytes | None) -> bytes | None:
        """A reply as the faulty device sends it: dropped, late, or after garbage."""
        if reply is None or self.drop_replies:
            return None
        if self.reply_delay_s:
            time.sleep(self.reply_delay_s)
        out, self.garbage = self.garbage + reply, b""
        return out


RATE_BASELINE_S = 0.02     # the shortest gap between commands a program-track rate is estimated over


class RotatorModel:
    """Two or three axes moving toward commanded targets under rate and acceleration limits,
    with a first-order servo lag on top (``lag_s``) and position read-back in steps of
    ``resolution_deg``. Like a program-track controller it feeds forward the rate the commands
    imply, estimated over at least ``RATE_BASELINE_S`` (two commands a millisecond apart, from a
    sender catching up after a hiccup, say nothing about the rate)."""

    def __init__(self, max_rate_deg_s: ArrayLike, max_accel_deg_s2: ArrayLike, *, start_deg: ArrayLike = (0.0, 0.0),
                 lag_s: float = 0.0, resolution_deg: float = 0.0, clock: Callable[[], float] = time.monotonic,
                 park_deg: ArrayLike | None = None, travel_deg: ArrayLike | None = None) -> None:
        self.vmax = np.asarray(max_rate_deg_s, float)
        # (min, max) per axis: the end stops (a real controller's soft limits): an axis that reaches
        # one stops there, and so does its target (None: no end stops)
        self.travel_deg = None if travel_deg is None else np.asarray(travel_deg, float).reshape(-1, 2)
        self.amax = np.asarray(max_accel_deg_s2, float)
        self.q = np.array(start_deg, float)
        self.v = np.zeros_like(self.q)
        self.target = self.q.copy()
        self.lag_s = float(lag_s)
        self.resolution_deg = float(resolution_deg)
        self.clock = clock
        self._t = clock()
        self.faults = Faults()
        self.park_deg = np.array(park_deg if park_deg is not None else start_deg, float)
        self.commands: list[tuple[float, str]] = []
        self._lock = threading.Lock()
        self._target_rate = np.zeros_like(self.q)
        self._last_cmd: tuple[float, np.ndarray] | None = None   # (when, target) of the last tracking command

    def _advance(self) -> None:
        """Integrate the axes from the last call to now in steps of at most 0.01 s. Per axis, in
        plain floats (a few axes, tens of thousands of steps a pass: numpy's per-call cost on
        2-element arrays was most of a rehearsal's time); the same operations in the same order
        as the vectorised form, so the same numbers."""
        now = self.clock()
        dt = now - self._t
        self._t = now
        if not dt > 0:
            return
        steps = max(1, int(math.ceil(dt / 0.01)))
        h = dt / steps
        q, v, tgt, rate = self.q.tolist(), self.v.tolist(), self.target.tolist(), self._target_rate.tolist()
        vmax, amax = self.vmax.tolist(), self.amax.tolist()
        k_lag = min(1.0, h / self.lag_s) if self.lag_s > 0 else None
        stalled = self.faults.stalled_axes
        travel = None if self.travel_deg is None else self.travel_deg.tolist()
        for i in range(len(q)):
            qi, vi, ti, ri, vm, am = q[i], v[i], tgt[i], rate[i], vmax[i], amax[i]
            dv_max = am * h
            lo, hi = travel[i] if travel is not None else (-math.inf, math.inf)
            for _ in range(steps):
                # program track: the target moves on at the rate the last two commands imply
                ti = ti + ri * h
                err = ti - qi
                # the speed that still lets the axis stop at the target, capped by the rate limit,
                # plus the target's own rate (feed-forward, as tracking controllers do)
                sign = 1.0 if err > 0 else -1.0 if err < 0 else 0.0
                want = sign * min(vm, math.sqrt(2.0 * am * abs(err))) + ri
                want = min(max(want, -vm), vm)
                if k_lag is not None:
                    want = vi + (want - vi) * k_lag
                vi = vi + min(max(want - vi, -dv_max), dv_max)
                if i in stalled:
                    vi = 0.0
                qi = qi + vi * h
                if qi < lo or qi > hi:        # an end stop: the axis and its target stop there
                    qi, ti = min(max(qi, lo), hi), min(max(ti, lo), hi)
                    vi = ri = 0.0
            q[i], v[i], tgt[i], rate[i] = qi, vi, ti, ri
        self.q, self.v, self.target = np.array(q), np.array(v), np.array(tgt)
        self._target_rate = np.array(rate)

    def command(self, target_deg: ArrayLike, text: str = "", track: bool = True) -> None:
        with self._lock:
            self._advance()
            new = np.array(target_deg, float)
            now = self.clock()
            last = self._last_cmd
            since = now - last[0] if last is not None else math.inf
            if track and since < RATE_BASELINE_S:
                pass            # commands bunched together (a late sender catching up): keep the rate
            elif track and last is not None and since < 2.0:
                rate = (new - last[1]) / since
                self._target_rate = np.clip(rate, -self.vmax, self.vmax)
                self._last_cmd = (now, new.copy())
            else:
                self._target_rate = np.zeros_like(new)
                self._last_cmd = (now, new.copy())
            self.target = new
            self.commands.append((now, text))

    def stop(self) -> None:
        with self._lock:
            self._advance()
            self.target = self.q.copy()
            self.v[:] = 0.0
            self._target_rate = np.zeros_like(self.q)
            self._last_cmd = None
            self.commands.append((self.clock(), "stop"))

    def true_position(self) -> np.ndarray:
        """Where the axes really are now (not rounded to the read-back's resolution): the truth a
        simulated receiver measures the dish's pointing from."""
        with self._lock:
            self._advance()
            return self.q.copy()

    def position(self) -> np.ndarray:
        with self._lock:
            self._advance()
            q = self.q.copy()
        if self.resolution_deg > 0:
            q = np.round(q / self.resolution_deg) * self.resolution_deg
        return q


class OnOffRotatorModel:
    """An on-off controller (a G-5500 on a GS-232B, a SPID on a Rot2Prog): each command's targets
    are rounded to the controller's resolution, a stopped axis starts only beyond the dead band
    and runs at its one fixed speed until it is there (``planner.controller.OnOffAxes``, the
    motion the schedule planner simulates); motor starts are counted per axis. A drop-in for
    ``RotatorModel`` behind the rotctld server and the serial device emulations."""

    def __init__(self, controller: OnOffController, *, start_deg: ArrayLike = (0.0, 0.0),
                 clock: Callable[[], float] = time.monotonic, park_deg: ArrayLike | None = None) -> None:
        from planner.controller import OnOffAxes
        self.controller = controller
        self.clock = clock
        self._axes = OnOffAxes(controller, start_deg, clock())
        self.target = np.array(start_deg, float)        # the last target received, as received
        self.faults = Faults()
        self.park_deg = np.array(park_deg if park_deg is not None else start_deg, float)
        self.commands: list[tuple[float, str]] = []
        self._lock = threading.Lock()

    def command(self, target_deg: ArrayLike, text: str = "", track: bool = True) -> None:
        with self._lock:
            now = self.clock()
            self.target = np.array(target_deg, float)
            self._axes.command(now, self.target)
            for i in self.faults.stalled_axes:        # a stalled motor: switched on, nothing moves
                self._axes.dir[i] = 0.0
                self._axes.target[i] = self._axes.q[i]
            self.commands.append((now, text))

    def stop(self) -> None:
        with self._lock:
            self._axes.stop(self.clock())
            self.commands.append((self.clock(), "stop"))

    def position(self) -> np.ndarray:
        """The position read back, in steps of the controller's resolution."""
        with self._lock:
            self._axes.advance(self.clock())
            return self.controller.quantise(self._axes.q)

    @property
    def q(self) -> np.ndarray:
        with self._lock:
            self._axes.advance(self.clock())
            return self._axes.q.copy()

    @property
    def resolution_deg(self) -> float:
        return self.controller.resolution_deg

    @property
    def motor_starts(self) -> tuple[int, ...]:
        return tuple(int(s) for s in self._axes.starts)

    @property
    def start_times_s(self) -> tuple[tuple[float, ...], ...]:
        return tuple(tuple(s) for s in self._axes.start_times_s)


class SimModel(Protocol):
    """What the simulator's front ends drive (``SimRotator``, the rotctld server, the serial device
    emulations): a ``RotatorModel`` or an ``OnOffRotatorModel``."""

    faults: Faults
    park_deg: np.ndarray
    commands: list[tuple[float, str]]      # (clock time, what was received), every command and stop

    @property
    def resolution_deg(self) -> float: ...

    def command(self, target_deg: ArrayLike, text: str = "", track: bool = True) -> None: ...

    def stop(self) -> None: ...

    def position(self) -> np.ndarray: ...


# ---- rotctld-compatible TCP server ----------------------------------------------------------

class _ModelBackend(Backend):
    """The simulated rotator behind the rotctld protocol (hardware.rotctl_protocol)."""

    def __init__(self, model: SimModel, travel: Travel) -> None:
        self.model = model
        self.travel = travel

    def set_pos(self, az_deg: float, el_deg: float) -> None:
        if not self.travel.contains(az_deg, el_deg):
            raise RotctlError(RIG_EINVAL, f"({az_deg}, {el_deg}) outside the travel")
        self.model.command([az_deg, el_deg], f"P {az_deg} {el_deg}")

    def get_pos(self) -> tuple[float, float]:
        q = self.model.position()
        return float(q[0]), float(q[1])

    def stop(self) -> None:
        self.model.stop()

    def park(self) -> None:
        self.model.command(self.model.park_deg, "park", track=False)

    def get_info(self) -> str:
        return "keyhole-planner simulator"

    def dump_state(self) -> Travel:
        return self.travel

    def dump_caps(self) -> str:
        t = self.travel
        return (f"Caps dump for model:\t2\nModel name:\t\tkeyhole-planner simulator\nRot type:\t\tAz-El\n"
                f"Min Azimuth:\t\t{t.min_az_deg:.2f}\nMax Azimuth:\t\t{t.max_az_deg:.2f}\n"
                f"Min Elevation:\t\t{t.min_el_deg:.2f}\nMax Elevation:\t\t{t.max_el_deg:.2f}\n"
                f"Can Stop:\tY\nCan Park:\tY\n")


class RotctldServer(RotctlServer):
    """The simulator as a rotctld (``hardware.rotctl_protocol``): P, p, S, K, _, \\dump_state,
    \\dump_caps (the lines a client reads: model, travel, what it can do), q and their extended forms; unknown commands get no reply, as from rotctld. Faults
    (``model.faults``) act on every reply."""

    def __init__(self, model: SimModel, host: str = "127.0.0.1", port: int = 0,
                 travel_deg: tuple[float, float, float, float] | None = None) -> None:
        self.model = model
        if travel_deg is not None and isinstance(model, RotatorModel) and model.travel_deg is None \
                and model.q.size == 2:
            model.travel_deg = np.asarray(travel_deg, float).reshape(2, 2)     # the travel served: its end stops
        travel_deg = travel_deg if travel_deg is not None else (-180.0, 540.0, 0.0, 180.0)
        self.travel_deg = travel_deg
        backend = _ModelBackend(model, Travel(*travel_deg, model=1))
        super().__init__(lambda peer, n_open: Session(backend, strict=False), host, port,
                         reply_filter=lambda reply: model.faults.apply(reply))


# ---- the simulator's receiver, sent as udp lines ----------------------------------------------

class SignalEmitter:
    """The received power a simulated station measures, sent as ``<Unix time> <power dB>`` lines
    (``hardware.signal_source``'s udp:// format) to ``host:port``: the ``sim://`` receiver
    (``hardware.signal_source.SimSignal``: the link budget, the Gaussian beam at the **true**
    pointing error, the meter's noise) computed from the model's true position (sampled at the
    batch, interpolated between, the mount bias added by the receiver) against the true satellite. A
    thread on ``clock`` (a ``LockstepClock`` member when it is one); one datagram every ``batch_s``."""

    def __init__(self, model: RotatorModel, signal: Any, clock: Any, host: str, port: int, *,
                 batch_s: float = 0.1, keep_history: bool = False,
                 to_joints: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        import socket

        from .clocks import attach_to
        self.model, self.signal, self.clock = model, signal, clock
        self.addr = (host, int(port))
        self.batch_s = float(batch_s)
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self.sent = 0
        self.datagrams = 0
        self.keep_history = keep_history       # every true position kept (``history()``: the truth of a run)
        self.to_joints = to_joints or (lambda fields: fields)     # the model's axes -> the mount's joints
        self._all_t: list[float] = []
        self._all_q: list[np.ndarray] = []
        signal.pointing = self._pointing
        signal.opened_s = clock.now()
        self._thread = attach_to(clock, threading.Thread(target=self._run, daemon=True, name="signal-emitter"))
        self._thread.start()

    def _pointing(self, t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, float))
        rt, rq = np.asarray(self._t), np.asarray(self._q)
        return np.stack([np.interp(t, rt, rq[:, i]) for i in range(rq.shape[1])], axis=-1)

    def _record(self) -> None:
        """The model's true position now (the samples between two are interpolated: the servo is
        smooth over a batch, 0.1 s; a 4 s scan circle's chord leaves 1e-4 deg)."""
        self._t.append(self.clock.now())
        self._q.append(self.to_joints(np.asarray(self.model.true_position(), float)))
        if self.keep_history:
            self._all_t.append(self._t[-1])
            self._all_q.append(self._q[-1])
        if len(self._t) > 2000:
            del self._t[:1000], self._q[:1000]

    def _run(self) -> None:
        from .clocks import wait_on
        from .signal_source import UNIX_J2000_S
        rate = float(self.signal.rate_hz)
        since = math.floor(self.clock.now() * rate) / rate
        self._record()
        k = int(math.floor(self.clock.now() / self.batch_s)) + 1
        while True:
            wait = k * self.batch_s - self.clock.now()
            if wait > 0 and wait_on(self.clock, self._stop, wait):
                return
            if self._stop.is_set():
                return
            k = int(math.floor(self.clock.now() / self.batch_s + 1e-9)) + 1
            self._record()
            smp = self.signal.samples(since)
            if len(smp):
                since = float(smp.time_s[-1])
                text = "".join(f"{t + UNIX_J2000_S:.4f} {p:.3f}\n" for t, p in zip(smp.time_s, smp.power_db))
                try:
                    self._sock.sendto(text.encode(), self.addr)
                    self.sent += len(smp)
                    self.datagrams += 1
                except OSError:
                    pass            # nobody listening yet: a receiver gets the lines from when it binds

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """The true positions sampled (UTC (N,), joints (N, n)), with ``keep_history``."""
        return np.asarray(self._all_t, float), np.asarray(self._all_q, float)

    def write_truth(self, path: str) -> None:
        """The true positions and the true pointing error (the receiver's truth) as CSV, 10 a second."""
        from orbit import isoformat
        t, q = self.history()
        if t.size == 0:
            return
        k = np.unique(np.searchsorted(t, np.arange(t[0], t[-1], 0.1)))
        err = self.signal.true_error_deg(t[k], q[k])
        with open(path, "w") as fh:
            # utc_s: seconds from J2000 (2000-01-01T12:00:00 UTC), the package's time scale
            fh.write("time_utc,utc_s," + ",".join(f"q{i}_deg" for i in range(q.shape[1])) + ",true_error_deg\n")
            for tt, qq, e in zip(t[k], q[k], err):
                fh.write(f"{isoformat(float(tt), 3)},{tt:.3f}," + ",".join(f"{x:.5f}" for x in qq)
                         + f",{e:.5f}\n")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._sock.close()


# ---- GS-232B device on a serial port --------------------------------------------------------

_W = re.compile(r"^W(\d{3})\s(\d{3})$")


class _FdDevice:
    """A serial device emulation on a file descriptor: a reader thread, framing by subclasses."""

    def __init__(self, model: SimModel, fd: int) -> None:
        self.model = model
        self.fd = fd
        self.received = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self.fd, 256)
            except OSError:
                break
            self.received += chunk
            buf += chunk
            while True:
                frame, buf = self.split(buf)
                if frame is None:
                    break
                out = self.model.faults.apply(self.handle(frame))
                if out:
                    os.write(self.fd, out)

    def split(self, buf: bytes) -> tuple[bytes | None, bytes]:
        """(the first whole frame in ``buf`` or None, the bytes left to read on)."""
        raise NotImplementedError

    def handle(self, frame: bytes) -> bytes | None:
        """The reply to one frame (None: no reply)."""
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


class _LineDevice(_FdDevice):
    """A text protocol: frames end in ``terminator``; ``reply(line)`` answers one (or None)."""

    terminator = b"\n"

    def split(self, buf: bytes) -> tuple[bytes | None, bytes]:
        if self.terminator not in buf:
            return None, buf
        line, rest = buf.split(self.terminator, 1)
        return line, rest

    def reply(self, line: str) -> str | None:
        """The reply to one line (None: no reply)."""
        raise NotImplementedError

    def handle(self, frame: bytes) -> bytes | None:
        reply = self.reply(frame.decode(errors="replace").strip())
        return None if reply is None else reply.encode()


class GS232BDevice(_LineDevice):
    """A Yaesu GS-232B controller on a file descriptor (a pty end): ``Waaa eee``, ``C2``, ``S``.

    Replies to C2 with ``AZ=aaa  EL=eee`` and CR LF, as the controller does; records every byte
    it receives in ``received`` so tests can compare the wire with another client's.
    """

    terminator = b"\r"

    def reply(self, line: str) -> str | None:
        m = self.model
        w = _W.match(line)
        if w:
            m.command([float(w.group(1)), float(w.group(2))], line)
            return None
        if line == "C2":
            q = m.position()
            return f"AZ={int(round(q[0])) % 360:03d}  EL={int(round(q[1])):03d}\r\n"
        if line == "C":
            q = m.position()
            return f"AZ={int(round(q[0])) % 360:03d}\r\n"
        if line == "S":
            m.stop()
            return None
        if line == "":
            return None
        return "?>\r\n"


_EC_SET = re.compile(r"^AZ(-?[\d.]+)\s+EL(-?[\d.]+)$")


class EasyCommIIDevice(_LineDevice):
    """EasyComm II: ``AZx.x ELy.y`` sets, ``AZ EL`` asks (reply ``AZx.x ELy.y``), ``SA SE`` stops,
    ``PARK`` parks; lines end in LF."""

    def reply(self, line: str) -> str | None:
        m = _EC_SET.match(line)
        if m:
            self.model.command([float(m.group(1)), float(m.group(2))], line)
            return None
        if line == "AZ EL":
            q = self.model.position()
            return f"AZ{q[0]:.1f} EL{q[1]:.1f}\n"
        if line == "SA SE":
            self.model.stop()
            return None
        if line == "PARK":
            self.model.command(self.model.park_deg, line, track=False)
        return None


class Rot2ProgDevice(_FdDevice):
    """SPID Rot2Prog: 13-byte frames ``W H1..H4 PH V1..V4 PV K 0x20``; K = 0x2F set, 0x1F status,
    0x0F stop; status and stop answer with 12 bytes ``W h1..h4 PH v1..v4 PV 0x20`` (digits as
    values 0-9, tenths of a degree, offset by 360)."""

    def __init__(self, model: SimModel, fd: int, pulses_per_degree: int = 2) -> None:
        self.ppd = int(pulses_per_degree)
        super().__init__(model, fd)

    @staticmethod
    def split(buf: bytes) -> tuple[bytes | None, bytes]:
        start = buf.find(b"W")
        if start < 0:
            return None, b""
        if len(buf) - start < 13:
            return None, buf[start:]
        return buf[start:start + 13], buf[start + 13:]

    def _status(self) -> bytes:
        q = self.model.position()
        out = [0x57]
        for value in (q[0], q[1]):
            x = int(round((value + 360.0) * 10))
            out += [x // 1000, (x // 100) % 10, (x // 10) % 10, x % 10, self.ppd]
        return bytes(out + [0x20])

    def handle(self, frame: bytes) -> bytes | None:
        k = frame[11]
        if k == 0x2F:
            digits = frame[1:5].decode(errors="replace"), frame[6:10].decode(errors="replace")
            try:
                az = int(digits[0]) / frame[5] - 360.0
                el = int(digits[1]) / frame[10] - 360.0
            except (ValueError, ZeroDivisionError):
                return None
            self.model.command([az, el], f"W {az} {el}")
            return None
        if k == 0x1F:
            return self._status()
        if k == 0x0F:
            self.model.stop()
            return self._status()
        return None


# ---- command line: a device emulation on a pty, for rehearsals through a real Hamlib ------------

_DEVICES = {"gs232b": GS232BDevice, "easycomm2": EasyCommIIDevice, "rot2prog": Rot2ProgDevice}
# the mount a device's emulation runs when --mount is not given: the rotator that protocol drives
_DEFAULT_MOUNTS = {"gs232b": "g5500-gs232b", "easycomm2": "g5500-gs232b", "rot2prog": "spid-rot2prog"}


def main(argv: list[str] | None = None) -> int:
    """``python -m hardware.simulator gs232b --mount g5500-gs232b``: a controller emulation on a
    new pty (its path printed; point ``rotctld -m 603 -r PATH`` or track-pass's serial URL at it),
    running the mount's on-off controller model (or a servo model for a mount without one) until
    Ctrl-C or SIGTERM; then the commands it received and the motor starts it switched."""
    import argparse
    import signal
    import tty

    from planner.limits import load_mount
    ap = argparse.ArgumentParser(prog="python -m hardware.simulator", description=main.__doc__)
    ap.add_argument("device", choices=sorted(_DEVICES) + ["rotctld"],
                    help="the controller protocol to emulate (rotctld: a rotctld-compatible TCP server)")
    ap.add_argument("--mount", default=None, help="preset or mount TOML (its [controller]); default the "
                    "device's rotator: " + ", ".join(f"{d} {m}" for d, m in _DEFAULT_MOUNTS.items())
                    + "; rotctld: the --plan's mount")
    ap.add_argument("--start", default="0,0", help="where the rotator rests at start: AZ,EL in deg (default 0,0)")
    rg = ap.add_argument_group("rotctld", "the simulator as a rotctld, with the station's receiver (issue 24)")
    rg.add_argument("--port", type=int, default=4533, help="rotctld: the TCP port on 127.0.0.1 (default 4533; 0: "
                    "a free one, printed)")
    rg.add_argument("--plan", default=None, metavar="SETPOINTS.csv",
                    help="rotctld: the plan (its .plan.json: the pass, the station, the mount) the receiver flies "
                         "the truth of")
    rg.add_argument("--signal", default=None, metavar="sim://?...",
                    help="rotctld: the receiver, the query of track-pass --signal sim:// (truth=FILE, along=S, "
                         "cross=KM, bias=AZ,EL, cn0=DBHZ, rate=HZ, seed=N)")
    rg.add_argument("--signal-to", default=None, metavar="udp://127.0.0.1:PORT",
                    help="rotctld: where the received power goes, as '<Unix time> <power dB>' lines (track-pass "
                         "--signal udp://127.0.0.1:PORT reads them)")
    rg.add_argument("--link", default="fersat-x", help="rotctld: the link budget preset (default fersat-x)")
    rg.add_argument("--now", default=None, metavar="ISO-8601", help="rotctld: rehearsal time (as track-pass --now)")
    rg.add_argument("--anchor", type=float, default=None, metavar="UNIX_S",
                    help="rotctld: the wall-clock instant --now refers to (track-pass's must be the same)")
    rg.add_argument("--speedup", type=float, default=1.0, help="rotctld: the rehearsal clock's speed (default 1)")
    rg.add_argument("--truth-log", default=None, metavar="FILE.csv",
                    help="rotctld with --signal: at exit, the true positions and the true pointing error, 10 a "
                         "second (columns time_utc (ISO 8601), utc_s (seconds from J2000, 2000-01-01T12:00:00 UTC), "
                         "q0_deg.. (the joints), true_error_deg)")
    args = ap.parse_args(argv)
    try:
        start = tuple(float(x) for x in args.start.split(","))
    except ValueError:
        start = ()
    if len(start) != 2 or not all(map(math.isfinite, start)):
        ap.error(f"--start {args.start!r}: expected AZ,EL in degrees, e.g. 180,0")
    if args.device == "rotctld":
        return _serve_rotctld(ap, args, start)
    mount = load_mount(args.mount or _DEFAULT_MOUNTS[args.device])
    c = mount.controller
    model: SimModel
    if c is not None:
        model = OnOffRotatorModel(c, start_deg=start)
        what = f"on-off: speed {tuple(c.speed_deg_s)} deg/s, dead band {c.dead_band_deg:g} deg"
    else:
        model = RotatorModel([a.max_rate_deg_s for a in mount.axes], [a.max_accel_deg_s2 for a in mount.axes],
                             start_deg=start, travel_deg=[(a.min_deg, a.max_deg) for a in mount.axes])
        what = "servo"
    master, slave = os.openpty()
    tty.setraw(slave)
    dev = _DEVICES[args.device](model, master)
    done = threading.Event()
    # before the line that names the pty: a SIGTERM sent as soon as it is read must be a clean stop
    # (it was installed after it, and a caller quick to stop it saw the default action, -15)
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    print(f"{args.device} emulation of {mount.name or mount.type} ({what}) at {start} deg on {os.ttyname(slave)}",
          flush=True)
    _until_stopped(done)
    dev.close()
    starts = getattr(model, "motor_starts", None)
    print(f"received {len(model.commands)} commands ({len(dev.received)} bytes)"
          + (f"; motor starts {'+'.join(map(str, starts))} = {sum(starts)}" if starts is not None else ""), flush=True)
    os.close(master)
    os.close(slave)
    return 0


def _serve_rotctld(ap: Any, args: Any, start: tuple[float, ...]) -> int:
    """``python -m hardware.simulator rotctld --plan FILE.setpoints.csv --signal sim://?... --signal-to
    udp://127.0.0.1:P``: a servo model (the mount's rate and acceleration limits and travel) served as
    a rotctld on 127.0.0.1, and, with --signal, the station's receiver: the power at the model's true
    position sent as udp lines (``SignalEmitter``), until SIGTERM or Ctrl-C."""
    import signal as signals

    from planner.limits import load_mount
    from planner.setpoints import read_setpoints

    from .clocks import RealClock, RehearsalClock
    from .signal_source import SignalError, SimSignal, sim_options, truth_offset_text, truth_propagator
    if (args.signal or args.signal_to) and not (args.signal and args.signal_to and args.plan):
        ap.error("--signal and --signal-to go together, with --plan (the pass the receiver flies)")
    mount = load_mount(args.mount) if args.mount else None
    table = read_setpoints(args.plan, mount) if args.plan else None
    if table is None and mount is None:
        ap.error("rotctld: give --mount or --plan")
    mount = table.mount if table is not None else mount
    assert mount is not None
    if args.now is not None:
        import orbit
        now_s = float(orbit.to_seconds([args.now])[0])
        clock: Any = RehearsalClock(now_s, speedup=args.speedup, anchor_unix_s=args.anchor)
    else:
        clock = RealClock()
    # the served axes: the mount's joints, or with its [protocol] table the two fields it maps them to
    # (field k = sign k * joint + offset k, as track-pass sends them), the receiver given the joints back
    order, sign, off = list(range(mount.n_axes)), np.ones(mount.n_axes), np.zeros(mount.n_axes)
    if mount.protocol_axes:
        if len(mount.protocol_axes) != mount.n_axes:
            ap.error(f"rotctld: mount {mount.name!r} maps {len(mount.protocol_axes)} of its {mount.n_axes} joints to "
                     f"the protocol's fields; the simulator serves a mount whose [protocol] covers every joint")
        order = [mount.axis_names.index(a) for a in mount.protocol_axes]
        sign, off = np.asarray(mount.protocol_signs, float), np.asarray(mount.protocol_offsets_deg, float)
    served = [mount.axes[i] for i in order]
    field_travel = [tuple(sorted((sign[k] * a.min_deg + off[k], sign[k] * a.max_deg + off[k])))
                    for k, a in enumerate(served)]

    def to_joints(fields: np.ndarray) -> np.ndarray:
        q = np.empty(mount.n_axes)
        q[order] = (np.asarray(fields, float) - off) / sign
        return q
    model = RotatorModel([a.max_rate_deg_s for a in served], [a.max_accel_deg_s2 for a in served],
                         start_deg=start, clock=clock.now, travel_deg=field_travel)
    travel = tuple(x for lo_hi in field_travel for x in lo_hi)
    srv = RotctldServer(model, port=args.port, travel_deg=travel)
    emitter = None
    if args.signal:
        from urllib.parse import urlsplit

        from .closed_loop import pass_from_metadata
        from .link import LINK_PRESETS
        assert table is not None
        try:
            opts = sim_options(args.signal)
            to = urlsplit(args.signal_to)
            if to.scheme != "udp" or not to.hostname or to.port is None:
                raise SignalError(f"--signal-to {args.signal_to!r}: expected udp://HOST:PORT")
            p = pass_from_metadata(table.metadata)
            link = LINK_PRESETS[args.link]
            truth = truth_propagator(p, opts)
            sim = SimSignal(p, mount, link, lambda t: np.empty((0, mount.n_axes)), clock, truth=truth,
                            bias_deg=opts["bias_deg"], cn0_dbhz=opts["cn0_dbhz"], rate_hz=opts["rate_hz"],
                            seed=opts["seed"], url=args.signal)
        except (SignalError, ValueError, KeyError) as exc:
            srv.close()
            ap.error(str(exc))
        emitter = SignalEmitter(model, sim, clock, to.hostname, to.port, keep_history=args.truth_log is not None,
                                to_joints=to_joints)
    done = threading.Event()
    signals.signal(signals.SIGTERM, lambda *a: done.set())
    print(f"rotctld simulator of {mount.name or mount.type} at {start} deg on 127.0.0.1:{srv.port}"
          + (f"; the receiver {args.signal} to {args.signal_to} (C/N0 {sim.cn0_dbhz:.1f} dBHz at culmination, noise "
             f"floor {sim.noise_floor_dbw:.2f} dBW; {truth_offset_text(p, truth)})" if emitter is not None else ""),
          flush=True)
    _until_stopped(done)
    if emitter is not None:
        emitter.close()
        if args.truth_log:
            emitter.write_truth(args.truth_log)
    srv.close()
    print(f"received {len(model.commands)} commands"
          + (f"; sent {emitter.sent} power samples in {emitter.datagrams} datagrams" if emitter else ""), flush=True)
    return 0


def _until_stopped(done: threading.Event) -> None:
    """Serve until SIGTERM (its handler sets ``done``) or Ctrl-C."""
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    raise SystemExit(main())
