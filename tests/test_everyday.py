"""The everyday face: stations with a leading minus and station files in every command, stale
elements refused in one line, satellites dropped with their reason, CelesTrak fetch against a
local server, TDM / program-track / pass-list CSV parsed back, --version and help texts."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import threading
import time
import warnings
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

import orbit
from hardware.cli import main as track_main
from orbit.fetch import fetch_gp
from planner import cliargs, load_mount, read_setpoints
from planner.cli import _parser as plan_parser
from planner.cli import main as plan_main

DATA = Path(__file__).parent / "data"
RECORDED = (DATA / "celestrak-gp-bundled.json").read_bytes()   # the bundled example as CelesTrak's JSON
CAPE_TOWN = "-33.92,18.42,20"


# ---------------------------------------------------------------- stations


def test_leading_minus_reaches_every_option_that_takes_a_value():
    args = plan_parser().parse_args(["--list", "--station", CAPE_TOWN, "--park", "-10,45", "--min-elevation", "-2"])
    assert args.station == CAPE_TOWN and args.park == "-10,45" and args.min_elevation == -2.0
    p = plan_parser()
    # the rest of a --plan line is left for the plan-pass parser
    assert cliargs.join_negative_values(p, ["--station", "-1,2", "--", "--station", "-3,4"]) == \
        ["--station=-1,2", "--", "--station", "-3,4"]


def test_plan_pass_list_at_a_southern_western_station(capsys):
    assert plan_main(["--list", "--station", "-22.9,-43.2,10", "--hours", "6"]) == 0
    out = capsys.readouterr().out
    assert "(22.9000 S, 43.2000 W, 10 m)" in out and "found" in out


def test_plan_and_track_at_cape_town(tmp_path, capsys):
    assert plan_main(["--station", CAPE_TOWN, "--pass", "next", "--solver", "convex", "--hours", "12",
                      "--out", str(tmp_path), "--no-figure"]) == 0
    meta = read_setpoints(next(tmp_path.glob("*.setpoints.csv"))).metadata
    assert meta["station"]["latitude_deg"] == -33.92 and meta["station"]["longitude_deg"] == 18.42
    capsys.readouterr()
    out2 = tmp_path / "track"
    assert track_main(["--speedup", "0", "--plan", "--station", CAPE_TOWN, "--solver", "convex", "--pass", "next",
                       "--hours", "12", "--out", str(out2)]) == 0
    assert "pass tracked" in capsys.readouterr().out
    assert json.loads(next(out2.glob("*.plan.json")).read_text())["station"]["latitude_deg"] == -33.92


def test_toml_station_file_with_a_horizon_mask_reaches_the_pass_search(tmp_path, capsys):
    plain = tmp_path / "ct.toml"
    plain.write_text('name = "Cape Town"\nlatitude_deg = -33.92\nlongitude_deg = 18.42\nheight_m = 20\n')
    masked = tmp_path / "ct-mask.toml"
    masked.write_text(plain.read_text() + "horizon_mask = [[0, 20], [90, 5], [180, 20], [270, 5]]\n")
    runs = {}
    for f in (plain, masked):
        assert plan_main(["--list", "--json", "--station", str(f), "--hours", "24"]) == 0
        runs[f.name] = json.loads(capsys.readouterr().out)
    st = orbit.load_station_file(masked)
    assert st.name == "Cape Town" and float(st.horizon_mask.min_elevation_deg_at(45.0)) == pytest.approx(12.5)
    free, cut = runs["ct.toml"], runs["ct-mask.toml"]
    assert 0 < len(cut) < len(free)
    for p in cut:     # every pass rises where it clears the mask (to the search tolerance)
        assert float(st.horizon_mask.min_elevation_deg_at(p["aos_azimuth_deg"])) <= p["max_elevation_deg"] + 1e-3
    first = {(p["satellite"], p["tca"][:16]): p for p in free}
    moved = [p for p in cut if (p["satellite"], p["tca"][:16]) in first]
    assert moved and all(p["aos"] >= first[(p["satellite"], p["tca"][:16])]["aos"] for p in moved)


def test_gpredict_qth_file(tmp_path, capsys):
    qth = tmp_path / "capetown.qth"
    qth.write_text("[QTH]\nLOCATION=Cape Town, South Africa\nLAT=-33.92\nLON=18.42\nALT=20\nWX=FACT\nQTH_TYPE=0\n")
    st = orbit.station_from_text(str(qth))
    assert (st.name, st.latitude_deg, st.longitude_deg, st.height_m) == ("capetown", -33.92, 18.42, 20.0)
    assert plan_main(["--list", "--station", str(qth), "--hours", "2"]) == 0
    assert "Passes over capetown (33.9200 S, 18.4200 E, 20 m)" in capsys.readouterr().out


@pytest.mark.parametrize("text, expected", [
    ("-33.92,18.42,20", "33.9200 S, 18.4200 E, 20 m"),        # Cape Town: south is S, not '-33.92 N'
    ("40.0,-105.25,1650", "40.0000 N, 105.2500 W, 1650 m"),   # Boulder: west is W
    ("-12.5,290,0", "12.5000 S, 70.0000 W, 0 m"),             # longitude east 0..360 shown as W
])
def test_station_position_text_names_the_hemispheres(text, expected):
    assert orbit.station_from_text(text).position_text() == expected


def test_pass_list_header_states_hemispheres_and_the_horizon_mask(tmp_path, capsys):
    f = tmp_path / "ct.toml"
    f.write_text('name = "Cape Town"\nlatitude_deg = -33.92\nlongitude_deg = 18.42\nheight_m = 20\n'
                 'horizon_mask = [[0, 5], [90, 20], [180, 5], [270, 30]]\n')
    assert plan_main(["--list", "--station", str(f), "--hours", "2"]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "Passes over Cape Town (33.9200 S, 18.4200 E, 20 m; horizon mask 5..30 deg over 4 azimuths)" in head


@pytest.mark.parametrize("name, text, fragment", [
    ("a.toml", "latitude_deg = -33.9\n", "'longitude_deg' is missing"),
    ("b.toml", "latitude_deg = -133.9\nlongitude_deg = 18\n", "latitude_deg = -133.9"),
    ("c.toml", "latitude_deg = 1\nlongitude_deg = 2\nheight = 5\n", "unknown key(s) ['height']"),
    ("d.toml", "latitude_deg = 1\nlongitude_deg = 2\nhorizon_mask = [5, 6]\n", "[azimuth_deg, min_elevation_deg]"),
    ("e.qth", "[QTH]\nLAT=north\nLON=18\n", "LAT='north'"),
    ("f.qth", "LAT=1\n", "not a key file"),
])
def test_bad_station_files_name_the_value(tmp_path, capsys, name, text, fragment):
    f = tmp_path / name
    f.write_text(text)
    assert plan_main(["--list", "--station", str(f)]) == 1
    assert fragment in capsys.readouterr().err


# ---------------------------------------------------------------- element age and dropped satellites


def test_stale_elements_are_refused_in_one_line_with_their_age(capsys):
    assert plan_main(["--list", "--start", "2023-08-01T00:00:00Z", "--hours", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    # the oldest of the 7: FUNCUBE-1, epoch 2023-07-03T21:14:48Z, 28.16 days from the window's end
    assert "7 of 7 element sets are more than 14 days" in err[0] and "FUNCUBE-1" in err[0] and "28.2 days" in err[0]
    assert plan_main(["--list", "--start", "2023-08-01T00:00:00Z", "--hours", "1", "--max-age-days", "30"]) == 0
    assert plan_main(["--list", "--start", "2023-08-01T00:00:00Z", "--hours", "1", "--allow-stale"]) == 0
    err = capsys.readouterr().err
    assert "using stale elements (--allow-stale)" in err and err.count("\n") <= 3


def test_some_stale_are_left_out_and_the_rest_listed(tmp_path, capsys):
    lines = [ln.strip() for ln in orbit.bundled_elements_path().read_text().splitlines()]
    iss = lines[lines.index("ISS (ZARYA)"):lines.index("ISS (ZARYA)") + 3]
    old = list(iss)
    old[0] = "ISS OLD"
    old[1] = old[1][:18] + "23100.00000000" + old[1][32:68]
    from orbit.elements import tle_checksum
    old[1] += str(tle_checksum(old[1]))
    f = tmp_path / "mixed.tle"
    f.write_text("\n".join(iss + old) + "\n")
    assert plan_main(["--list", "--elements", str(f), "--start", "2023-07-05T00:00:00Z", "--hours", "12"]) == 0
    cap = capsys.readouterr()
    assert "refused: 1 of 2 element sets" in cap.err and "ISS OLD" in cap.err
    assert "ISS (ZARYA)" in cap.out and "ISS OLD" not in cap.out


def test_propagation_outside_the_physical_range_is_dropped_with_its_reason(catalogue):
    sats = catalogue.select(["25544", "33591"])     # ISS and NOAA 19, 1,259 days on
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", orbit.StaleElementsWarning)
        found = orbit.search_passes(sats, orbit.PRESET_STATIONS["fer-zagreb"], "2026-12-15T00:00Z", "2026-12-16T00:00Z")
    reasons = {d.satellite.norad_id: d.reason for d in found.dropped}
    # SGP4 runs the ISS's drag out to |r| of millions of km without an error code
    assert "radius 3,169,807 km" in reasons[25544] and "outside 6,746..6,847 km" in reasons[25544]
    assert all(p.satellite.norad_id != 25544 for p in found.passes)
    assert 33591 not in reasons and any(p.satellite.norad_id == 33591 for p in found.passes)
    with pytest.warns(orbit.PropagationWarning, match="dropped 1 satellite"):
        warnings.simplefilter("ignore", orbit.StaleElementsWarning)
        orbit.find_passes(sats, orbit.PRESET_STATIONS["fer-zagreb"], "2026-12-15T00:00Z", "2026-12-16T00:00Z")


def test_sgp4_error_codes_drop_with_the_code(catalogue):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", orbit.StaleElementsWarning)
        found = orbit.search_passes(catalogue.satellites[:400], orbit.PRESET_STATIONS["fer-zagreb"],
                                    "2026-12-15T00:00Z", "2026-12-15T06:00Z")
    coded = [d for d in found.dropped if d.reason.startswith("SGP4 error")]
    assert coded and all(("decayed" in d.reason) or ("eccentricity" in d.reason) for d in coded)
    assert not {d.satellite.norad_id for d in found.dropped} & {p.satellite.norad_id for p in found.passes}


@pytest.mark.filterwarnings("ignore::orbit.StaleElementsWarning")
@pytest.mark.slow
def test_a_fresh_catalogue_drops_nothing(catalogue):
    found = orbit.search_passes(catalogue, orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-04T12:00Z",
                                "2023-07-05T12:00Z")
    assert found.dropped == () and len(found.passes) > 40000


def test_check_element_age_splits_and_refuses():
    cat = orbit.load_elements(orbit.bundled_elements_path())
    t0 = float(orbit.to_seconds("2023-07-20T00:00Z")[0])
    age = orbit.check_element_age(list(cat), t0, t0 + 86400, 16.0)
    assert {s.name for s in age.fresh} | {s.name for s, _ in age.stale} == {s.name for s in cat}
    assert all(a > 16.0 for _, a in age.stale) and age.oldest[1] == max(a for _, a in age.stale)
    with pytest.raises(orbit.StaleElementsError, match="7 of 7"):
        orbit.check_element_age(list(cat), t0 + 30 * 86400, t0 + 31 * 86400)
    with pytest.raises(ValueError, match="max_age_days = 0"):
        orbit.check_element_age(list(cat), t0, t0 + 1, 0)


# ---------------------------------------------------------------- CelesTrak fetch, local server only


class _Recorded(BaseHTTPRequestHandler):
    mode = "ok"
    requests: list[str] = []

    def do_GET(self):                                   # noqa: N802 (http.server's name)
        type(self).requests.append(self.path)
        if self.mode == "http-error":
            self.send_error(503, "Service Unavailable")
            return
        if self.mode == "slow":
            time.sleep(1.5)
        body = {"garbage": b"<html>Moved</html>", "no-data": b"No GP data found", "empty": b"[]"}.get(self.mode,
                                                                                                    RECORDED)
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        try:
            self.wfile.write(body)
        except OSError:
            pass

    def log_message(self, *args):
        pass


@pytest.fixture
def celestrak(tmp_path, monkeypatch):
    _Recorded.mode, _Recorded.requests = "ok", []
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Recorded)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.server_address[1]}/NORAD/elements/gp.php"
    monkeypatch.setenv("KEYHOLE_CELESTRAK_URL", url)
    monkeypatch.setenv("KEYHOLE_CACHE_DIR", str(tmp_path / "cache"))
    yield url
    server.shutdown()
    server.server_close()
    thread.join(5)


@pytest.mark.realtime
def test_fetch_downloads_caches_and_waits_two_hours(celestrak, tmp_path):
    clock = [1_800_000_000.0]
    r = fetch_gp("stations", now=lambda: clock[0])
    assert not r.from_cache and r.records == 7 and r.path.read_bytes() == RECORDED
    assert _Recorded.requests == ["/NORAD/elements/gp.php?GROUP=stations&FORMAT=json"]
    meta = json.loads(r.path.with_name("celestrak-group-stations.meta.json").read_text())
    assert meta["downloaded_unix_s"] == clock[0] and meta["downloaded_utc"] == "2027-01-15T08:00:00Z"
    clock[0] += 7199.0
    again = fetch_gp("stations", now=lambda: clock[0])
    assert again.from_cache and len(_Recorded.requests) == 1 and "downloaded 2.0 h ago" in again.note
    clock[0] += 2.0
    assert not fetch_gp("stations", now=lambda: clock[0]).from_cache and len(_Recorded.requests) == 2
    fetch_gp("25544", now=lambda: clock[0])       # another query has its own cache and clock
    assert _Recorded.requests[-1] == "/NORAD/elements/gp.php?CATNR=25544&FORMAT=json"


@pytest.mark.parametrize("mode, fragment", [
    ("http-error", "CelesTrak answered HTTP 503"),
    ("garbage", "not OMM JSON (it starts '<html>Moved</html>')"),
    ("no-data", "CelesTrak has no GP data for group weather (it answered 'No GP data found')"),
    ("empty", "CelesTrak has no GP data for group weather (it answered '[]')"),
    ("slow", "within 0.5 s (timed out)"),
])
@pytest.mark.realtime
def test_fetch_failures_fall_back_to_the_cache_with_its_age(celestrak, mode, fragment):
    t = 1_800_000_000.0
    with pytest.raises(orbit.FetchError, match="no cached copy") as info:
        _Recorded.mode = mode
        fetch_gp("weather", now=lambda: t, timeout_s=0.5)
    assert fragment in str(info.value) and "\n" not in str(info.value)
    _Recorded.mode = "ok"
    fetch_gp("weather", now=lambda: t)
    _Recorded.mode = mode
    r = fetch_gp("weather", now=lambda: t + 5 * 3600, timeout_s=0.5)
    assert r.from_cache and fragment in r.note and "downloaded 5.0 h ago" in r.note


@pytest.mark.realtime
def test_fetch_with_nothing_listening_says_so_in_one_line(tmp_path):
    import socket
    with socket.socket() as s:           # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(orbit.FetchError) as info:
        fetch_gp("stations", base_url=f"http://127.0.0.1:{port}/gp.php", cache=tmp_path, timeout_s=2)
    assert f"cannot reach 127.0.0.1:{port}" in str(info.value) and "\n" not in str(info.value)
    assert not list(tmp_path.iterdir())


@pytest.mark.realtime
def test_fetch_refuses_a_query_that_is_neither_group_nor_number(celestrak):
    with pytest.raises(ValueError, match="expected a CelesTrak group"):
        fetch_gp("stations&FORMAT=tle")


@pytest.mark.realtime
def test_plan_pass_fetch_end_to_end(celestrak, capsys):
    assert plan_main(["--list", "--fetch", "stations", "--start", "2023-07-05T00:00Z", "--hours", "6"]) == 0
    cap = capsys.readouterr()
    assert "downloaded 7 element sets" in cap.err and "ISS (ZARYA)" in cap.out
    assert plan_main(["--list", "--fetch", "stations", "--elements", "x.tle"]) == 1
    assert "give one of them" in capsys.readouterr().err
    _Recorded.mode = "http-error"
    assert plan_main(["--list", "--fetch", "amateur"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "HTTP 503" in err[0] and "no cached copy" in err[0]


def test_omm_records_go_through_sgp4_omm_and_match_the_tle():
    cat = orbit.load_elements(RECORDED.decode(), format="omm-json")
    tle = orbit.load_elements(orbit.bundled_elements_path())
    for a, b in zip(sorted(cat, key=lambda s: s.norad_id), sorted(tle, key=lambda s: s.norad_id)):
        t = b.epoch_s + np.linspace(0, 86400, 13)
        ra = orbit.SGP4Propagator(a).state_teme(t).r_teme_km
        rb = orbit.SGP4Propagator(b).state_teme(t).r_teme_km
        assert np.max(np.linalg.norm(ra - rb, axis=1)) < 1e-3       # km
        assert a.satrec.intldesg == b.satrec.intldesg and a.satrec.revnum == b.satrec.revnum


# ---------------------------------------------------------------- exports


def _kvn(path):
    header, data = {}, []
    for line in path.read_text().splitlines():
        key, _, value = (x.strip() for x in line.partition("="))
        if key in ("ANGLE_1", "ANGLE_2"):
            stamp, number = value.split()
            data.append((key, stamp, float(number)))
        elif value:
            header.setdefault(key, value)
    return header, data


def _beam_az_el(q_deg, mount):
    b = mount.forward(q_deg)
    return np.degrees(np.mod(np.arctan2(b[:, 0], b[:, 1]), 2 * np.pi)), np.degrees(np.arcsin(b[:, 2])), b


def test_tdm_and_program_track_parse_back_to_the_setpoints(tmp_path, capsys):
    assert plan_main(["--out", str(tmp_path), "--solver", "convex", "--format", "csv,tdm", "--format",
                      "program-track", "--no-figure"]) == 0
    table = read_setpoints(next(tmp_path.glob("*.setpoints.csv")))
    header, data = _kvn(next(tmp_path.glob("*.tdm")))
    assert header["CCSDS_TDM_VERS"] == "2.0" and header["ANGLE_TYPE"] == "AZEL" and header["TIME_SYSTEM"] == "UTC"
    assert header["PARTICIPANT_1"] == "FER Zagreb" and header["PARTICIPANT_2"] == "ISS (ZARYA)"
    a1 = np.array([v for k, _, v in data if k == "ANGLE_1"])
    a2 = np.array([v for k, _, v in data if k == "ANGLE_2"])
    stamps = [s for k, s, _ in data if k == "ANGLE_1"]
    assert len(a1) == len(a2) == len(table.t_s)
    assert stamps[0] == header["START_TIME"] == table.time_utc[0][:-1] and stamps[-1] == header["STOP_TIME"]
    az, el, _ = _beam_az_el(table.q_deg, table.mount)
    assert np.max(np.abs((a1 - az + 180) % 360 - 180)) < 2e-6 and np.max(np.abs(a2 - el)) < 2e-6
    rows = [ln.split() for ln in next(tmp_path.glob("*.program-track.txt")).read_text().splitlines()
            if not ln.startswith("#")]
    assert [r[0] for r in rows] == list(table.time_utc)
    pt = np.array([[float(r[1]), float(r[2])] for r in rows])
    assert np.max(np.abs(pt - table.q_deg)) < 1e-4       # AZ/EL: the axis angles, 4 decimals
    assert np.allclose(np.diff(table.t_s), 0.1)          # at the setpoint rate (10 Hz)


def test_tdm_of_an_xy_mount_is_xeyn_and_rebuilds_the_beam(tmp_path, capsys):
    assert plan_main(["--out", str(tmp_path), "--solver", "convex", "--mount", "cgc-type1-xy", "--pass", "next",
                      "--hours", "6", "--format", "tdm", "--format", "csv", "--no-figure"]) == 0
    header, data = _kvn(next(tmp_path.glob("*.tdm")))
    assert header["ANGLE_TYPE"] == "XEYN"          # the preset's X axis lies north-south
    text = next(tmp_path.glob("*.tdm")).read_text()    # X and Y are not elevations: the comment says angles
    assert "COMMENT angles geometric: the station has no refraction model" in text and "elevations" not in text
    x = np.radians([v for k, _, v in data if k == "ANGLE_1"])
    y = np.radians([v for k, _, v in data if k == "ANGLE_2"])
    table = read_setpoints(next(tmp_path.glob("*.setpoints.csv")))
    _, _, b = _beam_az_el(table.q_deg, table.mount)
    rebuilt = np.column_stack([np.sin(x) * np.cos(y), np.sin(y), np.cos(x) * np.cos(y)])   # (E, N, U)
    assert np.max(np.linalg.norm(rebuilt - b, axis=1)) < 1e-6


def test_format_alone_writes_only_what_is_asked(tmp_path, capsys):
    assert plan_main(["--out", str(tmp_path), "--solver", "convex", "--pass", "next", "--hours", "6",
                      "--format", "tdm"]) == 0
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".png", ".tdm"]
    assert plan_main(["--out", str(tmp_path), "--format", "ccsds"]) == 1
    assert "--format 'ccsds'" in capsys.readouterr().err


def test_pass_list_csv_matches_the_json(capsys):
    assert plan_main(["--list", "--csv", "--hours", "12"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert plan_main(["--list", "--json", "--hours", "12"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert len(rows) == len(js) > 5
    for r, j in zip(rows, js):
        assert r["satellite"] == j["satellite"] and r["aos"] == j["aos"] and r["los"] == j["los"]
        assert float(r["max_elevation_deg"]) == j["max_elevation_deg"] and int(r["norad_id"]) == j["norad_id"]
        assert r["refraction"] == j["refraction"] == "none"


def test_the_pass_list_on_a_mount_marks_the_keyhole_passes_and_plan_pass_plans_the_first(tmp_path, capsys):
    """--list --mount marks each pass with whether it crosses that mount's keyhole, the same
    judgement as --pass keyhole: the first pass marked yes is the one plan-pass plans; a mount that
    is neither a preset nor a file is refused by name."""
    from planner.limits import load_mount
    from planner.passlist import PassListRequest, list_passes, needs_reshaping
    assert plan_main(["--list", "--json", "--hours", "12", "--mount", "cgc-type1-xy"]) == 0
    js = json.loads(capsys.readouterr().out)
    marks = [j["keyhole"] for j in js]
    assert set(marks) <= {"yes", "no", "unfit"} and "yes" in marks and "no" in marks
    assert {j["refraction"] for j in js} == {"none"}        # the default station: geometric elevations
    mount = load_mount("cgc-type1-xy")       # independently, pass by pass
    passes = list_passes(PassListRequest(hours=12.0)).passes
    assert [j["aos"] for j in js] == [p.summary()["aos"] for p in passes]
    for p, mark in zip(passes, marks):
        if mark != "unfit":
            assert needs_reshaping(p, mount) == (mark == "yes")
    assert plan_main(["--list", "--hours", "12", "--mount", "cgc-type1-xy"]) == 0
    table = capsys.readouterr().out
    assert f"keyhole on CGC Type 1 2.4 m X/Y: {marks.count('yes')} cross it" in table and "keyhole yes:" in table
    first = js[marks.index("yes")]
    assert plan_main(["--out", str(tmp_path), "--solver", "convex", "--mount", "cgc-type1-xy", "--hours", "12",
                      "--no-figure", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["aos"] == first["aos"] and summary["satellite"] == first["satellite"]
    assert plan_main(["--list", "--mount", "no-such-mount"]) == 1      # as when planning
    assert "mount 'no-such-mount' is neither a file nor a preset" in capsys.readouterr().err
    assert plan_main(["--list", "--json", "--hours", "12"]) == 0       # no mount: no keyhole key, no cost
    assert all("keyhole" not in j for j in json.loads(capsys.readouterr().out))


# ---------------------------------------------------------------- times


def test_iso_times_with_offsets_are_converted_and_stated(capsys):
    assert orbit.to_seconds("2023-07-04T14:00:00+02:00")[0] == orbit.to_seconds("2023-07-04T12:00:00Z")[0]
    assert orbit.as_datetime64("2023-07-04T12:00:00.123456789Z")[0] == np.datetime64("2023-07-04T12:00:00.123456789")
    assert orbit.to_seconds("20230704T120000Z")[0] == orbit.to_seconds("2023-07-04T12:00")[0]
    assert orbit.utc_offset_note("2023-07-04T12:00Z") is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # numpy's deprecation warning must not leak
        assert plan_main(["--list", "--start", "2023-07-05T04:00:00-03:30", "--hours", "1"]) == 0
    cap = capsys.readouterr()
    assert "2023-07-05T04:00:00-03:30 is 2023-07-05T07:30:00.000Z (UTC-03:30 converted to UTC)" in cap.err
    assert "from 2023-07-05T07:30:00Z" in cap.out


# ---------------------------------------------------------------- version, help, package


@pytest.mark.parametrize("module, prog", [("planner.cli", "plan-pass"), ("hardware.cli", "track-pass"),
                                          ("studies.sweep_cli", "sweep-passes"),
                                          ("planner.pointing_cli", "fit-pointing")])
def test_version_and_exit_codes_in_every_command(module, prog):
    r = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == (f"{prog} {version('keyhole-planner')} (keyhole-planner; "
                                                      f"compiled loops: C++ (planner._loops))")
    assert r.stderr == ""           # no CompiledLoopsMissing warning
    h = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True).stdout
    assert "exit codes:" in h and "  0    " in h


def test_track_pass_help_lists_every_rotator_scheme():
    h = subprocess.run([sys.executable, "-m", "hardware.cli", "--help"], capture_output=True, text=True).stdout
    for scheme in ("rotctld://", "gs232b://", "easycomm2://", "rot2prog://", "sim://"):
        assert scheme in h
    for code in ("0", "2", "3", "4", "130"):
        assert f"  {code:<4} " in h


def test_package_files():
    root = Path(__file__).parent.parent
    assert (root / "orbit" / "py.typed").exists() and "MIT License" in (root / "LICENSE").read_text()
    import planner
    assert planner.__version__ == version("keyhole-planner")
    import hardware
    assert "open issue" not in hardware.__doc__


# ---------------------------------------------------------------- mistyped names


@pytest.mark.parametrize("typo, suggestion", [("cgc-type1-yx", "cgc-type1-xy"), ("azel4dps", "azel-4dps"),
                                              ("yaesu-g550", "yaesu-g5500")])
def test_a_mistyped_mount_preset_is_answered_with_the_nearest_name(typo, suggestion):
    with pytest.raises(FileNotFoundError, match=f"did you mean '{suggestion}'"):
        load_mount(typo)


def test_a_mount_preset_in_another_case_is_the_preset():
    assert load_mount("CGC-Type1-XY") == load_mount("cgc-type1-xy")


def test_a_missing_mount_file_is_named_as_a_missing_file(tmp_path):
    missing = tmp_path / "my-mount.toml"
    with pytest.raises(FileNotFoundError, match=r"mount file '.*my-mount\.toml' does not exist"):
        load_mount(missing)


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "two"])
def test_max_age_days_that_is_not_a_positive_number_is_a_usage_error_naming_the_option(value, capsys):
    with pytest.raises(SystemExit) as exc:
        plan_main(["--list", "--max-age-days", value])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument --max-age-days: {value!r} is not a number of days > 0" in err


def test_the_sky_plot_shades_the_station_horizon_mask(tmp_path, monkeypatch):
    from matplotlib.figure import Figure
    figures: list = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: figures.append(self))
    f = tmp_path / "ct.toml"
    f.write_text('name = "Cape Town"\nlatitude_deg = -33.92\nlongitude_deg = 18.42\nheight_m = 20\n'
                 'horizon_mask = [[0, 5], [90, 20], [180, 5], [270, 30]]\n')
    assert plan_main(["--station", str(f), "--solver", "convex", "--format", "tdm", "--out", str(tmp_path)]) == 0
    sky = next(ax for ax in figures[0].axes if ax.name == "polar")
    assert "horizon mask" in [t.get_text() for t in sky.get_legend().get_texts()]
    shade = next(c for c in sky.collections if c.get_label() == "horizon mask")
    r = np.concatenate([p.vertices[:, 1] for p in shade.get_paths()])
    assert r.min() == pytest.approx(60.0, abs=0.01) and r.max() == pytest.approx(90.0)   # 30 deg at 270, rim


@pytest.mark.parametrize("argv, fragment", [
    (["--list", "--csv", "--json"], "argument --json: not allowed with argument --csv"),
    (["--csv"], "--csv prints the pass list: use it with --list"),
])
def test_csv_is_for_the_pass_list_and_excludes_json(argv, fragment, capsys):
    with pytest.raises(SystemExit) as exc:
        plan_main(argv)
    assert exc.value.code == 2 and fragment in capsys.readouterr().err


def test_a_qth_file_is_read_as_gpredict_reads_it(tmp_path):
    # GLib key files: leading blanks ignored, only '=' separates, '#' comments
    qth = tmp_path / "indented.qth"
    qth.write_text("# written by hand\n[QTH]\nLOCATION=Cape Town: roof\nLAT = -33.92\nLON=18.42\n  ALT=20\n")
    st = orbit.station_from_text(str(qth))
    assert (st.latitude_deg, st.longitude_deg, st.height_m) == (-33.92, 18.42, 20.0)


def test_planning_with_every_satellite_dropped_says_why_not_only_no_pass(capsys):
    argv = ["--satellite", "25544", "--start", "2026-12-15T00:00Z", "--allow-stale", "--hours", "2"]
    assert plan_main(argv) == 1
    err = capsys.readouterr().err
    assert "no complete pass" in err and "dropped 1 satellite(s)" in err and "ISS (ZARYA) (25544): radius" in err
