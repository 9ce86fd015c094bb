"""Reply parsers: any byte string gives a parsed reply or a typed ProtocolError, never another
exception (hypothesis)."""

from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.drivers import parse_gs232_position, parse_rotctld_position, parse_rprt
from hardware.errors import ProtocolError


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=64))
def test_parsers_never_raise_anything_but_protocol_error(data):
    for parse in (parse_rprt, parse_rotctld_position, parse_gs232_position):
        try:
            parse(data)
        except ProtocolError as exc:
            assert exc.received == data


@given(st.floats(-180, 540), st.floats(0, 180))
def test_well_formed_replies_parse_back(az, el):
    assert parse_rotctld_position(f"{az:.6f}\n{el:.6f}\n".encode()) == (float(f"{az:.6f}"), float(f"{el:.6f}"))
    assert parse_gs232_position(f"AZ={int(az) % 360:03d}  EL={int(el):03d}\r\n".encode()) == (int(az) % 360, int(el))
    parse_rprt(b"RPRT 0\n")
