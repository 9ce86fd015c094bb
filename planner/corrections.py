"""``<stem>.corrections.csv``: a closed loop's estimate over a pass, and the along-track offset a later
plan of the same satellite reuses (``plan-pass --time-offset FILE``).

The file is CSV with ``#`` comment lines first (``# key = value``: ``norad_id``, ``satellite``,
``elements_epoch``, ``aos``, ``mount``, ``estimator``; optional, but a ``norad_id`` that is not the
planned satellite's is refused), then a header row and one row per filter update:

========================  =====  ==================================================================
column                    unit   meaning
========================  =====  ==================================================================
time_utc                  ISO    the update's time, UTC (ISO 8601, ``Z``)
t_s                       s      the same, seconds from the plan's AOS
along_track_s             s      along-track time offset: the satellite is where the elements put it
                                 this much later (positive: ahead of the prediction;
                                 ``orbit.OffsetPropagator``'s ``time_offset_s``)
along_track_sigma_s       s      its 1-sigma
cross_track_km            km     cross-track offset along the orbit normal ``r x v`` (positive: left
                                 of the direction of travel)
cross_track_sigma_km      km     its 1-sigma
bias1_deg, bias2_deg      deg    the mount's pointing bias on its two tracking joints (AZ/EL:
                                 azimuth, elevation; X/Y: x, y)
bias1_sigma_deg,          deg    their 1-sigma
bias2_sigma_deg
level_db                  dB     the received level's offset from the link budget
converged                 0/1    1 once the estimate has settled (the estimator's own test)
========================  =====  ==================================================================

A later plan takes ``along_track_s`` from the last converged row (the estimate at the end of the pass,
on the most signal); along-track errors grow with the elements' age (km a day), so the offset
holds for the next passes of the same elements, not for new elements.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

COLUMNS = ("time_utc", "t_s", "along_track_s", "along_track_sigma_s", "cross_track_km", "cross_track_sigma_km",
           "bias1_deg", "bias1_sigma_deg", "bias2_deg", "bias2_sigma_deg", "level_db", "converged")
_NUMERIC = COLUMNS[1:-1]


@dataclass(frozen=True)
class TimeOffset:
    """The along-track offset a plan is made with, and where it came from."""

    along_track_s: float
    sigma_s: float | None = None
    source: str = "--time-offset"
    row_time_utc: str | None = None
    cross_track_km: float | None = None     # the file's cross-track estimate (reported, not applied)
    norad_id: str | None = None             # the file's satellite, when its header names it

    def check_satellite(self, norad_id: int | None) -> None:
        """Refuse an offset estimated on another satellite than the plan's."""
        if self.norad_id not in (None, "") and norad_id is not None and self.norad_id != str(norad_id):
            raise ValueError(f"the time offset's {self.source} is for NORAD {self.norad_id}, the plan is for {norad_id}")

    def to_dict(self) -> dict[str, object]:
        return {"along_track_s": self.along_track_s, "sigma_s": self.sigma_s, "source": self.source,
                "estimated_at_utc": self.row_time_utc, "cross_track_km_not_applied": self.cross_track_km}


def write_corrections(path: str | Path, rows: Iterable[Mapping[str, Any]],
                      header: Mapping[str, object] | None = None) -> Path:
    """Write a corrections file: ``header`` as ``# key = value`` lines, then ``COLUMNS`` (every row must
    have them all; ``converged`` as 0/1)."""
    path = Path(path)
    with path.open("w", newline="") as f:
        for k, v in (header or {}).items():
            f.write(f"# {k} = {v}\n")
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for n, row in enumerate(rows, 1):
            missing = [c for c in COLUMNS if c not in row]
            if missing:
                raise ValueError(f"corrections row {n} has no {', '.join(missing)}")
            w.writerow([row["time_utc"]] + [f"{float(row[c]):.9g}" for c in _NUMERIC] + [int(bool(row["converged"]))])
    return path


def read_corrections(path: str | Path) -> tuple[dict[str, str], list[dict[str, object]]]:
    """(header, rows) of a corrections file; every value checked (the message names the row and column)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"corrections file {str(path)!r} does not exist")
    header: dict[str, str] = {}
    lines = path.read_text().splitlines()
    body = []
    for line in lines:
        if line.startswith("#"):
            key, sep, value = line[1:].partition("=")
            if sep:
                header[key.strip()] = value.strip()
        elif line.strip():
            body.append(line)
    reader = csv.DictReader(body)
    missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise ValueError(f"corrections file {str(path)!r}: no column {', '.join(missing)} (expected {', '.join(COLUMNS)})")
    rows: list[dict[str, object]] = []
    for n, raw in enumerate(reader, 2):
        row: dict[str, object] = {"time_utc": raw["time_utc"]}
        for c in _NUMERIC:
            try:
                row[c] = float(raw[c])
            except (TypeError, ValueError):
                raise ValueError(f"corrections file {str(path)!r} line {n}: {c} = {raw[c]!r}, expected a number") from None
        if raw["converged"] not in ("0", "1"):
            raise ValueError(f"corrections file {str(path)!r} line {n}: converged = {raw['converged']!r}, expected 0 or 1")
        row["converged"] = raw["converged"] == "1"
        rows.append(row)
    return header, rows


def time_offset_from_file(path: str | Path, norad_id: int | None = None) -> TimeOffset:
    """The along-track offset of the last converged row of a corrections file. Refused: a file with
    no converged row, a non-finite offset, a ``norad_id`` header that is not ``norad_id``."""
    header, rows = read_corrections(path)
    done = [r for r in rows if r["converged"]]
    if not done:
        raise ValueError(f"corrections file {str(path)!r}: no converged row (of {len(rows)}): its estimate never "
                         f"settled, there is no offset to reuse")
    last = done[-1]
    s = float(last["along_track_s"])        # type: ignore[arg-type]
    if not math.isfinite(s):
        raise ValueError(f"corrections file {str(path)!r}: along_track_s = {s} in its last converged row")
    out = TimeOffset(s, float(last["along_track_sigma_s"]), f"corrections file {Path(path).name}",   # type: ignore[arg-type]
                     str(last["time_utc"]), float(last["cross_track_km"]), header.get("norad_id"))    # type: ignore[arg-type]
    out.check_satellite(norad_id)
    return out


def parse_time_offset(text: str) -> TimeOffset | Path:
    """``--time-offset``'s value: a number of seconds (a TimeOffset), else the path of a corrections file
    (read once the plan's satellite is known)."""
    try:
        s = float(text)
    except ValueError:
        return Path(text)
    if not math.isfinite(s) or abs(s) > 600.0:
        raise ValueError(f"--time-offset {text}: expected seconds within +-600 (an along-track offset) or a "
                         f"<stem>.corrections.csv file")
    return TimeOffset(s)
