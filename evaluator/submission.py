"""Reading a submission in the official dump layout (PROTOCOL.md §1) from a folder, a ``.zip``
or a ``.tar``/``.tar.gz`` — archives are read member by member, never extracted to disk."""

from __future__ import annotations

import io
import tarfile
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

from . import protocol as P


class SubmissionError(ValueError):
    """A submission file cannot be read; the message names the file."""


def view_member(scene_id: int, camera: str, view: int, split: str | None = None) -> str:
    """Relative path of one view's file: ``<split>/scene_XXXX/<camera>/suction/XXXX.npz``."""
    split = split or P.split_of_scene(scene_id)
    return f"{split}/{P.scene_dir(scene_id)}/{camera}/suction/{P.view_name(view)}.npz"


def load_npz_array(data: bytes | io.BufferedIOBase, name: str) -> np.ndarray:
    """The ``arr_0`` array of an ``.npz`` payload (no pickles)."""
    try:
        with np.load(io.BytesIO(data) if isinstance(data, bytes) else data, allow_pickle=False) as z:
            if P.ARRAY_KEY not in z.files:
                raise SubmissionError(f"{name}: no array '{P.ARRAY_KEY}' (keys: {', '.join(z.files) or 'none'})")
            return z[P.ARRAY_KEY]
    except SubmissionError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, ValueError (pickled object arrays), OSError, ...
        raise SubmissionError(f"{name}: not a readable .npz file ({exc.__class__.__name__}: {exc})") from exc


class SubmissionReader:
    """Common interface; use :func:`open_submission`."""

    #: members are relative to this prefix inside the container (a single top folder is allowed)
    prefix: str = ""

    def members(self) -> list[str]:
        raise NotImplementedError

    def _read(self, member: str) -> bytes:
        raise NotImplementedError

    def load(self, member: str) -> np.ndarray:
        """The array of a member (relative path as returned by :meth:`members`)."""
        return load_npz_array(self._read(member), member)

    def close(self) -> None:
        pass

    def __enter__(self) -> "SubmissionReader":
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

    def _read(self, member: str) -> bytes:
        try:
            return (self.root / member).read_bytes()
        except OSError as exc:
            raise SubmissionError(f"{member}: cannot read ({exc})") from exc


class ZipSubmission(SubmissionReader):
    def __init__(self, path: Path) -> None:
        try:
            self._zip = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise SubmissionError(f"{path.name}: not a readable zip archive ({exc})") from exc
        names = [i.filename for i in self._zip.infolist() if not i.is_dir()]
        self.prefix, self._names = self._strip_common_top(sorted(names))

    def members(self) -> list[str]:
        return list(self._names)

    def _read(self, member: str) -> bytes:
        try:
            return self._zip.read(self.prefix + member)
        except Exception as exc:  # BadZipFile, zlib.error, RuntimeError (encrypted), NotImplementedError, ...
            raise SubmissionError(f"{member}: cannot read from the archive ({exc.__class__.__name__}: {exc})") from exc

    def close(self) -> None:
        self._zip.close()


class TarSubmission(SubmissionReader):
    def __init__(self, path: Path) -> None:
        try:
            self._tar = tarfile.open(path, "r:*")
            infos = self._tar.getmembers()
        except (tarfile.TarError, OSError, EOFError) as exc:
            raise SubmissionError(f"{path.name}: not a readable tar archive ({exc})") from exc
        self._infos = {_strip_dot_slash(i.name): i for i in infos if i.isreg()}
        self.prefix, self._names = self._strip_common_top(sorted(self._infos))

    def members(self) -> list[str]:
        return list(self._names)

    def _read(self, member: str) -> bytes:
        info = self._infos.get(self.prefix + member)
        if info is None:
            raise SubmissionError(f"{member}: not in the archive")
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


def open_submission(path: str | Path) -> SubmissionReader:
    """Open a submission folder, ``.zip``, ``.tar``, ``.tar.gz``/``.tgz`` (detected by content)."""
    path = Path(path)
    if path.is_dir():
        return FolderSubmission(path)
    if not path.is_file():
        raise SubmissionError(f"submission not found: {path}")
    with open(path, "rb") as fh:
        head = fh.read(4)
    # Decide by the leading bytes first: a tar of .npz files contains zip records near its end, so
    # zipfile.is_zipfile (which looks for the end-of-archive record) would claim it.
    if head in (b"PK\x03\x04", b"PK\x05\x06"):
        return ZipSubmission(path)
    try:
        if tarfile.is_tarfile(path):
            return TarSubmission(path)
    except OSError:
        pass
    if zipfile.is_zipfile(path):  # zips with a prefix (e.g. self-extracting)
        return ZipSubmission(path)
    raise SubmissionError(f"{path.name}: not a folder, zip or tar archive")


def parse_member(member: str) -> tuple[str, int, str, int] | None:
    """``(split, scene_id, camera, view)`` of a well-formed member path, else ``None``."""
    parts = PurePosixPath(member).parts
    if len(parts) != 5 or parts[3] != "suction" or not parts[4].endswith(".npz"):
        return None
    split, scene, camera, _, fname = parts
    if not (scene.startswith("scene_") and len(scene) == 10 and scene[6:].isdigit()):
        return None
    stem = fname[:-4]
    if not (len(stem) == 4 and stem.isdigit()):
        return None
    return split, int(scene[6:]), camera, int(stem)
