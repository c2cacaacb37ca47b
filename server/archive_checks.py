"""Safety checks on an uploaded archive's member list, BEFORE anything is extracted.

Accepted: ``.zip``, ``.tar``, ``.tar.gz`` (detected by content, not by name). Rejected with an
``ArchiveRejected(status_code, message)`` that names offending members and counts:
unsupported/corrupt archive (400), too many members or too much uncompressed data or a
compression-ratio bomb (413), absolute paths, ``..`` components, symlinks, hard links or
devices (422). Sizes in bytes.
"""

from __future__ import annotations

import stat
import tarfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

EXAMPLES = 5  # offending member names quoted per problem
#: members smaller than this are not judged by their own compression ratio (tiny files compress oddly)
MEMBER_RATIO_MIN_BYTES = 1024 * 1024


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
    uncompressed_bytes: int = 0
    compressed_bytes: int = 0
    names: list[str] = field(default_factory=list, repr=False)

    @property
    def extension(self) -> str:
        return "." + self.kind


def detect_kind(path: Path) -> str | None:
    """``"zip"``, ``"tar.gz"``, ``"tar"`` from the file's magic bytes, else None."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    if head[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        return "zip"
    if head[:2] == b"\x1f\x8b":
        return "tar.gz"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    return None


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

    def problem(self, what: str, name: str) -> None:
        self.problems.setdefault(what, []).append(name)

    def add_file(self, name: str, size: int, packed: int | None = None) -> None:
        info = self.info
        info.members += 1
        info.uncompressed_bytes += max(size, 0)
        info.names.append(name)
        if info.members > self.limits.max_members:
            raise ArchiveRejected(413, f"archive has more than {self.limits.max_members} files (limit reached at {name!r})")
        if info.uncompressed_bytes > self.limits.max_uncompressed_bytes:
            raise ArchiveRejected(413, (
                f"archive expands to more than {self.limits.max_uncompressed_bytes} bytes uncompressed "
                f"(limit passed at member {name!r}, {info.members} files so far)"))
        ratio_base = max(info.compressed_bytes, 1)
        if info.uncompressed_bytes > MEMBER_RATIO_MIN_BYTES and info.uncompressed_bytes / ratio_base > self.limits.max_compression_ratio:
            raise ArchiveRejected(413, (
                f"compression bomb: {info.uncompressed_bytes} bytes uncompressed from a {info.compressed_bytes}-byte "
                f"archive (ratio > {self.limits.max_compression_ratio:g}; passed at member {name!r})"))
        if packed is not None and size > MEMBER_RATIO_MIN_BYTES and size / max(packed, 1) > self.limits.max_compression_ratio:
            raise ArchiveRejected(413, (
                f"compression bomb: member {name!r} expands {size} bytes from {packed} "
                f"(ratio {size / max(packed, 1):.0f} > {self.limits.max_compression_ratio:g})"))

    def finish(self) -> ArchiveInfo:
        if self.problems:
            total = sum(len(v) for v in self.problems.values())
            parts = []
            for what, names in self.problems.items():
                shown = ", ".join(repr(n) for n in names[:EXAMPLES]) + (" ..." if len(names) > EXAMPLES else "")
                parts.append(f"{len(names)} {what} ({shown})")
            raise ArchiveRejected(422, f"unsafe archive: {total} unsafe member(s): " + "; ".join(parts))
        if self.info.members == 0:
            raise ArchiveRejected(422, "archive contains no files")
        return self.info


def _check_zip(path: Path, col: _Collector) -> None:
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ArchiveRejected(400, f"corrupt zip archive: {exc}") from None
    for zi in infos:
        name = zi.filename
        why = unsafe_name_problem(name)
        if why:
            col.problem("member(s) with " + why if why != "absolute path" else "absolute path(s)", name)
            continue
        mode = zi.external_attr >> 16
        if stat.S_ISLNK(mode):
            col.problem("symlink(s)", name)
            continue
        if mode and (stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)):
            col.problem("device/special file(s)", name)
            continue
        if zi.is_dir():
            continue
        col.add_file(name, zi.file_size, zi.compress_size)


def _check_tar(path: Path, col: _Collector, mode: str) -> None:
    try:
        with tarfile.open(path, mode) as tf:
            while True:  # incremental: limits abort before a bomb is fully decompressed
                ti = tf.next()
                if ti is None:
                    break
                name = ti.name
                why = unsafe_name_problem(name)
                if why:
                    col.problem("member(s) with " + why if why != "absolute path" else "absolute path(s)", name)
                elif ti.issym():
                    col.problem("symlink(s)", name)
                elif ti.islnk():
                    col.problem("hard link(s)", name)
                elif ti.ischr() or ti.isblk() or ti.isfifo() or ti.isdev():
                    col.problem("device/special file(s)", name)
                elif ti.isfile():
                    col.add_file(name, ti.size)
                elif not ti.isdir():
                    col.problem("special member(s)", name)
    except (tarfile.TarError, OSError, EOFError, ValueError) as exc:
        raise ArchiveRejected(400, f"corrupt {col.info.kind} archive: {exc}") from None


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
