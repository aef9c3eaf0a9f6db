"""The log's one-step MCAP Message records against the mcap library's own ``add_message``: the same
records into two writers give the same file, byte for byte (chunks rolled over, several channels,
log times out of order, both compressions)."""

from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bridge.mcap_messages import batch_appender


def _file(fast: bool | str, compression: CompressionType, records: list[tuple]) -> bytes:
    fh = io.BytesIO()
    w = Writer(fh, chunk_size=4096, compression=compression, enable_crcs=True, enable_data_crcs=True)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans = [w.register_channel(f"/c{k}", "json", sid) for k in range(3)]
    add_many = batch_appender(w)
    if fast == "batches":  # the same records handed over in batches of 0-40
        rng, i = random.Random(3), 0
        while i < len(records):
            k = rng.randrange(0, 41)
            add_many([(chans[c], t, data, t + 1, seq) for c, t, data, seq in records[i:i + k]])
            i += k
        records = []
    for c, t, data, seq in records:
        if fast:  # one record at a time
            add_many([(chans[c], t, data, t + 1, seq)])
        else:
            w.add_message(channel_id=chans[c], log_time=t, data=data, publish_time=t + 1, sequence=seq)
    w.finish()
    return fh.getvalue()


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.NONE])
def test_the_file_is_the_librarys_to_the_byte(compression):  # noqa: ANN001
    rng = random.Random(7)
    records = [(rng.randrange(3), 1_000_000 + 10 * k + rng.randrange(-30, 30), rng.randbytes(rng.randrange(0, 300)), k)
               for k in range(3000)]  # about 500 kB: many 4-kB chunks
    ours, theirs = _file(True, compression, records), _file(False, compression, records)
    assert ours == theirs
    assert _file("batches", compression, records) == theirs
    got = [(m.log_time, m.data) for _, _, m in make_reader(io.BytesIO(ours)).iter_messages(log_time_order=False)]
    assert got == [(t, d) for _, t, d, _ in records]
