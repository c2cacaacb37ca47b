"""The launcher records the set-up's first stage before it prints the URL (no ``none``, no stale stage)."""

from __future__ import annotations

from pathlib import Path

from server.setup_status import read_status, write_status
from suctionboard.seeding import write_first_stage


def test_first_stage_is_generating_without_a_benchmark_and_replaces_a_stale_final_stage(tmp_path: Path) -> None:
    data, bench = tmp_path / "data", tmp_path / "bench"
    data.mkdir()
    assert read_status(data)["stage"] == "none"
    write_status(data, "done", "ready", benchmark="old")  # a previous run's final stage
    write_first_stage(data, bench, "mini")
    got = read_status(data)
    assert (got["stage"], got["message"], got["benchmark"]) == ("generating", "starting", "mini")


def test_first_stage_is_registering_when_the_benchmark_exists(tmp_path: Path) -> None:
    data, bench = tmp_path / "data", tmp_path / "bench"
    data.mkdir()
    bench.mkdir()
    (bench / "benchmark.json").write_text("{}")
    write_first_stage(data, bench, "mini")
    got = read_status(data)
    assert (got["stage"], got["benchmark"]) == ("registering", "mini")
