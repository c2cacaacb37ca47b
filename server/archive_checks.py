"""Safety checks on an uploaded archive's member list, BEFORE anything is extracted.

Accepted: ``.zip``, ``.tar``, ``.tar.gz`` (detected by content, not by name). Rejected with an
``ArchiveRejected(status_code, message)`` that names offending members and counts:
unsupported/corrupt archive (400), too many members or too much uncompressed data or a
compression-ratio bomb or an oversized tar header record (413), absolute paths, ``..``
components, symlinks, hard links, devices, duplicate members, names that are too long or hold
control characters (422). Memory stays bounded whatever the archive declares: the zip entry count
comes from the end-of-central-directory record before the directory is streamed, tar header
records are bounded before they are read and count against the uncompressed budget. Sizes in bytes.
"""

from __future__ import annotations

import hashlib
import io
import stat
import struct
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from evaluator.submission import ARCHIVE_KINDS, BoundedTarInfo, TarHeaderTooLarge, archive_kind

EXAMPLES = 5  # offending member names quoted per problem
#: members smaller than this are not judged by their own compression ratio (tiny files compress oddly)
MEMBER_RATIO_MIN_BYTES = 1024 * 1024
#: longest member name accepted, characters (the layout's names are ~50)
MAX_NAME_CHARS = 256
#: characters of a member name quoted in a message
SHOWN_CHARS = 80


def shown(name: str) -> str:
    """``repr`` of a member name for messages, cut to :data:`SHOWN_CHARS` characters."""
    return repr(name[:SHOWN_CHARS]) + (f"... ({len(name)} characters)" if len(name) > SHOWN_CHARS else "")


def name_problem(name: str) -> str | None:
    """Why a member name is refused outright (too long, control characters), or None."""
    if len(name) > MAX_NAME_CHARS:
        return f"name(s) longer than {MAX_NAME_CHARS} characters"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "name(s) with control characters"
    return None


class ArchiveRejected(Exception):
    """The archive is refused; ``status_code`` is the HTTP status, ``message`` human-readable."""

    def __init__(self, status_code: int, message: str) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.message = message


@dataclass(frozen=True)
class ArchiveLimits:
    max_members: int
    max_uncompressed_bytes: int
    max_compression_ratio: float


@dataclass
class ArchiveInfo:
    kind: str  # "zip" | "tar" | "tar.gz"
    members: int = 0  # regular files
    uncompressed_bytes: int = 0  # file contents + header records (tar) / central directory (zip)
    compressed_bytes: int = 0

    @property
    def extension(self) -> str:
        return ARCHIVE_KINDS[self.kind][0]


def detect_kind(path: Path) -> str | None:
    """``"zip"``, ``"tar.gz"``, ``"tar"`` from the file's magic bytes, else None
    (:func:`evaluator.submission.archive_kind`, the one detection)."""
    return archive_kind(path)


def unsafe_name_problem(name: str) -> str | None:
    """Why a member name is unsafe (``"absolute path"`` / ``"'..' component"``), or None."""
    norm = name.replace("\\", "/")
    if norm.startswith("/") or (len(norm) > 1 and norm[1] == ":") or "\x00" in norm:
        return "absolute path"
    if ".." in PurePosixPath(norm).parts:
        return "'..' component"
    return None


class _Collector:
    def __init__(self, limits: ArchiveLimits, compressed: int, kind: str) -> None:
        self.limits = limits
        self.info = ArchiveInfo(kind=kind, compressed_bytes=compressed)
        self.problems: dict[str, list[str]] = {}
        self.problem_counts: dict[str, int] = {}
        self._seen: set[int] = set()  # 8-byte digests of member names (duplicates), constant size per entry
        self._entries = 0

    def problem(self, what: str, name: str) -> None:
        names = self.problems.setdefault(what, [])
        self.problem_counts[what] = self.problem_counts.get(what, 0) + 1
        if len(names) < EXAMPLES:
            names.append(name[: SHOWN_CHARS * 2])

    def check_name(self, name: str) -> bool:
        """Record a problem and return False if ``name`` is unsafe, malformed or a duplicate."""
        why = name_problem(name)
        if why:
            self.problem(why, name)
            return False
        why = unsafe_name_problem(name)
        if why:
            self.problem("member(s) with " + why if why != "absolute path" else "absolute path(s)", name)
            return False
        key = int.from_bytes(hashlib.blake2b(name.rstrip("/").encode("utf-8", "surrogatepass"), digest_size=8).digest(), "little")
        if key in self._seen:
            self.problem("duplicate member(s)", name)
            return False
        self._seen.add(key)
        return True

    def add_header_bytes(self, n: int, count_member: bool = False) -> None:
        """Count header/directory bytes against the uncompressed budget (and entries against the member cap)."""
        self.info.uncompressed_bytes += max(n, 0)
        if count_member:
            self._entries += 1
            if self._entries > self.limits.max_members:
                raise ArchiveRejected(413, f"archive has more than {self.limits.max_members} entries")
        self._check_budget("(headers)")

    def _check_budget(self, name: str) -> None:
        info = self.info
        if info.uncompressed_bytes > self.limits.max_uncompressed_bytes:
            raise ArchiveRejected(413, (
                f"archive expands to more than {self.limits.max_uncompressed_bytes} bytes uncompressed "
                f"(limit passed at member {shown(name)}, {info.members} files so far)"))
        ratio_base = max(info.compressed_bytes, 1)
        if info.uncompressed_bytes > MEMBER_RATIO_MIN_BYTES and info.uncompressed_bytes / ratio_base > self.limits.max_compression_ratio:
            raise ArchiveRejected(413, (
                f"compression bomb: {info.uncompressed_bytes} bytes uncompressed from a {info.compressed_bytes}-byte "
                f"archive (ratio > {self.limits.max_compression_ratio:g}; passed at member {shown(name)})"))

    def add_file(self, name: str, size: int, packed: int | None = None) -> None:
        info = self.info
        info.members += 1
        info.uncompressed_bytes += max(size, 0)
        if info.members > self.limits.max_members:
            raise ArchiveRejected(413, f"archive has more than {self.limits.max_members} files (limit reached at {shown(name)})")
        self._check_budget(name)
        if packed is not None and size > MEMBER_RATIO_MIN_BYTES and size / max(packed, 1) > self.limits.max_compression_ratio:
            raise ArchiveRejected(413, (
                f"compression bomb: member {shown(name)} expands {size} bytes from {packed} "
                f"(ratio {size / max(packed, 1):.0f} > {self.limits.max_compression_ratio:g})"))

    def finish(self) -> ArchiveInfo:
        if self.problems:
            total = sum(self.problem_counts.values())
            parts = []
            for what, names in self.problems.items():
                n = self.problem_counts[what]
                quoted = ", ".join(shown(x) for x in names) + (" ..." if n > len(names) else "")
                parts.append(f"{n} {what} ({quoted})")
            raise ArchiveRejected(422, f"unsafe archive: {total} unsafe member(s): " + "; ".join(parts))
        if self.info.members == 0:
            raise ArchiveRejected(422, "archive contains no files")
        return self.info


_EOCD = struct.Struct("<4s4H2LH")  # end of central directory
_EOCD64_LOCATOR = struct.Struct("<4sLQL")
_EOCD64 = struct.Struct("<4sQ2H2L4Q")
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")  # central directory file header (46 bytes)
_EOCD_SEARCH = 22 + 0xFFFF


def _zip_directory(fh: BinaryIO, file_size: int) -> tuple[int, int, int]:
    """``(entries, cd_offset, cd_size)`` from the end-of-central-directory record (zip64 included),
    read without listing anything. ``cd_offset`` is absolute (a prefix before the zip is allowed)."""
    tail_start = max(0, file_size - _EOCD_SEARCH)
    fh.seek(tail_start)
    tail = fh.read()
    pos = tail.rfind(b"PK\x05\x06")
    if pos < 0 or pos + _EOCD.size > len(tail):
        raise ArchiveRejected(400, "corrupt zip archive: no end-of-central-directory record")
    _sig, _disk, _cd_disk, _n_disk, entries, cd_size, cd_offset, _clen = _EOCD.unpack_from(tail, pos)
    eocd_at = tail_start + pos
    if entries == 0xFFFF or cd_size == 0xFFFFFFFF or cd_offset == 0xFFFFFFFF:
        loc = pos - _EOCD64_LOCATOR.size
        if loc < 0 or tail[loc:loc + 4] != b"PK\x06\x07":
            raise ArchiveRejected(400, "corrupt zip archive: zip64 locator missing")
        _s, _d, eocd64_offset, _t = _EOCD64_LOCATOR.unpack_from(tail, loc)
        eocd64_at = tail_start + loc - _EOCD64.size  # where it sits (the offset may be shifted by a prefix)
        fh.seek(max(eocd64_at, 0))
        rec = fh.read(_EOCD64.size)
        if len(rec) < _EOCD64.size or rec[:4] != b"PK\x06\x06":
            raise ArchiveRejected(400, "corrupt zip archive: zip64 end-of-central-directory record missing")
        fields = _EOCD64.unpack(rec)
        entries, cd_size, cd_offset = fields[7], fields[8], fields[9]
        eocd_at = eocd64_at
    concat = eocd_at - cd_size - cd_offset  # bytes prepended to the zip (self-extracting archives)
    return int(entries), int(cd_offset + concat), int(cd_size)


def _zip_entries(fh: BinaryIO, count: int, offset: int, size: int) -> Iterator[tuple[str, int, int, int, bool]]:
    """Stream the central directory: ``(name, file_size, compress_size, mode, is_dir)`` per entry."""
    fh.seek(offset)
    reader = io.BufferedReader(_Bounded(fh, size), 256 * 1024)  # type: ignore[arg-type]
    for _ in range(count):
        head = reader.read(_CENTRAL.size)
        if len(head) < _CENTRAL.size or head[:4] != b"PK\x01\x02":
            raise ArchiveRejected(400, "corrupt zip archive: truncated or bad central directory")
        f = _CENTRAL.unpack(head)
        flags, csize, usize, nlen, xlen, clen, ext_attr = f[5], f[10], f[11], f[12], f[13], f[14], f[17]
        raw = reader.read(nlen)
        extra = reader.read(xlen)
        reader.read(clen)
        if len(raw) < nlen or len(extra) < xlen:
            raise ArchiveRejected(400, "corrupt zip archive: truncated central directory")
        if usize == 0xFFFFFFFF or csize == 0xFFFFFFFF:
            usize, csize = _zip64_sizes(extra, usize, csize)
        name = raw.decode("utf-8" if flags & 0x800 else "cp437", "replace")
        yield name, int(usize), int(csize), int(ext_attr >> 16), name.endswith("/")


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

    def readinto(self, buf) -> int:  # type: ignore[no-untyped-def]
        n = min(len(buf), self.left)
        if n <= 0:
            return 0
        data = self.fh.read(n)
        buf[:len(data)] = data
        self.left -= len(data)
        return len(data)


def _check_zip(path: Path, col: _Collector) -> None:
    """Entry count from the end-of-central-directory record FIRST, then a streamed directory walk
    (no ``ZipFile.infolist()``: memory stays constant whatever the number of entries)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        entries, offset, cd_size = _zip_directory(fh, size)
        if entries > col.limits.max_members:
            raise ArchiveRejected(413, f"archive has more than {col.limits.max_members} files ({entries} entries in its central directory)")
        if offset < 0 or cd_size > size or offset + cd_size > size:
            raise ArchiveRejected(400, "corrupt zip archive: central directory outside the file")
        col.add_header_bytes(cd_size)
        for name, usize, csize, mode, is_dir in _zip_entries(fh, entries, offset, cd_size):
            if not col.check_name(name):
                continue
            if stat.S_ISLNK(mode):
                col.problem("symlink(s)", name)
                continue
            if mode and (stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)):
                col.problem("device/special file(s)", name)
                continue
            if is_dir:
                continue
            col.add_file(name, usize, csize)


def _check_tar(path: Path, col: _Collector, mode: str) -> None:
    """Incremental walk; header records (long names, pax) are bounded before ``tarfile`` reads
    them and their bytes count against the uncompressed budget."""
    name = "(first member)"
    try:
        with tarfile.open(path, mode, tarinfo=BoundedTarInfo) as tf:
            while True:  # incremental: limits abort before a bomb is fully decompressed
                ti = tf.next()
                if ti is None:
                    break
                tf.members.clear()  # tarfile keeps every TarInfo otherwise (memory grows with members)
                col.add_header_bytes(max(ti.offset_data - ti.offset, 0), count_member=True)
                name = ti.name
                if not col.check_name(_strip_dot_slash(name)):
                    continue
                if ti.issym():
                    col.problem("symlink(s)", name)
                elif ti.islnk():
                    col.problem("hard link(s)", name)
                elif ti.ischr() or ti.isblk() or ti.isfifo() or ti.isdev():
                    col.problem("device/special file(s)", name)
                elif ti.isfile():
                    col.add_file(_strip_dot_slash(name), ti.size)
                elif not ti.isdir():
                    col.problem("special member(s)", name)
    except TarHeaderTooLarge as exc:
        raise ArchiveRejected(413, f"tar header refused: {exc} after member {shown(name)}") from None
    except (tarfile.TarError, OSError, EOFError, ValueError, UnicodeError) as exc:
        raise ArchiveRejected(400, f"corrupt {col.info.kind} archive: {str(exc)[:200]}") from None


def _strip_dot_slash(name: str) -> str:
    while name.startswith("./"):
        name = name[2:]
    return name


def check_archive(path: Path, limits: ArchiveLimits) -> ArchiveInfo:
    """Inspect ``path``'s member list (nothing is extracted); raise ``ArchiveRejected`` if unsafe."""
    kind = detect_kind(path)
    if kind is None:
        raise ArchiveRejected(400, "unsupported archive type: upload a .zip, .tar or .tar.gz file")
    col = _Collector(limits, path.stat().st_size, kind)
    if kind == "zip":
        _check_zip(path, col)
    else:
        _check_tar(path, col, "r:gz" if kind == "tar.gz" else "r:")
    return col.finish()
