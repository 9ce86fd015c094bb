"""Planned pointing for other tools: CCSDS TDM (KVN), a plain program-track file, and the pass
list as CSV. (The project's own setpoint CSV + JSON is ``planner.setpoints``.)

* TDM (CCSDS 503.0-B-2, keyword = value notation): one segment of ANGLE_1 / ANGLE_2 records at
  the setpoint rate, UTC, degrees. ``ANGLE_TYPE = AZEL`` gives the planned beam direction as
  azimuth (0..360, from north through east) and elevation. For an X/Y mount whose X (primary)
  axis lies north-south the angles are ``XEYN`` (X: the tilt from the zenith toward east about
  the north-south axis, Y: the tilt out of that plane toward north); for an X axis east-west,
  ``XSYE`` (X: toward south about the east-west axis, Y: toward east). These are computed from
  the planned beam direction, so they do not depend on the mount's own sign conventions. An X/Y
  mount at any other orientation, and AZ/X/Y, get AZEL with a COMMENT saying so. The data are a
  plan, not a measurement: the header says so.
* Program track: ``#`` comment lines, then ``UTC azimuth_deg elevation_deg`` per setpoint. For an
  AZ/EL mount the angles are its axis angles (azimuth continuous through the cable wrap,
  elevation above 90 on a flip-over plan), which an antenna control unit follows as they are;
  for other mounts the planned beam direction.

Both follow the plan's line of sight, which is apparent when the station has a refraction model
(``orbit.refraction``): the beam points where the refracted ray comes from. Each file says which
in a comment (TDM: ``COMMENT`` in its metadata; it has no keyword for a refraction model, and its
``CORRECTION_ANGLE_2`` is one constant, not an elevation-dependent correction).
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

import orbit

if TYPE_CHECKING:
    from orbit import Pass

    from .plan import Plan

FORMATS = ("csv", "tdm", "program-track")


def export_formats(values: Sequence[str] | None) -> tuple[str, ...]:
    """``--format`` values (repeated and/or comma-separated) -> known names in order; default csv."""
    if not values:
        return ("csv",)
    out: list[str] = []
    for v in values:
        for name in (x.strip().lower() for x in v.split(",")):
            if name not in FORMATS:
                raise ValueError(f"--format {name!r}: expected one or more of {', '.join(FORMATS)}")
            if name not in out:
                out.append(name)
    return tuple(out)


def beam_angles(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (0..360) and elevation (deg) of the planned beam at each setpoint."""
    b = plan.mount.forward(plan.q_deg)
    az = np.degrees(np.mod(np.arctan2(b[:, 0], b[:, 1]), 2 * np.pi))
    el = np.degrees(np.arcsin(np.clip(b[:, 2], -1.0, 1.0)))
    return az, el


def tdm_angles(plan: Plan) -> tuple[str, np.ndarray, np.ndarray, str]:
    """(ANGLE_TYPE, ANGLE_1, ANGLE_2, comment) of the planned beam (see the module docstring)."""
    mount = plan.mount
    b = mount.forward(plan.q_deg)
    e, n, u = b[:, 0], b[:, 1], b[:, 2]
    if mount.type == "xy":
        alpha = mount.x_axis_azimuth_deg % 180.0
        if min(alpha, 180.0 - alpha) < 1e-6:          # X axis north-south
            return ("XEYN", np.degrees(np.arctan2(e, u)), np.degrees(np.arcsin(np.clip(n, -1, 1))),
                    "X/Y mount, X axis north-south: XEYN")
        if abs(alpha - 90.0) < 1e-6:                    # X axis east-west
            return ("XSYE", np.degrees(np.arctan2(-n, u)), np.degrees(np.arcsin(np.clip(e, -1, 1))),
                    "X/Y mount, X axis east-west: XSYE")
        az, el = beam_angles(plan)
        return ("AZEL", az, el, f"X/Y mount with its X axis at azimuth {mount.x_axis_azimuth_deg:.3f} deg, "
                                f"neither north-south (XEYN) nor east-west (XSYE): the beam as AZEL")
    az, el = beam_angles(plan)
    return "AZEL", az, el, f"{mount.type.upper()} mount: the planned beam as azimuth and elevation"


def elevation_note(pass_: Pass, what: str = "elevations") -> str:
    """Which ``what`` the file's angles are (elevations, or a TDM's X/Y angles): apparent (with the
    station's refraction model) or geometric."""
    st = pass_.station
    if not st.refraction.on:
        return f"{what} geometric: the station has no refraction model (refraction none)"
    return (f"{what} apparent: the beam points along the refracted ray (refraction {st.refraction.model}, "
            f"{st.refraction.conditions(st.height_m)})")


def _clean(x: np.ndarray) -> np.ndarray:
    """No '-0.000000' in a file: round-off below the printed digits is zero."""
    return np.where(np.abs(x) < 5e-7, 0.0, x)


def _ccsds_time(t_s: float) -> str:
    return orbit.isoformat(t_s, 3)[:-1]          # CCSDS ASCII time code A, UTC, no 'Z'


def write_tdm(p: Pass, plan: Plan, path: Path) -> Path:
    """The planned pointing of ``plan`` (of the pass ``p``) as a CCSDS TDM in KVN."""
    angle_type, a1, a2, comment = tdm_angles(plan)
    a1, a2 = _clean(a1), _clean(a2)
    t = p.aos_s + plan.t_s
    st = p.station
    lines = ["CCSDS_TDM_VERS = 2.0",
             "COMMENT planned pointing from keyhole-planner plan-pass (a plan, not measured tracking data)",
             f"COMMENT {p.satellite.label()} over {st.name}; mount {plan.mount.name or plan.mount.type}; "
             f"strategy {plan.strategy.describe()}; elements epoch {p.satellite.epoch_iso}",
             f"CREATION_DATE = {time.strftime('%Y-%m-%dT%H:%M:%S', time.gmtime())}",
             "ORIGINATOR = keyhole-planner",
             "META_START",
             f"COMMENT {comment}",
             f"COMMENT station latitude {st.latitude_deg:.6f} deg, longitude {st.longitude_deg:.6f} deg, "
             f"height {st.height_m:.1f} m (WGS-84)",
             f"COMMENT {elevation_note(p, 'elevations' if angle_type == 'AZEL' else 'angles')}",
             "TIME_SYSTEM = UTC",
             f"START_TIME = {_ccsds_time(float(t[0]))}",
             f"STOP_TIME = {_ccsds_time(float(t[-1]))}",
             f"PARTICIPANT_1 = {_kvn_value(st.name)}",
             f"PARTICIPANT_2 = {_kvn_value(p.satellite.name)}",
             "MODE = SEQUENTIAL",
             "PATH = 2,1",
             f"ANGLE_TYPE = {angle_type}",
             "META_STOP",
             "DATA_START"]
    for k in range(t.size):
        stamp = _ccsds_time(float(t[k]))
        lines.append(f"ANGLE_1 = {stamp} {a1[k]:.6f}")
        lines.append(f"ANGLE_2 = {stamp} {a2[k]:.6f}")
    lines.append("DATA_STOP")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def _kvn_value(text: str) -> str:
    return " ".join(str(text).split()) or "UNKNOWN"


def write_program_track(p: Pass, plan: Plan, path: Path) -> Path:
    """UTC, azimuth and elevation per setpoint of ``plan`` (of the pass ``p``; see the module docstring)."""
    if plan.mount.type == "azel":
        az, el = plan.q_deg[:, 0], plan.q_deg[:, 1]
        what = "the mount's axis angles (azimuth continuous through its wrap, elevation above 90 on a flip)"
    else:
        az, el = beam_angles(plan)
        what = "the planned beam direction (azimuth 0..360 from north through east, elevation)"
    az, el = _clean(np.asarray(az)), _clean(np.asarray(el))
    t = p.aos_s + plan.t_s
    rate = plan.options.rate_hz
    lines = [f"# keyhole-planner program track: {p.satellite.label()} over {p.station.name}, "
             f"mount {plan.mount.name or plan.mount.type}",
             f"# {t.size} points at {rate:g} Hz from {orbit.isoformat(float(t[0]), 3)} to "
             f"{orbit.isoformat(float(t[-1]), 3)}; angles in degrees: {what}",
             f"# {elevation_note(p)}",
             "# time_utc azimuth_deg elevation_deg"]
    lines += [f"{orbit.isoformat(float(t[k]), 3)} {az[k]:.4f} {el[k]:.4f}" for k in range(t.size)]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


PASS_LIST_COLUMNS = ("satellite", "norad_id", "aos", "tca", "los", "duration_s", "max_elevation_deg",
                     "aos_azimuth_deg", "tca_azimuth_deg", "los_azimuth_deg", "starts_in_progress",
                     "ends_in_progress")


def pass_list_rows(passes: Sequence[orbit.Pass], keyhole: Sequence[str] | None = None) -> list[dict[str, object]]:
    """``Pass.summary`` per pass with ``refraction`` (the station's model: AOS, LOS and the elevations
    are apparent with one, geometric with none), and ``keyhole`` (yes / no / unfit on the listed
    mount) when given."""
    rows = [{**p.summary(), "refraction": p.station.refraction.model} for p in passes]
    if keyhole is not None:
        for row, mark in zip(rows, keyhole, strict=True):
            row["keyhole"] = mark
    return rows


def pass_list_csv(passes: Sequence[orbit.Pass], keyhole: Sequence[str] | None = None) -> str:
    """The pass list as CSV with a header row (the keys of ``pass_list_rows``)."""
    buf = io.StringIO()
    cols = PASS_LIST_COLUMNS + ("refraction",) + (("keyhole",) if keyhole is not None else ())
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for row in pass_list_rows(passes, keyhole):
        w.writerow(row)
    return buf.getvalue()
