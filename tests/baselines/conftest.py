"""Baseline submissions on the tiny preset, made once per test session (fresh, never cached on disk)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def random_submission(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from evaluator.baselines import run_baseline

    return run_baseline("random", tiny_dataset, "realsense", out=tmp_path_factory.mktemp("random"), progress=False)


@pytest.fixture(scope="session")
def oracle_submission(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from evaluator.baselines import run_baseline

    return run_baseline("oracle", tiny_dataset, "realsense", out=tmp_path_factory.mktemp("oracle"), progress=False)


@pytest.fixture(scope="session")
def submissions(tiny_submission: Path, random_submission: Path, oracle_submission: Path) -> dict[str, Path]:
    return {"normal-std": tiny_submission, "random": random_submission, "oracle": oracle_submission}
