"""MCAP Message records appended in one step: what ``mcap.writer.Writer.add_message`` does for a chunked
writer (the file's statistics, the chunk's time range and message index, the record itself), with the
record packed by one ``struct`` call instead of the library's field-by-field writes.

A log writes about twenty records per control tick, and the library's per-record Python was a large
share of the writer process's work. The file is the library's to the byte:
tests/bridge/test_mcap_messages.py writes the same records both ways and compares the files. This
depends on the library's internals (mcap 1.x's ``Writer``); where they are not as expected,
:func:`appender` returns the library's own ``add_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from mcap.records import MessageIndex
from mcap.writer import Writer

_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE = 0x05  # mcap.opcode.Opcode.MESSAGE
_FIXED = _HEAD.size - 9  # the record's bytes before its data, after opcode and length


def _widen(rec, first: bool, t: int) -> None:  # noqa: ANN001 - the library's Statistics or ChunkBuilder
    """The time range [ns] of ``rec`` (the file's statistics, a chunk) to include ``t``, as the library does:
    the first message sets its start."""
    if first or t < rec.message_start_time:
        rec.message_start_time = t
    if t > rec.message_end_time:
        rec.message_end_time = t


def appender(w: Writer) -> Callable[[int, int, bytes, int, int], None]:
    """``add(channel_id, log_time, data, publish_time, sequence)`` for the started, chunked writer ``w``."""
    st = getattr(w, "_Writer__statistics", None)
    cb = getattr(w, "_Writer__chunk_builder", None)
    finish = getattr(w, "_Writer__maybe_finalize_chunk", None)
    buf = getattr(getattr(cb, "record_writer", None), "_buffer", None)
    if st is None or cb is None or finish is None or buf is None or not hasattr(cb, "message_indices"):
        return lambda channel_id, log_time, data, publish_time, sequence: w.add_message(
            channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)

    def add(channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        _widen(st, st.message_count == 0, log_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        _widen(cb, cb.num_messages == 0, log_time)
        records = cb.message_indices.get(channel_id)
        if not records:
            records = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        b = cb.record_writer._buffer  # (a new buffer after every chunk)
        records.records.append((log_time, b.tell()))
        cb.num_messages += 1
        b.write(_HEAD.pack(_MESSAGE, _FIXED + len(data), channel_id, sequence, log_time, publish_time))
        b.write(data)
        finish()

    return add
