"""Builders of hostile inputs: crafted ``.npy`` headers, array bombs, tar header bombs, zip
directories that lie, duplicate members. Everything is built in memory or streamed to a file;
nothing here needs more than a few tens of MiB in the test process."""

from __future__ import annotations

import io
import struct
import tarfile
import warnings
import zipfile
from pathlib import Path

import numpy as np

VIEW0 = "test_seen/scene_0100/realsense/suction/0000.npz"


def npy_header(shape: tuple[int, ...], descr: str = "<f4", fortran: bool = False, pad: int = 0) -> bytes:
    """A version-1 ``.npy`` header (magic..dict, padded to 64 bytes) declaring ``shape``/``descr``."""
    text = "{'descr': %r, 'fortran_order': %r, 'shape': %r, }" % (descr, fortran, shape)
    text += " " * pad
    body = text.encode("latin-1")
    total = 10 + len(body) + 1
    body += b" " * ((64 - total % 64) % 64) + b"\n"
    if len(body) < 65536:
        return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(body)) + body
    return b"\x93NUMPY\x02\x00" + struct.pack("<I", len(body)) + body


def npz_of(npy: bytes, compress: bool = False, name: str = "arr_0.npy") -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
        zf.writestr(name, npy)
    return buf.getvalue()


def npz_array(arr: np.ndarray, compress: bool = False) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, arr_0=arr)
    return buf.getvalue()


def lying_npz(shape: tuple[int, ...], descr: str = "<f4") -> bytes:
    """A small npz whose header DECLARES ``shape`` (the data is a few bytes)."""
    return npz_of(npy_header(shape, descr) + b"\x00" * 64)


def honest_bomb(rows: int, cols: int = 7, descr: str = "<f4") -> bytes:
    """A real deflated npz of zeros of ``rows``×``cols`` (streamed: the full array never exists)."""
    buf = io.BytesIO()
    itemsize = int(descr[-1])
    total = rows * cols * itemsize
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("arr_0.npy", "w", force_zip64=True) as fh:
            fh.write(npy_header((rows, cols), descr))
            chunk = bytes(4 << 20)
            left = total
            while left > 0:
                fh.write(chunk[: min(left, len(chunk))])
                left -= len(chunk)
    return buf.getvalue()


def npz_many_entries(n: int) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("arr_0.npy", npy_header((1, 7)) + bytes(28))
        for i in range(n):
            zf.writestr(f"x{i}.npy", b"")
    return buf.getvalue()


def zip_of(members: dict[str, bytes], compress: bool = False) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate names on purpose
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
            for name, data in members.items() if isinstance(members, dict) else members:
                zf.writestr(name, data)
    return buf.getvalue()


def zip_pairs(pairs: list[tuple[str, bytes]]) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
            for name, data in pairs:
                zf.writestr(name, data)
    return buf.getvalue()


def tar_of(pairs: list[tuple[str, bytes]], gz: bool = True, fmt: int = tarfile.PAX_FORMAT) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w", format=fmt) as tf:
        for name, data in pairs:
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tf.addfile(ti, io.BytesIO(data))
    return buf.getvalue()


def tar_special(kind: str) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        ti = tarfile.TarInfo(VIEW0)
        ti.type = {"symlink": tarfile.SYMTYPE, "hardlink": tarfile.LNKTYPE, "device": tarfile.CHRTYPE}[kind]
        ti.linkname = "/etc/passwd"
        tf.addfile(ti)
    return buf.getvalue()


def _tar_header(name: bytes, size: int, typeflag: bytes) -> bytes:
    """One 512-byte ustar/GNU header block with a valid checksum."""
    h = bytearray(512)
    h[0:len(name[:100])] = name[:100]
    h[100:108] = b"0000644\x00"
    h[108:116] = b"0000000\x00"
    h[116:124] = b"0000000\x00"
    h[124:136] = ("%011o" % size).encode() + b"\x00"
    h[136:148] = b"00000000000\x00"
    h[148:156] = b" " * 8
    h[156:157] = typeflag
    h[257:265] = b"ustar  \x00"  # GNU magic
    chk = sum(h)
    h[148:156] = ("%06o" % chk).encode() + b"\x00 "
    return bytes(h)


def tar_gz_header_bomb(record_bytes: int, typeflag: bytes, path: Path) -> Path:
    """A tar.gz whose first record is a GNU long name (``b"L"``) or pax header (``b"x"``) of
    ``record_bytes`` bytes, streamed to ``path`` (it compresses to a few hundred KB)."""
    import gzip

    with gzip.open(path, "wb", compresslevel=6) as gz:
        gz.write(_tar_header(b"././@LongLink" if typeflag == b"L" else b"pax", record_bytes, typeflag))
        chunk, left = b"a" * (1 << 20), record_bytes
        while left > 0:
            gz.write(chunk[: min(left, len(chunk))])
            left -= len(chunk)
        gz.write(b"\x00" * ((512 - record_bytes % 512) % 512))
        gz.write(_tar_header(VIEW0.encode(), 0, b"0"))
        gz.write(b"\x00" * 1024)
    return path


def zip_claiming_entries(entries: int, zip64: bool) -> bytes:
    """A tiny 'zip' whose end-of-central-directory record claims ``entries`` entries."""
    body = b"PK\x03\x04" + bytes(26)
    if not zip64:
        return body + struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, min(entries, 0xFFFE), min(entries, 0xFFFE),
                                  46 * entries, len(body), 0)
    eocd64_at = len(body)
    rec = struct.pack("<4sQ2H2L4Q", b"PK\x06\x06", 44, 45, 45, 0, 0, entries, entries, 46 * entries, 0)
    loc = struct.pack("<4sLQL", b"PK\x06\x07", 0, eocd64_at, 1)
    eocd = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 0xFFFF, 0xFFFF, 0xFFFFFFFF, 0xFFFFFFFF, 0)
    return body + rec + loc + eocd


def zip_bomb_member(uncompressed: int) -> bytes:
    """A zip with one member of ``uncompressed`` zero bytes, deflated (streamed)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open(VIEW0, "w", force_zip64=True) as fh:
            chunk = bytes(4 << 20)
            left = uncompressed
            while left > 0:
                fh.write(chunk[: min(left, len(chunk))])
                left -= len(chunk)
    return buf.getvalue()


def zip_directory_outnumbering_its_end_record(claimed: int, held: int, path: Path) -> Path:
    """A zip of one empty member whose central directory holds ``held`` headers (distinct names)
    while its end record claims ``claimed``, written to ``path`` (~58 bytes per header)."""
    local = struct.pack("<4s5H3L2H", b"PK\x03\x04", 20, 0, 0, 0, 0, 0, 0, 0, 1, 0) + b"x"
    central = struct.Struct("<4s4B4HL2L5H2L")
    with open(path, "wb") as fh:
        fh.write(local)
        cd_size = 0
        batch: list[bytes] = []
        for i in range(held):
            name = f"junk/{i:07d}".encode()
            batch.append(central.pack(b"PK\x01\x02", 20, 3, 20, 0, 0, 0, 0, 0, 0, 0, 0, len(name), 0, 0, 0, 0,
                                      0o100644 << 16, 0) + name)
            if len(batch) == 10_000:
                chunk = b"".join(batch)
                fh.write(chunk)
                cd_size += len(chunk)
                batch = []
        chunk = b"".join(batch)
        fh.write(chunk)
        cd_size += len(chunk)
        fh.write(struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, claimed, claimed, cd_size, len(local), 0))
    return path
