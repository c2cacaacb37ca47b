"""Safety checks on an uploaded archive's member list, BEFORE anything is extracted.

Accepted: ``.zip``, ``.tar``, ``.tar.gz`` (detected by content, not by name). Rejected with an
``ArchiveRejected(status_code, message)`` that names offending members and counts:
unsupported/corrupt archive (400), too many members or too much uncompressed data or a
compression-ratio bomb or an oversized tar header record (413), absolute paths, ``..``
components, symlinks, hard links, devices, duplicate members, names that are too long or hold
control characters (422). Memory stays bounded whatever the archive declares: the zip entry count
comes from the end-of-central-directory record before the directory is streamed, and the stream
stops at the first header past that count or the member limit (a directory holding more entries
than its end record claims is refused, 400), tar header
records are bounded before they are read and count against the uncompressed budget. Sizes in bytes.
"""

from __future__ import annotations

import hashlib
import stat
import tarfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from evaluator import zip_directory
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


def _check_zip(path: Path, col: _Collector) -> None:
    """The end record's entry count and directory size FIRST, then a streamed walk of the
    directory (:mod:`evaluator.zip_directory`, never ``ZipFile``): it stops at the first header
    past the member limit or past the end record's claim, so memory stays constant whatever the
    file holds or claims."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        try:
            directory = zip_directory.end_record(fh, size)
            if directory.entries > col.limits.max_members:
                raise ArchiveRejected(413, f"archive has more than {col.limits.max_members} files "
                                           f"({directory.entries} entries in its central directory)")
            directory.check_place()
            col.add_header_bytes(directory.size)
            for entry in zip_directory.entries(fh, directory, col.limits.max_members):
                _check_zip_entry(col, entry)
        except zip_directory.ZipDirectoryError as exc:
            if exc.too_many:
                raise ArchiveRejected(413, f"archive has {exc}") from None
            raise ArchiveRejected(400, f"corrupt zip archive: {exc}") from None


def _check_zip_entry(col: _Collector, entry: zip_directory.Entry) -> None:
    name, mode = entry.name, entry.mode
    if not col.check_name(name):
        return
    if stat.S_ISLNK(mode):
        col.problem("symlink(s)", name)
    elif mode and (stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)):
        col.problem("device/special file(s)", name)
    elif not entry.is_dir:
        col.add_file(name, entry.file_size, entry.compress_size)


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
