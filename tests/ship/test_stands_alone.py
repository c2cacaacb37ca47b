"""The repository stands alone: no tracked file refers to a folder beside it, and the golden copy
is complete (every case in the manifest unpacks and verifies, byte for byte)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.golden import store

ROOT = Path(__file__).resolve().parents[2]
SIBLING = "../" + "shared"  # spelled in two pieces so this file does not match itself


def test_no_tracked_file_refers_to_a_sibling_folder():
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    hits = []
    for name in filter(None, files):
        path = ROOT / name.decode()
        if not path.is_file() or path.stat().st_size > 2_000_000:
            continue
        data = path.read_bytes()
        if SIBLING.encode() in data:
            hits.append(name.decode())
    assert not hits, f"files that refer to {SIBLING}: {hits}"


def test_golden_copy_is_complete_and_verified(golden_dir: Path):
    manifest = store.manifest()
    assert manifest["cases"]
    for case, entry in manifest["cases"].items():
        for rel in entry["files"]:
            assert (golden_dir / case / rel).is_file(), (case, rel)
        assert (golden_dir / case / "dataset" / "dense_point_clouds").is_dir()
    total = sum((store.HERE / e["archive"]).stat().st_size for e in manifest["cases"].values())
    # tiny + tiny-f32 thinned to every 4th view (22 MiB) and edges-f32 whole (19.3 MiB: its dense
    # clouds are deflated .npz members, stored byte for byte, so they compress no further)
    assert total <= 45 * 2**20, f"golden data {total / 2**20:.1f} MiB > 45 MiB"
