"""The live run as a small state machine: checks, pre-position, arrival, tracking, finish.

::

    CHECKS --refused--> (Refused raised: nothing was sent)
      |  (late: --late)                                        every phase --stop/fault--> FINISH
      +--------------------> RECOVER <-----------------+  (fell behind, reconnected, drifted)
      v                         |                       |
    WAIT --pre-position time--> PREPOSITION --> ARRIVAL --> TRACKING --LOS--> FINISH --> DONE
                                                  |  (not there by motion start: EXIT_NOT_ARRIVED)
                                                  +--> FINISH

A ``TrackSession`` owns one plan on one rotator. ``check()`` runs every check before motion and
raises ``Refused`` (exit 2) naming the value; ``step()`` does the one action the current phase
has due (it never sleeps: ``due_utc_s()`` says when to call it next); ``run()`` is the loop that
sleeps on the injected clock and steps until DONE, turning Ctrl-C and SIGTERM into a logged stop
(and park). ``request_stop()`` ends a run from outside (a proxy's ``S``/``K``), ``latest`` is the
last read-back. Commands go out on a ``CommandSchedule`` (times and targets): by default the
plan's rows thinned to what the link carries; an on-off controller's planner can pass its own.

One recovery path: whatever takes the dish off its plan (the loop fell behind, the link dropped
and came back, the rotator restarted elsewhere, drift beyond the follow window, a --late start),
RECOVER reads the dish twice, estimates its state (position, and rate from the two read-backs),
and splices in at once a continuation from that state (``hardware.recovery.continue_from``: a
``planner.replan`` of the plan at hand when the session has one, else Ruckig's join from the
moving state). Commands whose time has passed by more than a row are dropped, not sent late.

Tracking is a measured claim, in every phase: from AOS to LOS each read-back's pointing error
against the satellite's line of sight is compared with the plan's own tolerance (its planned error
+ the driver's quantisation + a margin), whatever the session is doing; time above it counts (from
the read-back before), and so does time without a read-back for longer than ``follow_window_s``
(not known to be within tolerance). Exit 0 only when neither was counted and the run reached LOS
(after --late: from the continuation's landing). Separately, a rotator whose read-backs stay off
the motion it is commanded (the continuation's own planned error + the same allowance) for
``follow_window_s`` is recovered if it moved, and stopped (EXIT_NOT_FOLLOWING) if it did not or
after ``max_recoveries`` such recoveries in a row.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NoReturn, Protocol, Sequence, TypeVar

import numpy as np
from numpy.typing import NDArray

import orbit
from orbit.frames import enu_from_azimuth_elevation
from planner.errors import LimitError
from planner.setpoints import SetpointTable

from .checks import (
    Refused,
    check_fields,
    check_join,
    check_not_over,
    check_park,
    check_travel,
    check_wire_step,
    park_line,
)
from .checks import fmt_joints as _fmt
from .clocks import Clock, RealClock, link_timer
from .drivers import RotatorLike
from .errors import ConnectionLostError, ProtocolError, RotatorError, RotatorTimeoutError
from .recovery import LANDED_DEG, Continuation
from .report import (  # noqa: F401
    Budget,
    CommandSchedule,
    LogWriteError,
    ReadBack,
    TrackLog,
    TrackResult,
    _ago,
    _iso,
    link_budget,
    log_columns,
    next_free_log,
    plan_epoch_s,
    row_schedule,
    wrapped_deg,
)
from .transport import Transport

if TYPE_CHECKING:
    from planner.plan import Plan
    from planner.schedule import SchedulePlan

    from .onoff import StartCounter

T = TypeVar("T")

# called after each tracking row: (plan time t_s, the measured error deg (nan: no read-back), the joints read)
StatusCallback = Callable[[float, float, Sequence[float]], None]
# joint angles (deg), as read back or as a table's row
Joints = Sequence[float] | NDArray[np.float64]


class Aim(Protocol):
    """A closed loop the session consults (``hardware.closed_loop.ClosedLoop``; None: open loop, the
    session as it always was): each timed command goes out as ``command(t, q)``, each scored read-back
    is given to ``observe(t, q)`` and scored by ``error_deg(t, q)`` (NaN: against the plan's line of
    sight, as without an aim); after each command is on the wire the session calls its ``sent()``, if it
    has one (the closed loop's update starts then). Times are plan times (s from the plan's epoch)."""

    def command(self, t_s: float, q_deg: Sequence[float]) -> list[float]: ...

    def observe(self, t_s: float, q_deg: Sequence[float]) -> None: ...

    def error_deg(self, t_s: float, q_deg: Sequence[float]) -> float: ...

STOP_NEAR_DEG = 0.05         # a read-back this close to an axis's travel limit is at its end stop (said with the worst)
EXIT_OK = 0                  # tracked: every read-back within tolerance, to LOS (--late: from the join on,
                             # as the final line says: 'tracked from t=... s (joined late; AOS..t not tracked)')
EXIT_REFUSED = Refused.exit_code  # a check before motion refused (or a usage error); nothing was sent
EXIT_NOT_FOLLOWING = 3       # error above tolerance for longer than follow_window_s: stopped
EXIT_STALL = EXIT_NOT_FOLLOWING
EXIT_LOST = 4                # connection lost or the rotator failed
EXIT_NOT_ARRIVED = 5         # not at the first setpoint by the time motion starts: stopped
EXIT_NOT_TRACKED = 6         # ran to LOS, but not within tolerance all the way (or read-backs missing); or no
                             # continuation from a recovery met the pass: stopped, the rest not tracked
EXIT_LOG_FAILED = 7          # the track log could not be written (disk full, ...): stopped
EXIT_INTERRUPTED = 130       # Ctrl-C: stopped (and parked)
EXIT_TERMINATED = 143        # SIGTERM: as Ctrl-C
EXIT_HANGUP = 129            # SIGHUP (the terminal or ssh session closed): as Ctrl-C

EXIT_CODES = {EXIT_OK: "tracked (with --late: from the join's landing to LOS, the final line says from when; "
                       "the part before it was not)", EXIT_REFUSED: "refused before anything moved (or usage error)",
              EXIT_NOT_FOLLOWING: "rotator did not follow: stopped", EXIT_LOST: "connection lost / rotator failed",
              EXIT_NOT_ARRIVED: "did not arrive at the first setpoint in time: stopped",
              EXIT_NOT_TRACKED: "not tracked: not within tolerance all the way to LOS (or read-backs missing), or "
                                "stopped where no continuation could meet the pass",
              EXIT_LOG_FAILED: "the track log could not be written: stopped",
              EXIT_INTERRUPTED: "interrupted (Ctrl-C): stopped (and parked per --park, if it can)",
              EXIT_HANGUP: "hung up (SIGHUP: terminal closed; not under nohup): stopped (and parked per --park, "
                           "if it can)",
              EXIT_TERMINATED: "terminated (SIGTERM): stopped (and parked per --park, if it can)"}


class Phase(str, enum.Enum):
    CHECKS = "checks"
    WAIT = "wait"                  # checked; idle until the pre-position time
    PREPOSITION = "preposition"    # send the first setpoint
    ARRIVAL = "arrival"            # read back until there (or the motion start passes)
    RECOVER = "recover"            # read the moving state, splice in a continuation from it (--late, faults)
    TRACKING = "tracking"
    FINISH = "finish"              # stop, park if asked, the result
    DONE = "done"


class Terminated(KeyboardInterrupt):
    """Raised by a SIGTERM (or SIGHUP) handler: the run finishes as after Ctrl-C, with
    EXIT_TERMINATED (EXIT_HANGUP)."""

    def __init__(self, signame: str = "SIGTERM", exit_code: int = EXIT_TERMINATED):
        super().__init__(signame)
        self.signame, self.exit_code = signame, exit_code


def arrival_note(lead_s: float, off_deg: float) -> str:
    """The note of an arrival ``lead_s`` before motion start (the read-back that shows the rotator
    there may come just after it: negative)."""
    when = (f"{lead_s:.1f} s before motion start" if lead_s >= 0.05 else "at motion start" if lead_s > -0.05
            else f"at motion start (the read-back that showed it came {-lead_s:.1f} s after it)")
    return f"arrived {when} ({off_deg:.3f} deg off)"


@dataclass
class TrackOptions:
    lead_s: float = 30.0                 # pre-position at least this long before motion starts
    late: bool = False                   # too late to pre-position: join mid-pass instead of refusing
    retries: int = 2
    backoff_s: tuple[float, ...] = (0.2, 0.5, 1.0, 2.0, 4.0)
    reconnect_until_los: bool = False    # after the backoff, go on trying every backoff_s[-1] s until the
                                         # pass's LOS (the proxy: an outage is survived, its time counted unknown)
    margin_deg: float = 0.25             # tolerance = planned error + quantisation + margin
    follow_window_s: float = 3.0         # above tolerance this long: the rotator does not follow
    arrival_tol_deg: float = 0.5         # (+ the driver's resolution) from the first setpoint to start
    settle_s: float = 2.0                # added to the slew time the check allows for arrival
    behind_s: float = 0.5                # a row this late: the loop fell behind, recover from the measured state
    max_recoveries: int = 2              # drift recoveries in a row (no read-back back on the motion between)
    max_rate_hz: float = 10.0            # commands at most this often
    link_share: float = 0.8              # the share of the link's time the loop may fill
    park: bool = True                    # park after Ctrl-C / SIGTERM / SIGHUP (False: stop only)
    park_deg: tuple | None = None        # where: None, the rotator's own park command (rotctld K, EasyComm
                                         # II PARK; none on GS-232B, Rot2Prog: stop only); joint angles:
                                         # command that position (checked against the travel before motion)


RECOVER_COST_GUESS_S = 0.1          # a recovery's compute time before one is measured (clock seconds)
MAX_PREDICT_S = 2.0                 # a recovery's state is predicted at most this far ahead of its read-back


class TrackSession:
    """One plan on one rotator, phase by phase (see the module docstring)."""

    def __init__(self, table: SetpointTable, rotator: RotatorLike, log_path: Path, *, clock: Clock | None = None,
                 options: TrackOptions | None = None, status: StatusCallback | None = None,
                 schedule: CommandSchedule | None = None, plan: Plan | SchedulePlan | None = None,
                 aim: Aim | None = None) -> None:
        self.table, self.rotator = table, rotator
        self.aim = aim                 # closed loop (hardware.closed_loop): corrects the commands, scores the read-backs
        self.plan = plan               # the plan the table is from (Plan, SchedulePlan), if at hand: re-planned
        # the plan's promise: its planned error by plan time, what the measured truth is held to
        # whatever continuation is driven (a continuation's own error only says if the rotator follows it)
        self._promise_t, self._promise_err = np.array(table.t_s, float), np.array(table.planned_error_deg, float)
        self._plan_table = table        # what recoveries land on (the spliced table holds their continuations)
        self._ran_to_los = False        # the run reached the plan's end (else the final line names the rest)
        self.clock: Clock = clock or RealClock()
        self.opt = options or TrackOptions()
        self.status = status
        self.log_path = Path(log_path)
        self.mount = table.mount
        self.epoch = plan_epoch_s(table)
        self.los = enu_from_azimuth_elevation(table.target_azimuth_deg, table.target_elevation_deg)
        self._scored = self._pass_span()
        self.phase = Phase.CHECKS
        self.result = TrackResult(EXIT_OK, "", 0, 0)
        self.latest: ReadBack | None = None
        self._sent_q: list[float] = []         # the joints of the last command sent (closed loop: corrected)
        self._read_mid_utc = math.nan          # when the last read-back's joints were read (UTC)
        self.checked: Checked | None = None
        self.budget: Budget | None = None
        self.log: TrackLog | None = None
        self._schedule = schedule
        self._command_cost_s = 0.0              # the longest a command has taken on the wire (measured)
        self._readback_times: list[float] = []          # how long each read-back took (measured, without retries)
        self._readback_median_s = 0.0                   # the median of the last 5 of them (at least 3; else 0)
        self._due = -math.inf
        self._stop: tuple[int, str, bool] | None = None   # (exit_code, reason, park) once a stop is requested
        self._recover_why = ""         # what the recovery under way recovers from
        self._recover_first: tuple[float, list[float]] | None = None   # its first read-back: (plan time, raw joints)
        # the longest a continuation took to compute, in clock seconds: at first, a re-plan's median
        # here (bench/bench_replan.py: 0.05-0.13 s CPU), so the first recovery's state is predicted
        # ahead by more than one row; one that took longer is followed by a second recovery, whose
        # state is predicted 1.5 times the measured time ahead
        self._recover_cost_s = RECOVER_COST_GUESS_S
        self._score_from = -math.inf   # --late: the truth counts from the continuation's landing
        self._drift_recoveries = 0     # recoveries from drift since the last read-back back on the motion
        self._above_q: list[float] | None = None   # the read-back where the current stretch off the motion began
        self.continuation: Continuation | None = None   # the last continuation spliced in
        self._arrival_prev: list[float] | None = None   # the previous arrival read-back
        self._arrival_logged_s = -math.inf   # when the last arrival row was logged
        self._jog: NDArray[np.float64] | None = None   # on-off: a target beyond the dead band, on the way to the first
        self._jogged = False
        self._starts: StartCounter | None = None   # on-off controller: motor starts counted from the read-backs
        controller = getattr(self.mount, "controller", None)
        if controller is not None:
            from .onoff import StartCounter
            self._starts = StartCounter(controller.resolution_deg, self.mount.n_axes)

    # ---- helpers ---------------------------------------------------------------------------
    def utc(self, t_s: float) -> float:
        return self.epoch + float(t_s)

    def _pass_span(self) -> tuple[float, float]:
        """AOS..LOS in plan time from the sidecar: the measured truth counts there only, like the
        plan's errors (the pre-roll before AOS and the braking after LOS aim below the horizon)."""
        p = self.table.metadata.get("pass") or {}
        try:
            aos, los = (float(orbit.to_seconds([p[k]])[0]) for k in ("aos", "los"))
        except (KeyError, ValueError, TypeError):
            return -math.inf, math.inf
        return self.plan_t(aos) - 1e-6, self.plan_t(los) + 1e-6

    def plan_t(self, utc_s: float) -> float:
        return float(utc_s) - self.epoch

    def due_utc_s(self) -> float:
        """When ``step()`` has something to do next (clock seconds); -inf: now."""
        return self._due

    def _n(self) -> int:
        return self.mount.n_axes

    def _nan(self) -> list[float]:
        return [math.nan] * self._n()

    # the state check() sets up: every phase after it runs with it
    @property
    def _budget(self) -> Budget:
        assert self.budget is not None, "check() first"
        return self.budget

    @property
    def _log(self) -> TrackLog:
        assert self.log is not None, "check() first"
        return self.log

    @property
    def _checked(self) -> Checked:
        assert self.checked is not None, "check() first"
        return self.checked

    @property
    def _sched(self) -> CommandSchedule:
        assert self._schedule is not None, "check() first"
        return self._schedule

    # ---- CHECKS ------------------------------------------------------------------------------
    def check(self) -> Checked:
        """Every check before motion; raises Refused naming the value. Reads the rotator (its
        state, travel and position), sends nothing that moves it."""
        t, opt, mount = self.table, self.opt, self.mount
        now = self.clock.now()
        los_utc = self.utc(t.t_s[-1])            # the last row (at rest after LOS), unless the sidecar names LOS
        los_plan_t = self._pass_span()[1]
        if math.isfinite(los_plan_t):
            los_utc = min(los_utc, self.utc(los_plan_t - 1e-6))
        check_not_over(now, los_utc, self.utc(t.t_s[0]), mount, opt)
        start_text = t.metadata.get("motion_start_utc")
        if start_text:
            try:
                motion_start = float(orbit.to_seconds([start_text])[0])
            except ValueError:
                raise Refused(f"sidecar motion_start_utc is {start_text!r}, expected ISO 8601 UTC") from None
        else:
            motion_start = self.utc(t.t_s[0])
        k0 = min(int(np.searchsorted(t.t_s, self.plan_t(motion_start) - 1e-6)), t.t_s.size - 1)
        info = self._check_call(self.rotator.describe)
        check_fields(info, mount)
        if info.travel_deg is not None:
            check_travel(t, info, k0)
        check_park(opt, mount, info)
        if self._schedule is not None and info.wire_step_deg and not mount.protocol_axes:
            check_wire_step(t, self._schedule.q_deg, info, info.wire_step_deg)
        try:
            here = self._check_call(self.rotator.read_joints, list(t.q_deg[k0]))
        except RotatorError as exc:
            raise RotatorError(f"cannot read the rotator's position before motion: {exc}") from None
        now = self.clock.now()              # after the rotator's replies: the time left is measured from here
        self.latest = ReadBack(now, self.plan_t(now), tuple(here), math.nan)
        from planner.slew import time_slew
        # the read-back as it comes (a controller reporting 400 deg as 40 is taken at its word: the
        # slew is then over-estimated, never under-estimated)
        off = float(np.max(np.abs(np.asarray(here[:mount.n_axes]) - t.q_deg[k0])))
        slew_s = 0.0 if off <= opt.arrival_tol_deg else \
            time_slew(mount.axes, self._clip(here), t.q_deg[k0]).duration_s + opt.settle_s
        left = motion_start - now
        late = False
        cycle = float(np.median(np.diff(t.t_s))) if t.t_s.size > 1 else 1.0 / opt.max_rate_hz
        cmd_s, rb_s = link_budget(info, cycle, getattr(self.rotator, "min_interval_s", 0.0), opt)
        if left < slew_s:
            if not opt.late:
                where = "has started" if left < 0 else "starts"
                # a command schedule has no --late (refused for it): say when to start instead
                hint = "--late joins the pass mid-way from the dish's measured state" if self._schedule is None else (
                    f"A command schedule cannot be joined late (--late is refused for it): start track-pass "
                    f"by {_iso(math.floor(motion_start - max(opt.lead_s, slew_s + self._jog_allowance_s(rb_s)) - 5.0))}"
                    f" (its pre-position time, less a few seconds for the checks before motion; in a rehearsal, "
                    f"--now at that time or earlier)")
                raise Refused(
                    f"too late to pre-position: the slew from {_fmt(here)} to the first setpoint "
                    f"{_fmt(t.q_deg[k0])} needs {slew_s:.1f} s (with {opt.settle_s:g} s to settle), "
                    f"{max(left, 0.0):.1f} s are left: motion {where} at {_iso(motion_start, 1)} "
                    f"(clock {_iso(now, 1)}). {hint}")
            rb1 = float(info.readback_s) if info.readback_s and math.isfinite(info.readback_s) else 0.0
            # Ruckig's join from rest, starting after two read-backs, must land before LOS
            late_note = check_join(t, here, self.plan_t(now + 2 * rb1), self.plan_t(los_utc), now=now,
                                   los_utc=los_utc, left_s=left, cmd_s=cmd_s, scored_los_t=self._scored[1])
            late = True
        res = info.resolution_deg
        # half a step per axis when the protocol rounds, a whole step when it truncates
        step = res if info.truncates else res / 2.0
        lo, hi = self._scored
        in_pass = (t.t_s >= lo) & (t.t_s <= hi)
        in_pass[:k0] = False
        planned_max = float(np.max(t.planned_error_deg[in_pass])) if in_pass.any() else \
            float(np.max(t.planned_error_deg[k0:]))
        self.budget = Budget(info, planned_max, step * math.sqrt(2.0),
                             opt.margin_deg, cycle, cmd_s, rb_s)
        self.result.readback_interval_s, self.result.readback_budget_s = rb_s, info.readback_s
        if self._schedule is None:
            self._schedule = row_schedule(t, cmd_s)
        self.checked = checked = Checked(now, motion_start, k0, tuple(here), slew_s,
                                         motion_start - max(opt.lead_s, slew_s + self._jog_allowance_s(rb_s)), late)
        self.log = TrackLog(self.log_path, mount.axis_names, self.epoch, plan_columns=self.aim is not None)
        self._k = k0
        self._j = int(np.searchsorted(self._schedule.t_s, t.t_s[k0] - 1e-9))
        self._last_rb_t = -math.inf
        self._last_meas_t: float | None = None
        self._above_since: float | None = None
        if late:
            self.phase, self._due = Phase.RECOVER, now
            self._recover_why = "late start"
            self._score_from = math.inf        # until the continuation's landing is known
            self.result.notes.append(late_note)
        else:
            self.phase, self._due = Phase.WAIT, checked.preposition_utc_s
        return checked

    def _check_call(self, fn: Callable[..., T], *args: object) -> T:
        """A read of the checks, retried like the run's reads (``retries``): one reply lost to a busy
        backend (Hamlib's RPRT -5) does not end the run before it starts."""
        for attempt in range(self.opt.retries + 1):
            try:
                return fn(*args)
            except (RotatorTimeoutError, ProtocolError) as exc:
                if attempt == self.opt.retries:
                    raise
                self.result.retries += 1
                self.result.notes.append(f"retry before motion after: {exc}")
                self._flush_input()
        raise AssertionError("unreachable: the last attempt returns or raises")

    def _clip(self, q: Sequence[float]) -> list[float]:
        return [float(np.clip(x, a.min_deg, a.max_deg)) for x, a in zip(q, self.mount.axes)]

    def park_line(self) -> str:
        """What a Ctrl-C / SIGTERM / SIGHUP does after the stop (said before the run starts)."""
        return park_line(self.opt, self._budget.info if self.budget is not None else None)

    def _splice(self, cont: SetpointTable) -> None:
        """Drive ``cont`` (a continuation on this session's plan time axis, from its first row on)
        instead of the rest of the table: the rows before it are kept (the log's past), the command
        schedule is rebuilt, and tracking goes on at the first row not yet past."""
        old, t_from = self.table, float(cont.t_s[0])
        keep = old.t_s < t_from - 1e-9
        # the rows between the one due and the continuation's first: their time passed in the fault
        self.result.rows_dropped += max(0, int(np.count_nonzero(keep)) - self._k)
        cat = lambda a, b: np.concatenate([a[keep], b])
        geo = lambda tab: (tab.target_geometric_elevation_deg if tab.target_geometric_elevation_deg is not None
                           else tab.target_elevation_deg)
        self.table = SetpointTable(tuple(np.asarray(old.time_utc)[keep]) + tuple(cont.time_utc),
                                   cat(old.t_s, cont.t_s), cat(old.q_deg, cont.q_deg),
                                   cat(old.rate_deg_s, cont.rate_deg_s), cat(old.accel_deg_s2, cont.accel_deg_s2),
                                   cat(old.target_azimuth_deg, cont.target_azimuth_deg),
                                   cat(old.target_elevation_deg, cont.target_elevation_deg),
                                   cat(old.planned_error_deg, cont.planned_error_deg), old.mount, old.metadata,
                                   cat(geo(old), geo(cont)))
        self.los = enu_from_azimuth_elevation(self.table.target_azimuth_deg, self.table.target_elevation_deg)
        self._schedule = row_schedule(self.table, self._budget.command_interval_s)
        self._k = int(np.searchsorted(self.table.t_s, t_from - 1e-9))
        self._j = int(np.searchsorted(self._sched.t_s, t_from - 1e-9))

    # ---- the machine ---------------------------------------------------------------------------
    def request_stop(self, reason: str, exit_code: int = EXIT_INTERRUPTED, park: bool = False) -> None:
        """End the run at the next step: stop the rotator (and park it), log both."""
        if self._stop is None:
            self._stop = (exit_code, reason, park)
            self._due = -math.inf

    def step(self) -> Phase:
        """Do what the current phase has due now (never sleeps; nothing before ``due_utc_s()``, so
        a caller may poll it); returns the phase after it."""
        if self.phase is Phase.CHECKS:
            self.check()
            return self.phase
        if self._stop is None and self.clock.now() < self._due - 1e-6:
            return self.phase
        if self._stop is not None and self.phase not in (Phase.FINISH, Phase.DONE):
            code, reason, _ = self._stop
            self.result.exit_code, self.result.reason = code, reason
            self.phase = Phase.FINISH
        handler = {Phase.WAIT: self._wait, Phase.PREPOSITION: self._preposition, Phase.ARRIVAL: self._arrival,
                   Phase.RECOVER: self._recover, Phase.TRACKING: self._tracking, Phase.FINISH: self._finish,
                   Phase.DONE: lambda: None}[self.phase]
        try:
            handler()
        except LogWriteError as exc:
            self._fail(EXIT_LOG_FAILED, f"{exc.strerror}; stopped (the rows before it are in the log)", stop=True)
        except ConnectionLostError as exc:
            if self.log is not None:          # the log says how the run ended (no stop could be sent)
                self._log.row(self.plan_t(self.clock.now()), "connection-lost", self._nan(), self._nan())
            self._fail(EXIT_LOST, f"connection lost: {exc}; no stop could be sent", stop=False)
        except (RotatorError, LimitError) as exc:
            self._fail(EXIT_LOST, f"rotator failed: {exc}", stop=True)
        return self.phase

    def run(self) -> TrackResult:
        """Check, then step until DONE, sleeping on the clock. Ctrl-C / SIGTERM: stop (and park)."""
        if self.phase is Phase.CHECKS:
            self.check()
        while self.phase is not Phase.DONE:
            try:
                wait = self._due - self.clock.now()
                if wait > 0:
                    self.clock.sleep(wait)
                self.step()
            except KeyboardInterrupt as exc:
                if isinstance(exc, Terminated):
                    what = "hung up" if exc.signame == "SIGHUP" else "terminated"
                    self.request_stop(f"{what} ({exc.signame})", exc.exit_code, self.opt.park)
                else:
                    self.request_stop("interrupted (Ctrl-C)", EXIT_INTERRUPTED, self.opt.park)
                if self.phase is Phase.FINISH:      # interrupted while finishing: finish without the park
                    assert self._stop is not None     # request_stop set it
                    self._stop = (self._stop[0], self._stop[1], False)
                    self.phase = Phase.FINISH
        if self.log is not None:
            self.log.close()
        return self.result

    def _fail(self, code: int, reason: str, stop: bool = True) -> None:
        self.result.exit_code, self.result.reason = code, reason
        self._stop = (code, reason, False) if stop else None
        if stop and self.phase is not Phase.FINISH:
            self.phase, self._due = Phase.FINISH, -math.inf
        else:
            self.phase = Phase.DONE
            self._finalise()

    # ---- driver calls with retries and reconnects -------------------------------------------------
    def _call(self, fn: Callable[..., T], *args: object) -> tuple[T | None, bool]:
        """(value, reconnected): a driver call with retries and reconnects; after a reconnect the
        call is not repeated (the run recovers from the measured state)."""
        tries, r, opt = 0, self.result, self.opt
        while True:
            try:
                return fn(*args), False
            except (RotatorTimeoutError, ProtocolError) as exc:
                tries += 1
                r.retries += 1
                if tries > opt.retries:
                    raise
                r.notes.append(f"retry after: {exc}")
                if hasattr(self.rotator, "reconnect"):
                    # a stream (rotctld over TCP): the reply that did not come in time may still be
                    # on its way (a stalled path delivers late, in order) and would answer the next
                    # command; the retry goes on a fresh connection, where nothing stale can arrive
                    try:
                        self.rotator.reconnect()
                        r.reconnects += 1
                    except ConnectionLostError:
                        pass                     # the retry then fails as lost: the backoff below
                else:
                    self._flush_input()
            except ConnectionLostError as exc:
                if not hasattr(self.rotator, "reconnect"):
                    raise
                if not self._reconnect(exc):
                    return self._gave_up(exc)
                return None, True

    def _flush_input(self) -> None:
        """Stale input on the driver's byte transport, dropped (a driver without one has none)."""
        t: Transport | None = getattr(self.rotator, "t", None)
        if t is not None:
            t.flush_input()

    def _reconnect_rotator(self) -> None:
        """The driver's own reconnect (rotctld's); only called for a driver that has one."""
        if not hasattr(self.rotator, "reconnect"):
            raise AttributeError(f"{type(self.rotator).__name__!r} object has no attribute 'reconnect'")
        self.rotator.reconnect()

    def _reconnect(self, exc: Exception) -> bool:
        """Reconnect after the backoff (``backoff_s``; with ``reconnect_until_los``, then every
        ``backoff_s[-1]`` s until the pass's LOS): True once connected."""
        r, opt = self.result, self.opt
        waits = list(opt.backoff_s)
        k = 0
        while True:
            if k < len(waits):
                wait = waits[k]
            elif opt.reconnect_until_los and waits and self.plan_t(self.clock.now()) < self._los_t():
                wait = waits[-1]
            else:
                return False
            k += 1
            self.clock.sleep(wait)
            try:
                self._reconnect_rotator()
            except ConnectionLostError:
                continue
            r.reconnects += 1
            r.notes.append(f"reconnected after {k} attempt(s): {exc}")
            return True

    def _gave_up(self, exc: Exception) -> NoReturn:
        n = len(self.opt.backoff_s)
        until = " and until LOS" if self.opt.reconnect_until_los else ""
        raise ConnectionLostError(f"gave up reconnecting after {n} attempts{until}: {exc}")

    def _los_t(self) -> float:
        """The pass's LOS in plan time (the table's end where it names no pass)."""
        hi = self._scored[1]
        return float(hi) if math.isfinite(hi) else float(self.table.t_s[-1])

    def _send(self, q: Joints, due_utc_s: float = math.nan) -> tuple[float, bool]:
        """Command ``q``; ``due_utc_s``, when the command has a time, counts it late if it goes on
        the wire more than ``_late_s()`` after it (what the summary's 'sent late' counts)."""
        if self.aim is not None and math.isfinite(due_utc_s):       # closed loop: the corrected command
            q = self.aim.command(self.plan_t(due_utc_s), list(q))
        self._sent_q = [float(x) for x in q]                           # what the track log's cmd_ columns say
        sent = self.clock.now()               # when the command goes on the wire (its reply comes after)
        ok, again = self._call(self.rotator.set_position, list(q))
        if self.aim is not None:              # the command is out: the closed loop's update may run now
            hook = getattr(self.aim, "sent", None)
            if hook is not None:
                hook()
        if not again:
            r = self.result
            r.commands_sent += 1
            self._command_cost_s = max(self._command_cost_s, self.clock.now() - sent)
            if sent - due_utc_s > self._late_s():
                r.commands_late += 1
                r.worst_late_s = max(r.worst_late_s, sent - due_utc_s)
        return sent, again

    def _late_s(self) -> float:
        return max(0.05, self._budget.cycle_s / 2) if self.budget is not None else 0.05

    def _readback_s(self) -> float:
        """One read-back's time: the budget's, or, if longer, the median of the last 5 measured in
        this run (at least 3: one slow reply on a busy host does not change the budget)."""
        return max(self._budget.info.readback_s, self._readback_measured_s())

    def _readback_measured_s(self) -> float:
        return self._readback_median_s

    def _commanding_s(self) -> float:
        return max(self._budget.info.command_s, self._command_cost_s)

    def _adapt_readback(self, t_row: float) -> None:
        """Read-backs slower than the budget assumed: widen the read-back interval to what the link
        carries at the measured time (never narrower; the command schedule stays), and say so."""
        b = self._budget
        took = self._readback_measured_s()
        if took <= b.info.readback_s * 1.1 + 0.005:
            return
        from dataclasses import replace
        measured = replace(b.info, readback_s=took, command_s=self._commanding_s())
        _, rb = link_budget(measured, b.cycle_s, getattr(self.rotator, "min_interval_s", 0.0), self.opt)
        if rb > b.readback_interval_s + 1e-9:
            self.result.notes.append(
                f"read-backs take {took * 1e3:.1f} ms (median of the last {min(5, len(self._readback_times))}, "
                f"measured by t={t_row:.1f} s), the budget "
                f"assumed {b.info.readback_s * 1e3:.1f} ms ({b.info.readback_source or 'not measured'}): reading "
                f"back every {rb:.2f} s instead of every {b.readback_interval_s:.2f} s")
            self.budget = replace(b, readback_interval_s=rb)
            self.result.readback_interval_s = rb

    def _behind_limit_s(self) -> float:
        """How late a row may be before the loop has fallen behind: ``behind_s``, or more where one
        command and one read-back take longer (a blocking command delays the rows after it: behind
        rotctld -m 901 a set_pos takes 0.6 s, and every command made the loop 'fall behind')."""
        return max(self.opt.behind_s, self._commanding_s() + self._readback_s() + self._budget.cycle_s)

    def _read(self, q_hint: Joints) -> tuple[list[float] | None, float, bool]:
        """(joints, when they arrived, reconnected); the time a read-back takes is measured (one
        without retries or a reconnect), the worst kept for the budget and the summary."""
        r = self.result
        timer = link_timer(self.clock)       # link time is real time (a rehearsal clock may run fast), virtual in lockstep
        t0, tries, asked = timer(), r.retries, self.clock.now()
        meas, again = self._call(self.rotator.read_joints, list(q_hint))
        took, at = timer() - t0, self.clock.now()
        self._read_mid_utc = 0.5 * (asked + at) if r.retries == tries else at     # when the joints were read
        if not again and meas is not None and r.retries == tries:
            self._readback_times.append(took)
            last = sorted(self._readback_times[-5:])       # their median (at least 3), asked several times a row
            self._readback_median_s = (last[len(last) // 2] if len(last) % 2 else
                                       (last[len(last) // 2 - 1] + last[len(last) // 2]) / 2) if len(last) >= 3 else 0.0
            r.readback_worst_s = float(np.fmax(r.readback_worst_s, took))
        return meas, at, again

    # ---- phases -------------------------------------------------------------------------------
    def _wait(self) -> None:
        if self.clock.now() >= self._checked.preposition_utc_s:
            self.phase, self._due = Phase.PREPOSITION, -math.inf

    def _preposition(self) -> None:
        k0 = self._checked.first_row
        q0 = self.table.q_deg[k0] if self._jog is None else self._jog
        sent, again = self._send(q0)
        self._log.row(self.plan_t(sent), "preposition" if self._jog is None else "jog", q0, self._nan(), sent=sent)
        self.phase, self._due = Phase.ARRIVAL, self.clock.now() + min(0.2, self._budget.readback_interval_s)
        if again:
            self.phase = Phase.PREPOSITION

    def _jog_allowance_s(self, readback_s: float) -> float:
        """Time a jog onto the first target needs (see _jog_target): 0 unless an on-off schedule."""
        c = getattr(self.mount, "controller", None)
        if self._schedule is None or c is None or not hasattr(c, "dead_band_deg"):
            return 0.0
        run_deg = 3 * c.dead_band_deg + 2 * c.resolution_deg
        return run_deg / float(np.min(c.speed_deg_s)) + 4 * max(0.2, readback_s) + self.opt.settle_s

    def _jog_target(self, meas: Joints, at: float) -> NDArray[np.float64] | None:
        """An on-off controller at rest within its dead band of the first target, but a step or more
        off it, never moves there: the schedule's motion (planned from rest on that target) would
        then lag by that step all the way to the first pass command. The fix an operator makes by
        hand: a target one dead band plus one step beyond it (inside the travel), then the target
        again. None when no axis needs it, it was done, or too little time is left for it."""
        c = getattr(self.mount, "controller", None)
        if self._schedule is None or c is None or self._jogged or not hasattr(c, "dead_band_deg"):
            return None
        q0 = np.asarray(self.table.q_deg[self._checked.first_row], float)
        d = q0 - np.asarray(meas, float)
        stuck = np.abs(d) >= c.resolution_deg / 2 - 1e-9
        if not stuck.any():
            return None
        step = c.dead_band_deg + c.resolution_deg
        jog = q0.copy()
        for i in np.flatnonzero(stuck):
            ax = self.mount.axes[i]
            for side in (np.sign(d[i]) or 1.0, -(np.sign(d[i]) or 1.0)):
                x = q0[i] + side * step
                if ax.min_deg <= x <= ax.max_deg and abs(x - meas[int(i)]) > c.dead_band_deg:
                    jog[i] = x
                    break
        if np.allclose(jog, q0):
            return None
        need_s = float(np.max((np.abs(jog - meas) + np.abs(jog - q0)) / np.asarray(c.speed_deg_s, float)))
        need_s += 4 * max(0.2, self._budget.readback_interval_s)
        self._jogged = True
        left = self._checked.motion_start_utc_s - at
        if left < need_s:
            self.result.notes.append(f"at rest {_fmt(meas)}, a step off the first target {_fmt(q0)} inside the "
                                     f"dead band ({c.dead_band_deg:g} deg): no time to jog it there ({need_s:.1f} s "
                                     f"needed, {left:.1f} s left)")
            return None
        return jog

    def _arrival(self) -> None:
        k0 = self._checked.first_row
        q0 = self.table.q_deg[k0] if self._jog is None else self._jog
        meas, at, again = self._read(q0)
        if again or meas is None:
            self.phase, self._due = Phase.PREPOSITION, -math.inf       # reconnected: command it again
            return
        meas = list(meas[:self._n()])
        self.latest = ReadBack(at, self.plan_t(at), tuple(meas), math.nan)
        off = float(np.max(np.abs(wrapped_deg(np.asarray(meas) - q0))))
        tol = self.opt.arrival_tol_deg + self._budget.info.resolution_deg
        start = self._checked.motion_start_utc_s
        prev, self._arrival_prev = self._arrival_prev, meas
        still = prev is not None and float(np.max(np.abs(np.asarray(meas) - prev))) <= max(0.05, tol / 4)
        if off <= tol and still and self._jog is not None:    # jogged beyond the dead band: now the target
            self._log.row(self.plan_t(at), "arrival", q0, meas, tol=tol, readback=at)
            self._jog, self._arrival_prev = None, None
            self.phase, self._due = Phase.PREPOSITION, -math.inf
            return
        if off <= tol and still:
            jog = self._jog_target(meas, at)
            if jog is not None:
                self._log.row(self.plan_t(at), "arrival", q0, meas, tol=tol, readback=at)
                self.result.notes.append(f"at rest {_fmt(meas)} inside the dead band of the first target "
                                         f"{_fmt(q0)}: jogged through {_fmt(jog)}")
                self._jog, self._arrival_prev = jog, None
                self.phase, self._due = Phase.PREPOSITION, -math.inf
                return
        if off <= tol and still:      # there, and not passing through (two read-backs that agree)
            self._log.row(self.plan_t(at), "arrived", q0, meas, tol=tol, readback=at)
            self.result.notes.append(arrival_note(start - at, off))
            self.phase, self._due = Phase.TRACKING, self.utc(self.table.t_s[k0])
            return
        if at >= start:
            self._log.row(self.plan_t(at), "not-arrived", q0, meas, tol=tol, readback=at)
            self._fail(EXIT_NOT_ARRIVED, f"did not arrive: at motion start ({_iso(start, 1)}) the read-back "
                                         f"{_fmt(meas)} is {off:.2f} deg from the first setpoint {_fmt(q0)} "
                                         f"(tolerance {tol:.2f} deg); rotator stopped")
            return
        self._due = min(at + max(0.2, self._budget.readback_interval_s), start)
        if at - self._arrival_logged_s >= 0.95:      # about one arrival row a second in the log
            self._arrival_logged_s = at
            self._log.row(self.plan_t(at), "arrival", q0, meas, tol=tol, readback=at)

    def _recover(self) -> None:
        """RECOVER: read the dish twice (a read-back interval apart, each scored against the
        satellite), estimate its moving state from the two, and splice in at once a continuation
        from that state a little ahead (``hardware.recovery.continue_from``: a re-plan of the plan
        at hand, else Ruckig's join from the moving state). No continuation that meets the pass:
        stopped, the rest of the pass named as not tracked."""
        from .recovery import continue_from, estimate_state
        t, r = self.table, self.result
        now_t = self.plan_t(self.clock.now())
        if now_t >= float(t.t_s[-1]):
            return self._end_of_plan()
        hint = t.q_deg[min(int(np.searchsorted(t.t_s, now_t)), t.t_s.size - 1)]
        try:
            got, at, again = self._read(hint)
        except (RotatorTimeoutError, ProtocolError) as exc:      # retried already
            got, at, again = None, math.nan, False
            r.notes.append(f"no read-back at t={now_t:.1f} s: {exc}")
        if again or got is None:
            self._recover_first = None
            self._due = self.clock.now() + self._budget.readback_interval_s
            return
        raw = list(got[:self._n()])
        t_rb = self.plan_t(at)
        meas = self._unwrap(raw, hint)
        err, tol = self._score(t_rb, meas, at)
        r.recovery_readbacks += 1
        self._log.row(t_rb, "recover", self._nan(), meas, err, math.nan, tol, readback=at)
        if self._recover_first is None:
            self._recover_first = (t_rb, raw)
            self._due = at + max(self._budget.readback_interval_s, self._budget.cycle_s)
            return
        (t0, q0), self._recover_first = self._recover_first, None
        cycle = self._budget.command_interval_s
        # (a read-back's rate says little beyond a few seconds: a position-commanded rotator stops at
        # its last target; a compute that takes longer leaves the next recovery a fresh state)
        lead = min(max(self._budget.cycle_s, 1.5 * self._recover_cost_s), MAX_PREDICT_S)
        here = estimate_state(t0, q0, t_rb, raw, self.mount)
        from planner.options import StartState
        v = np.asarray(here.rate_deg_s)
        q_ahead = np.asarray(self._clip(np.asarray(here.q_deg) + v * lead))
        state = StartState(t_rb + lead, tuple(q_ahead), tuple(v), here.accel_deg_s2)
        why = self._recover_why or "recovery"
        c0 = self.clock.now()
        try:
            cont = continue_from(state, self._plan_table, self.plan, cycle_s=cycle, los_t_s=self._scored[1])
        except (LimitError, ValueError) as exc:
            self._log.row(t_rb, "no-continuation", self._nan(), meas, err, math.nan, tol, readback=at)
            lo, hi = self._scored
            return self._fail(EXIT_NOT_TRACKED, f"{why} at t={t_rb:.1f} s: no continuation from the measured "
                                                f"state {_fmt(q_ahead)} moving {_fmt(v)}/s meets the pass ({exc}); "
                                                f"rotator stopped: t={t_rb:.1f}..{min(hi, float(t.t_s[-1])):.1f} s "
                                                f"(LOS) not tracked")
        self._recover_cost_s = max(self._recover_cost_s, self.clock.now() - c0)
        self.continuation = cont
        r.recoveries += 1
        if why == "late start" and math.isnan(r.joined_late_t_s):
            # the truth counts from the landing; a continuation that never lands: from its start
            land = cont.landing_t_s if math.isfinite(cont.landing_t_s) else state.t_from_aos_s
            r.joined_late_t_s = self._score_from = land
        back = (f"back on the plan's own error at t={cont.landing_t_s:.1f} s ({cont.landing_t_s - state.t_from_aos_s:.1f}"
                f" s)" if math.isfinite(cont.landing_t_s) else "not back on the plan's own error before its end")
        r.notes.append(f"{why} at t={t_rb:.1f} s: {cont.kind} from the measured state {_fmt(q_ahead)} moving "
                       f"{_fmt(v)}/s at t={state.t_from_aos_s:.1f} s ({cont.took_s * 1e3:.0f} ms to compute), {back}"
                       + (f"; {cont.note}" if cont.note else ""))
        self._splice(cont.table)
        self._above_since = None
        self._recover_why = ""
        if self._k >= self.table.t_s.size:
            return self._end_of_plan()
        self.phase, self._due = Phase.TRACKING, self.utc(self.table.t_s[self._k])

    def _start_recovery(self, why: str) -> None:
        self._recover_why, self._recover_first = why, None
        self.phase, self._due = Phase.RECOVER, -math.inf

    def _promise_tol(self, t_rel: float) -> float:
        """The plan's own tolerance at plan time ``t_rel`` (its planned error + quantisation + margin)."""
        return float(self._budget.tolerance_deg(float(np.interp(t_rel, self._promise_t, self._promise_err))))

    def _score(self, t_rel: float, meas: Sequence[float], at: float) -> tuple[float, float]:
        """A read-back at plan time ``t_rel`` against the satellite's line of sight then (the table's
        target, between rows along the great circle): (error, the plan's tolerance). From AOS to LOS
        (after --late: from the landing) it counts, in every phase: the worst error, the time above
        the tolerance (from the read-back before), the time without a read-back for longer than the
        follow window (not known to be within it)."""
        t, r = self.table, self.result
        # one sample, in floats (this runs on every read-back: numpy's per-call cost was most of it)
        i = min(max(int(np.searchsorted(t.t_s, t_rel)), 1), t.t_s.size - 1)
        t0, t1 = float(t.t_s[i - 1]), float(t.t_s[i])
        w = min(max((t_rel - t0) / max(t1 - t0, 1e-9), 0.0), 1.0)
        u = [(1 - w) * a + w * b for a, b in zip(self.los[i - 1].tolist(), self.los[i].tolist())]
        b = self.mount.forward_scalar([math.radians(float(x)) for x in meas], math.sin, math.cos)
        cross = (u[1] * b[2] - u[2] * b[1], u[2] * b[0] - u[0] * b[2], u[0] * b[1] - u[1] * b[0])
        # the angle between the beam and the (unnormalised) interpolated line of sight
        err = math.degrees(math.atan2(math.sqrt(sum(c * c for c in cross)), sum(x * y for x, y in zip(u, b))))
        if self.aim is not None:       # closed loop: fed with the read-back, scored against its estimate
            # at the instant the joints were read (the request's and the reply's midpoint), not the row's:
            # on a loaded host a read-back 30-50 ms after its row is a dish 0.02-0.05 deg further along,
            # which the filter would take for an along-track offset
            mid = self._read_mid_utc
            self.aim.observe(self.plan_t(mid) if math.isfinite(mid) and abs(mid - at) < 1.0 else t_rel, meas)
            closed = self.aim.error_deg(t_rel, meas)
            err = closed if closed == closed else err
        self.latest = ReadBack(at, t_rel, tuple(meas), err)
        tol = self._promise_tol(t_rel)
        lo, hi = max(self._scored[0], self._score_from), self._scored[1]
        if not lo <= t_rel <= hi:
            return err, tol
        if err == err and not err <= r.max_measured_error_deg:     # the worst so far: where it was said with it
            r.worst_error_t_s = t_rel
            stops = [f"{a.name} at its {'+' if q >= a.max_deg - STOP_NEAR_DEG else ''}"
                     f"{a.max_deg if q >= a.max_deg - STOP_NEAR_DEG else a.min_deg:g} deg end stop"
                     for a, q in zip(self.mount.axes, meas) if q >= a.max_deg - STOP_NEAR_DEG or q <= a.min_deg + STOP_NEAR_DEG]
            r.worst_error_where = ", ".join(stops)
            r.worst_error_at_los = bool(math.isfinite(hi) and hi - t_rel <= 2.0)
        r.max_measured_error_deg = float(np.fmax(r.max_measured_error_deg, err))
        prev = self._last_meas_t
        if prev is None and math.isfinite(lo):
            prev = lo                    # from AOS (the landing) to the first read-back
        if prev is not None:
            gap = t_rel - prev
            r.longest_gap_s = max(r.longest_gap_s, gap)
            if gap > self.opt.follow_window_s:
                r.seconds_unknown_s += gap
            elif err > tol:
                r.seconds_above_tolerance_s += gap
        self._last_meas_t = t_rel
        return err, tol

    def _lag_allowance_deg(self) -> float:
        """How far a rotator may lag a slew it follows (a continuation before its landing): its top
        rate over a command interval, a read-back and two rows (the read-back is taken before the
        row's command, of the motion a row older), beyond the arrival tolerance."""
        b = self._budget
        return (self.opt.arrival_tol_deg + b.info.resolution_deg + max(a.max_rate_deg_s for a in self.mount.axes)
                * (b.command_interval_s + self._readback_s() + 2 * b.cycle_s))

    def _drop_passed_rows(self, now: float) -> None:
        """Rows (and their commands) whose time has passed by more than a row are dropped, not sent
        late: tracking goes on at the row due now."""
        t, sch = self.table, self._sched
        k_now = int(np.searchsorted(t.t_s, self.plan_t(now) - self._budget.cycle_s - self._commanding_s()
                                    - self._readback_s(), side="right"))
        k_now = min(k_now, t.t_s.size - 1)
        if k_now <= self._k:
            return
        self.result.rows_dropped += k_now - self._k
        self._k = k_now
        self._j = max(self._j, int(np.searchsorted(sch.t_s, float(t.t_s[k_now]) - 1e-3)))

    def _tracking(self) -> None:
        t, r, opt, sch = self.table, self.result, self.opt, self._sched
        now = self.clock.now()
        late = now - self.utc(float(t.t_s[self._k]))
        if late > self._behind_limit_s():
            return self._behind(late)
        if late > self._budget.cycle_s + self._commanding_s() + self._readback_s() + 1e-3:
            self._drop_passed_rows(now)    # (a row late by one blocking exchange is not passed: Hamlib 901's 0.6 s)
        k = self._k
        n = t.t_s.size
        t_row = float(t.t_s[k])
        t_cmd = float(sch.t_s[self._j]) if self._j < sch.t_s.size else math.inf
        if t_cmd < t_row - 1e-3:                           # a scheduled command between rows
            late = now - self.utc(t_cmd)
            if late > self._behind_limit_s():
                return self._behind(late)
            q = sch.q_deg[self._j]
            self._j += 1
            sent, again = self._send(q, self.utc(t_cmd))
            self._log.row(t_cmd, "command", self._sent_q, self._nan(), sent=sent, plan=q)
            if again:
                return self._reconnected()
            self._due = self.utc(min(t_row, sch.t_s[self._j] if self._j < sch.t_s.size else math.inf))
            return
        q_cmd = t.q_deg[k]
        sent = math.nan
        meas, err, at = self._nan(), math.nan, math.nan
        planned = float(t.planned_error_deg[k])
        tol = self._promise_tol(t_row)
        # is the motion commanded followed? On the plan: the error within the row's tolerance; on a
        # continuation not yet landed (a slew far off the satellite, where the pointing error says
        # little of the motion): the read-back within a lag allowance of the row's joints
        slewing = planned > float(np.interp(t_row, self._promise_t, self._promise_err)) + LANDED_DEG
        follow_tol = self._lag_allowance_deg() if slewing else float(self._budget.tolerance_deg(planned))
        row_q = t.q_deg[k]
        info = self._budget.info
        command_here = t_cmd <= t_row + 1e-3
        crowded = command_here and info.command_s + self._readback_s() > opt.link_share * self._budget.cycle_s
        # ... unless deferring it would leave more than the follow window without one (a schedule's
        # commands on consecutive rows through Hamlib 901, 0.6 s a command: 4 s gaps, 'not tracked')
        crowded = crowded and (not math.isfinite(self._last_rb_t)
                               or t_row + self._budget.cycle_s - self._last_rb_t <= opt.follow_window_s + 1e-6)
        asked = t_row - self._last_rb_t >= self._budget.readback_interval_s - 1e-6 and not crowded
        missing = None                 # counted once the row is logged (a Ctrl-C in _send leaves it out)
        if not asked:                  # not asked by the link budget (or deferred off this command row)
            missing = "skipped"
        else:
            self._last_rb_t = t_row
            try:
                got, at, again = self._read(q_cmd)
            except (RotatorTimeoutError, ProtocolError) as exc:     # retried already: a missing read-back
                got, at, again = None, math.nan, False
                r.notes.append(f"no read-back at t={t_row:.1f} s: {exc}")
            if again:
                self._log.row(t_row, "reconnected", q_cmd, self._nan(), sent=sent)
                return self._reconnected()
            if got is None:
                missing = "failed"
                since = self._last_meas_t if self._last_meas_t is not None else float(t.t_s[self._checked.first_row])
                if t_row - since > opt.follow_window_s:
                    r.rows_without_readback += 1
                    r.rows_readback_failed += 1
                    r.tracking_rows += 1
                    self._log.row(t_row, "no-readback", q_cmd, self._nan(), math.nan, planned, tol)
                    return self._fail(EXIT_LOST, f"the rotator stopped answering: no read-back for "
                                                 f"{t_row - since:.1f} s since t={since:.1f} s (window "
                                                 f"{opt.follow_window_s:g} s): {r.notes[-1]}")
            else:
                meas = self._unwrap(got[:self._n()], q_cmd)
                err, tol = self._score(t_row, meas, at)
                r.rows_measured += 1
                self._adapt_readback(t_row)
                if self._starts is not None:
                    for i in self._starts.update(meas):
                        self._log.row(t_row, f"motor-start {self.mount.axis_names[i]}", q_cmd, meas, readback=at)
                    r.motor_starts = tuple(int(x) for x in self._starts.starts)
        if command_here:               # the command due at this row, after the read-back (which measures
            q_cmd = sch.q_deg[self._j]  # where the last command took the mount by this row's time)
            t_due = self.utc(sch.t_s[self._j])
            self._j += 1
            sent, again = self._send(q_cmd, t_due)
            if again:
                self._log.row(t_row, "reconnected", q_cmd, self._nan(), sent=sent)
                return self._reconnected()
        off = float(np.max(np.abs(np.asarray(meas) - row_q))) if slewing else err
        if off > follow_tol:
            if self._above_since is None:
                self._above_since, self._above_q = t_row, list(meas)
            self._last_above = (t_row, off, follow_tol, "read back {:.2f} deg from the joints commanded" if slewing
                                else "measured error {:.2f} deg")
        elif err == err:
            self._above_since = None
        if err <= tol:                 # back within the plan's own tolerance: drift recoveries start again
            self._drift_recoveries = 0
        self._log.row(t_row, "track", self._sent_q if sent == sent else q_cmd, meas, err, planned, tol, sent=sent,
                      readback=at, plan=q_cmd)
        r.tracking_rows += 1
        if missing is not None:
            r.rows_without_readback += 1
            if missing == "skipped":
                r.rows_readback_skipped += 1
            else:
                r.rows_readback_failed += 1
        if self.status is not None:
            self.status(t_row, err, meas)
        if self._above_since is not None and t_row - self._above_since >= opt.follow_window_s:
            t_err, err_last, tol_last, what = self._last_above     # the last read-back above (this row may have none)
            moved = float(np.max(np.abs(np.asarray(meas) - np.asarray(self._above_q)))) if err == err else 0.0
            if moved > opt.arrival_tol_deg and self._drift_recoveries < opt.max_recoveries:
                self._drift_recoveries += 1
                self._above_since = None
                self._log.row(t_row, "drifted", q_cmd, meas, err, planned, tol, readback=at)
                return self._start_recovery(f"drifted off the motion ({what.format(err_last)}, allowed {tol_last:.2f}"
                                            f" deg, for {opt.follow_window_s:g} s; recovery {self._drift_recoveries} "
                                            f"of {opt.max_recoveries})")
            self._log.row(t_row, "not-following", q_cmd, meas, err, planned, tol, readback=at)
            still = (f"it moved {moved:.2f} deg meanwhile" if moved <= opt.arrival_tol_deg else
                     f"{self._drift_recoveries} recoveries from the measured state did not bring it back")
            return self._fail(EXIT_NOT_FOLLOWING, f"the rotator does not follow: {what.format(err_last)} "
                              f"(read back at t={t_err:.1f} s) above the tolerance {tol_last:.2f} deg in every "
                              f"read-back for {t_row - self._above_since:.1f} s in a row, since the first of "
                              f"them at t={self._above_since:.1f} s (window {opt.follow_window_s:g} s; {still}); "
                              f"rotator stopped")
        self._k = k + 1
        if self._k >= n:
            return self._end_of_plan()
        nxt = float(t.t_s[self._k])
        if self._j < sch.t_s.size:
            nxt = min(nxt, float(sch.t_s[self._j]))
        self._due = self.utc(nxt)

    def _unwrap(self, meas: Sequence[float], q_cmd: Sequence[float]) -> list[float]:
        """A read-back as the joint nearest the command that it can mean (a controller may report
        400 deg as 40): the command plus the wrapped difference."""
        qc = np.asarray(q_cmd, float)
        return list(qc + wrapped_deg(np.asarray(meas, float) - qc))

    def _behind(self, late: float) -> None:
        r = self.result
        r.falls_behind += 1
        r.worst_behind_s = max(r.worst_behind_s, late)
        self._start_recovery(f"fell behind by {late:.2f} s")

    def _reconnected(self) -> None:
        self._start_recovery("reconnected")

    def _end_of_plan(self) -> None:
        r = self.result
        self._ran_to_los = True
        window = self.opt.follow_window_s
        lo, hi = max(self._scored[0], self._score_from), self._scored[1]
        last = self._last_meas_t if self._last_meas_t is not None else lo
        if math.isfinite(hi) and math.isfinite(last) and hi - 1e-6 - last > window:
            r.seconds_unknown_s += hi - 1e-6 - last          # the last read-back to LOS
            r.longest_gap_s = max(r.longest_gap_s, hi - 1e-6 - last)
        if r.rows_measured == 0:
            code, reason = EXIT_NOT_TRACKED, "ran to LOS without a single read-back: not tracked"
        elif r.seconds_above_tolerance_s > 0:
            code, reason = EXIT_NOT_TRACKED, (f"ran to LOS but not tracked: {r.seconds_above_tolerance_s:.1f} s "
                                              f"above the plan's tolerance")
        elif r.seconds_unknown_s > 0:
            code, reason = EXIT_NOT_TRACKED, (f"ran to LOS but not tracked: {r.seconds_unknown_s:.1f} s without a "
                                              f"read-back for longer than {window:g} s at a stretch (the longest "
                                              f"{r.longest_gap_s:.1f} s)")
        elif not math.isnan(r.joined_late_t_s):     # --late: tracked from the join's landing only
            aos = self._pass_span()[0]
            aos_text = (f"AOS (t={aos + 1e-6:.1f} s)" if math.isfinite(aos)
                        else f"the plan's start (t={self.table.t_s[0]:.1f} s)")
            code, reason = EXIT_OK, (f"tracked from t={r.joined_late_t_s:.1f} s to LOS (joined late: {aos_text}"
                                     f"..t={r.joined_late_t_s:.1f} s not tracked)")
            r.tracked = True
        else:
            code, reason = EXIT_OK, "pass tracked"
            r.tracked = True
        if code != EXIT_OK and not math.isnan(r.joined_late_t_s):   # a late start: what was never driven, too
            aos = self._pass_span()[0]
            aos_text = (f"AOS (t={aos + 1e-6:.1f} s)" if math.isfinite(aos)
                        else f"the plan's start (t={self.table.t_s[0]:.1f} s)")
            reason += (f"; scored from the late start's landing at t={r.joined_late_t_s:.1f} s ({aos_text}"
                       f"..t={r.joined_late_t_s:.1f} s not tracked)")
        r.exit_code, r.reason = code, reason
        self._stop = (code, reason, False)
        self.phase, self._due = Phase.FINISH, -math.inf

    def _finish(self) -> None:
        """Stop (always), park if asked, each a logged row; then DONE."""
        code, reason, park = self._stop if self._stop is not None else (self.result.exit_code, self.result.reason,
                                                                          False)
        r = self.result
        r.exit_code = code
        r.reason = reason
        if self._readback_times:           # the run's read-back times, once (not per row of the loop)
            r.readback_median_s = float(np.median(self._readback_times))
        t_now = self.plan_t(self.clock.now())
        self._flush_input()
        try:
            sent = self.clock.now()
            self.rotator.stop()
            self._log.row(t_now, "stop", self._nan(), self._nan(), sent=sent)
            stopped = "rotator stopped"
        except RotatorError as exc:
            self._log.row(t_now, "stop-failed", self._nan(), self._nan(), sent=self.clock.now())
            stopped = f"stop failed: {exc}"
        parked = ""
        if not park and not self.opt.park and code in (EXIT_INTERRUPTED, EXIT_TERMINATED, EXIT_HANGUP):
            parked = "; not parked (--park none)"
        elif park and r.commands_sent == 0:
            parked = "; not parked (nothing had been sent)"
        elif park and self.opt.park_deg is not None:
            target = [float(x) for x in self.opt.park_deg]
            try:
                sent = self.clock.now()
                self.rotator.set_position(target)
                self._log.row(t_now, "park", target, self._nan(), sent=sent)
                parked = f"; parking at {_fmt(target)} (--park; commanded, not waited for)"
            except (RotatorError, LimitError) as exc:
                self._log.row(t_now, "park-failed", target, self._nan(), sent=self.clock.now())
                parked = f"; park at {_fmt(target)} refused: {exc}"
        elif park:
            info = self._budget.info if self.budget else None
            if info is not None and info.can_park is False:
                self._log.row(t_now, "park-unavailable", self._nan(), self._nan())
                parked = (f"; not parked: {info.description} cannot park (no park of its own; --park A,B names "
                          f"a position)")
            else:
                try:
                    sent = self.clock.now()
                    self.rotator.park()
                    self._log.row(t_now, "park", self._nan(), self._nan(), sent=sent)
                    parked = "; park commanded (the rotator's own park position; not waited for)"
                except RotatorError as exc:
                    self._log.row(t_now, "park-failed", self._nan(), self._nan(), sent=self.clock.now())
                    parked = f"; park refused: {exc}"
        if code != EXIT_OK or stopped != "rotator stopped":
            r.reason = f"{reason}" + ("" if "stopped" in reason else f"; {stopped}") + parked
        r.tracked = code == EXIT_OK
        self.phase = Phase.DONE
        self._finalise()

    def ended_from_outside(self, why: str, exit_code: int = EXIT_NOT_TRACKED) -> TrackResult:
        """The result of a run ended from outside before it finished (the proxy's drive ended by its
        client: exit 6, not tracked; by the proxy's own Ctrl-C or SIGTERM: that signal's code): the
        truth measured so far, the rest named as not tracked."""
        r = self.result
        if self.phase is not Phase.DONE:
            r.exit_code, r.reason, r.tracked = exit_code, why, False
            if self._readback_times:
                r.readback_median_s = float(np.median(self._readback_times))
            self.phase = Phase.DONE
            self._finalise()
        return r

    def _finalise(self) -> None:
        if self.log is not None:
            self.result.rows_logged = self.log.rows
        self._say_untracked_tail()

    def _say_untracked_tail(self) -> None:
        """A run that ended before LOS (a failure, a stop, an interrupt) says the span it did not
        track: from its last read-back (or AOS, the landing after --late) to LOS."""
        r = self.result
        if self._ran_to_los or r.exit_code == EXIT_OK or "(LOS) not tracked" in r.reason:
            return
        lo, hi = max(self._scored[0], self._score_from), self._los_t()
        last = self._last_meas_t if self._last_meas_t is not None else lo
        start = max(last, lo) if math.isfinite(lo) else last
        if not (math.isfinite(start) and math.isfinite(hi)) or hi - start <= 1e-6:
            return
        r.seconds_untracked_s = hi - start
        r.reason += f"; t={start:.1f}..{hi:.1f} s (LOS) not tracked ({hi - start:.1f} s)"


@dataclass(frozen=True)
class Checked:
    """What the checks found and decided."""

    now_utc_s: float
    motion_start_utc_s: float
    first_row: int
    start_joints_deg: tuple
    slew_s: float
    preposition_utc_s: float
    late: bool
