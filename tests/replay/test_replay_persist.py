"""SegmentLog: records round-trip, torn/corrupt tails are cut with a warning, disk bound."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from vtt.replay import SegmentLog
from vtt.replay.persist import HEADER, _scan

LOGGER = "vtt.replay.persist"


def payloads(n, seed=0, max_len=300):
    rng = np.random.default_rng(seed)
    return [rng.bytes(int(rng.integers(0, max_len))) for _ in range(n)]


def test_round_trip_across_segments(tmp_path):
    recs = payloads(200)
    with SegmentLog(tmp_path, segment_bytes=4096, max_total_bytes=1 << 30) as log:
        for i, r in enumerate(recs):
            log.append(r, sync=i % 50 == 0)
        assert list(log.records()) == recs
        assert len(log.segments) > 3
        assert log.nbytes_on_disk == sum(HEADER.size + len(r) for r in recs)
        assert [p.name for p in log.segments][:2] == ["seg-000001.log", "seg-000002.log"]
    reopened = SegmentLog(tmp_path, segment_bytes=4096, max_total_bytes=1 << 30)
    assert list(reopened.records()) == recs
    reopened.append(b"more")
    assert list(reopened.records()) == [*recs, b"more"]
    reopened.close()
    with pytest.raises(ValueError, match="bytes"):
        reopened.append("text")


@pytest.mark.parametrize("cut", [1, HEADER.size - 1, HEADER.size + 3])
def test_torn_tail_is_truncated_with_a_warning(tmp_path, caplog, cut):
    recs = payloads(20, max_len=100)
    recs[-1] = b"x" * 50
    with SegmentLog(tmp_path) as log:
        for r in recs:
            log.append(r)
    seg = tmp_path / "seg-000001.log"
    size = seg.stat().st_size
    os.truncate(seg, size - (HEADER.size + 50) + cut)  # the last record, written partly
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        log = SegmentLog(tmp_path)
        got = list(log.records())
    assert got == recs[:-1]
    assert any("torn tail" in m for m in caplog.messages)
    assert seg.stat().st_size == size - HEADER.size - 50  # cut back to the last good record
    log.append(b"after")
    assert list(log.records()) == [*recs[:-1], b"after"]
    log.close()
    assert list(SegmentLog(tmp_path).records()) == [*recs[:-1], b"after"]


def test_tail_torn_while_open_is_handled_by_records(tmp_path, caplog):
    log = SegmentLog(tmp_path)
    for r in (b"a" * 10, b"b" * 10, b"c" * 10):
        log.append(r)
    seg = tmp_path / "seg-000001.log"
    os.truncate(seg, seg.stat().st_size - 4)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert list(log.records()) == [b"a" * 10, b"b" * 10]
    assert caplog.messages
    log.append(b"d")
    assert list(log.records()) == [b"a" * 10, b"b" * 10, b"d"]
    log.close()


def test_crc_mismatch_on_last_record(tmp_path, caplog):
    with SegmentLog(tmp_path) as log:
        for r in (b"one", b"two", b"three"):
            log.append(r)
    seg = tmp_path / "seg-000001.log"
    data = bytearray(seg.read_bytes())
    data[-1] ^= 0xFF
    seg.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        log = SegmentLog(tmp_path)
        assert list(log.records()) == [b"one", b"two"]
    assert any("crc mismatch" in m for m in caplog.messages)
    log.append(b"four")
    assert list(log.records()) == [b"one", b"two", b"four"]
    log.close()


def test_corruption_inside_older_segment_skips_rest_of_it(tmp_path, caplog):
    recs = [bytes([i]) * 100 for i in range(30)]
    with SegmentLog(tmp_path, segment_bytes=1000, max_total_bytes=1 << 20) as log:
        for r in recs:
            log.append(r)
        per_segment = [_scan(p.read_bytes())[0] for p in log.segments]
    first = tmp_path / "seg-000001.log"
    data = bytearray(first.read_bytes())
    data[HEADER.size + 112 + 5] ^= 0x01  # payload of the second record of segment 1
    first.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        got = list(SegmentLog(tmp_path, segment_bytes=1000, max_total_bytes=1 << 20).records())
    n1 = len(per_segment[0])
    assert got == [recs[0], *recs[n1:]]
    assert any("skipping the rest" in m for m in caplog.messages)


def test_corruption_inside_newest_segment_moves_appends_to_a_new_segment(tmp_path, caplog):
    with SegmentLog(tmp_path) as log:
        for r in (b"a" * 20, b"b" * 20, b"c" * 20):
            log.append(r)
    seg = tmp_path / "seg-000001.log"
    data = bytearray(seg.read_bytes())
    data[HEADER.size + 20 + 2] ^= 0xFF  # magic of the second record
    seg.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        log = SegmentLog(tmp_path)
        assert list(log.records()) == [b"a" * 20]
    log.append(b"d")
    assert [p.name for p in log.segments] == ["seg-000001.log", "seg-000002.log"]
    assert list(log.records()) == [b"a" * 20, b"d"]
    log.close()


def test_disk_bound_deletes_oldest_segments(tmp_path):
    seg_bytes, total = 2000, 6000
    recs = [i.to_bytes(4, "little") * 40 for i in range(300)]  # 172 bytes on disk each
    with SegmentLog(tmp_path, segment_bytes=seg_bytes, max_total_bytes=total) as log:
        for r in recs:
            log.append(r, sync=False)
            assert log.nbytes_on_disk <= total
        kept = list(log.records())
        on_disk = sum(p.stat().st_size for p in tmp_path.iterdir())
        assert on_disk == log.nbytes_on_disk <= total
    assert kept == recs[-len(kept) :]  # the newest, contiguous
    assert len(kept) * 172 > total - 2 * seg_bytes
    assert not (tmp_path / "seg-000001.log").exists()
    with pytest.raises(ValueError):
        SegmentLog(tmp_path, segment_bytes=4096, max_total_bytes=100)


def test_records_while_another_thread_appends(tmp_path, caplog):
    import threading

    recs = payloads(400, seed=3, max_len=2000)
    log = SegmentLog(tmp_path, segment_bytes=20_000, max_total_bytes=1 << 30)
    writer = threading.Thread(target=lambda: [log.append(r, sync=False) for r in recs])
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        writer.start()
        while writer.is_alive():
            got = list(log.records())
            assert got == recs[: len(got)]  # always a clean prefix, never a "torn" record
        writer.join()
    assert caplog.messages == []
    assert list(log.records()) == recs
    log.close()
