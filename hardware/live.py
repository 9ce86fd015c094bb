"""The live loop: stream a setpoint file to a rotator on the UTC clock, read back, log, recover.

``track(table, rotator, ...)`` pre-positions on the first setpoint before AOS, then at each
setpoint's time sends it (at most as fast as the driver takes commands), reads the position
back, computes the measured pointing error against the true line of sight (the file's target
columns) and writes a CSV log row, flushed at once, so a crash loses nothing logged.

Faults: a timeout or a garbled reply is retried (``retries``); a dropped connection is
reconnected with backoff and tracking rejoins the plan with a Ruckig jerk-limited join from
the measured position onto the plan's state a little later; an axis whose
following error keeps growing while it is commanded to move is a stall: the rotator is stopped
and the loop ends with EXIT_STALL. Ctrl-C stops and parks the rotator (EXIT_INTERRUPTED).
Nothing is ever sent outside the mount's travel: the file is validated first, and the driver
checks every position again.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import orbit
from planner.mounts import pointing_error_deg
from planner.setpoints import SetpointTable
from orbit.frames import enu_from_azimuth_elevation

from .drivers import Rotator
from .errors import ConnectionLostError, ProtocolError, RotatorError, RotatorTimeoutError

EXIT_OK, EXIT_REFUSED, EXIT_STALL, EXIT_LOST, EXIT_INTERRUPTED = 0, 2, 3, 4, 130

def log_columns(axis_names) -> list[str]:
    return (["time_utc", "t_s", "event"] + [f"cmd_{a}_deg" for a in axis_names] + [f"meas_{a}_deg" for a in axis_names]
            + ["measured_error_deg", "planned_error_deg"])


class RealClock:
    """UTC seconds since J2000 now, and a sleep."""

    UNIX_J2000_S = 946_728_000.0   # 2000-01-01T12:00:00 UTC in Unix seconds

    def now(self) -> float:
        return time.time() - self.UNIX_J2000_S

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)


class SimClock:
    """Simulated UTC for accelerated runs: ``sleep`` advances time at once (``speedup`` = inf) or
    waits dt / speedup of real time."""

    def __init__(self, start_s: float, speedup: float = math.inf):
        self.t = float(start_s)
        self.speedup = speedup

    def now(self) -> float:
        return self.t

    def monotonic(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        if dt > 0:
            if math.isfinite(self.speedup):
                time.sleep(dt / self.speedup)
            self.t += dt


@dataclass
class TrackOptions:
    lead_s: float = 30.0                 # pre-position this long before AOS at the latest
    retries: int = 2
    backoff_s: tuple[float, ...] = (0.2, 0.5, 1.0, 2.0, 4.0)
    stall_deg: float = 3.0               # following error that, growing, means a stall
    stall_window_s: float = 3.0
    max_rate_hz: float = 10.0


@dataclass
class TrackResult:
    exit_code: int
    reason: str
    rows_logged: int
    commands_sent: int
    retries: int = 0
    reconnects: int = 0
    max_measured_error_deg: float = float("nan")
    notes: list = field(default_factory=list)


def _plan_state(table: SetpointTable):
    def state(t_rel):
        i = int(np.clip(np.searchsorted(table.t_s, t_rel), 0, table.t_s.size - 1))
        return table.q_deg[i], table.rate_deg_s[i], table.accel_deg_s2[i]
    return state


def _rejoin(table, rotator, clock, aos, attempt, log, result, cycle_s) -> int:
    """After a gap: read where the mount is, stream a Ruckig join (from rest there onto the plan's
    state at a later time, within the limits), and return the plan index to resume at."""
    from planner.timing import join
    meas, _ = attempt(rotator.read_joints, list(table.q_deg[0]))
    t_now = clock.now() - aos
    if meas is None:
        return int(np.searchsorted(table.t_s, t_now))
    ts, q, _, _ = join(table.mount.axes, meas[:table.mount.n_axes], _plan_state(table), t_now, cycle_s)
    for t_rel, qj in zip(ts[1:], q[1:]):
        wait = aos + t_rel - clock.now()
        if wait > 0:
            clock.sleep(wait)
        attempt(rotator.set_position, list(qj))
        result.commands_sent += 1
        log(float(t_rel), "rejoin", qj, [float("nan")] * len(qj), float("nan"), 0.0)
    result.notes.append(f"rejoined the plan at t={ts[-1]:.1f} s after {ts[-1] - ts[0]:.1f} s of jerk-limited join")
    return int(np.searchsorted(table.t_s, ts[-1] + 1e-9))


def aos_seconds(table: SetpointTable) -> float:
    return float(orbit.to_seconds(table.time_utc[0])[0]) - float(table.t_s[0])


def track(table: SetpointTable, rotator: Rotator, log_path: Path, *, clock=None,
          options: TrackOptions | None = None, status=None) -> TrackResult:
    clock = clock or RealClock()
    opt = options or TrackOptions()
    aos = aos_seconds(table)
    los = enu_from_azimuth_elevation(table.target_azimuth_deg, table.target_elevation_deg)
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    result = TrackResult(EXIT_OK, "pass tracked", 0, 0)
    mount = table.mount
    with open(log_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(log_columns(mount.axis_names))
        fh.flush()

        def log(t_rel, event, cmd, meas, err, planned):
            w.writerow([orbit.isoformat(aos + t_rel, 3), f"{t_rel:.3f}", event,
                        *(f"{x:.6f}" for x in cmd), *(f"{x:.6f}" if x == x else "" for x in meas),
                        "" if err != err else f"{err:.6f}", f"{planned:.6f}"])
            fh.flush()
            result.rows_logged += 1

        def attempt(fn, *args):
            """(value, reconnected): a driver call with retries and reconnects; after a reconnect
            the call is not repeated (the loop resumes at the current plan time)."""
            tries = 0
            while True:
                try:
                    return fn(*args), False
                except (RotatorTimeoutError, ProtocolError) as exc:
                    tries += 1
                    result.retries += 1
                    if tries > opt.retries:
                        raise
                    result.notes.append(f"retry after: {exc}")
                    if hasattr(rotator, "t"):
                        rotator.t.flush_input()
                except ConnectionLostError as exc:
                    if not hasattr(rotator, "reconnect"):
                        raise
                    for k, wait in enumerate(opt.backoff_s):
                        clock.sleep(wait)
                        try:
                            rotator.reconnect()
                            result.reconnects += 1
                            result.notes.append(f"reconnected after {k + 1} attempt(s): {exc}")
                            break
                        except ConnectionLostError:
                            continue
                    else:
                        raise ConnectionLostError(f"gave up reconnecting after {len(opt.backoff_s)} attempts: {exc}")
                    return None, True

        try:
            # pre-position on the first setpoint
            attempt(rotator.set_position, table.q_deg[0])
            result.commands_sent += 1
            log(table.t_s[0] - max(0.0, aos - clock.now()), "preposition", table.q_deg[0],
                [math.nan] * mount.n_axes, math.nan, table.planned_error_deg[0])
            growth = []
            k = 0
            n = table.t_s.size
            min_dt = max(1.0 / opt.max_rate_hz, rotator.min_interval_s)
            last_sent = -math.inf
            rejoin = False
            while k < n:
                t_rel = float(table.t_s[k])
                wait = aos + t_rel - clock.now()
                if rejoin:                # after a reconnect: join the plan from where the mount is
                    rejoin = False
                    k = _rejoin(table, rotator, clock, aos, attempt, log, result, min_dt)
                    continue
                if wait > 0:
                    clock.sleep(wait)
                elif wait < -0.5:       # behind: join the plan where it is now
                    k = _rejoin(table, rotator, clock, aos, attempt, log, result, min_dt)
                    if k >= n:
                        break
                    continue
                q_cmd = table.q_deg[k]
                event = "track"
                if t_rel - last_sent >= min_dt - 1e-9:
                    _, again = attempt(rotator.set_position, q_cmd)
                    if again:
                        event, rejoin = "reconnected", True
                    else:
                        result.commands_sent += 1
                    last_sent = t_rel
                meas, again = attempt(rotator.read_joints, list(q_cmd))
                if again:
                    event, rejoin = "reconnected", True
                if meas is None:
                    meas = [math.nan] * mount.n_axes
                    err = math.nan
                else:
                    b = mount.forward(np.array([meas[:mount.n_axes]]))
                    err = float(pointing_error_deg(b, los[k:k + 1])[0])
                    result.max_measured_error_deg = float(np.fmax(result.max_measured_error_deg, err))   # NaN: none yet
                    # stall: the following error grows past stall_deg over the window while commanded
                    follow = float(np.max(np.abs(np.asarray(meas[:mount.n_axes]) - q_cmd)))
                    growth.append((t_rel, follow))
                    growth = [g for g in growth if g[0] >= t_rel - opt.stall_window_s]
                    if follow > opt.stall_deg and len(growth) > 2 and growth[-1][1] > growth[0][1] + 0.5 * opt.stall_deg:
                        log(t_rel, "stall", q_cmd, meas, err, table.planned_error_deg[k])
                        attempt(rotator.stop)
                        result.exit_code, result.reason = EXIT_STALL, (
                            f"stall at t={t_rel:.1f} s: following error {follow:.2f} deg and growing; rotator stopped")
                        return result
                log(t_rel, event, q_cmd, meas, err, table.planned_error_deg[k])
                if status is not None:
                    status(t_rel, err, meas)
                k += 1
            attempt(rotator.stop)
        except KeyboardInterrupt:
            try:
                rotator.stop()
                rotator.park()
            except RotatorError:
                pass
            result.exit_code, result.reason = EXIT_INTERRUPTED, "interrupted: rotator stopped and parked"
        except ConnectionLostError as exc:
            result.exit_code, result.reason = EXIT_LOST, f"connection lost: {exc}"
        except RotatorError as exc:
            try:
                rotator.stop()
            except RotatorError:
                pass
            result.exit_code, result.reason = EXIT_LOST, f"rotator failed: {exc}"
    return result
