"""PX4's events protocol (EVENT 410, CURRENT_EVENT_SEQUENCE 411), which pymavlink 2.4.50 lacks and
bridge/events.py adds. The oracle: frames captured from PX4 SITL 752ecd3d on loopback (2026-12-22), with
the fields a pymavlink module generated from PX4's own mavlink definitions decoded from them (that
module is not in this repository). Each frame must decode to those fields and pack back to its bytes."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as m2

from bridge import events

ZEROS = [0] * 40

# (frame as PX4 sent it, its type, its fields)
CAPTURED = [
    ("fd0300000501019b0100f6ff01a100", "CURRENT_EVENT_SEQUENCE", {"sequence": 65526, "flags": 1}),
    ("fd0100008601019b010006d915", "CURRENT_EVENT_SEQUENCE", {"sequence": 6, "flags": 0}),
    ("fd0e00009a01019a0100f3ca9001242f0000050000006604c3b5", "EVENT",  # commander_armed_by(command_external)
     {"id": 26266355, "event_time_boot_ms": 12068, "sequence": 5, "log_levels": 102, "arguments": [4] + ZEROS[1:]}),
    ("fd120000d901019a0100d9c20501281000000000000066080000001406c8", "EVENT",  # check_modes_mission; sequence wrapped
     {"id": 17154777, "event_time_boot_ms": 4136, "sequence": 0, "log_levels": 102,
      "arguments": [8, 0, 0, 0, 20] + ZEROS[5:]}),
    ("fd1e0000b501019a0100e093a80124080000f7ff000088000000120180000000803b0180803b0180e86d", "EVENT",
     {"id": 27825120, "event_time_boot_ms": 2084, "sequence": 65527, "log_levels": 136,  # arming check summary
      "arguments": [0, 0, 0, 18, 1, 128, 0, 0, 0, 128, 59, 1, 128, 128, 59, 1, 128] + ZEROS[17:]}),
]


@pytest.mark.parametrize("frame, kind, fields", CAPTURED)
def test_a_frame_px4_sent_decodes_to_its_fields_and_packs_back_to_its_bytes(frame, kind, fields):
    raw = bytes.fromhex(frame)
    msg = m2.MAVLink(None).decode(bytearray(raw))
    assert msg.get_type() == kind
    assert {k: (list(v) if k == "arguments" else v) for k, v in msg.to_dict().items() if k in fields} == fields
    mav = m2.MAVLink(None, raw[5], raw[6])
    mav.seq = raw[4]
    if kind == "EVENT":
        again = events.event(fields["id"], fields["sequence"], fields["event_time_boot_ms"], fields["log_levels"],
                             bytes(fields["arguments"]).rstrip(b"\0"))
        assert (again.destination_component, again.destination_system) == (msg.destination_component, msg.destination_system)
    else:
        again = events.MAVLink_current_event_sequence_message(fields["sequence"], fields["flags"])
    assert again.pack(mav) == raw  # MAVLink 2 drops the payload's trailing zeros: so does this


def test_log_levels_and_arguments_are_checked():
    assert events.log_levels(external=2, internal=6) == 98  # commander_arm_denied_resolve_failures, as PX4 sent it
    with pytest.raises(ValueError, match="at most 40 bytes"):
        events.event(1, 0, 0, 102, bytes(41))
