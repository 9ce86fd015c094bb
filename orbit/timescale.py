"""UTC time at the edges (numpy.datetime64, ISO 8601) and inside (float seconds since J2000).

Inside the orbit package a time is ``t_s``: seconds of UTC since 2000-01-01T12:00:00 UTC, counted
as numpy counts datetime64 (every day has 86400 s, leap seconds are not counted). This is the
same convention as the Julian dates the ``sgp4`` library takes (its ``jday`` ignores leap
seconds as well), so no leap-second table is needed. A float64 of ~8e8 s resolves 0.1 us.
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

J2000_UTC = np.datetime64("2000-01-01T12:00:00", "ns")
JD_J2000 = 2451545.0
SECONDS_PER_DAY = 86400.0


def as_datetime64(value) -> np.ndarray:
    """ISO 8601 text, datetime, datetime64 or a sequence of them -> datetime64[ns] array (UTC).

    Text with a zone other than UTC ('Z' or '+00:00') is refused.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=object))
    out = np.empty(arr.shape, dtype="datetime64[ns]")
    for i, v in enumerate(arr.flat):
        out.flat[i] = _one_datetime64(v)
    return out


def _one_datetime64(v) -> np.datetime64:
    if isinstance(v, np.datetime64):
        return v.astype("datetime64[ns]")
    if isinstance(v, _dt.datetime):
        if v.tzinfo is not None:
            v = v.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        return np.datetime64(v, "ns")
    if isinstance(v, str):
        text = v.strip()
        if text.endswith("Z"):
            text = text[:-1]
        elif text.endswith("+00:00"):
            text = text[:-6]
        try:
            return np.datetime64(text, "ns")
        except ValueError:
            raise ValueError(f"time {v!r} is not ISO 8601 UTC (expected e.g. '2023-07-04T12:00:00Z')") from None
    raise TypeError(f"time {v!r} of type {type(v).__name__} is not a datetime64, datetime or ISO 8601 text")


def to_seconds(times) -> np.ndarray:
    """datetime64 / ISO text (scalar or array) -> float seconds since J2000 UTC, shape (N,)."""
    dt = as_datetime64(times)
    return (dt - J2000_UTC).astype("timedelta64[ns]").astype(np.int64) / 1e9


def from_seconds(t_s) -> np.ndarray:
    """Float seconds since J2000 UTC -> datetime64[ns] array."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    return J2000_UTC + np.round(t * 1e9).astype("timedelta64[ns]")


def isoformat(t_s: float, digits: int = 1) -> str:
    """One time as ISO 8601 UTC text with a trailing 'Z', rounded to `digits` decimals of a second."""
    unit = {0: "s", 1: "ms", 2: "ms", 3: "ms"}.get(digits, "us")
    text = str(np.datetime_as_string(from_seconds(t_s)[0], unit=unit))
    if 0 < digits < 3 and "." in text:
        text = text[: len(text) - (3 - digits)]
    return text + "Z"


def jd_split(t_s) -> tuple[np.ndarray, np.ndarray]:
    """Seconds since J2000 -> (whole Julian date at midnight, fraction of day), as sgp4 wants."""
    t = np.asarray(t_s, dtype=float)
    days = np.floor((t + 43200.0) / SECONDS_PER_DAY)
    fr = (t + 43200.0 - days * SECONDS_PER_DAY) / SECONDS_PER_DAY
    return JD_J2000 - 0.5 + days, fr


def seconds_from_jd(jd, fr=0.0) -> np.ndarray:
    """(Julian date, fraction) -> seconds since J2000."""
    return ((np.asarray(jd, float) - JD_J2000) + np.asarray(fr, float)) * SECONDS_PER_DAY
