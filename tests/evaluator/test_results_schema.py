"""The published JSON Schema of the one results model (``docs/results.schema.json``)."""

from __future__ import annotations

import json
import subprocess
import sys

import jsonschema
import numpy as np
import pytest

from evaluator import protocol as P
from evaluator.results import build_results, schema_text
from tests.fixtures.results_schema import SCHEMA_PATH, assert_valid_results


def test_committed_schema_is_the_models_current_schema() -> None:
    assert SCHEMA_PATH.read_text() == schema_text(), (
        "docs/results.schema.json is stale: regenerate with "
        "`python -m evaluator.results --schema > docs/results.schema.json`")


def test_schema_script_prints_the_schema() -> None:
    out = subprocess.run([sys.executable, "-m", "evaluator.results", "--schema"], capture_output=True, text=True,
                         check=True).stdout
    assert json.loads(out) == json.loads(SCHEMA_PATH.read_text())


def test_schema_accepts_built_results_and_rejects_other_layouts() -> None:
    rng = np.random.default_rng(0)
    doc = json.loads(build_results(rng.random((3, 2, P.TOP_K, len(P.THRESHOLDS))), [100, 130, 160], n_boot=5).to_json())
    assert_valid_results(doc)
    assert_valid_results(build_results(np.zeros((0, 0, 50, 4)), [], n_boot=0).brief())  # null metrics are allowed
    official = {"overall": doc["splits"]["all"]["metrics"], "per_split": {}, "per_scene": {}}
    with pytest.raises(jsonschema.ValidationError):
        assert_valid_results(official)  # the official layout is not this schema
    missing = json.loads(json.dumps(doc))
    del missing["splits"]["test_seen"]["metrics"]["AP_top1"]
    with pytest.raises(jsonschema.ValidationError):
        assert_valid_results(missing)
    renamed = json.loads(json.dumps(doc))
    renamed["splits"]["all"]["metrics"]["AP_0.9"] = 0.5
    with pytest.raises(jsonschema.ValidationError):
        assert_valid_results(renamed)
    short_curve = json.loads(json.dumps(doc))
    short_curve["splits"]["all"]["curve"][0] = [0.1, 0.2]
    with pytest.raises(jsonschema.ValidationError):
        assert_valid_results(short_curve)
