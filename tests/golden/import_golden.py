"""Copy golden cases (the official evaluator's outputs) into the repository, bit for bit and compact.

Usage (from the repository root; SRC is the golden folder delivered beside the project)::

    python -m tests.golden.import_golden SRC [--view-stride 4]

For every case ``SRC/<case>/`` (``dataset/``, optional ``submissions/<name>/``,
``official/<name>/{res.npy, summary.json, details/}``) it writes ``tests/golden/<case>.tar.xz`` and
records in ``tests/golden/MANIFEST.json``:

- the SHA-256 of every file it copied, taken from the source file (the extracted copy is verified
  against these: what the tests read is byte-identical to what the official evaluator produced);
- which views were kept: the dataset is copied whole, the per-view files of the submissions and of
  ``official/*/details/`` are thinned to every ``view_stride``-th view (the repository keeps its test
  data under 25 MiB); ``res.npy`` and ``summary.json`` are copied whole (all views);
- where each official result's submission lives: in the case itself, or in another case when the
  case's README says it reuses one (``tiny-f32`` scores ``tiny``'s ``clean`` submission).

A case of the other delivered structure — ``SRC/<case>/dataset/`` and ``SRC/<case>/cases/<name>/``
with ``dump/`` (a submission tree), ``official/res.npy`` and ``search_record.json`` (one crafted
knife edge per name, e.g. ``edges-f32``) — is copied whole (its per-view files are few) and listed
with ``"kind": "cases"``: per name its scene, split, dump and ``res.npy`` paths (relative to the
case folder), read from the files themselves.

Archives are deterministic (sorted members, mtime 0, uid/gid 0), so re-importing unchanged material
changes nothing in git. Run it again whenever new material arrives; existing cases are replaced.
"""

from __future__ import annotations

import argparse
import io
import json
import lzma
import re
import sys
import tarfile
from pathlib import Path

from tests.golden.store import _sha256

HERE = Path(__file__).resolve().parent
MANIFEST = HERE / "MANIFEST.json"
_VIEW_FILE = re.compile(r"(?:^|/)(\d{4})\.npz$")


def _keep(rel: str, stride: int) -> bool:
    """Per-view files (``XXXX.npz`` under submissions/ or details/) are thinned; everything else is kept."""
    if not (rel.startswith("submissions/") or "/details/" in rel):
        return True
    m = _VIEW_FILE.search(rel)
    return m is None or int(m.group(1)) % stride == 0


def _submission_sources(case_dir: Path, official: list[str]) -> dict[str, str]:
    """Where each official result's submission lives, relative to the golden root."""
    out = {}
    for name in official:
        own = case_dir / "submissions" / name
        if own.is_dir():
            out[name] = f"{case_dir.name}/submissions/{name}"
            continue
        # a case without its own submission reuses a sibling case's submission of the same name
        siblings = sorted(p for p in case_dir.parent.glob(f"*/submissions/{name}") if p.is_dir())
        if not siblings:
            raise SystemExit(f"{case_dir.name}: official/{name} has no submission in the case or beside it")
        out[name] = f"{siblings[0].parents[1].name}/submissions/{name}"
    return out


def _write_archive(case_dir: Path, kept: list[Path]) -> Path:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for p in kept:
            info = tarfile.TarInfo(f"{case_dir.name}/{p.relative_to(case_dir).as_posix()}")
            info.size = p.stat().st_size
            info.mtime = 0
            info.mode = 0o644
            with open(p, "rb") as f:
                tar.addfile(info, f)
    archive = HERE / f"{case_dir.name}.tar.xz"
    archive.write_bytes(lzma.compress(buf.getvalue(), preset=9 | lzma.PRESET_EXTREME))
    return archive


def _sub_case(case_dir: Path, sub: Path) -> dict:
    """One crafted case of a ``cases/`` structure: where its files are, and its scene and split
    (from the one scene folder its dump holds; the search record must name the same scene)."""
    scene_dirs = sorted(p for p in (sub / "dump").glob("*/scene_*") if p.is_dir())
    if len(scene_dirs) != 1:
        raise SystemExit(f"{sub}: the dump must hold exactly one scene, found {len(scene_dirs)}")
    scene = int(scene_dirs[0].name.split("_")[1])
    record = json.loads((sub / "search_record.json").read_text())
    if int(record.get("scene", -1)) != scene:
        raise SystemExit(f"{sub}/search_record.json: scene {record.get('scene')!r}, the dump holds {scene}")
    cameras = sorted(p.name for p in scene_dirs[0].iterdir() if p.is_dir())
    if not (sub / "official" / "res.npy").is_file() or len(cameras) != 1:
        raise SystemExit(f"{sub}: needs official/res.npy and one camera folder in its dump")
    rel = sub.relative_to(case_dir).as_posix()
    return {"scene": scene, "split": scene_dirs[0].parent.name, "camera": cameras[0], "dump": f"{rel}/dump",
            "res": f"{rel}/official/res.npy", "record": f"{rel}/search_record.json"}


def import_cases_folder(case_dir: Path) -> dict:
    """A case of the ``cases/<name>/`` structure (see the module docstring), copied whole."""
    files = sorted(p for p in case_dir.rglob("*") if p.is_file())
    subs = sorted(p for p in (case_dir / "cases").glob("*/") if p.is_dir())
    if not subs or not (case_dir / "dataset").is_dir():
        raise SystemExit(f"{case_dir}: needs dataset/ and at least one cases/<name>/")
    archive = _write_archive(case_dir, files)
    return {
        "kind": "cases",
        "archive": archive.name,
        "archive_sha256": _sha256(archive),
        "cases": {p.name: _sub_case(case_dir, p) for p in subs},
        "files": {p.relative_to(case_dir).as_posix(): _sha256(p) for p in files},
        "source_files": len(files),
        "source_bytes": sum(p.stat().st_size for p in files),
    }


def import_case(case_dir: Path, stride: int) -> dict:
    files = sorted(p for p in case_dir.rglob("*") if p.is_file())
    kept = [p for p in files if _keep(p.relative_to(case_dir).as_posix(), stride)]
    official = sorted(p.name for p in (case_dir / "official").glob("*/") if p.is_dir())
    archive = _write_archive(case_dir, kept)
    views = sorted({int(m.group(1)) for p in files
                    if (m := _VIEW_FILE.search(p.relative_to(case_dir).as_posix())) and "/details/" in p.as_posix()})
    return {
        "archive": archive.name,
        "archive_sha256": _sha256(archive),
        "view_stride": stride,
        "views_kept": [v for v in views if v % stride == 0],
        "views_total": len(views),
        "official": official,
        "submission_of": _submission_sources(case_dir, official),
        "files": {p.relative_to(case_dir).as_posix(): _sha256(p) for p in kept},
        "source_files": len(files),
        "source_bytes": sum(p.stat().st_size for p in files),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="the golden folder (one sub-folder per case)")
    ap.add_argument("--view-stride", type=int, default=4, help="keep every N-th view's per-view files")
    args = ap.parse_args(argv)
    cases = sorted(p for p in args.src.glob("*/") if (p / "official").is_dir() or (p / "cases").is_dir())
    if not cases:
        print(f"no golden cases under {args.src}", file=sys.stderr)
        return 1
    manifest = json.loads(MANIFEST.read_text()) if MANIFEST.is_file() else {"cases": {}}
    for case in cases:
        manifest["cases"][case.name] = (import_cases_folder(case) if (case / "cases").is_dir()
                                        else import_case(case, args.view_stride))
        entry = manifest["cases"][case.name]
        size = (HERE / entry["archive"]).stat().st_size
        print(f"{case.name}: {len(entry['files'])}/{entry['source_files']} files, "
              f"{entry['source_bytes'] / 2**20:.1f} MiB -> {size / 2**20:.1f} MiB")
    MANIFEST.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    total = sum((HERE / e["archive"]).stat().st_size for e in manifest["cases"].values())
    print(f"golden data in the repository: {total / 2**20:.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
