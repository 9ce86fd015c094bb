"""The official SGP4 verification vectors (Vallado et al. 2006, "Revisiting Spacetrack Report #3",
files SGP4-VER.TLE and tcppver.out as shipped inside the ``sgp4`` package) through this project's
own TLE parser, time handling and propagator interface."""

from pathlib import Path

import numpy as np
import sgp4

from orbit import SGP4Propagator, TLEError, parse_tle

DATA = Path(sgp4.__file__).parent


def _cases():
    lines = [l.rstrip("\n") for l in (DATA / "SGP4-VER.TLE").read_text().splitlines() if not l.startswith("#")]
    return [(lines[i], lines[i + 1]) for i in range(0, len(lines), 2)]


def _expected():
    blocks, cur = {}, None
    for line in (DATA / "tcppver.out").read_text().replace("\r", "").splitlines():
        if "xx" in line:
            cur = int(line.split()[0])
            blocks[cur] = []
        else:
            blocks[cur].append([float(x) for x in line.split()[:7]])
    return {k: np.array(v) for k, v in blocks.items()}


def test_all_verification_cases_reproduce_to_a_centimetre():
    expected = _expected()
    cases = _cases()
    assert len(cases) == 33
    refused_checksums, refused_elements = 0, []
    for l1, l2 in cases:
        # columns 70+ of the verification file hold its start/stop/step schedule, not elements
        try:
            try:
                sat = parse_tle(l1[:69], l2[:69])
            except TLEError as exc:
                assert exc.field in ("checksum", "elements"), exc
                refused_checksums += exc.field == "checksum"
                sat = parse_tle(l1[:69], l2[:69], verify_checksum=False)
        except TLEError as exc:
            assert exc.field == "elements", exc   # SGP4's own initialisation flags the elements
            refused_elements.append(int(l1[2:7]))
            continue
        rows = expected[sat.norad_id]
        st = SGP4Propagator(sat).state_teme(sat.epoch_s + rows[:, 0] * 60.0)
        good = st.error == 0
        assert good.sum() >= 1
        assert np.max(np.abs(st.r_teme_km[good] - rows[good, 1:4])) < 1e-5      # km (1 cm)
        assert np.max(np.abs(st.v_teme_km_s[good] - rows[good, 4:7])) < 1e-8    # km/s (0.01 mm/s)
    assert refused_checksums == 3   # the file has three lines with a wrong checksum digit
    # 33334 is the file's "perturbed eccentricity" error case: tcppver.out holds only its epoch row
    assert refused_elements == [33334] and len(expected[33334]) == 1
