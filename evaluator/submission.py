"""Reading a submission in the official dump layout (PROTOCOL.md §1) from a folder, a ``.zip``
or a ``.tar``/``.tar.gz`` — archives are read member by member, never extracted to disk."""

from __future__ import annotations

import ast
import functools
import io
import math
import os
import struct
import tarfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from . import protocol as P
from . import zip_directory


class SubmissionError(ValueError):
    """A submission file cannot be read; the message names the file."""


def view_member(scene_id: int, camera: str, view: int, split: str | None = None) -> str:
    """Relative path of one view's file: ``<split>/scene_XXXX/<camera>/suction/XXXX.npz``."""
    split = split or P.split_of_scene(scene_id)
    return f"{split}/{P.scene_dir(scene_id)}/{camera}/suction/{P.view_name(view)}.npz"


class ArrayRefused(SubmissionError):
    """A view file refused from its headers alone, before its array is allocated.

    ``code`` is the validator's finding code (``not_2d``, ``too_many_rows``, ``too_few_columns``,
    ``too_many_columns``, ``non_numeric``, ``bomb``, ``bad_header``, ``too_large``, ``unreadable``,
    ``wrong_key``); the message starts with the member name.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ArrayLimits:
    """What a view file's headers must satisfy before its array is read (``None``: not checked).

    Sizes in bytes. The defaults are the protocol's (PROTOCOL.md §6); :meth:`structural` keeps
    only the bounds that protect memory (any shape and float/int dtype, bounded size).
    """

    max_rows: int | None = P.DEFAULT_MAX_ROWS
    min_columns: int | None = P.MIN_COLUMNS
    max_columns: int | None = P.MAX_COLUMNS
    require_2d: bool = True
    dtypes: tuple[str, ...] | None = P.ARRAY_DTYPES
    max_ratio: float = P.MAX_NPY_RATIO
    max_header_bytes: int = P.MAX_NPY_HEADER_BYTES
    max_entries: int = P.MAX_NPZ_ENTRIES
    #: bound of the array's data when rows/columns are not both bounded
    max_data_bytes_unbounded: int = 64 << 20

    @classmethod
    def structural(cls) -> ArrayLimits:
        return cls(max_rows=None, min_columns=None, max_columns=None, require_2d=False, dtypes=None)

    @property
    def max_data_bytes(self) -> int:
        """Largest array payload accepted (8-byte elements at the row and column caps)."""
        if self.max_rows is not None and self.max_columns is not None:
            return self.max_rows * self.max_columns * 8
        return self.max_data_bytes_unbounded

    @property
    def max_member_bytes(self) -> int:
        """Largest ``.npz`` file accepted (array payload + headers + zip records)."""
        return self.max_data_bytes + self.max_header_bytes + 64 * 1024


@dataclass(frozen=True)
class NpyHeader:
    """The ``arr_0.npy`` header of a view file: shape, dtype (``numpy`` str), Fortran order and sizes
    (bytes: ``header_bytes`` up to the data, ``data_bytes`` declared by the shape, ``stored_bytes`` /
    ``compressed_bytes`` of the zip entry)."""

    shape: tuple[int, ...]
    dtype: str
    fortran_order: bool
    header_bytes: int
    data_bytes: int
    stored_bytes: int
    compressed_bytes: int


NPY_MAGIC = b"\x93NUMPY"
_EOCD = b"PK\x05\x06"


def _npz_entry_count(data: bytes) -> int | None:
    """Entry count from the zip end-of-central-directory record of ``data`` (None: no record)."""
    pos = data.rfind(_EOCD, max(0, len(data) - 22 - 0xFFFF))
    if pos < 0 or pos + 22 > len(data):
        return None
    (total,) = struct.unpack_from("<H", data, pos + 10)
    return int(total)


def _refuse(code: str, name: str, what: str) -> ArrayRefused:
    return ArrayRefused(code, f"{name}: {what}")


@functools.lru_cache(maxsize=64)
def _literal_header(raw: bytes, encoding: str) -> object:
    """``ast.literal_eval`` of an ``.npy`` header dict (cached: a submission's thousands of view
    files share a handful of headers; errors are not cached and propagate). Callers must not
    modify the result."""
    return ast.literal_eval(raw.decode(encoding))


def _parse_npy_header(fh: io.BufferedIOBase, info: zipfile.ZipInfo, name: str, limits: ArrayLimits) -> tuple[NpyHeader, np.dtype]:
    """Read and judge the ``.npy`` header at the start of ``fh``; nothing beyond it is read."""
    magic = fh.read(8)
    if len(magic) < 8 or magic[:6] != NPY_MAGIC:
        raise _refuse("unreadable", name, f"'{P.ARRAY_KEY}' is not an .npy array (bad magic)")
    major = magic[6]
    if major == 1:
        length_bytes, fmt = 2, "<H"
    elif major in (2, 3):
        length_bytes, fmt = 4, "<I"
    else:
        raise _refuse("unreadable", name, f"unsupported .npy format version {major}.{magic[7]}")
    raw_len = fh.read(length_bytes)
    if len(raw_len) < length_bytes:
        raise _refuse("unreadable", name, "truncated .npy header")
    (hlen,) = struct.unpack(fmt, raw_len)
    header_bytes = 8 + length_bytes + int(hlen)
    if header_bytes > limits.max_header_bytes:
        raise _refuse("bad_header", name, f".npy header of {header_bytes} bytes is longer than the limit of {limits.max_header_bytes}")
    raw = fh.read(hlen)
    if len(raw) < hlen:
        raise _refuse("unreadable", name, "truncated .npy header")
    try:
        d = _literal_header(bytes(raw), "utf-8" if major == 3 else "latin-1")
    except (ValueError, SyntaxError, UnicodeDecodeError, MemoryError, RecursionError) as exc:
        raise _refuse("bad_header", name, f"unparsable .npy header ({type(exc).__name__})") from None
    if not isinstance(d, dict) or set(d) != {"descr", "fortran_order", "shape"}:
        raise _refuse("bad_header", name, "the .npy header is not a dict of descr, fortran_order and shape")
    shape, fortran = d["shape"], d["fortran_order"]
    if (not isinstance(shape, tuple) or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in shape)
            or not isinstance(fortran, bool) or len(shape) > 32):
        raise _refuse("bad_header", name, "the .npy header has an invalid shape or fortran_order")
    try:
        dtype = np.lib.format.descr_to_dtype(d["descr"])
    except Exception as exc:  # noqa: BLE001 -- TypeError/ValueError on unknown type strings
        raise _refuse("non_numeric", name, f"unknown dtype {str(d['descr'])[:40]!r} ({type(exc).__name__})") from None
    head = NpyHeader(tuple(shape), dtype.str, fortran, header_bytes, math.prod(shape) * dtype.itemsize,
                     int(info.file_size), int(info.compress_size))
    _judge(head, dtype, name, limits)
    return head, dtype


def _judge(head: NpyHeader, dtype: np.dtype, name: str, limits: ArrayLimits) -> None:
    """Every refusal decided from the header alone (shape, dtype, sizes)."""
    if dtype.hasobject:
        raise _refuse("unreadable", name, f"dtype {dtype} holds Python objects (pickles are refused)")
    if limits.dtypes is not None:
        if dtype.kind != "f" or dtype.str[1:] not in limits.dtypes:
            raise _refuse("non_numeric", name, f"dtype {dtype} is not one of float16, float32, float64")
    elif dtype.kind not in "biuf":
        raise _refuse("non_numeric", name, f"dtype {dtype} is not numeric")
    shape = head.shape
    if limits.require_2d and len(shape) != 2:
        raise _refuse("not_2d", name, f"shape {shape} is not 2-D")
    if len(shape) == 2:
        rows, cols = shape
        if limits.min_columns is not None and cols < limits.min_columns:
            raise _refuse("too_few_columns", name, f"shape {shape}: fewer than {limits.min_columns} columns")
        if limits.max_columns is not None and cols > limits.max_columns:
            raise _refuse("too_many_columns", name, f"shape {shape}: more than {limits.max_columns} columns")
        if limits.max_rows is not None and rows > limits.max_rows:
            raise _refuse("too_many_rows", name, f"{rows} rows (limit {limits.max_rows})")
    if head.data_bytes > limits.max_data_bytes:
        raise _refuse("too_large", name, f"shape {shape} declares {head.data_bytes} bytes (limit {limits.max_data_bytes})")
    if head.stored_bytes < head.header_bytes + head.data_bytes:
        raise _refuse("unreadable", name, f"'{P.ARRAY_KEY}.npy' holds {head.stored_bytes} bytes, fewer than its "
                      f"header declares ({head.header_bytes + head.data_bytes})")
    ratio = head.stored_bytes / max(head.compressed_bytes, 1)
    if head.stored_bytes > P.NPY_RATIO_MIN_BYTES and ratio > limits.max_ratio:
        raise _refuse("bomb", name, f"'{P.ARRAY_KEY}.npy' expands {head.stored_bytes} bytes from {head.compressed_bytes} "
                      f"(ratio {ratio:.0f} > {limits.max_ratio:g})")


def _open_npz(data: bytes, name: str, limits: ArrayLimits) -> tuple[zipfile.ZipFile, zipfile.ZipInfo]:
    if len(data) > limits.max_member_bytes:
        raise _refuse("too_large", name, f"{len(data)} bytes, larger than any valid view file ({limits.max_member_bytes})")
    entries = _npz_entry_count(data)
    if entries is None:
        raise _refuse("unreadable", name, "not a readable .npz file (no zip end-of-central-directory record)")
    if entries > limits.max_entries:
        raise _refuse("bomb", name, f".npz with {entries} entries (limit {limits.max_entries})")
    try:  # the directory itself, bounded, before zipfile lists whatever it holds
        zip_directory.scan(io.BytesIO(data), len(data), limits.max_entries)
    except zip_directory.ZipDirectoryError as exc:
        code = "bomb" if exc.too_many else "unreadable"
        raise _refuse(code, name, f"not a readable .npz file ({exc})" if code == "unreadable" else f".npz with {exc}") from None
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except Exception as exc:  # noqa: BLE001 -- BadZipFile, ValueError, OSError, ...
        raise _refuse("unreadable", name, f"not a readable .npz file ({exc.__class__.__name__}: {exc})") from None
    names = zf.namelist()
    key = P.ARRAY_KEY + ".npy"
    if key not in names:
        zf.close()
        keys = ", ".join(n[:-4] if n.endswith(".npy") else n for n in names[: limits.max_entries]) or "none"
        raise _refuse("wrong_key", name, f"no array '{P.ARRAY_KEY}' (keys: {keys})")
    return zf, zf.getinfo(key)


def read_npy_header(data: bytes, name: str, limits: ArrayLimits | None = None) -> NpyHeader:
    """THE header check of a view file (``.npz`` bytes, ``name`` for messages): zip records and the
    ``arr_0.npy`` header (magic, version, dict: shape, descr, fortran_order) are read and judged
    against ``limits`` (default: the protocol's) WITHOUT reading or allocating the array.

    Raises :class:`ArrayRefused` (a :class:`SubmissionError` naming the member and with a ``code``).
    Used by the validator, the scorer's reader, the web viewer and the client.
    """
    limits = limits or ArrayLimits()
    zf, info = _open_npz(data, name, limits)
    try:
        with zf.open(info) as fh:
            return _parse_npy_header(fh, info, name, limits)[0]
    except ArrayRefused:
        raise
    except Exception as exc:  # noqa: BLE001 -- zlib.error, BadZipFile, NotImplementedError, RuntimeError (encrypted)
        raise _refuse("unreadable", name, f"not a readable .npz file ({exc.__class__.__name__}: {exc})") from None
    finally:
        zf.close()


def load_npz_array(data: bytes | io.BufferedIOBase, name: str, limits: ArrayLimits | None = None) -> np.ndarray:
    """The ``arr_0`` array of an ``.npz`` payload (no pickles), read only after
    :func:`read_npy_header`'s checks passed (``limits=None``: :meth:`ArrayLimits.structural`)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        data = data.read()
    data = bytes(data)
    limits = limits or ArrayLimits.structural()
    zf, info = _open_npz(data, name, limits)
    try:
        with zf.open(info) as fh:
            head, dtype = _parse_npy_header(fh, info, name, limits)
            buf = bytearray(head.data_bytes)
            view, got = memoryview(buf), 0
            while got < head.data_bytes:
                n = fh.readinto(view[got:])
                if not n:
                    raise _refuse("unreadable", name, "truncated array data")
                got += n
    except ArrayRefused:
        raise
    except Exception as exc:  # noqa: BLE001 -- zlib.error, BadZipFile (CRC), NotImplementedError, RuntimeError, ...
        raise _refuse("unreadable", name, f"not a readable .npz file ({exc.__class__.__name__}: {exc})") from None
    finally:
        zf.close()
    arr = np.frombuffer(buf, dtype=dtype) if head.data_bytes else np.empty(0, dtype=dtype)
    return arr.reshape(head.shape, order="F" if head.fortran_order else "C")


class BoundedTarInfo(tarfile.TarInfo):
    """A ``TarInfo`` that refuses GNU long-name/long-link and pax records longer than
    :attr:`max_record_bytes` BEFORE ``tarfile`` reads them into memory (``tarfile.open(...,
    tarinfo=BoundedTarInfo)``)."""

    max_record_bytes = 64 * 1024

    def _proc_member(self, tarfile_obj):
        if self.type in (tarfile.GNUTYPE_LONGNAME, tarfile.GNUTYPE_LONGLINK, tarfile.XHDTYPE, tarfile.XGLTYPE,
                         tarfile.SOLARIS_XHDTYPE) and self.size > self.max_record_bytes:
            raise TarHeaderTooLarge(self.type, self.size, self.max_record_bytes)
        return super()._proc_member(tarfile_obj)


class TarHeaderTooLarge(Exception):
    """A tar header record (long name or pax) longer than the limit; sizes in bytes."""

    def __init__(self, kind: bytes, size: int, limit: int) -> None:
        what = {tarfile.GNUTYPE_LONGNAME: "GNU long name", tarfile.GNUTYPE_LONGLINK: "GNU long link name"}.get(kind, "pax header")
        super().__init__(f"{what} record of {size} bytes (limit {limit})")
        self.size, self.limit = size, limit


class SubmissionReader:
    """Common interface; use :func:`open_submission`."""

    #: members are relative to this prefix inside the container (a single top folder is allowed)
    prefix: str = ""
    #: header checks applied by :meth:`load` (set by :func:`open_submission`)
    limits: ArrayLimits = ArrayLimits()

    def members(self) -> list[str]:
        raise NotImplementedError

    def _read(self, member: str, max_bytes: int) -> bytes:
        """The member's bytes; ``ArrayRefused`` when its declared size exceeds ``max_bytes`` (nothing read)."""
        raise NotImplementedError

    @staticmethod
    def _too_large(member: str, size: int, max_bytes: int) -> None:
        if size > max_bytes:
            raise ArrayRefused("too_large", f"{member}: {size} bytes, larger than any valid view file ({max_bytes})")

    def header(self, member: str, limits: ArrayLimits | None = None) -> NpyHeader:
        """The checked ``.npy`` header of a member (:func:`read_npy_header`); the array is not read."""
        limits = limits or self.limits
        return read_npy_header(self._read(member, limits.max_member_bytes), member, limits)

    def load(self, member: str, limits: ArrayLimits | None = None) -> np.ndarray:
        """The array of a member (relative path as returned by :meth:`members`), after the header
        checks (``limits``, default the reader's)."""
        limits = limits or self.limits
        return load_npz_array(self._read(member, limits.max_member_bytes), member, limits)

    def close(self) -> None:
        pass

    def __enter__(self) -> SubmissionReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def _strip_common_top(names: list[str]) -> tuple[str, list[str]]:
        """Accept archives whose tree sits inside one top folder (``dump/test_seen/...``).
        macOS Finder's ``__MACOSX/`` metadata folder is dropped."""
        names = [n for n in names if not n.startswith("__MACOSX/")]
        splits = set(P.OFFICIAL_SPLITS)
        if not names or any(n.split("/", 1)[0] in splits for n in names):
            return "", names
        tops = {n.split("/", 1)[0] for n in names if "/" in n}
        if len(tops) == 1 and all("/" in n for n in names):
            top = tops.pop() + "/"
            return top, [n[len(top):] for n in names]
        return "", names


class FolderSubmission(SubmissionReader):
    def __init__(self, root: Path) -> None:
        self.root = root
        self._names = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())

    def members(self) -> list[str]:
        return list(self._names)

    def _read(self, member: str, max_bytes: int) -> bytes:
        try:
            self._too_large(member, (self.root / member).stat().st_size, max_bytes)
            return (self.root / member).read_bytes()
        except OSError as exc:
            raise SubmissionError(f"{member}: cannot read ({exc})") from exc


class ZipSubmission(SubmissionReader):
    """A zip, listed by :func:`evaluator.zip_directory.scan` (bounded, streamed) BEFORE ``zipfile``
    reads its directory: ``ZipFile`` keeps one ``ZipInfo`` per header it finds, however many the
    end record claims, so a lying directory would otherwise cost memory in proportion to its size."""

    def __init__(self, path: Path, max_members: int = P.MAX_ARCHIVE_MEMBERS) -> None:
        try:
            with open(path, "rb") as fh:
                zip_directory.scan(fh, os.fstat(fh.fileno()).st_size, max_members)
        except zip_directory.ZipDirectoryError as exc:
            raise SubmissionError(f"{path.name}: zip archive refused: {exc}") from None
        except OSError as exc:
            raise SubmissionError(f"{path.name}: not a readable zip archive ({exc})") from exc
        try:
            self._zip = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise SubmissionError(f"{path.name}: not a readable zip archive ({exc})") from exc
        names = [i.filename for i in self._zip.infolist() if not i.is_dir()]
        self.prefix, self._names = self._strip_common_top(sorted(names))

    def members(self) -> list[str]:
        return list(self._names)

    def _read(self, member: str, max_bytes: int) -> bytes:
        try:
            self._too_large(member, self._zip.getinfo(self.prefix + member).file_size, max_bytes)
            return self._zip.read(self.prefix + member)
        except ArrayRefused:
            raise
        except Exception as exc:  # BadZipFile, zlib.error, RuntimeError (encrypted), NotImplementedError, ...
            raise SubmissionError(f"{member}: cannot read from the archive ({exc.__class__.__name__}: {exc})") from exc

    def close(self) -> None:
        self._zip.close()


class TarSubmission(SubmissionReader):
    def __init__(self, path: Path) -> None:
        try:
            self._tar = tarfile.open(path, "r:*", tarinfo=BoundedTarInfo)
            infos = self._tar.getmembers()
        except (tarfile.TarError, OSError, EOFError, TarHeaderTooLarge) as exc:
            raise SubmissionError(f"{path.name}: not a readable tar archive ({exc})") from exc
        self._infos = {_strip_dot_slash(i.name): i for i in infos if i.isreg()}
        self.prefix, self._names = self._strip_common_top(sorted(self._infos))

    def members(self) -> list[str]:
        return list(self._names)

    def _read(self, member: str, max_bytes: int) -> bytes:
        info = self._infos.get(self.prefix + member)
        if info is None:
            raise SubmissionError(f"{member}: not in the archive")
        self._too_large(member, info.size, max_bytes)
        try:
            fh = self._tar.extractfile(info)
            return fh.read() if fh is not None else b""
        except Exception as exc:  # TarError, zlib.error, OSError, EOFError, ...
            raise SubmissionError(f"{member}: cannot read from the archive ({exc.__class__.__name__}: {exc})") from exc

    def close(self) -> None:
        self._tar.close()


def _strip_dot_slash(name: str) -> str:
    while name.startswith("./"):
        name = name[2:]
    return name


#: the archive types a submission may be uploaded as, with their file extension and HTTP content type
ARCHIVE_KINDS: dict[str, tuple[str, str]] = {
    "zip": (".zip", "application/zip"),
    "tar": (".tar", "application/x-tar"),
    "tar.gz": (".tar.gz", "application/gzip"),
}


def archive_kind(path: str | Path) -> str | None:
    """``"zip"``, ``"tar.gz"`` or ``"tar"`` from the file's leading bytes, else None — THE archive
    type detection (the client picks the upload's content type with it, the server accepts only
    what it names, the reader below opens by it). A zip starts with a local-file or an
    end-of-archive record (an empty zip), a gzip stream with ``1f 8b``, a POSIX/GNU tar with
    ``ustar`` at offset 257. By content, never by the name: a tar of ``.npz`` files holds zip
    records near its end, which ``zipfile.is_zipfile`` (it looks there) would claim."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    if head[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        return "zip"
    if head[:2] == b"\x1f\x8b":
        return "tar.gz"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    return None


def open_submission(path: str | Path, limits: ArrayLimits | None = None, *,
                    max_rows: int | None = None, max_members: int = P.MAX_ARCHIVE_MEMBERS) -> SubmissionReader:
    """Open a submission folder, ``.zip``, ``.tar``, ``.tar.gz``/``.tgz`` (detected by content).

    Every :meth:`~SubmissionReader.load` first checks the member's headers against ``limits``
    (default: the protocol's :class:`ArrayLimits`, with ``max_rows`` if given). A zip whose
    directory holds more than ``max_members`` entries, or other than its end record claims, is
    refused (:class:`SubmissionError`) before it is listed.
    """
    if limits is None:
        limits = ArrayLimits() if max_rows is None else ArrayLimits(max_rows=max_rows)
    reader = _open(Path(path), max_members)
    reader.limits = limits
    return reader


def _open(path: Path, max_members: int) -> SubmissionReader:
    if path.is_dir():
        return FolderSubmission(path)
    if not path.is_file():
        raise SubmissionError(f"submission not found: {path}")
    if archive_kind(path) == "zip":  # by the leading bytes first (see archive_kind)
        return ZipSubmission(path, max_members)
    # tarfile checks a tar (or tar.gz) in full; offline, beyond what the server accepts, it also
    # reads pre-POSIX and bz2/xz tars, and zipfile zips with a prefix
    try:
        if tarfile.is_tarfile(path):
            return TarSubmission(path)
    except OSError:
        pass
    if zipfile.is_zipfile(path):  # zips with a prefix (e.g. self-extracting)
        return ZipSubmission(path, max_members)
    raise SubmissionError(f"{path.name}: not a folder, zip or tar archive")


def parse_member(member: str) -> tuple[str, int, str, int] | None:
    """``(split, scene_id, camera, view)`` of a well-formed member path, else ``None``."""
    parts = member.split("/")
    if "" in parts or "." in parts:  # what PurePosixPath normalises away: let it
        parts = list(PurePosixPath(member).parts)
    if len(parts) != 5 or parts[3] != "suction" or not parts[4].endswith(".npz"):
        return None
    split, scene, camera, _, fname = parts
    if not (scene.startswith("scene_") and len(scene) == 10 and scene[6:].isdigit()):
        return None
    stem = fname[:-4]
    if not (len(stem) == 4 and stem.isdigit()):
        return None
    return split, int(scene[6:]), camera, int(stem)
