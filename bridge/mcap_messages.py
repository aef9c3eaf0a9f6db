"""MCAP Message records appended a batch at a time: what ``mcap.writer.Writer.add_message`` does for a
chunked writer (the file's statistics, the chunk's time range and message index, the record itself), with
each record packed by one ``struct`` call instead of the library's field-by-field writes and each chunk's
share of a batch written in one step (:func:`batch_appender`).

A log writes about twenty records per control tick, and the library's per-record Python was a large
share of the writer process's work. The file is the library's to the byte:
tests/bridge/test_mcap_messages.py writes the same records both ways and compares the files. This
depends on the library's internals (mcap 1.x's ``Writer``); where they are not as expected, it
falls back to the library's own ``add_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from itertools import chain

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE = 0x05  # mcap.opcode.Opcode.MESSAGE
_FIXED = _HEAD.size - 9  # the record's bytes before its data, after opcode and length


_INDEX_HEAD = struct.Struct("<HI")  # a Message Index record's channel id and the byte length of its entries


class _Index(MessageIndex):
    """The library's Message Index, its entries written in one ``struct`` call instead of two calls each."""

    def write(self, stream) -> None:  # noqa: ANN001 - the library's RecordBuilder
        n = len(self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(_INDEX_HEAD.pack(self.channel_id, 16 * n))
        stream.write(struct.pack(f"<{2 * n}Q", *chain.from_iterable(self.records)))
        stream.finish_record()


def _internals(w: Writer):  # noqa: ANN202
    """The library's statistics, chunk builder, chunk check and chunk size, or None where not as expected."""
    st = getattr(w, "_Writer__statistics", None)
    cb = getattr(w, "_Writer__chunk_builder", None)
    finish = getattr(w, "_Writer__maybe_finalize_chunk", None)
    size = getattr(w, "_Writer__chunk_size", None)
    buf = getattr(getattr(cb, "record_writer", None), "_buffer", None)
    if (st is None or cb is None or finish is None or buf is None or not hasattr(cb, "message_indices")
            or not isinstance(size, int)):
        return None
    return st, cb, finish, size


Record = tuple[int, int, bytes, int, int]  # channel id, log time [ns], data, publish time [ns], sequence


def batch_appender(w: Writer) -> Callable[[list[Record]], None]:
    """``add_many(records)``: the library's ``add_message`` of each record in order (the file's statistics, the
    chunk's time range and message index, the record), with the bookkeeping kept in locals and each chunk's
    records written in one step (the same file to the byte)."""
    parts = _internals(w)
    if parts is None:
        def add_each(records: list[Record]) -> None:
            for channel_id, log_time, data, publish_time, sequence in records:
                w.add_message(channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time,
                              sequence=sequence)

        return add_each
    st, cb, finish, chunk_size = parts
    pack = _HEAD.pack
    counts = st.channel_message_counts

    def add_many(records: list[Record]) -> None:
        n, i = len(records), 0
        if not n:
            return
        s_first, s_start, s_end = st.message_count == 0, st.message_start_time, st.message_end_time
        while i < n:  # one chunk's worth per pass: the library closes a chunk after the record that overfills it
            b = cb.record_writer._buffer  # (a new buffer after every chunk)
            pos = b.tell()
            first, start, end, count = cb.num_messages == 0, cb.message_start_time, cb.message_end_time, cb.num_messages
            indices = cb.message_indices
            out = []
            while i < n:
                channel_id, t, data, publish_time, sequence = records[i]
                i += 1
                if first or t < start:
                    start, first = t, False
                if t > end:
                    end = t
                if s_first or t < s_start:
                    s_start, s_first = t, False
                if t > s_end:
                    s_end = t
                counts[channel_id] += 1
                index = indices.get(channel_id)
                if not index:
                    index = indices[channel_id] = _Index(channel_id=channel_id, records=[])
                index.records.append((t, pos))
                head = pack(_MESSAGE, _FIXED + len(data), channel_id, sequence, t, publish_time)
                out.append(head)
                out.append(data)
                pos += len(head) + len(data)
                count += 1
                if pos > chunk_size:
                    break
            b.write(b"".join(out))
            cb.message_start_time, cb.message_end_time, cb.num_messages = start, end, count
            st.message_count += len(out) // 2
            finish()
        st.message_start_time, st.message_end_time = s_start, s_end

    return add_many
