"""The checks a live run makes before anything moves: each one refuses (``Refused``, exit 2) with the
value it found and what it expected, and says that nothing was sent.

These are the checks that need only the plan, the mount, the options and what the rotator says of
itself (``RotatorInfo``); ``TrackSession.check()`` reads the rotator and calls them in order: the
pass not over, the protocol's fields fit for the mount, the plan inside the rotator's travel, a
``--park`` position inside both travels, an on-off schedule on the protocol's step, and (``--late``)
a join that lands before LOS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import LimitError
from planner.setpoints import SetpointTable

from .drivers import RotatorInfo
from .report import _ago, _iso

if TYPE_CHECKING:
    from planner.mounts import Mount

    from .session import TrackOptions


class Refused(ValueError):
    """A check before motion failed; nothing was sent to the rotator."""

    exit_code = 2            # session.EXIT_REFUSED


def fmt_joints(q: Iterable[float]) -> str:
    """Joint angles as the messages give them: '(280.00, 45.00) deg'."""
    return "(" + ", ".join(f"{round(float(x), 2) + 0.0:.2f}" for x in q) + ") deg"


def with_article(word: str) -> str:
    """'an xy', 'an azel', 'a ...'"""
    return ("an " if word[:1] in "aeioux" else "a ") + word      # "an xy", "an azel"


def _toml_list(names: Iterable[str]) -> str:
    return "[" + ", ".join(f'"{n}"' for n in names) + "]"


def check_not_over(now: float, los_utc: float, first_utc: float, mount: Mount, opt: TrackOptions) -> None:
    """Refused when LOS has passed, with the --now that would rehearse the pass (time for the longest slew)."""
    if now < los_utc:
        return
    longest = max(opt.lead_s, max((a.max_deg - a.min_deg) / a.max_rate_deg_s for a in mount.axes) + opt.settle_s)
    raise Refused(f"the pass is over: LOS was {_iso(los_utc)}, {_ago(now - los_utc)} (clock {_iso(now)}); "
                  f"nothing was sent. Plan a coming pass, or rehearse this one with --now "
                  f"{_iso(math.floor(first_utc - longest))} (time for the longest slew)")


def check_fields(info: RotatorInfo, mount: Mount) -> None:
    """A rotator that takes azimuth and elevation cannot drive other joints without a [protocol] table."""
    if info.fields == "azel" and not mount.protocol_axes and mount.type != "azel":
        raise Refused(f"the plan is for {with_article(mount.type)} mount ({mount.name!r}, axes "
                      f"{', '.join(mount.axis_names)}) but {info.description} takes azimuth and elevation: "
                      f"its joints would be sent as az/el. Give --mount a mount file with a [protocol] "
                      f"table (which joint goes in which field, as sign * joint + offset), e.g. a copy of "
                      f"the preset with: [protocol] axes = {_toml_list(mount.axis_names[-2:])}, offset_deg "
                      f"= [90.0, 90.0], sign = [1, 1]; or drive {with_article(mount.type)} rotator")


def protocol_fields(mount: Mount, q_deg: ArrayLike) -> tuple[NDArray[np.float64], list[str]]:
    """Joint positions (rows) in the rotator's two protocol fields, with the fields' names."""
    q = np.atleast_2d(np.asarray(q_deg, float))
    if mount.protocol_axes:
        idx = [mount.axis_names.index(a) for a in mount.protocol_axes]
        fields = np.stack([mount.protocol_signs[k] * q[:, i] + mount.protocol_offsets_deg[k]
                           for k, i in enumerate(idx)], axis=1)
        return fields, [f"{f} field ({a})" for f, a in zip(("azimuth", "elevation"), mount.protocol_axes)]
    return q[:, :2], ["azimuth", "elevation"]


def check_travel(table: SetpointTable, info: RotatorInfo, k0: int) -> None:
    """Every row from the first one driven inside the travel the rotator reports."""
    q = table.q_deg[k0:]
    if info.fields == "joints":
        fields, names = q, list(table.mount.axis_names)
    else:
        fields, names = protocol_fields(table.mount, q)
    assert info.travel_deg is not None       # called for a travel the rotator reports
    for c, ((lo, hi), name) in enumerate(zip(info.travel_deg, names)):
        bad = (fields[:, c] < lo - 1e-9) | (fields[:, c] > hi + 1e-9)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            r = k + k0
            raise Refused(f"the plan leaves the rotator's travel: row {r + 2} ({table.time_utc[r]}) has "
                          f"{name} {fields[k, c]:.3f} deg, outside {lo:g}..{hi:g} deg ({info.travel_source}, "
                          f"{info.description}); plan for a mount with this travel. Nothing was sent")


def check_park(opt: TrackOptions, mount: Mount, info: RotatorInfo) -> None:
    """A --park position is refused if it is not the mount's joints or lies outside the mount's
    travel or the rotator's (naming the value and the travel)."""
    q = opt.park_deg
    if not opt.park or q is None:
        return
    text = ",".join(f"{float(x):g}" for x in q)
    if len(q) != mount.n_axes or not all(math.isfinite(float(x)) for x in q):
        raise Refused(f"--park {text}: expected {mount.n_axes} finite joint angles ({', '.join(mount.axis_names)}) "
                      f"in degrees; nothing was sent")
    for x, a in zip(q, mount.axes):
        if not a.min_deg - 1e-9 <= float(x) <= a.max_deg + 1e-9:
            raise Refused(f"--park {text}: {a.name} {float(x):g} deg is outside the mount's travel "
                          f"{a.min_deg:g}..{a.max_deg:g} deg ({mount.name or mount.type}); nothing was sent")
    if info.travel_deg is not None and info.fields != "joints":
        fields, names = protocol_fields(mount, [float(x) for x in q])
        for v, (lo, hi), name in zip(fields[0], info.travel_deg, names):
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise Refused(f"--park {text}: {name} {v:g} deg is outside the rotator's travel {lo:g}..{hi:g} "
                              f"deg ({info.travel_source}, {info.description}); nothing was sent")


def park_line(opt: TrackOptions, info: RotatorInfo | None) -> str:
    """What a Ctrl-C / SIGTERM / SIGHUP does after the stop (said before the run starts)."""
    head = "on Ctrl-C, SIGTERM or SIGHUP: stop"
    if not opt.park:
        return f"{head} only (--park none)"
    if opt.park_deg is not None:
        return f"{head}, then park at {fmt_joints(opt.park_deg)} (--park)"
    if info is not None and info.can_park is False:
        return f"{head} only: {info.description} has no park of its own (--park A,B names a park position)"
    maybe = " (if its backend can: it does not say)" if info is not None and info.can_park is None else ""
    return f"{head}, then the rotator's own park{maybe} (--park own; --park none only stops)"


def check_wire_step(table: SetpointTable, schedule_q_deg: NDArray[np.float64], info: RotatorInfo,
                    step: float) -> None:
    """An on-off schedule goes out as planned only if its targets are on the step the protocol
    carries (a 0.5 deg grid through GS-232's whole degrees would not: other targets, other motor
    starts)."""
    mount = table.mount
    res = getattr(mount.controller, "resolution_deg", 0.0)
    rows = [(2, table.q_deg[0])] + [(j + 3, q) for j, q in enumerate(schedule_q_deg)]
    for row, q in rows:
        off = np.abs(np.asarray(q) / step - np.round(np.asarray(q) / step)) > 1e-6
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise Refused(f"schedule row {row} sends {mount.axes[i].name} to {q[i]:g} deg, but "
                          f"{info.resolution_source}: it would go out as {step * round(q[i] / step):g} deg and "
                          f"the motion and motor starts planned on the controller's {res:g} deg grid would "
                          f"not hold. Describe the controller with resolution_deg = {step:g} (or a multiple) "
                          f"and plan again, or use a protocol that carries {res:g} deg; nothing was sent")


def check_join(table: SetpointTable, here: Sequence[float], start_t: float, los_t: float, *, now: float,
               los_utc: float, left_s: float, cmd_s: float, scored_los_t: float) -> str:
    """--late: Ruckig's jerk-limited join from rest at ``here`` (clipped to the travel) at plan time
    ``start_t`` onto the moving plan (the slowest continuation the recovery can fall back on) must
    land before LOS (plan time ``los_t``); otherwise refused (nothing was sent). Returns the 'late
    start' note. ``now``, ``los_utc``: clock seconds; ``left_s``: the time to motion start
    (negative: started that long ago)."""
    from planner.options import StartState

    from .recovery import NoContinuation, continue_from
    clipped = tuple(float(np.clip(x, a.min_deg, a.max_deg)) for x, a in zip(here, table.mount.axes))
    try:
        cont = continue_from(StartState(start_t, clipped), table, None, cycle_s=cmd_s, los_t_s=scored_los_t)
        ts = cont.table.t_s[cont.table.t_s <= cont.landing_t_s + 1e-9]
        land_t = float(ts[-1])
    except NoContinuation as exc:         # lands after the plan's end: said as a landing after LOS
        land_t = exc.land_t_s
    except LimitError as exc:
        raise Refused(f"too late even to join: from {fmt_joints(here)}, {exc}; LOS is in {los_utc - now:.1f} s "
                      f"({_iso(los_utc)}); nothing was sent") from None
    need = land_t - start_t
    k = min(int(np.searchsorted(table.t_s, land_t)), table.t_s.size - 1)
    onto = f"the jerk-limited join from {fmt_joints(here)} onto the moving plan (there {fmt_joints(table.q_deg[k])})"
    if land_t >= los_t or land_t >= float(table.t_s[-1]):
        raise Refused(f"too late even to join: {onto} needs {need:.1f} s and would land at t={land_t:.1f} s, "
                      f"LOS is in {los_utc - now:.1f} s (t={los_t:.1f} s, {_iso(los_utc)}); nothing was sent")
    started = f"motion started {-left_s:.1f} s ago" if left_s < 0 else f"{left_s:.1f} s left before motion starts"
    return (f"late start ({started}): {onto} needs {need:.1f} s, landing at t={land_t:.1f} s, "
            f"{los_t - land_t:.1f} s before LOS; joining")


@dataclass(frozen=True)
class FloatOption:
    """A float option of track-pass and, with ``config_key``, of the proxy's config file: its range.
    A value beyond the highest can only be a mistake (a unit, a typo) and would turn a check off
    (--margin 1e6: the follow check passes anything) or overflow (--lead 1e12)."""

    flag: str
    attribute: str
    config_key: str | None
    low: float
    low_allowed: bool
    unit: str
    high: float | None = None
    why: str = ""

    def takes(self, v: float) -> bool:
        return (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                and (v >= self.low if self.low_allowed else v > self.low) and (self.high is None or v <= self.high))

    def expected(self) -> str:
        bound = f"{'>=' if self.low_allowed else '>'} {self.low:g}" + (f" and <= {self.high:g}" if self.high is not None
                                                                      else "")
        what = (f"a finite number {bound} {self.unit}" if self.unit.startswith("(")
                else f"a finite number of {self.unit} {bound}")
        return what + (f" ({self.why})" if self.why else "")


FLOAT_OPTIONS = (
    FloatOption("--margin", "margin", None, 0.0, True, "degrees", 10.0,
                "a wider margin no longer tells a dish that follows from one that does not"),
    FloatOption("--follow-window", "follow_window", None, 0.0, False, "seconds", 600.0,
                "longer is most of a pass: a stuck rotator would never stop the run"),
    FloatOption("--lead", "lead", None, 0.0, True, "seconds", 3600.0,
                "a slew takes minutes at most; an hour ahead is as good as any earlier"),
    FloatOption("--timeout", "timeout", "timeout_s", 0.0, False, "seconds", 60.0,
                "a rotator that takes longer to reply is gone, and the 10 Hz loop would wait on it"),
    FloatOption("--speedup", "speedup", None, 0.0, True, "(0: as fast as possible)"),
    FloatOption("--idle-timeout", "idle_timeout", "idle_timeout_s", 0.0, False, "seconds", 86400.0,
                "a day; longer keeps a silent client in control for good"),
    FloatOption("--refresh-hours", "refresh_hours", "refresh_hours", 0.0, False, "hours", 720.0,
                "30 days; elements go stale within days"),
    FloatOption("--max-age-days", "max_age_days", "max_element_age_days", 0.0, False, "days", 365.0,
                "SGP4 elements a year from their epoch are kilometres off"),
)
FLOAT_CONFIG_KEYS = {o.config_key: o for o in FLOAT_OPTIONS if o.config_key is not None}

