"""The pass listing behind ``plan-pass --list``: elements + station + window -> passes."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import orbit


@dataclass(frozen=True)
class PassListRequest:
    """What to list. ``elements`` None means the bundled example; ``start`` None means its epoch
    (for the bundled example) or now (for a user's file)."""

    elements: Path | None = None
    satellites: tuple[str, ...] = ()
    station: str = "fer-zagreb"
    start: str | None = None
    hours: float = 24.0
    min_elevation_deg: float = 0.0
    skip_bad: bool = False
    dut1_s: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.hours, (int, float)) and math.isfinite(self.hours) and 0 < self.hours <= 24 * 366):
            raise ValueError(f"hours = {self.hours!r}, expected a window of more than 0 and at most 8784 h")


@dataclass(frozen=True)
class PassList:
    passes: list[orbit.Pass]
    station: orbit.Station
    start_s: float
    end_s: float
    problems: tuple[orbit.ElementsError, ...] = ()
    notes: tuple[str, ...] = field(default=())


def list_passes(req, progress=None, *, stale_notes: bool = True) -> PassList:
    """Load, select, search. Warnings (stale elements, propagation flags) become ``notes``.

    ``req`` is a PassListRequest or anything with its fields (the planning request reuses this).
    """
    path = req.elements or orbit.bundled_elements_path()
    cat = orbit.load_elements(path, skip_bad=req.skip_bad)
    sats = cat.select(list(req.satellites))
    station = orbit.station_from_text(req.station)
    if req.start is not None:
        start_s = float(orbit.to_seconds(req.start)[0])
    elif req.elements is None:
        start_s = math.floor(max(s.epoch_s for s in sats) / 60.0) * 60.0
    else:
        start_s = float(orbit.to_seconds(np.datetime64("now", "s"))[0])
    end_s = start_s + req.hours * 3600.0
    kinds = (orbit.StaleElementsWarning, orbit.PropagationWarning) if stale_notes else (orbit.PropagationWarning,)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        passes = orbit.find_passes(sats, station, orbit.from_seconds(start_s)[0], orbit.from_seconds(end_s)[0],
                                   req.min_elevation_deg, dut1_s=req.dut1_s, progress=progress)
    notes = tuple(str(w.message) for w in caught if issubclass(w.category, kinds))
    return PassList(passes, station, start_s, end_s, cat.problems, notes)
