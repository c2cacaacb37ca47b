"""A bounded, streamed read of a zip's central directory — THE listing of untrusted zips.

``zipfile.ZipFile`` reads the whole central directory into memory and builds one ``ZipInfo`` per
header it finds there, however many the end record claims: a file whose end record says 18
entries while its directory holds 1,000,000 costs ~500 MiB to open. :func:`scan` walks the
directory in fixed-size chunks instead, counts headers as it goes and stops at the first one past
the end record's claim or past ``max_entries``, so memory stays constant whatever the file holds;
the upload check (``server.archive_checks``) lists archives with it and the submission reader
(:mod:`evaluator.submission`) runs it before it lets ``zipfile`` open anything.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO

_EOCD = struct.Struct("<4s4H2LH")  # end of central directory (22 bytes)
_EOCD64_LOCATOR = struct.Struct("<4sLQL")
_EOCD64 = struct.Struct("<4sQ2H2L4Q")
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")  # central directory file header (46 bytes)
_EOCD_SEARCH = _EOCD.size + 0xFFFF  # the record and the longest comment
_CHUNK = 256 * 1024


class ZipDirectoryError(ValueError):
    """The directory cannot be listed safely. ``too_many``: it holds more entries than allowed
    (a limit, HTTP 413) rather than being malformed or lying about its count (400)."""

    def __init__(self, message: str, too_many: bool = False) -> None:
        super().__init__(message)
        self.too_many = too_many


@dataclass(frozen=True)
class Directory:
    """Where the central directory is (absolute offset: a prefix before the zip is allowed), its
    size in bytes and the number of entries the end record claims, as the end record says (not yet
    checked against ``file_size``, the zip's size)."""

    entries: int
    offset: int
    size: int
    file_size: int

    def check_place(self) -> None:
        """Raise :class:`ZipDirectoryError` unless the directory lies inside the file."""
        if self.offset < 0 or self.size < 0 or self.offset + self.size > self.file_size:
            raise ZipDirectoryError("central directory outside the file")


@dataclass(frozen=True)
class Entry:
    """One central-directory header: name, uncompressed and compressed size (bytes), Unix mode."""

    name: str
    file_size: int
    compress_size: int
    mode: int

    @property
    def is_dir(self) -> bool:
        return self.name.endswith("/")


def end_record(fh: BinaryIO, file_size: int) -> Directory:
    """The central directory's place and claimed entry count from the end record (zip64 included),
    read without listing anything."""
    tail_start = max(0, file_size - _EOCD_SEARCH)
    fh.seek(tail_start)
    tail = fh.read()
    pos = tail.rfind(b"PK\x05\x06")
    if pos < 0 or pos + _EOCD.size > len(tail):
        raise ZipDirectoryError("no end-of-central-directory record")
    _sig, _disk, _cd_disk, _n_disk, entries, cd_size, cd_offset, _clen = _EOCD.unpack_from(tail, pos)
    eocd_at = tail_start + pos
    if entries == 0xFFFF or cd_size == 0xFFFFFFFF or cd_offset == 0xFFFFFFFF:
        loc = pos - _EOCD64_LOCATOR.size
        if loc < 0 or tail[loc:loc + 4] != b"PK\x06\x07":
            raise ZipDirectoryError("zip64 locator missing")
        eocd64_at = tail_start + loc - _EOCD64.size  # where it sits (the offset may be shifted by a prefix)
        fh.seek(max(eocd64_at, 0))
        rec = fh.read(_EOCD64.size)
        if len(rec) < _EOCD64.size or rec[:4] != b"PK\x06\x06":
            raise ZipDirectoryError("zip64 end-of-central-directory record missing")
        fields = _EOCD64.unpack(rec)
        entries, cd_size, cd_offset = fields[7], fields[8], fields[9]
        eocd_at = eocd64_at
    concat = eocd_at - cd_size - cd_offset  # bytes prepended to the zip (self-extracting archives)
    return Directory(int(entries), int(cd_offset + concat), int(cd_size), file_size)


def entries(fh: BinaryIO, directory: Directory, max_entries: int) -> Iterator[Entry]:
    """Stream the directory's headers. Raises :class:`ZipDirectoryError` at the first header past
    ``max_entries`` (``too_many``) or past the end record's claim, when the directory ends before
    the claimed count, and for a header that is not one. Memory: one chunk, whatever the count."""
    if directory.entries > max_entries:
        raise ZipDirectoryError(f"{directory.entries} entries in its central directory (limit {max_entries})",
                                too_many=True)
    directory.check_place()
    fh.seek(directory.offset)
    reader = io.BufferedReader(_Bounded(fh, directory.size), _CHUNK)
    left, seen = directory.size, 0
    while left > 0:
        head = reader.read(_CENTRAL.size)
        if len(head) < _CENTRAL.size or head[:4] != b"PK\x01\x02":
            raise ZipDirectoryError("truncated or bad central directory")
        seen += 1
        if seen > max_entries:
            raise ZipDirectoryError(f"more than {max_entries} entries in its central directory", too_many=True)
        if seen > directory.entries:
            raise ZipDirectoryError(f"the central directory holds more entries than the {directory.entries} "
                                    "its end record claims")
        f = _CENTRAL.unpack(head)
        flags, csize, usize, nlen, xlen, clen, ext_attr = f[5], f[10], f[11], f[12], f[13], f[14], f[17]
        raw = reader.read(nlen)
        extra = reader.read(xlen)
        comment = reader.read(clen)
        if len(raw) < nlen or len(extra) < xlen or len(comment) < clen:
            raise ZipDirectoryError("truncated central directory")
        left -= _CENTRAL.size + nlen + xlen + clen
        if usize == 0xFFFFFFFF or csize == 0xFFFFFFFF:
            usize, csize = _zip64_sizes(extra, usize, csize)
        name = raw.decode("utf-8" if flags & 0x800 else "cp437", "replace")
        yield Entry(name, int(usize), int(csize), int(ext_attr >> 16))
    if seen != directory.entries:
        raise ZipDirectoryError(f"the central directory holds {seen} entries, not the {directory.entries} "
                                "its end record claims")


def scan(fh: BinaryIO, file_size: int, max_entries: int) -> int:
    """Check the whole directory of the zip in ``fh`` (``file_size`` bytes) as :func:`entries`
    does; returns the entry count."""
    n = 0
    for _ in entries(fh, end_record(fh, file_size), max_entries):
        n += 1
    return n


def _zip64_sizes(extra: bytes, usize: int, csize: int) -> tuple[int, int]:
    i = 0
    while i + 4 <= len(extra):
        tag, ln = struct.unpack_from("<HH", extra, i)
        if tag == 1:
            body, j = extra[i + 4:i + 4 + ln], 0
            if usize == 0xFFFFFFFF and j + 8 <= len(body):
                (usize,) = struct.unpack_from("<Q", body, j)
                j += 8
            if csize == 0xFFFFFFFF and j + 8 <= len(body):
                (csize,) = struct.unpack_from("<Q", body, j)
            break
        i += 4 + ln
    return usize, csize


class _Bounded(io.RawIOBase):
    """A raw read-only view of ``size`` bytes of ``fh`` from its current position."""

    def __init__(self, fh: BinaryIO, size: int) -> None:
        self.fh, self.left = fh, size

    def readable(self) -> bool:
        return True

    def readinto(self, buf) -> int:
        n = min(len(buf), self.left)
        if n <= 0:
            return 0
        data = self.fh.read(n)
        buf[:len(data)] = data
        self.left -= len(data)
        return len(data)
