"""The pass listing behind ``plan-pass --list``: elements + station + window -> passes."""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

import orbit

from .errors import LimitError

if TYPE_CHECKING:
    from .mounts import Mount
    from .options import PlanOptions

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PassListRequest:
    """What to list. ``elements`` None means the bundled example; ``start`` None means its epoch
    (for the bundled example) or now (for a user's file)."""

    elements: Path | None = None
    satellites: tuple[str, ...] = ()
    station: str = "fer-zagreb"
    start: str | None = None
    hours: float = 24.0
    min_elevation_deg: float = 0.0  # the elevation mask: AOS and LOS are where a pass crosses it (trims)
    min_max_elevation_deg: float | None = None   # keep only passes culminating at least this high (filters)
    skip_bad: bool = False
    dut1_s: float = 0.0
    max_age_days: float = 14.0      # elements farther than this from the window are refused ...
    allow_stale: bool = False       # ... unless this is set (then one warning names them)
    time_offset_s: float = 0.0      # passes of the elements shifted along track (orbit.OffsetPropagator)

    def __post_init__(self) -> None:
        if not (isinstance(self.hours, (int, float)) and math.isfinite(self.hours) and 0 < self.hours <= 24 * 366):
            raise ValueError(f"hours = {self.hours!r}, expected a window of more than 0 and at most 8784 h")
        m = self.min_max_elevation_deg
        if m is not None and not (isinstance(m, (int, float)) and -90.0 <= m <= 90.0):
            raise ValueError(f"min_max_elevation_deg = {m!r}, expected -90..90 deg (the least culmination kept)")


@dataclass(frozen=True)
class PassList:
    passes: list[orbit.Pass]
    station: orbit.Station
    start_s: float
    end_s: float
    problems: tuple[orbit.ElementsError, ...] = ()
    notes: tuple[str, ...] = field(default=())
    dropped: tuple[orbit.DroppedSatellite, ...] = ()
    # with a mount: per pass, whether it crosses the mount's keyhole (needs_reshaping): "yes", "no",
    # or "unfit" (the mount's travel cannot hold it); None without a mount
    keyhole: tuple[str, ...] | None = None
    mount_name: str = ""


def needs_reshaping(p: orbit.Pass, mount: Mount, options: PlanOptions | None = None) -> bool:
    """Whether ``p`` crosses ``mount``'s keyhole: no strategy's plain reference stays within its
    limits (on an on-off mount, within the controller's fixed speeds). Raises LimitError when the
    mount's travel cannot hold the pass at all."""
    from .options import PlanOptions
    from .strategy import choose_strategies
    if mount.controller is not None:             # on-off: only the fixed speeds count
        from .schedule import crosses_keyhole
        return crosses_keyhole(p, mount)
    best = choose_strategies(p, mount, options or PlanOptions())[0][0]
    return best.score > 0.0


def keyhole_marks(passes: list[orbit.Pass], mount: Mount, progress: Callable[[int, int], None] | None = None
                  ) -> tuple[str, ...]:
    """``needs_reshaping`` per pass as "yes" / "no" / "unfit" (outside the travel)."""
    marks = []
    for n, p in enumerate(passes, 1):
        try:
            marks.append("yes" if needs_reshaping(p, mount) else "no")
        except LimitError:
            marks.append("unfit")
        if progress is not None:
            progress(n, len(passes))
    return tuple(marks)


def filter_by_max_elevation(passes: list[orbit.Pass], min_max_elevation_deg: float | None) -> list[orbit.Pass]:
    """The passes whose maximum elevation is at least ``min_max_elevation_deg`` (all of them for None).
    A pass cut by the window (already up at its start, still up at its end) is judged by its
    highest elevation within the window, as its ``max_elevation_deg`` is."""
    if min_max_elevation_deg is None:
        return list(passes)
    return [p for p in passes if p.max_elevation_deg >= min_max_elevation_deg]


def list_passes(req: PassListRequest, progress: Callable[[int, int], None] | None = None, *,
                stale_notes: bool = True, mount: Mount | None = None,
                keyhole_progress: Callable[[int, int], None] | None = None) -> PassList:
    """Load, select, refuse stale elements, search. Warnings become ``notes``, one line each:
    the element sets refused (or used anyway, with ``allow_stale``) for their age, the satellites
    dropped because their propagation failed, and (with ``stale_notes``) elements more than 3 days
    from the window. Raises ``orbit.StaleElementsError`` when every selected set is refused.

    ``req`` is a PassListRequest or anything with its fields (the planning request reuses this).
    ``req.min_elevation_deg`` is the elevation mask of the search (AOS and LOS are where a pass
    crosses it); ``req.min_max_elevation_deg`` then drops the passes that culminate lower. With
    ``mount``, each pass is marked with whether it crosses that mount's keyhole (``keyhole``, about
    10 ms a pass, reported to ``keyhole_progress``).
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
    age = orbit.check_element_age(sats, start_s, end_s, req.max_age_days, allow_stale=req.allow_stale)
    notes: list[str] = []
    offset = orbit.utc_offset_note(req.start) if req.start is not None else None
    if offset:
        notes.append(f"start {offset}")
    if age.stale and req.allow_stale:
        notes.append(f"using stale elements (--allow-stale): {age.summary()}")
    elif age.stale:
        notes.append(f"refused: {age.summary()}; --allow-stale uses them, --fetch gets fresh ones")
        sats = list(age.fresh)
    search: list = list(sats)
    if req.time_offset_s:
        # a closed loop's estimate reused: the satellite is where its elements put it time_offset_s later
        search = [orbit.OffsetPropagator(orbit.propagator_for(s), req.time_offset_s) for s in sats]
    kinds = ((orbit.StaleElementsWarning,) if stale_notes and not age.stale else ())   # said once above
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = orbit.search_passes(search, station, orbit.from_seconds(start_s)[0], orbit.from_seconds(end_s)[0],
                                    req.min_elevation_deg, dut1_s=req.dut1_s, progress=progress)
    notes += [str(w.message) for w in caught if kinds and issubclass(w.category, kinds)]
    passes = filter_by_max_elevation(found.passes, req.min_max_elevation_deg)
    if len(passes) < len(found.passes):
        _log.debug("--min-max-elevation %g deg: kept %d of %d passes", req.min_max_elevation_deg,
                   len(passes), len(found.passes))
    if found.dropped:
        notes.append(found.dropped_summary())
    marks = keyhole_marks(passes, mount, keyhole_progress) if mount is not None else None
    return PassList(passes, station, start_s, end_s, cat.problems, tuple(notes), found.dropped, marks,
                    (mount.name or mount.type) if mount is not None else "")
