"""Append-only segment log: durable records on disk, bounded in size, safe against torn writes.

Format. A directory of segment files ``seg-000001.log``, ``seg-000002.log``, ... (numbered in
write order). Each file is a sequence of records; each record is a 12-byte little-endian
header ``magic (4 bytes b"VTR1") | length (uint32) | crc32 of the payload (uint32)`` followed
by ``length`` payload bytes. Payloads are opaque bytes (the replay service writes msgpack).

Guarantees:
- ``append(record, sync=True)`` returns once the record is written, flushed and fsynced. An
  append that fails (a full disk: ENOSPC, an I/O error) raises and leaves no bytes of its
  record behind: the segment is cut back to its last whole record (or, if even that fails,
  closed and never appended to again), so a later append after space is freed continues a
  segment that reads back whole.
- ``records()`` yields every valid record, oldest first. A torn or corrupt record at the tail of
  the newest segment (short header, short payload, bad magic or crc) is logged as a warning
  and the file is truncated back to the last good record, so later appends continue cleanly.
  Corruption earlier in a segment: a warning, and the rest of that segment is skipped (in the
  newest segment, later appends then go to a fresh segment so they stay readable).
- Disk bound: a segment is closed once it would exceed ``segment_bytes``; when the total
  exceeds ``max_total_bytes`` the oldest whole segments are deleted (never the one being
  written). The replay's capacity in steps therefore implies its disk bound: the service sizes
  ``max_total_bytes`` to a few times the bytes of ``capacity_steps`` steps, so a restart
  reloads at least what the memory store could hold.

Thread-safe: appends take an internal lock; ``records()`` reads each segment only up to the
size known when it started, so it may run while another thread appends.
"""

from __future__ import annotations

import logging
import os
import re
import struct
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

MAGIC = b"VTR1"
HEADER = struct.Struct("<4sII")  # magic, payload length, crc32(payload)
MAX_RECORD_BYTES = 2**32 - 1
_NAME = re.compile(r"^seg-(\d{6,})\.log$")


class SegmentLog:
    """Append-only log of byte records in rolling segment files (see module docstring)."""

    def __init__(
        self,
        directory: str | os.PathLike,
        segment_bytes: int = 64 * 2**20,
        max_total_bytes: int = 4 * 2**30,
    ) -> None:
        if int(segment_bytes) < HEADER.size + 1:
            raise ValueError(f"segment_bytes must be > {HEADER.size}, got {segment_bytes}")
        if int(max_total_bytes) < int(segment_bytes):
            raise ValueError(
                f"max_total_bytes ({max_total_bytes}) must be >= segment_bytes ({segment_bytes})"
            )
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.segment_bytes = int(segment_bytes)
        self.max_total_bytes = int(max_total_bytes)
        self._lock = threading.RLock()
        self._sizes: dict[int, int] = {}  # segment number -> bytes on disk
        for entry in self.directory.iterdir():
            m = _NAME.match(entry.name)
            if m and entry.is_file():
                self._sizes[int(m.group(1))] = entry.stat().st_size
        self._file = None
        self._roll_next = False  # the newest segment has mid-file corruption: start a new one
        if self._sizes:
            self._recover_tail(max(self._sizes))

    # ------------------------------------------------------------------ info
    @property
    def nbytes_on_disk(self) -> int:
        with self._lock:
            return sum(self._sizes.values())

    @property
    def segments(self) -> list[Path]:
        """Segment files, oldest first."""
        with self._lock:
            return [self._path(n) for n in sorted(self._sizes)]

    def _path(self, number: int) -> Path:
        return self.directory / f"seg-{number:06d}.log"

    # ------------------------------------------------------------------ write
    def append(self, record: bytes, sync: bool = True) -> None:
        """Append one record; when ``sync``, flush and fsync before returning."""
        if not isinstance(record, bytes | bytearray | memoryview):
            raise ValueError(f"record must be bytes, got {type(record).__name__}")
        payload = bytes(record)
        if len(payload) > MAX_RECORD_BYTES:
            raise ValueError(f"record of {len(payload)} bytes exceeds {MAX_RECORD_BYTES}")
        data = HEADER.pack(MAGIC, len(payload), zlib.crc32(payload)) + payload
        with self._lock:
            number = self._writable_segment(len(data))
            try:
                view = memoryview(data)
                while view:  # an unbuffered file: each write goes straight to the kernel
                    view = view[self._file.write(view):]
                if sync:
                    os.fsync(self._file.fileno())
            except OSError:
                self._cut_back(number)
                raise
            self._sizes[number] += len(data)
            self._enforce_bound(keep=number)

    def _cut_back(self, number: int) -> None:
        """After a failed append: the segment back to its last whole record."""
        try:
            os.ftruncate(self._file.fileno(), self._sizes[number])
        except OSError as exc:
            log.error("replay log %s: cannot cut a failed append back (%s); the next append "
                      "starts a new segment", self._path(number), exc)
            self._file.close()
            self._file = None
            self._roll_next = True

    def flush(self, sync: bool = True) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                if sync:
                    os.fsync(self._file.fileno())

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
                self._file = None

    def __enter__(self) -> SegmentLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _writable_segment(self, nbytes: int) -> int:
        """The segment number to write nbytes into, rolling to a new file when needed."""
        newest = max(self._sizes) if self._sizes else 0
        roll = (
            newest == 0
            or self._roll_next
            or (self._sizes[newest] > 0 and self._sizes[newest] + nbytes > self.segment_bytes)
        )
        if roll:
            if self._file is not None:
                # records appended with sync=False must be durable before the segment is left
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
                self._file = None
            newest += 1
            self._sizes[newest] = 0
            self._roll_next = False
        if self._file is None:
            path = self._path(newest)
            self._file = open(path, "ab", buffering=0)  # noqa: SIM115 (kept open)
            if roll:
                _fsync_dir(self.directory)
        return newest

    def _enforce_bound(self, keep: int) -> None:
        deleted = False
        while sum(self._sizes.values()) > self.max_total_bytes and len(self._sizes) > 1:
            oldest = min(self._sizes)
            if oldest == keep:
                break
            self._path(oldest).unlink(missing_ok=True)
            del self._sizes[oldest]
            deleted = True
        if deleted:
            _fsync_dir(self.directory)

    # ------------------------------------------------------------------ read
    def records(self) -> Iterator[bytes]:
        """Every valid record, oldest to newest (see the module docstring for corruption)."""
        with self._lock:
            if self._file is not None:
                self._file.flush()
            known = dict(self._sizes)
        numbers = sorted(known)
        newest = numbers[-1] if numbers else None
        for number in numbers:
            path = self._path(number)
            try:
                with open(path, "rb") as f:
                    # Only the bytes known to be complete: an append racing this read is
                    # never mistaken for a torn record.
                    data = f.read(known[number])
            except FileNotFoundError:  # deleted by the disk bound meanwhile
                continue
            good, problem, at_tail = _scan(data)
            yield from good
            if problem is not None:
                end = sum(HEADER.size + len(p) for p in good)
                self._handle_corruption(
                    number, path, end, problem, at_tail, number == newest, known[number]
                )

    def _recover_tail(self, number: int) -> None:
        path = self._path(number)
        good, problem, at_tail = _scan(path.read_bytes())
        if problem is not None:
            end = sum(HEADER.size + len(p) for p in good)
            self._handle_corruption(number, path, end, problem, at_tail, True, None)

    def _handle_corruption(
        self,
        number: int,
        path: Path,
        end: int,
        problem: str,
        at_tail: bool,
        newest: bool,
        read_size: int | None,
    ) -> None:
        with self._lock:
            # Still the tail only if nothing was appended after the bytes that were read.
            unchanged = read_size is None or self._sizes.get(number) == read_size
            if newest and at_tail and unchanged and number == max(self._sizes, default=None):
                log.warning(
                    "replay log %s: %s at byte %d (torn tail); truncating to the last good "
                    "record", path, problem, end,
                )
                if self._file is not None:
                    self._file.close()
                    self._file = None
                with open(path, "r+b") as f:
                    f.truncate(end)
                    f.flush()
                    os.fsync(f.fileno())
                self._sizes[number] = end
            else:
                log.warning(
                    "replay log %s: %s at byte %d; skipping the rest of this segment",
                    path, problem, end,
                )
                if newest:
                    self._roll_next = True


def _scan(data: bytes) -> tuple[list[bytes], str | None, bool]:
    """(valid payloads, problem or None, whether the problem runs to the end of the data)."""
    good: list[bytes] = []
    offset, size = 0, len(data)
    view = memoryview(data)
    while offset < size:
        if size - offset < HEADER.size:
            return good, "short header", True
        magic, length, crc = HEADER.unpack_from(data, offset)
        if magic != MAGIC:
            # Zero fill after a crash (pre-extended file) counts as a torn tail.
            return good, "bad magic", not data[offset:].strip(b"\0")
        start = offset + HEADER.size
        stop = start + length
        if stop > size:
            return good, "short record", True
        payload = bytes(view[start:stop])
        if zlib.crc32(payload) != crc:
            return good, "crc mismatch", stop == size
        good.append(payload)
        offset = stop
    return good, None, False


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_records(directory: str | os.PathLike) -> Iterator[bytes]:
    """Every valid record of the segment log in `directory`, oldest first, without writing
    anything (a torn tail or corruption ends that segment's records; nothing is truncated):
    for reading the log of a replay that may still be running."""
    directory = Path(directory)
    numbers = sorted(int(m.group(1)) for e in directory.iterdir()
                     if (m := _NAME.match(e.name)) and e.is_file())
    for number in numbers:
        try:
            data = (directory / f"seg-{number:06d}.log").read_bytes()
        except FileNotFoundError:  # deleted by the writer's disk bound meanwhile
            continue
        yield from _scan(data)[0]


def is_segment_log(directory: str | os.PathLike) -> bool:
    """Whether `directory` holds segment files."""
    directory = Path(directory)
    return directory.is_dir() and any(_NAME.match(e.name) for e in directory.iterdir())
