"""What a live run states and records: the error and link budgets before it (``Budget``,
``link_budget``), its CSV log during it (``TrackLog``, never overwriting an earlier one), and its
measured result after it (``TrackResult``, whose ``summary()`` is the final line)."""

from __future__ import annotations

import csv
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

import orbit
from planner.setpoints import SetpointTable

from .drivers import RotatorInfo, TravelDeg

if TYPE_CHECKING:
    from .session import TrackOptions


def count(n: int, one: str, many: str | None = None) -> str:
    """``n`` and its noun, plural unless n is 1: ``count(1, 'row')`` is '1 row', ``count(0, 'row')``
    '0 rows', ``count(2, 'retry', 'retries')`` '2 retries'."""
    return f"{n} {one if n == 1 else many or one + 's'}"


@dataclass
class TrackResult:
    exit_code: int
    reason: str
    rows_logged: int
    commands_sent: int
    retries: int = 0
    reconnects: int = 0
    max_measured_error_deg: float = float("nan")
    worst_error_t_s: float = float("nan")       # where it was (plan time), and at which axes' end stops
    worst_error_where: str = ""
    worst_error_at_los: bool = False
    seconds_above_tolerance_s: float = 0.0
    seconds_unknown_s: float = 0.0       # AOS..LOS time without a read-back for longer than the follow window
    rows_measured: int = 0
    rows_without_readback: int = 0       # tracking rows without a read-back, for whatever reason:
    rows_readback_skipped: int = 0       #   not asked (the link budget's read-back interval, or deferred
    rows_readback_failed: int = 0        #   off a command row it would crowd), and asked but none came
    tracking_rows: int = 0               # the tracking rows ('track' in the log): rows_measured + rows_without_readback
    rows_dropped: int = 0                # rows whose time had passed by more than a row: dropped, not sent late
    recoveries: int = 0                  # continuations spliced in from the measured state
    recovery_readbacks: int = 0          # the read-backs that measured those states (scored too)
    longest_gap_s: float = 0.0           # the longest stretch of tracking without a read-back
    seconds_untracked_s: float = 0.0     # a run that ended before LOS: its last read-back (or AOS) to LOS
    commands_late: int = 0               # commands sent later than max(0.05 s, half a row) after their time
    worst_late_s: float = 0.0            # the latest of those
    falls_behind: int = 0                # a row so late that the loop recovered from the measured state
    worst_behind_s: float = 0.0
    readback_interval_s: float = float("nan")   # the read-back interval at the end (the budget's, or adapted)
    readback_budget_s: float = float("nan")     # the time one read-back takes, as the budget assumed it
    readback_worst_s: float = float("nan")      # the slowest read-back measured in the run (NaN: none)
    readback_median_s: float = float("nan")     # their median
    tracked: bool = False
    joined_late_t_s: float = float("nan")       # --late: where the continuation landed (tracked from there; NaN: not late)
    notes: list[str] = field(default_factory=list)
    motor_starts: tuple[int, ...] = ()             # on-off controllers: starts per axis seen in the read-backs

    @property
    def rows_late(self) -> int:
        """Commands sent late plus rows the loop fell behind on (what 'rows late' counted before)."""
        return self.commands_late + self.falls_behind

    def summary(self) -> str:
        """The final line: what was measured, "tracked" only when it was."""
        worst = "none" if self.max_measured_error_deg != self.max_measured_error_deg \
            else f"{self.max_measured_error_deg:.3f} deg"
        if self.worst_error_t_s == self.worst_error_t_s and (self.worst_error_where or self.worst_error_at_los):
            worst += (f" at t={self.worst_error_t_s:.1f} s" + (" (LOS)" if self.worst_error_at_los else "")
                      + (f", {self.worst_error_where}: the travel, not the tracking" if self.worst_error_where else ""))
        n = self.commands_late
        late = (f", {count(n, 'command')} sent late (worst {self.worst_late_s:.3f} s after its time)"
                if n else "")
        if self.falls_behind:
            late += (f", fell behind {count(self.falls_behind, 'time')} (worst "
                     f"{self.worst_behind_s:.3f} s): recovered")
        if self.recoveries:
            late += f", {count(self.recoveries, 'recovery', 'recoveries')} from the measured state"
        if self.rows_dropped:
            late += f", {count(self.rows_dropped, 'row')} dropped (their time had passed)"
        starts = (f", {count(sum(self.motor_starts), 'motor start')} read back "
                  f"({'+'.join(map(str, self.motor_starts))})" if self.motor_starts else "")
        every = (f": the link budget reads back every {self.readback_interval_s:.2f} s"
                 if self.readback_interval_s == self.readback_interval_s else "")
        gaps = (f"{self.rows_readback_skipped} not asked{every}; {self.rows_readback_failed} asked and not answered"
                if self.rows_readback_skipped else f"{self.rows_readback_failed} asked and not answered")
        took = ""
        if self.readback_worst_s == self.readback_worst_s and self.readback_median_s == self.readback_median_s:
            took = (f", read-backs took {self.readback_median_s * 1e3:.1f} ms median (worst "
                    f"{self.readback_worst_s * 1e3:.1f} ms, budget {self.readback_budget_s * 1e3:.1f} ms)")
        unknown = (f", {self.seconds_unknown_s:.1f} s without a read-back for longer than the follow window "
                   f"(not known to be within it)" if self.seconds_unknown_s > 0 else "")
        span = ("AOS..LOS" if self.joined_late_t_s != self.joined_late_t_s
                else f"t={self.joined_late_t_s:.1f} s..LOS, from where the late join landed")
        return (f"{self.reason}; measured worst error {worst} ({span}, against the satellite), "
                f"{self.seconds_above_tolerance_s:.1f} s above "
                f"the follow tolerance in all (planned error + quantisation + margin; a read-back above it "
                f"counts from the one before){unknown}, "
                f"{count(self.rows_without_readback, 'row')} without a read-back (of "
                f"{count(self.tracking_rows, 'tracking row')}, {self.rows_measured} measured; {gaps}){took}, "
                f"{count(self.commands_sent, 'command')}{starts}, {count(self.retries, 'retry', 'retries')}, "
                f"{count(self.reconnects, 'reconnect')}{late}")


@dataclass(frozen=True)
class ReadBack:
    utc_s: float                  # when it arrived (clock seconds since J2000 UTC)
    t_s: float                    # plan time it belongs to
    joints_deg: tuple[float, ...]
    error_deg: float              # pointing error against the target line of sight (NaN outside tracking)


@dataclass(frozen=True)
class CommandSchedule:
    """Commands at plan times ``t_s`` (seconds on the plan's own t_s axis) to joints ``q_deg``."""

    t_s: np.ndarray
    q_deg: np.ndarray


def row_schedule(table: SetpointTable, interval_s: float) -> CommandSchedule:
    """The plan's rows, thinned so that consecutive commands are at least ``interval_s`` apart."""
    keep: list[int] = []
    last = -math.inf
    for k, t in enumerate(table.t_s):
        if t - last >= interval_s - 1e-9:
            keep.append(k)
            last = t
    return CommandSchedule(table.t_s[keep], table.q_deg[keep])


@dataclass(frozen=True)
class Budget:
    """The error budget and the link budget, stated before the run starts."""

    info: RotatorInfo
    planned_max_deg: float
    quantisation_deg: float
    margin_deg: float
    cycle_s: float
    command_interval_s: float
    readback_interval_s: float

    def tolerance_deg(self, planned_deg: ArrayLike) -> np.ndarray:
        return np.asarray(planned_deg) + self.quantisation_deg + self.margin_deg

    def lines(self) -> list[str]:
        i = self.info
        return [f"rotator: {i.description}; travel {_travel_text(i.travel_deg)} ({i.travel_source})",
                f"error budget: planned max {self.planned_max_deg:.3f} deg + quantisation {self.quantisation_deg:.3f}"
                f" deg ({i.resolution_source}) + margin {self.margin_deg:.3f} deg = tolerance "
                f"{self.planned_max_deg + self.quantisation_deg + self.margin_deg:.3f} deg at worst",
                f"link budget: {i.link}; a command takes {i.command_s * 1e3:.1f} ms, a read-back "
                f"{i.readback_s * 1e3:.1f} ms ({i.readback_source or 'not measured'}; measured again at every "
                f"read-back of the run, the interval widened if they take longer): command every "
                f"{self.command_interval_s:.2f} s, read back every {self.readback_interval_s:.2f} s (plan rows every "
                f"{self.cycle_s:.2f} s)"]


def _travel_text(travel: TravelDeg | None) -> str:
    if travel is None:
        return "unknown"
    return " / ".join(f"{lo:g}..{hi:g}" for lo, hi in travel) + " deg"


def link_budget(info: RotatorInfo, cycle_s: float, min_interval_s: float, options: TrackOptions) -> tuple[float, float]:
    """(command interval, read-back interval), whole multiples of the row cycle, such that the
    commands and read-backs fill at most ``link_share`` of the link's time, and a read-back that
    does not fit in a row beside a command has rows without one (the loop defers it there)."""
    share = options.link_share

    def whole(x: float) -> float:
        return cycle_s * max(1, math.ceil(x / cycle_s - 1e-9))
    cmd = whole(max(cycle_s, min_interval_s, 1.0 / options.max_rate_hz, info.command_s / (share / 2)))
    apart = info.command_s + info.readback_s > share * cycle_s   # not both in one row
    if apart and cmd < 2 * cycle_s - 1e-9:
        cmd = whole(2 * cycle_s)   # leave rows free for the read-backs
    room = share - info.command_s / cmd
    rb = whole(max(cycle_s, info.readback_s / room))
    return cmd, (max(rb, cmd) if apart else rb)     # as often as they really come (off the command rows)


def wrapped_deg(d: ArrayLike) -> np.ndarray:
    """Angle differences wrapped to [-180, 180): a controller reporting 400 deg as 40 is 0 off."""
    return (np.asarray(d, float) + 180.0) % 360.0 - 180.0


_RESERVED_LOGS: set[Path] = set()      # created empty by next_free_log(create=True), for a TrackLog to open
_RESERVED_LOCK = threading.Lock()


def next_free_log(path: Path, *, create: bool = False, numbered: Callable[[int], Path] | None = None) -> Path:
    """``path`` if free, else ``stem-2.csv``, ``stem-3.csv``, ... (or ``numbered(k)``, the k-th
    name, ``numbered(1)`` the first): an earlier log is never overwritten.

    ``create``: the file is created there at once, exclusively (``open(..., "x")``: a name another
    process takes meanwhile is passed over, the next number tried), for a ``TrackLog`` of this
    process to open. Any other OSError (a folder that cannot be written, a name too long) is
    raised as it comes, naming the path."""
    path = Path(path)
    stem = path.name[:-len(".csv")] if path.name.endswith(".csv") else path.name
    name = numbered or (lambda k: path if k == 1 else path.with_name(f"{stem}-{k}.csv"))
    k = 1
    while True:
        candidate = Path(name(k))
        k += 1
        if not create:
            if not candidate.exists():
                return candidate
            continue
        candidate.parent.mkdir(parents=True, exist_ok=True)
        try:
            open(candidate, "x").close()
        except FileExistsError:
            continue
        with _RESERVED_LOCK:
            _RESERVED_LOGS.add(candidate)
        return candidate


def check_log_writable(path: Path) -> None:
    """Can a log be created at ``path``: its folder made (as ``TrackLog`` and ``ProxyLog`` make it)
    and the file created, exclusively, then removed again (a refused run leaves no empty log, and
    ``next_free_log`` does not pass over its name next time). The OSError as it comes otherwise (a
    folder that is a file, one that cannot be made or written: ``log_error`` says it in a line)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    open(path, "x").close()
    path.unlink()


def log_error(path: Path, exc: OSError) -> str:
    """Why the log at ``path`` cannot be written, as one phrase: ``cannot write the log PATH:
    REASON`` (the OS error's text; a folder on the way that is a file, or a link to nothing, named as
    such)."""
    path = Path(path)
    reason = exc.strerror or str(exc)
    file = next((p for p in path.parents if p.is_symlink() and not p.exists() or p.exists() and not p.is_dir()),
                None)
    if file is not None:
        reason = (f"{file} is a link to {file.readlink()}, which does not exist" if not file.exists() else
                  f"{file} is a file, not a folder")
    elif exc.filename is not None and Path(exc.filename) != path:
        reason = f"{reason}: {exc.filename}"
    return f"cannot write the log {path}: {reason}"


def _ago(seconds: float) -> str:
    if seconds >= 86400:
        return f"{seconds / 86400:,.0f} days ago"
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h ago"
    if seconds >= 60:
        return f"{seconds / 60:.1f} min ago"
    return f"{seconds:.1f} s ago"


def _iso(utc_s: float, digits: int = 0) -> str:
    return orbit.isoformat(utc_s, digits)


class LogWriteError(OSError):
    """The track log could not be written (disk full, ...): the run stops cleanly."""


class TrackLog:
    """The CSV log of a run, one flushed row per event; opened exclusively (never overwrites). A
    row that cannot be written raises ``LogWriteError`` once; the rows after it are not attempted
    (the stop that follows must not fail on the log)."""

    def __init__(self, path: Path, axis_names: Sequence[str], epoch_utc_s: float, *, plan_columns: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with _RESERVED_LOCK:                  # created empty for us by next_free_log(create=True)?
            mine = self.path in _RESERVED_LOGS
            _RESERVED_LOGS.discard(self.path)
        self._fh = open(self.path, "w" if mine else "x", newline="")
        self._w = csv.writer(self._fh)
        self.epoch = epoch_utc_s
        self.rows = 0
        self.failed: OSError | None = None
        # closed loop: cmd_<axis>_deg is what was sent (corrected, with the scan), plan_<axis>_deg the plan's row
        self.plan_columns = len(axis_names) if plan_columns else 0
        self._write(log_columns(axis_names) + ([f"plan_{a}_deg" for a in axis_names] if plan_columns else []))

    def row(self, t_s: float, event: str, cmd: Iterable[float], meas: Iterable[float], err: float = math.nan,
            planned: float = math.nan, tol: float = math.nan, sent: float = math.nan,
            readback: float = math.nan, plan: Iterable[float] | None = None) -> None:
        def num(x: float) -> str:
            return "" if x != x else f"{x:.6f}"

        def when(x: float) -> str:
            return "" if x != x else orbit.isoformat(x, 3)
        if self.failed is not None:
            return
        extra = [] if not self.plan_columns else [num(x) for x in plan] if plan is not None else [""] * self.plan_columns
        self._write([orbit.isoformat(self.epoch + t_s, 3), f"{t_s:.3f}", event, *(num(x) for x in cmd),
                     *(num(x) for x in meas), num(err), num(planned), num(tol), when(sent), when(readback), *extra])
        self.rows += 1

    def _write(self, fields: Iterable[str]) -> None:
        """One row, flushed; a failed write (a full disk) raises LogWriteError naming the log's path
        (an OSError), once: the rows after it are not attempted."""
        try:
            self._w.writerow(fields)
            self._fh.flush()
        except OSError as exc:
            self.failed = exc
            raise LogWriteError(exc.errno, f"cannot write the track log {self.path}: {exc.strerror or exc}",
                                str(self.path)) from None

    def close(self) -> None:
        try:
            self._fh.close()
        except OSError as exc:         # the buffered rest could not be written: said by the run already
            self.failed = self.failed or exc


def log_columns(axis_names: Sequence[str]) -> list[str]:
    return (["time_utc", "t_s", "event"] + [f"cmd_{a}_deg" for a in axis_names] + [f"meas_{a}_deg" for a in axis_names]
            + ["measured_error_deg", "planned_error_deg", "tolerance_deg", "sent_utc", "readback_utc"])


def plan_epoch_s(table: SetpointTable) -> float:
    """UTC seconds of the plan's t_s = 0 (the reader checked every row's time_utc agrees)."""
    return float(orbit.to_seconds([table.time_utc[0]])[0]) - float(table.t_s[0])
