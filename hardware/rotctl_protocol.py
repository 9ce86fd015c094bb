"""Hamlib's NET rotator protocol (``rotctld``, TCP 4533) as Hamlib 4.5.4 speaks it: one parser,
one reply formatter and one TCP server, used by the simulator's emulation and by the proxy.

Commands (short and ``\\long`` forms): ``P``/``\\set_pos AZ EL``, ``p``/``\\get_pos``,
``S``/``\\stop``, ``K``/``\\park``, ``M``/``\\move DIR SPEED``, ``R``/``\\reset N``,
``_``/``\\get_info``, ``\\dump_state``, ``1``/``\\dump_caps``, ``q``/``Q`` (close). A first
character ``+`` asks for the extended reply (``set_pos: 10 20`` then ``RPRT 0``, each on its line),
``;``, ``|`` or ``,`` the same with that character between the fields. Plain replies: the values one per line for a get,
``RPRT n`` for a set (n = 0, or minus Hamlib's error code).

Measured against ``rotctld -m 1`` (Hamlib 4.5.4) and kept here: ``P abc 20``, ``M x 5`` and
out-of-range positions answer ``RPRT -1`` (-RIG_EINVAL); a number is what Hamlib's sscanf reads
at the start of its token (``c_number``: ``P 1_0 20`` moves to azimuth 1, ``P 10abc 20`` to 10,
``P 0x10 20`` to 16; ``M 2 5x`` is speed 5); ``P 5 nan`` is accepted by Hamlib (we refuse
non-finite numbers); an unknown one-letter command, an unknown ``\\long`` one, a lone ``\\`` and
an empty line get no reply at all (clients need timeouts), a garbage word sometimes ``RPRT -1``,
sometimes nothing (rotctld reads it a character at a time, as commands); a 2,000-byte line is
answered ``RPRT -1``, then rotctld 4.5.4 aborts. rotctld reads a stream of tokens, not lines: a
``P 10`` line waits for its elevation on the next line; here each line is a command, and one
short of arguments is answered ``RPRT -1``. A ``Session`` built ``strict`` (the proxy) answers
every non-empty line it cannot act on with ``RPRT -1`` and drops lines longer than
``MAX_LINE_BYTES`` (the connection stays); a lenient one (the simulator, emulating rotctld) stays
silent where rotctld does. Positions go
out with six decimals (rotctld prints two; every client parses either).
"""

from __future__ import annotations

import errno
import math
import re
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from orbit.elements import printable

RIG_OK, RIG_EINVAL, RIG_ENIMPL, RIG_ETIMEOUT, RIG_EIO, RIG_EPROTO, RIG_ERJCTED, RIG_ENAVAIL = 0, 1, 4, 5, 6, 8, 9, 11
MAX_LINE_BYTES = 1024
EXTENDED_PREFIXES = {"+": "\n", ";": ";", "|": "|", ",": ","}

# a client's address as accept() gives it: (host, port), or (host, port, flowinfo, scope_id) over IPv6
Peer = tuple[str, int] | tuple[str, int, int, int]
EventCallback = Callable[[str, str], None]      # (kind, text): told of requests, refusals, accept errors


class RotctlError(Exception):
    """A command answered with ``RPRT -code``; ``message`` is for the log, not the wire."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(message or f"RPRT -{code}")
        self.code = int(code)


@dataclass(frozen=True)
class CommandSpec:
    short: str
    long: str
    args: tuple[str, ...] = ()        # argument labels (a set command)
    results: tuple[str, ...] = ()     # result labels (a get command)


COMMANDS = {c.short: c for c in (
    CommandSpec("P", "set_pos", ("Azimuth", "Elevation")),
    CommandSpec("p", "get_pos", (), ("Azimuth", "Elevation")),
    CommandSpec("S", "stop"),
    CommandSpec("K", "park"),
    CommandSpec("M", "move", ("Direction", "Speed")),
    CommandSpec("R", "reset", ("Reset",)),
    CommandSpec("_", "get_info", (), ("Info",)),
    CommandSpec("q", "quit"),
)}
COMMANDS["Q"] = COMMANDS["q"]
BY_LONG = {c.long: c for c in COMMANDS.values()}
BY_LONG["dump_state"] = CommandSpec("", "dump_state")      # long form only
COMMANDS["1"] = BY_LONG["dump_caps"] = CommandSpec("1", "dump_caps")
BY_LONG["set_position"] = COMMANDS["P"]
BY_LONG["get_position"] = COMMANDS["p"]
NUMERIC = {"Azimuth", "Elevation"}
INTEGER = {"Direction", "Speed", "Reset"}


@dataclass(frozen=True)
class Request:
    spec: CommandSpec
    raw_args: tuple[str, ...]
    separator: str | None           # None: plain reply; else the extended reply's field separator

    @property
    def name(self) -> str:
        return self.spec.long


@dataclass(frozen=True)
class Travel:
    """What ``\\dump_state`` reports: the travel in az/el terms and the rotator model number."""

    min_az_deg: float = -180.0
    max_az_deg: float = 450.0
    min_el_deg: float = 0.0
    max_el_deg: float = 90.0
    model: int = 1
    south_zero: int = 0

    def contains(self, az_deg: float, el_deg: float) -> bool:
        return (self.min_az_deg - 1e-9 <= az_deg <= self.max_az_deg + 1e-9
                and self.min_el_deg - 1e-9 <= el_deg <= self.max_el_deg + 1e-9)


ReplyValue = int | float | str | Travel     # one value of a reply: a number, the info text, the travel


class BadRequest(ValueError):
    """A line that is no command we can act on (``code`` is the RPRT to answer, None: silence)."""

    def __init__(self, message: str, code: int | None = RIG_EINVAL, request: Request | None = None):
        super().__init__(message)
        self.code = code
        self.request = request


def parse_line(line: str) -> Request | None:
    """One command line (without its newline) -> Request; None for an empty line; BadRequest for
    anything else (unknown command, missing or bad arguments, non-ASCII bytes)."""
    text = line.strip()
    if not text:
        return None
    if any(ord(ch) < 32 and ch != "\t" or ord(ch) > 126 for ch in text):
        raise BadRequest(f"non-printable bytes in {text[:40]!r}")
    sep = None
    if text[0] in EXTENDED_PREFIXES:
        sep = EXTENDED_PREFIXES[text[0]]
        text = text[1:].lstrip()
        if not text:
            raise BadRequest("an extended-reply prefix with no command")
    if text.startswith("\\"):
        if not text[1:].strip():              # a lone backslash (rotctld: no reply)
            raise BadRequest("a backslash with no command name", code=None)
        word, *args = text[1:].split()
        spec = BY_LONG.get(word)
        if spec is None:
            raise BadRequest(f"unknown command \\{word[:40]}", code=None)
    else:
        spec = COMMANDS.get(text[0])
        if spec is None:
            raise BadRequest(f"unknown command {text[0]!r} in {text[:40]!r}", code=None)
        args = text[1:].split()
    req = Request(spec, tuple(args), sep)
    if len(args) < len(spec.args):
        raise BadRequest(f"{spec.long}: expected {len(spec.args)} arguments {list(spec.args)}, got {args}",
                         request=req)
    return req


_C_FLOAT = re.compile(r"[+-]?(?:0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?\d+)?"
                      r"|(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf(?:inity)?|nan)", re.IGNORECASE)
_C_INT = re.compile(r"[+-]?\d+")


def c_number(raw: str, integer: bool = False) -> int | float | None:
    """The number at the start of ``raw`` as Hamlib's ``sscanf("%f")`` (``%d``) reads it: the longest
    prefix C's strtod takes (``1_0`` is 1, ``10abc`` 10, ``0x10`` 16), the rest ignored; None when
    there is none (``abc``)."""
    m = (_C_INT if integer else _C_FLOAT).match(raw)
    if m is None:
        return None
    text = m.group(0)
    if integer:
        return int(text)
    return float.fromhex(text) if "x" in text.lower() else float(text)


def numeric_args(req: Request) -> list[int | float]:
    """The arguments as numbers, read as rotctld reads them (``c_number``): finite floats for
    angles, integers for the rest; BadRequest when an argument has no number to read (or a
    non-finite angle: rotctld takes ``nan``; it is never sent here)."""
    out: list[int | float] = []
    for label, raw in zip(req.spec.args, req.raw_args):
        value = c_number(raw, integer=label in INTEGER)
        if value is None:
            raise BadRequest(f"{req.name}: {label} = {raw[:40]!r} is not a number", request=req)
        if label in NUMERIC and not math.isfinite(value):
            raise BadRequest(f"{req.name}: {label} = {raw!r} is not a finite angle", request=req)
        out.append(value)
    return out


def _fmt(value: object) -> str:
    """One value of a reply, on its line: a float as rotctld writes it; text (get_info's) with its
    control characters written as escapes, so no value can end its line early and desync a client."""
    return f"{value:.6f}" if isinstance(value, float) else printable(str(value))


def format_reply(req: Request, code: int = RIG_OK, values: Sequence[ReplyValue] = ()) -> bytes:
    """The reply to ``req``: its values (a get) or ``RPRT n``, plain or extended."""
    spec = req.spec
    if spec.long == "dump_state":
        if code != RIG_OK:
            return _rprt(req, code)
        travel = values[0]
        if not isinstance(travel, Travel):
            raise TypeError(f"dump_state's value is a Travel, not {type(travel).__name__}")
        return _dump_state_reply(travel, req.separator)
    if spec.long == "dump_caps":          # rotctld: the caps text, then RPRT 0
        if code != RIG_OK:
            return _rprt(req, code)
        lines = [l for l in str(values[0]).splitlines() if l.strip()]
        if req.separator is None:
            return ("".join(f"{l}\n" for l in lines) + "RPRT 0\n").encode()
        return (req.separator.join(["dump_caps:", *lines, "RPRT 0"]) + "\n").encode()
    if req.separator is None:
        if code != RIG_OK or not spec.results:
            return f"RPRT {-abs(code) if code else 0}\n".encode()
        return "".join(f"{_fmt(v)}\n" for v in values).encode()
    sep = req.separator
    fields = [_head(req)]
    if code == RIG_OK:
        fields += [f"{label}: {_fmt(v)}" for label, v in zip(spec.results, values)]
    fields.append(f"RPRT {-abs(code) if code else 0}")
    return (sep.join(fields) + "\n").encode()


def _head(req: Request) -> str:
    """The first field of an extended reply: the long name and the arguments as given."""
    return f"{req.spec.long}:" + ("".join(f" {a}" for a in req.raw_args) if req.spec.args else "")


def _rprt(req: Request, code: int) -> bytes:
    if req.separator is None:
        return f"RPRT {-abs(code)}\n".encode()
    return f"{_head(req)}{req.separator}RPRT {-abs(code)}\n".encode()


def _dump_state_reply(t: Travel, sep: str | None) -> bytes:
    if sep is None:
        return (f"1\n{t.model}\nmin_az={t.min_az_deg:.6f}\nmax_az={t.max_az_deg:.6f}\nmin_el={t.min_el_deg:.6f}\n"
                f"max_el={t.max_el_deg:.6f}\nsouth_zero={t.south_zero}\nrot_type=AzEl\ndone\n").encode()
    fields = ["dump_state:", "rotctld Protocol Ver: 1", f"Rotor Model: {t.model}",
              f"Minimum Azimuth: {t.min_az_deg:.6f}", f"Maximum Azimuth: {t.max_az_deg:.6f}",
              f"Minimum Elevation: {t.min_el_deg:.6f}", f"Maximum Elevation: {t.max_el_deg:.6f}",
              f"South Zero: {t.south_zero}", "rot_type=AzEl", "done", "RPRT 0"]
    return (sep.join(fields) + "\n").encode()


class Backend:
    """What a session asks the rotator side to do; raise RotctlError(code) to refuse."""

    def set_pos(self, az_deg: float, el_deg: float) -> None:
        raise RotctlError(RIG_ENAVAIL)

    def get_pos(self) -> tuple[float, float]:
        raise RotctlError(RIG_ENAVAIL)

    def stop(self) -> None:
        raise RotctlError(RIG_ENAVAIL)

    def park(self) -> None:
        raise RotctlError(RIG_ENAVAIL)

    def move(self, direction: int, speed: int) -> None:
        raise RotctlError(RIG_ENAVAIL)

    def reset(self, kind: int) -> None:
        raise RotctlError(RIG_ENAVAIL)

    def get_info(self) -> str:
        return "Hamlib NET rotator"

    def dump_state(self) -> Travel:
        return Travel()

    def dump_caps(self) -> str:
        raise RotctlError(RIG_ENAVAIL)

    def owed_error(self, session: "Session") -> int | None:
        """An error code ``session`` is owed (answered once, instead of its next command), or None."""
        return None

    def heard(self, session: "Session") -> None:
        """``session`` sent a line (any command, even one refused): it is not silent."""


class Session:
    """One client connection: bytes in, replies out. ``feed`` frames lines (LF, CR LF), enforces
    ``MAX_LINE_BYTES`` and returns the replies; ``closed`` turns True on ``q``.

    ``strict``: every line that is not a command we can act on gets ``RPRT -1`` (the proxy);
    otherwise unknown commands are met with silence, as rotctld does. ``on_event(kind, text)``
    is told about every request and refusal (the proxy logs them)."""

    def __init__(self, backend: Backend, *, strict: bool = True, read_only: bool = False,
                 on_event: EventCallback | None = None) -> None:
        self.backend = backend
        self.strict = strict
        self.read_only = read_only
        self.on_event = on_event or (lambda kind, text: None)
        self.closed = False
        self.peer = ""                  # who it is ("host:port"), when its backend names it
        self._buf = b""
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        self._buf += data
        while not self.closed:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > MAX_LINE_BYTES:
                    if not self._discarding:
                        self.on_event("refused", f"line longer than {MAX_LINE_BYTES} bytes dropped")
                        out.append(b"RPRT -1\n")
                    self._discarding = True
                    self._buf = b""
                break
            line, self._buf = self._buf[:nl], self._buf[nl + 1:]
            if self._discarding:           # the tail of an over-long line
                self._discarding = False
                continue
            if len(line) > MAX_LINE_BYTES:
                self.on_event("refused", f"line of {len(line)} bytes (longer than {MAX_LINE_BYTES}) dropped")
                out.append(b"RPRT -1\n")
                continue
            reply = self.handle(line.decode("latin-1").rstrip("\r"))
            if reply:
                out.append(reply)
        return out

    def handle(self, line: str) -> bytes | None:
        if line.strip():
            self.backend.heard(self)
        try:
            req = parse_line(line)
        except BadRequest as exc:
            self.on_event("refused", f"{line[:60]!r}: {exc}")
            if exc.request is not None:
                return _rprt(exc.request, exc.code or RIG_EINVAL)
            if exc.code is None and not self.strict:
                return None
            return b"RPRT -1\n"
        if req is None:
            return None
        if req.spec.long == "quit":
            self.closed = True
            return None
        owed = self.backend.owed_error(self)
        if owed is not None:
            self.on_event("refused", f"{line[:60]!r}: not done, answered RPRT -{owed}: the rotator side failed "
                                     f"since the last command")
            return _rprt(req, owed)
        try:
            values = self._dispatch(req)
        except BadRequest as exc:
            self.on_event("refused", f"{line[:60]!r}: {exc}")
            return _rprt(req, exc.code or RIG_EINVAL)
        except RotctlError as exc:
            self.on_event("refused", f"{line[:60]!r}: {exc}")
            return _rprt(req, exc.code)
        return format_reply(req, RIG_OK, values)

    def _claim(self) -> bool:
        """A read-only connection asks to control (the backend's ``claim``, when it has one: the
        proxy grants it once the controlling client has left or gone silent)."""
        claim = getattr(self.backend, "claim", None)
        if claim is not None and claim(self):
            self.read_only = False
        return not self.read_only

    def _dispatch(self, req: Request) -> tuple[ReplyValue, ...]:
        b = self.backend
        name = req.spec.long
        if self.read_only and (req.spec.args or name in ("stop", "park")) and not self._claim():
            raise RotctlError(RIG_ERJCTED, f"{name} refused: this connection is read-only "
                                           f"(another client controls the rotator)")
        args = numeric_args(req)
        if name == "set_pos":
            b.set_pos(args[0], args[1])
            return ()
        if name == "get_pos":
            return tuple(float(x) for x in b.get_pos())
        if name == "stop":
            b.stop()
            return ()
        if name == "park":
            b.park()
            return ()
        if name == "move":
            b.move(int(args[0]), int(args[1]))
            return ()
        if name == "reset":
            b.reset(int(args[0]))
            return ()
        if name == "get_info":
            return (b.get_info(),)
        if name == "dump_state":
            return (b.dump_state(),)
        if name == "dump_caps":
            return (b.dump_caps(),)
        raise RotctlError(RIG_ENIMPL, f"{name} is not implemented")


class RotctlServer:
    """A threaded TCP server speaking the protocol; ``session_for(peer, n_open)`` returns the
    Session for a new connection (or None to refuse it: the socket is closed at once).
    ``reply_filter(bytes) -> bytes | None`` lets the simulator inject faults.

    An ``accept`` that fails (EMFILE or ENFILE out of file handles, ENOBUFS, ECONNABORTED, ...)
    never ends the accept loop: it waits ``ACCEPT_BACKOFF_S`` (0.1 s, doubling to 5 s) and tries
    again. ``on_event("accept", text)`` is told once per kind of error, when it first happens, and
    once when connections are accepted again (or at ``close``, if they never were), with how many
    of each kind failed and for how long."""

    ACCEPT_BACKOFF_S = (0.1, 5.0)        # the first wait after a failed accept, the longest (doubling)

    def __init__(self, session_for: Callable[[Peer, int], Session | None], host: str = "127.0.0.1", port: int = 0, *,
                 reply_filter: Callable[[bytes], bytes | None] | None = None,
                 on_disconnect: Callable[[Peer, Session], None] | None = None,
                 on_event: EventCallback | None = None) -> None:
        self.session_for = session_for
        self.reply_filter: Callable[[bytes], bytes | None] = reply_filter or (lambda b: b)
        self.on_disconnect = on_disconnect or (lambda peer, session: None)
        self.on_event = on_event or (lambda kind, text: None)
        self._failures: dict[str, int] = {}      # accept errors since the last accepted connection, by kind
        self._failing_since = 0.0                # time.monotonic() of the first of them
        self._srv = socket.create_server((host, port))
        self.host, self.port = self._srv.getsockname()[:2]
        self._stop = threading.Event()
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        # accept's timeout set here, not in the thread: a server closed before its thread first ran
        # had the thread call settimeout on the closed socket (EBADF, a thread's traceback)
        self._srv.settimeout(0.1)
        self._thread = threading.Thread(target=self._serve, daemon=True, name=f"rotctl-server-{self.port}")
        self._thread.start()

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _serve(self) -> None:
        wait_s = self.ACCEPT_BACKOFF_S[0]
        while not self._stop.is_set():
            try:
                conn, peer = self._srv.accept()
            except socket.timeout:
                continue
            except OSError as exc:
                if self._stop.is_set():          # closed by close()
                    break
                self._accept_failed(exc, wait_s)
                self._stop.wait(wait_s)
                wait_s = min(2.0 * wait_s, self.ACCEPT_BACKOFF_S[1])
                continue
            wait_s = self.ACCEPT_BACKOFF_S[0]
            if self._failures:
                self._accept_recovered("accepting connections again")
            with self._lock:
                session = self.session_for(peer, len(self._clients))
                if session is None:
                    conn.close()
                    continue
                self._clients.append(conn)
            threading.Thread(target=self._client, args=(conn, peer, session), daemon=True).start()

    @staticmethod
    def _kind(exc: OSError) -> str:
        return errno.errorcode.get(exc.errno, f"errno {exc.errno}") if exc.errno is not None else type(exc).__name__

    def _accept_failed(self, exc: OSError, wait_s: float) -> None:
        kind = self._kind(exc)
        if not self._failures:
            self._failing_since = time.monotonic()
        self._failures[kind] = self._failures.get(kind, 0) + 1
        if self._failures[kind] == 1:
            lo, hi = self.ACCEPT_BACKOFF_S
            self.on_event("accept", f"cannot accept a connection on {self.host}:{self.port}: {kind} "
                                    f"({exc.strerror or exc}); trying again after {wait_s:g} s, then waits "
                                    f"doubling from {lo:g} to {hi:g} s (said once per kind of error)")

    def _accept_recovered(self, what: str) -> None:
        counts = ", ".join(f"{n} {kind}" for kind, n in self._failures.items())
        self.on_event("accept", f"{what} on {self.host}:{self.port} after {counts} "
                                f"failed accept(s) over {time.monotonic() - self._failing_since:.1f} s")
        self._failures = {}

    def _client(self, conn: socket.socket, peer: Peer, session: Session) -> None:
        conn.settimeout(0.1)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            while not self._stop.is_set() and not session.closed:
                try:
                    chunk = conn.recv(4096)
                except socket.timeout:
                    continue
                except OSError:
                    break
                if not chunk:
                    break
                for reply in session.feed(chunk):
                    out = self.reply_filter(reply)
                    if out is None:
                        continue
                    try:
                        conn.sendall(out)
                    except OSError:
                        return
        finally:
            with self._lock:
                if conn in self._clients:
                    self._clients.remove(conn)
            try:
                conn.close()
            except OSError:
                pass
            self.on_disconnect(peer, session)

    def drop_clients(self) -> None:
        """Cut every open connection (the server keeps listening)."""
        with self._lock:
            clients, self._clients = list(self._clients), []
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
                c.close()
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self.drop_clients()
        try:
            self._srv.close()
        except OSError:
            pass
        self._thread.join(timeout=2)
        if self._failures and not self._thread.is_alive():
            self._accept_recovered("closed without accepting again")
