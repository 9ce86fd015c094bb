"""Element loading: TLE checks, OMM in four encodings, classical elements, bad-entry recovery."""

import json

import numpy as np
import pytest
from sgp4.exporter import export_omm

import orbit
from orbit.elements import parse_omm_csv, parse_omm_json, parse_omm_kvn, parse_omm_xml, tle_checksum
from orbit.errors import ElementsError, OMMError, TLEError

ISS_1 = "1 25544U 98067A   23186.10968024 -.00120065  00000+0 -21640-2 0  9990"
ISS_2 = "2 25544  51.6388 239.6867 0000584  94.6274 310.4783 15.49533251404577"
NOAA_1 = "1 33591U 09005A   23185.67452503  .00000194  00000+0  12938-3 0  9995"
NOAA_2 = "2 33591  99.0983 231.8800 0013750 189.5465 170.5447 14.12780756742414"


def fix_checksum(line):
    return line[:68] + str(tle_checksum(line))


def test_three_and_two_line_forms_agree():
    three = orbit.load_elements(f"ISS (ZARYA)\n{ISS_1}\n{ISS_2}\nNOAA 19\n{NOAA_1}\n{NOAA_2}\n")
    two = orbit.load_elements(f"{ISS_1}\n{ISS_2}\n{NOAA_1}\n{NOAA_2}\n")
    assert [s.name for s in three] == ["ISS (ZARYA)", "NOAA 19"]
    assert [s.norad_id for s in two] == [25544, 33591]
    assert two.satellites[0].name == "NORAD 25544"
    assert three.satellites[0].epoch_iso.startswith("2023-07-05T02:37:56")
    # 23186.10968024 = 2023-07-05 + 0.10968024 d = 02:37:56.373 UTC
    assert abs(three.satellites[0].epoch_s - orbit.to_seconds("2023-07-05T02:37:56.372736")[0]) < 1e-3


def test_full_catalogue_loads(catalogue):
    assert len(catalogue) == 8109 and not catalogue.problems
    assert sum(s.mean_motion_rev_day > 11.25 for s in catalogue) == 7331   # the data README's count


@pytest.mark.parametrize("line2, field, fragment", [
    (ISS_2[:8] + "1x1.6388" + ISS_2[16:], "inclination", "'1x1.6388'"),                     # non-numeric
    (ISS_2[:8] + "191.6388" + ISS_2[16:], "inclination", "0..180"),                         # impossible value
    (ISS_2[:26] + "-000584" + ISS_2[33:], "eccentricity", "implied leading decimal point"),  # sign in ecc
    (ISS_2[:52] + "25.49533251" + ISS_2[63:], "mean motion", "(0, 20)"),                   # too fast
])
def test_bad_field_names_line_field_and_expectation(line2, field, fragment):
    with pytest.raises(TLEError) as info:
        orbit.load_elements(f"ISS\n{ISS_1}\n{fix_checksum(line2)}\n")
    err = info.value
    assert err.line_no == 3 and err.field == field
    assert fragment in str(err) and "line 3" in str(err)


def test_bad_checksum_is_refused_with_both_digits():
    bad = ISS_1[:68] + str((int(ISS_1[68]) + 3) % 10)
    with pytest.raises(TLEError, match=r"checksum digit is 3 but the line's digits sum to 0") as info:
        orbit.load_elements(f"{bad}\n{ISS_2}\n")
    assert info.value.line_no == 1 and info.value.field == "checksum"


def test_shifted_column_is_refused():
    shifted = fix_checksum(ISS_2[:8] + ISS_2[9:68] + " ")  # everything from inclination one column left
    with pytest.raises(TLEError, match="column") as info:
        orbit.load_elements(f"{ISS_1}\n{shifted}\n")
    assert info.value.line_no == 2


def test_truncated_line_and_mismatched_numbers():
    with pytest.raises(TLEError, match="67 characters long, expected 69"):
        orbit.parse_tle(ISS_1, ISS_2[:67])
    other = fix_checksum(ISS_2[:2] + "25545" + ISS_2[7:68])
    with pytest.raises(TLEError, match="does not match 25544"):
        orbit.parse_tle(ISS_1, other)


def test_one_bad_entry_among_many_is_reported_and_the_rest_load():
    bad = ISS_2[:9] + "xx" + ISS_2[11:]
    text = f"ISS\n{ISS_1}\n{bad}\nNOAA 19\n{NOAA_1}\n{NOAA_2}\n"
    with pytest.raises(TLEError):
        orbit.load_elements(text)
    cat = orbit.load_elements(text, skip_bad=True)
    assert [s.name for s in cat] == ["NOAA 19"]
    assert len(cat.problems) == 1 and cat.problems[0].line_no == 3


def test_selection_by_name_and_number(catalogue):
    chosen = catalogue.select(["iss (zarya)", "33591"])
    assert [s.norad_id for s in chosen] == [25544, 33591]
    with pytest.raises(KeyError, match="NOT A SAT"):
        catalogue.select(["NOT A SAT"])


def _omm_fields():
    sat = orbit.parse_tle(NOAA_1, NOAA_2, "NOAA 19").satrec
    return export_omm(sat, "NOAA 19")


def _same_orbit(a, b):
    t = a.epoch_s + np.linspace(0, 86400, 25)
    ra = orbit.SGP4Propagator(a).state_teme(t).r_teme_km
    rb = orbit.SGP4Propagator(b).state_teme(t).r_teme_km
    return np.max(np.linalg.norm(ra - rb, axis=1))


def test_omm_json_xml_kvn_csv_reproduce_the_tle():
    tle = orbit.parse_tle(NOAA_1, NOAA_2, "NOAA 19")
    f = _omm_fields()
    xml = ("<?xml version='1.0'?><ndm xmlns:xsi='http://www.w3.org/2001/XMLSchema-instance'><omm><body><segment>"
           "<metadata>" + "".join(f"<{k}>{f[k]}</{k}>" for k in ("OBJECT_NAME", "OBJECT_ID", "CENTER_NAME",
                                                                 "REF_FRAME", "TIME_SYSTEM", "MEAN_ELEMENT_THEORY"))
           + "</metadata><data><meanElements>" + "".join(
               f"<{k}>{f[k]}</{k}>" for k in ("EPOCH", "MEAN_MOTION", "ECCENTRICITY", "INCLINATION", "RA_OF_ASC_NODE",
                                              "ARG_OF_PERICENTER", "MEAN_ANOMALY"))
           + "</meanElements><tleParameters>" + "".join(
               f"<{k}>{f[k]}</{k}>" for k in ("EPHEMERIS_TYPE", "CLASSIFICATION_TYPE", "NORAD_CAT_ID", "ELEMENT_SET_NO",
                                              "REV_AT_EPOCH", "BSTAR", "MEAN_MOTION_DOT", "MEAN_MOTION_DDOT"))
           + "</tleParameters></data></segment></body></omm></ndm>")
    kvn = "CCSDS_OMM_VERS = 2.0\nCOMMENT from a test\n" + "\n".join(f"{k} = {v}" for k, v in f.items())
    csv = ",".join(f) + "\n" + ",".join(str(v) for v in f.values()) + "\n"
    for cat in (parse_omm_json(json.dumps([f])), parse_omm_xml(xml), parse_omm_kvn(kvn), parse_omm_csv(csv)):
        (sat,) = cat.satellites
        assert sat.norad_id == 33591 and sat.name == "NOAA 19"
        assert _same_orbit(sat, tle) < 1e-3   # km: the OMM carries the TLE's digits


def test_omm_missing_and_bad_fields_are_named():
    f = dict(_omm_fields())
    del f["MEAN_MOTION"]
    with pytest.raises(OMMError, match="MEAN_MOTION is missing"):
        parse_omm_json(json.dumps(f))
    f = dict(_omm_fields(), ECCENTRICITY="1.3")
    with pytest.raises(OMMError, match="ECCENTRICITY is '1.3', expected 0 <= e < 1"):
        parse_omm_json(json.dumps(f))
    good = dict(_omm_fields())
    cat = parse_omm_json(json.dumps([f, good]), skip_bad=True)
    assert len(cat) == 1 and len(cat.problems) == 1


PAPER_TOML = """
name = "DNU nanosatellite (Souza et al. 2012, Table 1)"
epoch = "2012-04-02T09:00:00Z"
model = "j2"
angular_momentum_km2_s = 5.28e4
eccentricity = 1e-6
inclination_deg = 98.0
raan_deg = 0.0
arg_perigee_deg = 0.0
true_anomaly_deg = 0.0
"""


def test_classical_toml_loads_and_validates(tmp_path):
    p = tmp_path / "paper.toml"
    p.write_text(PAPER_TOML)
    (sat,) = orbit.load_elements(p).satellites
    assert sat.model == "j2" and sat.classical.inclination_deg == 98.0
    # a = h^2 / mu / (1 - e^2): 6994.6 km, i.e. ~616 km altitude, the paper's "about 600 km"
    assert abs(sat.classical.semi_major_axis_km - 5.28e4 ** 2 / 398600.4418) < 1e-3
    p.write_text(PAPER_TOML.replace("eccentricity = 1e-6", "eccentricity = 1.5"))
    with pytest.raises(ElementsError, match="eccentricity = 1.5, expected 0 <= e < 1"):
        orbit.load_elements(p)
    p.write_text(PAPER_TOML.replace('model = "j2"\n', ""))
    with pytest.raises(ElementsError, match="'model' is missing"):
        orbit.load_elements(p)
    p.write_text(PAPER_TOML.replace("5.28e4", "1.0e4"))
    with pytest.raises(ElementsError, match="inside the Earth"):
        orbit.load_elements(p)


def test_a_tle_file_cut_after_line_1_says_the_file_ends_there(tmp_path):
    good = orbit.bundled_elements_path().read_text().splitlines()
    f = tmp_path / "cut.tle"
    f.write_text("\n".join(good[:-1]) + "\n")          # the last satellite's line 2 is missing
    with pytest.raises(orbit.ElementsError) as exc:
        orbit.load_elements(f)
    msg = str(exc.value)
    assert f"line {len(good) - 1}: TLE line 1 is the last line of the file" in msg and "line 2" in msg
    assert "''" not in msg


def test_a_binary_file_given_as_elements_is_named_as_binary_without_echoing_it(tmp_path):
    f = tmp_path / "image.tle"
    f.write_bytes(bytes(range(256)) * 2)
    with pytest.raises(orbit.ElementsError) as exc:
        orbit.load_elements(f)
    msg = str(exc.value)
    assert "is not a text file" in msg and "byte 0" in msg and len(msg) < 300 and "\x00" not in msg


@pytest.mark.parametrize("text, reason", [("2023-13-01", "month must be in 1..12"),
                                          ("2023-07-05T25:00Z", "hour must be in 0..23"),
                                          ("2023-02-30T00:00Z", "day is out of range for month"),
                                          ("2023-07-05T00:00+25:00", "offset must be within -24..+24 h")])
def test_a_time_that_is_iso_8601_in_form_but_not_a_date_says_which_field(text, reason):
    with pytest.raises(ValueError) as exc:
        orbit.to_seconds(text)
    assert f"time {text!r}" in str(exc.value) and reason in str(exc.value) and "timedelta" not in str(exc.value)


def test_a_time_that_is_not_iso_8601_at_all_keeps_its_examples():
    with pytest.raises(ValueError, match=r"time 'yesterday' is not ISO 8601 \(expected e\.g\. '2023-07-04T12:00:00Z'"):
        orbit.to_seconds("yesterday")


def test_a_satellite_name_that_is_part_of_names_lists_those_names():
    cat = orbit.load_elements(orbit.bundled_elements_path())
    with pytest.raises(KeyError) as exc:
        cat.select(["noaa"])
    msg = exc.value.args[0]
    assert "no satellite named or numbered 'noaa'" in msg
    assert "names containing it: NOAA 15 (25338), NOAA 18 (28654), NOAA 19 (33591)" in msg
    with pytest.raises(KeyError, match=r"it holds NOAA 15 \(25338\), ISS \(ZARYA\)"):
        cat.select(["hubble"])


def _isoformat_by_numpy(t_s, digits):
    """orbit.isoformat's definition, through numpy: the time to the nanosecond as a datetime64,
    its text at the unit (seconds, milliseconds cut to ``digits``, microseconds)."""
    from orbit.timescale import from_seconds
    unit = "s" if digits == 0 else "ms" if digits <= 3 else "us"
    text = str(np.datetime_as_string(from_seconds(t_s)[0], unit=unit))
    if 0 < digits < 3:
        text = text[: len(text) - (3 - digits)]
    return text + "Z"


def test_isoformat_is_numpys_text_of_the_time_to_the_nanosecond():
    """The track log's time text (plain Python, three a row) against numpy's datetime64 text of the
    same instant: before J2000 and after, on whole seconds, at the edges of a unit, every digit count."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    edges = [0.0, -0.0005, -1e-10, -1.5, -43200.0, 741803314.2728369, 741803314.9995, 741803314.99949999,
             741803314.0, 1e9 + 0.5e-9]
    for t in edges:
        for d in range(7):
            assert orbit.isoformat(t, d) == _isoformat_by_numpy(t, d), (t, d)

    @settings(max_examples=300, deadline=None)
    @given(st.floats(-1.5e9, 2.5e9, allow_nan=False), st.integers(0, 6))
    def agree(t, d):
        assert orbit.isoformat(t, d) == _isoformat_by_numpy(t, d)
    agree()
