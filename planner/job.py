"""The ``plan-pass`` job: choose a pass, plan it, summarise it, write its files."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike

import orbit

from . import __version__
from .corrections import TimeOffset
from .errors import LimitError
from .limits import load_mount
from .mounts import Mount
from .passlist import PassListRequest, list_passes, needs_reshaping
from .plan import Plan, PlanOptions, plan_pass
from .schedule import SchedulePlan
from .setpoints import write_setpoints

_log = logging.getLogger(__name__)

DEFAULT_MOUNT = "azel-4dps"
PREPOSITION_MARGIN_S = 5.0      # the pre-positioning slew ends this long before the motion starts


@dataclass(frozen=True)
class PlanRequest(PassListRequest):
    """The pass-list fields (elements, satellites, station, start, hours, min_elevation_deg,
    skip_bad, dut1_s) plus what planning needs."""

    hours: float = 168.0
    mount: str = DEFAULT_MOUNT
    pass_selector: str = "keyhole"          # keyhole | next | INDEX | AOS-ISO
    link: str | None = None                 # a hardware.link.LINK_PRESETS key: adds the link to the summary
    best_time: bool = False                 # also search the best time above tolerance reachable (slow)
    options: PlanOptions = field(default_factory=PlanOptions)
    # the along-track offset the elements are shifted by (planner.corrections; sets time_offset_s)
    time_offset: TimeOffset | None = None
    scan_link: str | None = None            # the link whose beam the scan's loss is given on (options.scan)


@dataclass(frozen=True)
class PlanJob:
    plan: Plan | SchedulePlan
    pass_: orbit.Pass
    passes_searched: int
    notes: tuple[str, ...]
    link: str | None = None
    best_time_search: bool = False          # the summary includes planner.besttime's search (minutes)
    time_offset: TimeOffset | None = None
    scan_link: str | None = None

    def summary(self) -> dict:
        """The plan's summary (computed once: the sidecar and the command line both print it)."""
        if "_summary" not in self.__dict__:
            self.__dict__["_summary"] = self._summary()
        return dict(self.__dict__["_summary"])

    def _summary(self) -> dict:
        p, plan = self.pass_, self.plan
        out = {"satellite": p.satellite.name, "norad_id": p.satellite.norad_id,
               "aos": orbit.isoformat(p.aos_s, 1), "tca": orbit.isoformat(p.tca_s, 1), "los": orbit.isoformat(p.los_s, 1),
               "max_elevation_deg": round(p.max_elevation_deg, 3), "station": p.station.name,
               "mount": plan.mount.name or plan.mount.type, "strategy": plan.strategy.describe(),
               "needs_reshaping": plan.needs_reshaping,
               "solver": "on-off schedule" if getattr(plan, "kind", "") == "schedule" else plan.options.solver,
               "objective": plan.options.objective, "status": plan.status, "shipped": plan.shipped,
               "status_reason": plan.status_reason, "solve_time_s": round(plan.solve_time_s, 3),
               "motion_start_utc": orbit.isoformat(p.aos_s + plan.motion_start_s, 3),
               "motion_end_utc": orbit.isoformat(p.aos_s + plan.motion_end_s, 3),
               "pre_roll_s": round(-plan.motion_start_s, 3),
               # (a schedule's grid may end a sample before LOS: no braking, not a negative one)
               "braking_s": max(0.0, round(plan.motion_end_s - p.duration_s, 3)),
               "preposition": {"from_deg": [round(float(x), 3) for x in plan.slew.start_deg],
                               "to_deg": [round(float(x), 3) for x in plan.q_deg[0]],
                               "duration_s": round(plan.slew.duration_s, 2), "status": plan.slew.status,
                               **_preposition_times(p.aos_s, plan)},
               "windows": [{"start_s": round(w.start_s, 2), "end_s": round(w.end_s, 2), "knots": w.knots,
                            "solver": w.solver, "status": w.status, "shipped_because": w.shipped_because,
                            "objective": w.objective, "keyhole": w.keyhole, "max_error_deg": round(w.max_error_deg, 5),
                            "solve_time_s": round(w.solve_time_s, 3)} for w in plan.windows],
               "plan": _rounded(plan.metrics()),
               "best_time_above_tolerance": self.best_time(),
               "baselines": {k: _rounded(b.metrics(getattr(plan, "tolerance_deg", plan.options.tolerance_deg)))
                             for k, b in plan.baselines.items()}}
        if self.time_offset is not None:
            out["time_offset"] = self.time_offset.to_dict()
        if getattr(plan, "scan_plan", None) is not None:
            out["scan"] = self.scan_summary()
        if p.station.refraction.on:
            out["refraction"] = self.refraction_summary()
        pm = plan.mount.pointing_model
        if pm is not None and not pm.is_zero():      # the joints point the real beam: the terms planned with
            out["pointing_model"] = {k: v for k, v in pm.terms().items() if v}
        if self.link is not None:
            out["link"] = self.link_summary()
        return out

    def scan_summary(self) -> dict:
        """The scan the plan reserved (``ScanPlan.to_dict``: what the live side superposes), its loss on
        the link's beam (conical: the constant ``12 (r / theta_3dB)^2``; Lissajous: its mean and worst
        over a period), its pauses and the sum's least margin where it runs."""
        from .scan import scan_loss_db, scan_sum
        sp = getattr(self.plan, "scan_plan", None)
        assert sp is not None, "scan_summary() of a plan without a scan"
        out: dict = {**sp.to_dict(), "summary": sp.summary(), "paused_s": round(sp.paused_s, 2),
                     "pause_lines": sp.pause_lines()}
        if self.scan_link is not None:
            from hardware.link import LINK_PRESETS
            link = LINK_PRESETS[self.scan_link]
            t = np.linspace(0.0, sp.scan.period_s, 721)
            loss = sp.scan.loss_db(link.beamwidth_deg, t)
            out["loss"] = {"link": link.name, "beamwidth_deg": round(link.beamwidth_deg, 4),
                           "mean_db": round(float(np.mean(loss)), 4), "max_db": round(float(np.max(loss)), 4),
                           "radius_loss_db": round(float(scan_loss_db(sp.scan.radius_deg, link.beamwidth_deg)), 4)}
        total = scan_sum(self.plan, sp)
        axis, kind, left = total.tightest_running()
        out["sum_margin"] = {"axis": axis, "kind": kind, "margin": round(left, 5),
                             "per_limit": {f"{a} {k}": round(v, 5) for (a, k), v in total.running_margin.items()}}
        return out

    def refraction_summary(self) -> dict:
        """What the station's refraction model does to this pass: the shift of the target's
        elevation (apparent - geometric, deg) at AOS, TCA and LOS, and how much earlier AOS and
        later LOS are than the geometric ones (s; None when the pass does not rise above the
        minimum elevation geometrically at all)."""
        p = self.pass_
        st = p.station
        la = p.look(np.array([0.0, p.tca_s - p.aos_s, p.duration_s]))
        shift = la.elevation_deg - la.geometric_elevation_deg
        geo = geometric_twin(p)
        return {**st.refraction.to_dict(st.height_m), "conditions": st.refraction.conditions(st.height_m),
                "aos_shift_deg": round(float(shift[0]), 4), "tca_shift_deg": round(float(shift[1]), 4),
                "los_shift_deg": round(float(shift[2]), 4),
                "aos_earlier_s": None if geo is None else round(geo.aos_s - p.aos_s, 2),
                "los_later_s": None if geo is None else round(p.los_s - geo.los_s, 2)}

    def best_time(self, progress: Callable[[str], None] | None = None) -> dict:
        """The least time above the tolerance found at the plan's worst error by the independent
        search of ``planner.besttime`` (only when asked for: it takes minutes).
        Computed once; ``progress`` gets its lines (``best_time_reachable``) when it is computed."""
        if "_best_time" not in self.__dict__:
            from .besttime import HOW, best_time_reachable
            plan = self.plan
            out = {"time_s": None, "at_max_error_deg": round(float(plan.metrics()["max_error_deg"]), 5), "how": HOW}
            if isinstance(plan, SchedulePlan):
                out["how"] = ("not computed for an on-off command schedule (no optimal-control windows; the "
                              "schedule is the plan)")
            elif not self.best_time_search:
                out["how"] = "not computed (plan-pass --best-time computes it)"
            elif plan.shipped != "plan":
                out["how"] = "not computed: no optimised plan shipped"
            else:
                bt = best_time_reachable(plan, progress=progress)
                out.update(time_s=round(bt.time_s, 1) if np.isfinite(bt.time_s) else None,
                           found_by=bt.method, tries=len(bt.tried))
            self.__dict__["_best_time"] = out
        return self.__dict__["_best_time"]

    def link_summary(self) -> dict:
        """Link margin along the pass for the plan and each baseline (hardware.link)."""
        from hardware.link import LINK_PRESETS, link_along
        if self.link not in LINK_PRESETS:
            raise ValueError(f"link {self.link!r} is not one of {sorted(LINK_PRESETS)}")
        link = LINK_PRESETS[self.link]
        out = {"name": link.name, "beamwidth_deg": round(link.beamwidth_deg, 4)}
        for name, tr in [("plan", self.plan.tracked())] + list(self.plan.baselines.items()):
            r = link_along(link, self.pass_.look(tr.t_s).range_km, tr.error_deg, tr.t_s)
            out[name] = {"min_margin_db": round(r["min_margin_db"], 3), "seconds_below_rate": round(r["seconds_below_rate"], 1)}
        return out


def geometric_twin(p: orbit.Pass) -> orbit.Pass | None:
    """The same pass over the same station without refraction (the one whose TCA is nearest),
    searched within 10 min of it; None when the satellite does not rise above the minimum
    elevation geometrically (a grazing pass that only refraction lifts)."""
    import dataclasses
    import warnings
    plain = dataclasses.replace(p.station, refraction=orbit.Refraction())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")               # stale elements: said once already for the pass itself
        prop = p.propagator if p.propagator is not None else p.satellite     # (a pass searched has its propagator)
        found = orbit.find_passes(prop, plain, orbit.from_seconds(p.aos_s - 600.0)[0],
                                  orbit.from_seconds(p.los_s + 600.0)[0], p.min_elevation_deg, dut1_s=p.dut1_s)
    found = [g for g in found if g.aos_s <= p.tca_s <= g.los_s]
    return min(found, key=lambda g: abs(g.tca_s - p.tca_s)) if found else None


def error_envelope(t_s: ArrayLike, error_deg: ArrayLike, at_s: ArrayLike, half_width_s: float) -> np.ndarray:
    """The worst of ``error_deg`` within ``half_width_s`` of each time in ``at_s``. An on-off
    controller's error is a sawtooth whose peaks fall between 1 Hz samples: the sidecar's
    ``planned_worst_error_deg`` is this envelope, so a live run interpolating it never sits below the plan."""
    t_s, error_deg, at_s = (np.asarray(x, float) for x in (t_s, error_deg, at_s))
    lo = np.searchsorted(t_s, at_s - half_width_s - 1e-9, "left")
    hi = np.searchsorted(t_s, at_s + half_width_s + 1e-9, "right")
    return np.array([float(np.max(error_deg[a:b], initial=0.0)) for a, b in zip(lo, hi)])


def _preposition_times(aos_s: float, plan: Plan | SchedulePlan) -> dict[str, str]:
    """When the pre-positioning slew starts and ends. A setpoint plan's slew ends PREPOSITION_MARGIN_S
    before its first row (at rest there by ``motion_start_utc``); a schedule's first row *is* the
    pre-position command: the slew starts at its time and ends ``duration_s`` later (before AOS)."""
    if getattr(plan, "kind", "") == "schedule":
        start_s = aos_s + plan.motion_start_s
    else:
        start_s = aos_s + plan.motion_start_s - plan.slew.duration_s - PREPOSITION_MARGIN_S
    return {"start_utc": orbit.isoformat(start_s, 1), "on_target_utc": orbit.isoformat(start_s + plan.slew.duration_s, 1)}


def _rounded(d: Mapping[str, object]) -> dict[str, object]:
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in d.items()}


def run_plan(req: PlanRequest, progress: Callable[[int, int], None] | None = None) -> PlanJob:
    """Load, search passes, select one, plan it (raises ElementsError/ValueError/LimitError)."""
    mount = load_mount(req.mount)
    if req.time_offset is not None:
        import dataclasses
        req = dataclasses.replace(req, time_offset_s=req.time_offset.along_track_s)
    if req.scan_link is not None:
        from hardware.link import LINK_PRESETS
        if req.scan_link not in LINK_PRESETS:
            raise ValueError(f"scan link {req.scan_link!r} is not one of {sorted(LINK_PRESETS)}")
    found = list_passes(req, stale_notes=False)      # staleness is judged for the chosen pass below
    notes = list(found.notes)
    passes, start_s = found.passes, found.start_s
    passes = [p for p in passes if not p.starts_in_progress and not p.ends_in_progress and p.duration_s >= 10.0]
    if not passes:
        dropped = [n for n in found.notes if n.startswith("dropped ")]   # the reason there may be none
        high = ("" if req.min_max_elevation_deg is None
                else f" culminating at {req.min_max_elevation_deg:g} deg or higher")
        raise ValueError(f"no complete pass above {req.min_elevation_deg} deg{high} in the {req.hours:g} h from "
                         f"{orbit.isoformat(start_s, 0)}" + "".join(f"; {n}" for n in dropped))
    chosen, searched = _select(passes, req, mount, progress)
    if req.time_offset is not None:
        req.time_offset.check_satellite(chosen.satellite.norad_id)
        notes.append(f"elements shifted along track by {req.time_offset.along_track_s:+.3f} s "
                     f"({req.time_offset.source}): the satellite is planned where its elements put it that much later")
    age_d = abs(chosen.tca_s - chosen.satellite.epoch_s) / 86400.0
    if age_d > 3.0:
        notes.append(f"elements of {chosen.satellite.label()} (epoch {chosen.satellite.epoch_iso}) are {age_d:.1f} "
                     f"days from this pass; SGP4 errors grow by kilometres a day: plan with fresh elements")
    _log.debug("chose %s, AOS %s, max elevation %.2f deg (--pass %s: %d of %d passes looked at); mount %s; solver %s",
               chosen.satellite.label(), orbit.isoformat(chosen.aos_s, 1), chosen.max_elevation_deg, req.pass_selector,
               searched, len(passes), mount.name or mount.type, req.options.solver)
    plan = plan_pass(chosen, mount, req.options)
    for w in plan.windows:
        _log.debug("window %.1f..%.1f s from AOS: %d knots, %s (%s objective), %s, max error %.4f deg, %d iterations, "
                   "%.2f s%s", w.start_s, w.end_s, w.knots, w.solver, w.objective, w.status, w.max_error_deg,
                   w.iterations, w.solve_time_s, f" ({w.shipped_because})" if w.shipped_because else "")
    _log.debug("planned in %.2f s: %s, shipped %s, strategy %s", plan.solve_time_s, plan.status, plan.shipped,
               plan.strategy.describe())
    return PlanJob(plan, chosen, searched, tuple(notes + list(plan.notes)), req.link, req.best_time,
                   req.time_offset, req.scan_link if req.options.scan is not None else None)


def _select(passes: list[orbit.Pass], req: PlanRequest, mount: Mount,
            progress: Callable[[int, int], None] | None) -> tuple[orbit.Pass, int]:
    sel = req.pass_selector.strip()
    if sel == "next":
        return passes[0], 1
    if re.fullmatch(r"-?\d+", sel):
        k = int(sel)
        if not -len(passes) <= k < len(passes):
            raise ValueError(f"--pass {k}: there are {len(passes)} passes (index 0..{len(passes) - 1}, or "
                             f"-{len(passes)}..-1 counted from the last)")
        return passes[k], 1
    if sel == "keyhole":
        unfit = 0
        for n, p in enumerate(passes, 1):
            if progress is not None:
                progress(n, len(passes))
            try:
                if needs_reshaping(p, mount, req.options):
                    return p, n
            except LimitError:
                unfit += 1      # this mount's travel cannot hold the pass at all
        from .strategy import travel_hint
        extra = f" ({unfit} of them do not fit the mount's travel{travel_hint(mount)})" if unfit else ""
        raise ValueError(f"none of the {len(passes)} passes needs reshaping for mount {req.mount!r}{extra}: "
                         f"every one can be followed within the limits (try --pass next)")
    try:
        t = float(orbit.to_seconds(sel)[0])
    except ValueError:
        raise ValueError(f"--pass {sel!r}: expected keyhole, next, an index or an AOS time in ISO 8601") from None
    best = min(passes, key=lambda p: abs(p.aos_s - t))
    if abs(best.aos_s - t) > 120.0:
        raise ValueError(f"--pass {sel}: no pass has its AOS within 2 min (nearest {orbit.isoformat(best.aos_s, 0)})")
    return best, 1


def output_stem(job: PlanJob) -> str:
    name = re.sub(r"[^A-Za-z0-9]+", "-", job.pass_.satellite.name).strip("-")
    aos = orbit.isoformat(job.pass_.aos_s, 0).replace(":", "").replace("-", "")
    return f"{name}_{aos}"


def write_outputs(job: PlanJob, out_dir: Path, formats: tuple[str, ...] = ("csv",), figure: bool = True) -> list[Path]:
    """The files of ``formats`` (``csv``: the setpoints and their JSON sidecar; ``tdm``; ``program-track``,
    see planner.export) and, with ``figure`` (the default), the PNG (planner.plotting, which loads
    matplotlib), named after the satellite and AOS; the CSV first when asked."""
    from .export import write_program_track, write_tdm
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan, p = job.plan, job.pass_
    stem = output_stem(job)
    times = [orbit.isoformat(p.aos_s + t, 3) for t in plan.t_s]
    b = plan.los_enu                      # apparent: where the antenna points (the station's refraction)
    az = np.degrees(np.mod(np.arctan2(b[:, 0], b[:, 1]), 2 * np.pi))
    el = np.degrees(np.arcsin(np.clip(b[:, 2], -1, 1)))
    el_geo = p.look(plan.t_s).geometric_elevation_deg if p.station.refraction.on else el
    sat = p.satellite
    meta = {"version": __version__, "created_by": "keyhole-planner plan-pass",
            "elements": {"name": sat.name, "norad_id": sat.norad_id, "epoch": sat.epoch_iso, "model": sat.model,
                         "source": sat.source, "text": sat.raw},
            "station": {"name": p.station.name, "latitude_deg": p.station.latitude_deg,
                        "longitude_deg": p.station.longitude_deg, "height_m": p.station.height_m,
                        "refraction": p.station.refraction.to_dict(p.station.height_m)},
            "pass": {"aos": orbit.isoformat(p.aos_s, 3), "tca": orbit.isoformat(p.tca_s, 3),
                     "los": orbit.isoformat(p.los_s, 3), "max_elevation_deg": p.max_elevation_deg},
            "rate_hz": plan.options.rate_hz, "knot_spacing_s": plan.options.knot_spacing_s,
            "objective": plan.options.objective,
            "status": plan.status, "shipped": plan.shipped, "summary": job.summary()}
    scan_plan = getattr(plan, "scan_plan", None)
    if scan_plan is not None:
        meta["scan"] = scan_plan.to_dict()               # what the live side superposes, and where it pauses
    if job.time_offset is not None:
        meta["time_offset"] = job.time_offset.to_dict()  # the elements were shifted along track by this
    if not isinstance(plan, SchedulePlan):
        # the mount must be at rest at the first row by motion_start_utc (the pre-position time); a
        # schedule's first row is its pre-position command, sent at its own time
        meta["motion_start_utc"] = orbit.isoformat(p.aos_s + plan.motion_start_s, 3)
        meta["motion_end_utc"] = orbit.isoformat(p.aos_s + plan.motion_end_s, 3)
    if isinstance(plan, SchedulePlan):       # an on-off controller: one row per command
        from .schedule_file import schedule_sidecar, write_schedule
        if set(formats) - {"csv"}:
            raise ValueError(f"formats {sorted(set(formats) - {'csv'})}: an on-off controller's plan is a command "
                             f"schedule, written as CSV only")
        k = np.searchsorted(plan.t_s, np.arange(0.0, plan.t_s[-1] + 1e-9, 1.0))
        los = {"t_s": plan.t_s[k], "azimuth_deg": az[k], "elevation_deg": el[k], "geometric_elevation_deg": el_geo[k],
               "planned_error_deg": plan.error_deg[k],
               "planned_worst_error_deg": error_envelope(plan.t_s, plan.error_deg, plan.t_s[k], 1.0)}
        cmd_times = [orbit.isoformat(p.aos_s + t, 3) for t in plan.commands_t_s]
        csv_path = write_schedule(out_dir / f"{stem}.schedule.csv", plan, cmd_times, meta, los)
        if not figure:
            return [csv_path, schedule_sidecar(csv_path)]
        from .plotting import plot_schedule
        png = plot_schedule(plan, out_dir / f"{stem}.png",
                            f"{sat.name} over {p.station.name}, AOS {orbit.isoformat(p.aos_s, 0)}, "
                            f"max el {p.max_elevation_deg:.1f} deg, mount {plan.mount.name or plan.mount.type}")
        return [csv_path, schedule_sidecar(csv_path), png]
    files: list[Path] = []
    if "csv" in formats:
        csv_path = write_setpoints(out_dir / f"{stem}.setpoints.csv", plan.mount, times, plan.t_s, plan.q_deg,
                                   plan.rate_deg_s, plan.accel_deg_s2, az, el, plan.error_deg, meta, el_geo)
        files += [csv_path, csv_path.with_name(f"{stem}.plan.json")]
    if "tdm" in formats:
        files.append(write_tdm(p, plan, out_dir / f"{stem}.tdm"))
    if "program-track" in formats:
        files.append(write_program_track(p, plan, out_dir / f"{stem}.program-track.txt"))
    if not figure:
        return files
    from .plotting import plot_plan
    png = plot_plan(plan, out_dir / f"{stem}.png",
                    f"{sat.name} over {p.station.name}, AOS {orbit.isoformat(p.aos_s, 0)}, "
                    f"max el {p.max_elevation_deg:.1f} deg, mount {plan.mount.name or plan.mount.type}",
                    horizon_mask=p.station.horizon_mask)
    return files + [png]
