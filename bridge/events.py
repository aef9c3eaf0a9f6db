"""PX4's events protocol on the wire: EVENT (410) and CURRENT_EVENT_SEQUENCE (411).

PX4 says what it does (arming, a failsafe, a landing) in EVENT messages, not STATUSTEXT. pymavlink
2.4.50, the codec of record here, has neither message in its common dialect, so they are defined
here as pymavlink's generator defines messages (fields, wire order, CRC extra from MAVLink's
common.xml) and added to that dialect's table when this module is imported: our SITL can send them,
and our parsers and the conformance recorder can read them. Checked against frames captured from
PX4 SITL 752ecd3d (tests/bridge/test_events.py). An event's id and arguments mean something only
with the firmware's event metadata (PX4: ``events/all_events.json`` of its build); the ids PX4 uses
for what our SITL reports are in :mod:`sitl_sim.firmware.px4`.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

MAVLINK_MSG_ID_EVENT = 410
MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE = 411
ARGUMENTS = 40  # bytes of arguments in an EVENT


def log_levels(external: int, internal: int) -> int:
    """EVENT's log_levels: internal level in the high 4 bits, external in the low (0 emergency .. 7 debug,
    8 protocol)."""
    return (internal & 0xF) << 4 | (external & 0xF)


class MAVLink_event_message(mavlink2.MAVLink_message):  # noqa: N801 - pymavlink's naming
    """EVENT: one event of a component, numbered by ``sequence`` (uint16, wrapping)."""

    id = MAVLINK_MSG_ID_EVENT
    msgname = "EVENT"
    fieldnames = ["destination_component", "destination_system", "id", "event_time_boot_ms", "sequence",
                  "log_levels", "arguments"]
    ordered_fieldnames = ["id", "event_time_boot_ms", "sequence", "destination_component", "destination_system",
                          "log_levels", "arguments"]
    fieldtypes = ["uint8_t", "uint8_t", "uint32_t", "uint32_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"event_time_boot_ms": "ms"}
    native_format = bytearray(b"<IIHBBBB")
    orders = [3, 4, 0, 1, 2, 5, 6]
    lengths = [1, 1, 1, 1, 1, 1, ARGUMENTS]
    array_lengths = [0, 0, 0, 0, 0, 0, ARGUMENTS]
    crc_extra = 160
    unpacker = struct.Struct(f"<IIHBBB{ARGUMENTS}B")
    instance_field = None
    instance_offset = -1

    def __init__(self, destination_component: int, destination_system: int, id: int,  # noqa: A002 - the field
                 event_time_boot_ms: int, sequence: int, log_levels: int, arguments) -> None:  # noqa: ANN001
        mavlink2.MAVLink_message.__init__(self, MAVLink_event_message.id, MAVLink_event_message.msgname)
        self._fieldnames = MAVLink_event_message.fieldnames
        self._instance_field = MAVLink_event_message.instance_field
        self._instance_offset = MAVLink_event_message.instance_offset
        self.destination_component = destination_component
        self.destination_system = destination_system
        self.id = id
        self.event_time_boot_ms = event_time_boot_ms
        self.sequence = sequence
        self.log_levels = log_levels
        self.arguments = arguments

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(
            self.id, self.event_time_boot_ms, self.sequence, self.destination_component, self.destination_system,
            self.log_levels, *self.arguments), force_mavlink1=force_mavlink1)


class MAVLink_current_event_sequence_message(mavlink2.MAVLink_message):  # noqa: N801
    """CURRENT_EVENT_SEQUENCE: the last event's sequence, broadcast periodically (a gap means a lost event)."""

    id = MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE
    msgname = "CURRENT_EVENT_SEQUENCE"
    fieldnames = ["sequence", "flags"]
    ordered_fieldnames = ["sequence", "flags"]
    fieldtypes = ["uint16_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<HB")
    orders = [0, 1]
    lengths = [1, 1]
    array_lengths = [0, 0]
    crc_extra = 106
    unpacker = struct.Struct("<HB")
    instance_field = None
    instance_offset = -1

    def __init__(self, sequence: int, flags: int) -> None:
        mavlink2.MAVLink_message.__init__(self, MAVLink_current_event_sequence_message.id,
                                          MAVLink_current_event_sequence_message.msgname)
        self._fieldnames = MAVLink_current_event_sequence_message.fieldnames
        self._instance_field = MAVLink_current_event_sequence_message.instance_field
        self._instance_offset = MAVLink_current_event_sequence_message.instance_offset
        self.sequence = sequence
        self.flags = flags

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.sequence, self.flags),
                          force_mavlink1=force_mavlink1)


def event(event_id: int, sequence: int, t_ms: int, levels: int, arguments: bytes = b"") -> MAVLink_event_message:
    """An EVENT broadcast (destination 0/0) as PX4 sends them; ``arguments`` up to 40 bytes, zero-padded."""
    if len(arguments) > ARGUMENTS:
        raise ValueError(f"an EVENT carries at most {ARGUMENTS} bytes of arguments, got {len(arguments)}")
    return MAVLink_event_message(0, 0, event_id, t_ms & 0xFFFFFFFF, sequence & 0xFFFF, levels,
                                 list(arguments.ljust(ARGUMENTS, b"\0")))


def _register() -> None:
    """Add both messages to pymavlink's common dialect where it lacks them (2.4.50), so that every
    MAVLink object of that dialect packs and parses them; a pymavlink that has them keeps its own."""
    for cls in (MAVLink_event_message, MAVLink_current_event_sequence_message):
        if cls.id not in mavlink2.mavlink_map:
            mavlink2.mavlink_map[cls.id] = cls
    if not hasattr(mavlink2, "MAVLink_event_message"):
        mavlink2.MAVLink_event_message = MAVLink_event_message
        mavlink2.MAVLINK_MSG_ID_EVENT = MAVLINK_MSG_ID_EVENT
    if not hasattr(mavlink2, "MAVLink_current_event_sequence_message"):
        mavlink2.MAVLink_current_event_sequence_message = MAVLink_current_event_sequence_message
        mavlink2.MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE = MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE


_register()
