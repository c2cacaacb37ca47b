"""The repository's copy of the golden cases: which there are, and their files on disk.

``tests/golden/<case>.tar.xz`` plus ``MANIFEST.json`` (written by :mod:`tests.golden.import_golden`).
:func:`cases` reads only the manifest, so test parametrisation needs no extraction;
:func:`extract` unpacks every case once into a cache folder and checks each file's SHA-256 against
the manifest (the copy is bit for bit the official material). Several processes may extract into
one folder at once (the parallel test run, a bench beside it): an exclusive lock on
``<dest>/.extract.lock`` makes the first one unpack and the others wait and find the markers.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tarfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
MANIFEST = HERE / "MANIFEST.json"


@dataclass(frozen=True)
class Case:
    """One official result to reproduce: ``case`` (dataset folder) and the submission it scored."""

    case: str
    name: str
    submission: str  # path relative to the extracted golden root
    views: tuple[int, ...]  # the views whose per-view files (submission, details) were kept

    @property
    def id(self) -> str:
        return f"{self.case}-{self.name}"


def manifest() -> dict:
    return json.loads(MANIFEST.read_text())


@dataclass(frozen=True)
class EdgeCase:
    """One crafted case of a ``cases/<name>/`` golden folder (e.g. ``edges-f32``): a submission
    ``dump`` scored on one ``scene`` of the folder's dataset, and the official ``res`` — paths
    relative to the extracted golden root."""

    case: str
    name: str
    scene: int
    camera: str
    dump: str
    res: str
    record: str

    @property
    def id(self) -> str:
        return f"{self.case}-{self.name}"

    @property
    def dataset(self) -> str:
        return f"{self.case}/dataset"


def edge_cases() -> list[EdgeCase]:
    """Every crafted case of the manifest's ``"kind": "cases"`` entries."""
    out = []
    for case, entry in sorted(manifest()["cases"].items()):
        if entry.get("kind") != "cases":
            continue
        for name, c in sorted(entry["cases"].items()):
            out.append(EdgeCase(case, name, int(c["scene"]), c["camera"], f"{case}/{c['dump']}", f"{case}/{c['res']}",
                                f"{case}/{c['record']}"))
    return out


def cases() -> list[Case]:
    """The official results of the manifest's submission cases (``tiny``, ``tiny-f32``, …)."""
    out = []
    for case, entry in sorted(manifest()["cases"].items()):
        if entry.get("kind") == "cases":
            continue
        for name in entry["official"]:
            out.append(Case(case, name, entry["submission_of"][name], tuple(entry["views_kept"])))
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _safe_members(tar: tarfile.TarFile, case: str):
    for m in tar.getmembers():
        if not m.isfile() or m.name.startswith("/") or ".." in m.name.split("/") or not m.name.startswith(case + "/"):
            raise ValueError(f"unexpected member {m.name!r} in the {case} golden archive")
        yield m


def extract(dest: Path) -> Path:
    """Unpack every case under ``dest`` (once; a ``.ok`` marker per archive hash) and verify it.

    Returns ``dest``, laid out like the delivered golden folder: ``dest/<case>/dataset/...``.
    """
    dest.mkdir(parents=True, exist_ok=True)
    with open(dest / ".extract.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        _extract_locked(dest)
    return dest


def _extract_locked(dest: Path) -> None:
    for case, entry in manifest()["cases"].items():
        marker = dest / f".{case}.{entry['archive_sha256'][:16]}.ok"
        if marker.is_file():
            continue
        archive = HERE / entry["archive"]
        if _sha256(archive) != entry["archive_sha256"]:
            raise RuntimeError(f"{archive.name} does not match MANIFEST.json (re-run tests.golden.import_golden)")
        tmp = dest / f".{case}.tmp-{os.getpid()}"
        with tarfile.open(archive, "r:xz") as tar:
            tar.extractall(tmp, members=list(_safe_members(tar, case)))
        bad = [rel for rel, digest in entry["files"].items() if _sha256(tmp / case / rel) != digest]
        if bad:
            raise RuntimeError(f"{case}: {len(bad)} files differ from the manifest, first {bad[:3]}")
        final = dest / case
        if final.exists():
            import shutil

            shutil.rmtree(final)
        (tmp / case).rename(final)
        tmp.rmdir()
        marker.write_text("ok\n")


def default_cache() -> Path:
    """Where tests and benches unpack the cases: ``$SUCTIONBOARD_TEST_CACHE/golden`` or ``var/golden``."""
    env = os.environ.get("SUCTIONBOARD_TEST_CACHE")
    root = Path(env) if env else HERE.parents[1] / "var" / "test-cache"
    return root / "golden"


def renumbered_view_subset(golden: Path, case: Case, dest: Path) -> tuple[Path, Path]:
    """A dataset and submission holding only ``case.views``, renumbered 0…n−1, for whole-CLI runs.

    The dataset folder links the case's models and dense clouds, slices ``camera_poses.npy`` to the
    kept views (stored dtype kept), renames their annotations, and declares ``views_per_scene = n``
    in a ``benchmark.json`` with the case's scenes in ``test_seen``. The submission's view files are
    linked under their new numbers. Returns ``(dataset, submission)``.
    """
    import numpy as np

    src = golden / case.case / "dataset"
    ds, sub = dest / "dataset", dest / "submission"
    ds.mkdir(parents=True)
    for name in ("models", "dense_point_clouds"):
        (ds / name).symlink_to(src / name, target_is_directory=True)
    new_of = {v: i for i, v in enumerate(case.views)}
    scenes = []
    for scene in sorted((src / "scenes").iterdir()):
        scenes.append(int(scene.name.split("_")[1]))
        for cam in sorted(p for p in scene.iterdir() if p.is_dir()):
            out = ds / "scenes" / scene.name / cam.name
            (out / "annotations").mkdir(parents=True)
            for f in cam.iterdir():
                if f.is_file() and f.name != "camera_poses.npy":
                    (out / f.name).symlink_to(f)
            np.save(out / "camera_poses.npy", np.load(cam / "camera_poses.npy")[list(case.views)])
            for v, i in new_of.items():
                (out / "annotations" / f"{i:04d}.xml").symlink_to(cam / "annotations" / f"{v:04d}.xml")
    (ds / "benchmark.json").write_text(json.dumps({
        "name": f"golden-{case.case}-subset", "version": "test", "views_per_scene": len(case.views),
        "splits": {"test_seen": scenes}, "image_size": None}))
    for f in sorted((golden / case.submission).rglob("*.npz")):
        v = int(f.stem)
        if v in new_of:
            rel = f.relative_to(golden / case.submission).parent
            (sub / rel).mkdir(parents=True, exist_ok=True)
            (sub / rel / f"{new_of[v]:04d}.npz").symlink_to(f)
    return ds, sub
