"""The live run: stream a setpoint file to a rotator on the UTC clock, read back, log, recover.

``track(table, rotator, log_path, ...)`` runs one ``hardware.session.TrackSession``: checks
before motion (the pass not over, time to pre-position, the plan's mount type and travel against
the rotator's), pre-position at the pre-position time, arrival (the read-back within a tolerance
of the first setpoint before tracking starts), tracking (each setpoint at its time, commands and
read-backs as often as the link carries, the measured pointing error against the tolerance), and
finish (stop, park, each logged). The phases, options, results and exit codes live in
``hardware.session``; the clocks in ``hardware.clocks``; this module is their front.

Faults: a timeout or a garbled reply is retried (``retries``); a dropped connection is
reconnected with backoff; then, as after a loop that fell behind or drift while moving, the one
recovery path: the dish read twice, its moving state estimated, and a continuation from it
spliced in (``hardware.recovery``: a re-plan of the plan at hand, else Ruckig's jerk-limited join
from the moving state); a rotator whose measured error stays above the tolerance for
``follow_window_s`` without moving is stopped (EXIT_NOT_FOLLOWING). Ctrl-C, SIGTERM and SIGHUP
stop and park (a park the rotator cannot do is reported as such). Nothing is ever sent outside
the mount's travel: the file is validated first, and the driver checks every position again.
"""

from __future__ import annotations

from pathlib import Path

from planner.setpoints import SetpointTable

from .checks import Refused
from .clocks import Clock, RealClock, RehearsalClock, SimClock
from .drivers import Rotator
from .report import (
    Budget,
    CommandSchedule,
    ReadBack,
    TrackResult,
    log_columns,
    next_free_log,
    plan_epoch_s,
    row_schedule,
)
from .session import (
    EXIT_CODES,
    EXIT_HANGUP,
    EXIT_INTERRUPTED,
    EXIT_LOST,
    EXIT_NOT_ARRIVED,
    EXIT_NOT_FOLLOWING,
    EXIT_NOT_TRACKED,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_STALL,
    EXIT_TERMINATED,
    Phase,
    StatusCallback,
    Terminated,
    TrackOptions,
    TrackSession,
)

__all__ = ["EXIT_CODES", "EXIT_HANGUP", "EXIT_INTERRUPTED", "EXIT_LOST", "EXIT_NOT_ARRIVED", "EXIT_NOT_FOLLOWING",
           "EXIT_NOT_TRACKED",
           "EXIT_OK", "EXIT_REFUSED", "EXIT_STALL", "EXIT_TERMINATED", "Budget", "CommandSchedule", "Phase",
           "ReadBack", "RealClock", "RehearsalClock", "Refused", "SimClock", "Terminated", "TrackOptions",
           "TrackResult", "TrackSession", "aos_seconds", "log_columns", "next_free_log", "row_schedule", "track",
           "Clock", "StatusCallback"]


def aos_seconds(table: SetpointTable) -> float:
    """UTC seconds (J2000) of the plan's t_s = 0."""
    return plan_epoch_s(table)


def track(table: SetpointTable, rotator: Rotator, log_path: Path, *, clock: Clock | None = None,
          options: TrackOptions | None = None, status: StatusCallback | None = None,
          schedule: CommandSchedule | None = None) -> TrackResult:
    """Run the whole session; a refusal is returned as an EXIT_REFUSED result (nothing sent, no log)."""
    session = TrackSession(table, rotator, log_path, clock=clock, options=options, status=status, schedule=schedule)
    try:
        return session.run()
    except Refused as exc:
        return TrackResult(EXIT_REFUSED, f"refused: {exc}", 0, 0)
