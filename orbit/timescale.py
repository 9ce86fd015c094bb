"""UTC time at the edges (numpy.datetime64, ISO 8601) and inside (float seconds since J2000).

Inside the orbit package a time is ``t_s``: seconds of UTC since 2000-01-01T12:00:00 UTC, counted
as numpy counts datetime64 (every day has 86400 s, leap seconds are not counted). This is the
same convention as the Julian dates the ``sgp4`` library takes (its ``jday`` ignores leap
seconds as well), so no leap-second table is needed. A float64 of ~8e8 s resolves 0.1 us.
"""

from __future__ import annotations

import datetime as _dt
import re
from typing import Any

import numpy as np

J2000_UTC = np.datetime64("2000-01-01T12:00:00", "ns")
JD_J2000 = 2451545.0
SECONDS_PER_DAY = 86400.0


def as_datetime64(value: Any) -> np.ndarray:
    """ISO 8601 text, datetime, datetime64 or a sequence of them -> datetime64[ns] array (UTC).

    Text is read by ``datetime.fromisoformat`` (basic and extended forms, 'Z', a date alone);
    an offset such as '+02:00' is converted to UTC (:func:`utc_offset_note` states it), and text
    without a zone is UTC. Fractions of a second keep their nanoseconds.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=object))
    out = np.empty(arr.shape, dtype="datetime64[ns]")
    for i, v in enumerate(arr.flat):
        out.flat[i] = _one_datetime64(v)
    return out


def _one_datetime64(v: Any) -> np.datetime64:
    if isinstance(v, np.datetime64):
        return v.astype("datetime64[ns]")
    if isinstance(v, _dt.datetime):
        if v.tzinfo is not None:
            v = v.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        return np.datetime64(v, "ns")
    if isinstance(v, str):
        return _parse_iso(v)
    raise TypeError(f"time {v!r} of type {type(v).__name__} is not a datetime64, datetime or ISO 8601 text")


_FRACTION = re.compile(r"^(.*T?\d{2}:?\d{2}:?\d{2})[.,](\d+)(.*)$")


def _parse_iso(v: str) -> np.datetime64:
    text = v.strip()
    frac_ns = 0
    m = _FRACTION.match(text)
    if m:                                   # datetime keeps microseconds: carry the digits ourselves
        head, digits, zone = m.groups()
        frac_ns = int((digits + "000000000")[:9])
        text = head + zone
    try:
        d = _dt.datetime.fromisoformat(text)
    except ValueError as exc:
        why = str(exc)
        if why.startswith("offset must be"):
            why = "offset must be within -24..+24 h"
        if why.startswith("Invalid isoformat") or not why:
            raise ValueError(f"time {v!r} is not ISO 8601 (expected e.g. '2023-07-04T12:00:00Z' or "
                             f"'2023-07-04T14:00:00+02:00')") from None
        raise ValueError(f"time {v!r} is ISO 8601 in form but not a valid time: {why}") from None
    if d.tzinfo is not None:
        d = d.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return np.datetime64(d, "ns") + np.timedelta64(frac_ns, "ns")


def utc_offset_note(text: str) -> str | None:
    """'2023-07-04T14:00+02:00 is 2023-07-04T12:00:00Z' for text with a zone other than UTC, else None."""
    try:
        d = _dt.datetime.fromisoformat(_FRACTION.sub(r"\1\3", text.strip()))
    except ValueError:
        return None
    off = d.utcoffset()
    if off is None or off == _dt.timedelta(0):
        return None
    minutes = round(off.total_seconds() / 60)
    sign = "+" if minutes >= 0 else "-"
    return (f"{text.strip()} is {isoformat(float(to_seconds(text)[0]), 3)} "
            f"(UTC{sign}{abs(minutes) // 60:02d}:{abs(minutes) % 60:02d} converted to UTC)")


def to_seconds(times: Any) -> np.ndarray:
    """datetime64 / ISO text (scalar or array) -> float seconds since J2000 UTC, shape (N,)."""
    dt = as_datetime64(times)
    return (dt - J2000_UTC).astype("timedelta64[ns]").astype(np.int64) / 1e9


def from_seconds(t_s: Any) -> np.ndarray:
    """Float seconds since J2000 UTC -> datetime64[ns] array."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    return J2000_UTC + np.round(t * 1e9).astype("timedelta64[ns]")


_J2000_DATETIME = _dt.datetime(2000, 1, 1, 12, 0, 0)


def isoformat(t_s: float, digits: int = 1) -> str:
    """One time as ISO 8601 UTC text with a trailing 'Z', to `digits` decimals of a second: the time
    to the nanosecond (as ``from_seconds``), then cut to the unit (``numpy.datetime_as_string``'s
    text: seconds for 0, milliseconds for 1-3 cut to ``digits``, microseconds beyond). In plain
    Python: a track log writes three of these a row."""
    ns = round(float(t_s) * 1e9)
    unit_ns = 1_000_000_000 if digits == 0 else 1_000_000 if 0 < digits <= 3 else 1_000
    whole_s, sub_ns = divmod(ns - ns % unit_ns, 1_000_000_000)
    text = (_J2000_DATETIME + _dt.timedelta(seconds=whole_s)).isoformat()
    if digits == 0:
        return text + "Z"
    frac = f"{sub_ns // 1_000_000:03d}" if digits <= 3 else f"{sub_ns // 1_000:06d}"
    return f"{text}.{frac[:digits] if digits < 3 else frac}Z"


def jd_split(t_s: Any) -> tuple[np.ndarray, np.ndarray]:
    """Seconds since J2000 -> (whole Julian date at midnight, fraction of day), as sgp4 wants."""
    t = np.asarray(t_s, dtype=float)
    days = np.floor((t + 43200.0) / SECONDS_PER_DAY)
    fr = (t + 43200.0 - days * SECONDS_PER_DAY) / SECONDS_PER_DAY
    return JD_J2000 - 0.5 + days, fr


def seconds_from_jd(jd: Any, fr: Any = 0.0) -> np.ndarray:
    """(Julian date, fraction) -> seconds since J2000."""
    return ((np.asarray(jd, float) - JD_J2000) + np.asarray(fr, float)) * SECONDS_PER_DAY
