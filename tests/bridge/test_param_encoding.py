"""Integer parameters on the wire: PX4 carries an INT32's bytes in PARAM_VALUE's float ("bytewise",
its parameter manager copies them with param_get), ArduPilot the number itself ("C cast"). The oracle
is the MAVLink frame pymavlink packs and parses, read back with struct, not our decoder."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from bridge.framing import param_from_wire, param_to_wire


def _through_a_frame(field: float, ptype: int) -> bytes:
    """The four bytes of param_value in a PARAM_VALUE frame built and parsed by pymavlink."""
    mav = m2.MAVLink(None, 1, 1)
    frame = m2.MAVLink_param_value_message(b"COM_OBL_RC_ACT", field, ptype, 10, 3).pack(mav)
    msg = m2.MAVLink(None).decode(bytearray(frame))
    return struct.pack("<f", msg.param_value)


def _quiet(value: int) -> bool:
    """Not the bytes of a signalling NaN: a Python float (pymavlink's field) cannot hold one unchanged (the
    conversion sets its quiet bit), so those integers (2139095041 ... 2143289343 and -8388607 ... -4194305)
    do not survive pymavlink; no PX4 parameter takes such values."""
    bits = value & 0xFFFFFFFF
    return not ((bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF and not bits & 0x400000)


@given(st.integers(-(2**31), 2**31 - 1).filter(_quiet))
def test_px4_int32_travels_as_its_bytes(value):
    field = param_to_wire(value, m2.MAV_PARAM_TYPE_INT32, bytewise=True)
    assert _through_a_frame(field, m2.MAV_PARAM_TYPE_INT32) == struct.pack("<i", value)
    assert param_from_wire(field, m2.MAV_PARAM_TYPE_INT32, bytewise=True) == value


@pytest.mark.parametrize("ptype, fmt, value", [(m2.MAV_PARAM_TYPE_INT8, "<b", -5), (m2.MAV_PARAM_TYPE_UINT16, "<H", 40000),
                                               (m2.MAV_PARAM_TYPE_UINT8, "<B", 200)])
def test_smaller_integers_fill_the_low_bytes(ptype, fmt, value):
    field = param_to_wire(value, ptype, bytewise=True)
    assert _through_a_frame(field, ptype) == struct.pack(fmt, value).ljust(4, b"\0")
    assert param_from_wire(field, ptype, bytewise=True) == value


def test_ardupilot_and_floats_travel_as_numbers():
    assert param_to_wire(4, m2.MAV_PARAM_TYPE_INT32, bytewise=False) == 4.0
    assert param_from_wire(4.0, m2.MAV_PARAM_TYPE_INT32, bytewise=False) == 4.0
    assert param_to_wire(0.36, m2.MAV_PARAM_TYPE_REAL32, bytewise=True) == 0.36  # floats are floats for PX4 too
    assert param_from_wire(2.5, m2.MAV_PARAM_TYPE_REAL32, bytewise=True) == 2.5
