"""Who may see what on the web pages: the rules live in ``server.access`` (one access module);
this name stays for the web layer's imports."""

from __future__ import annotations

from server.access import (
    DETAIL_LEVELS, TRAIN_SPLIT, BenchmarkInfo, SubmissionInfo, Viewer, may_inspect_scene, split_of,
)

__all__ = ["DETAIL_LEVELS", "TRAIN_SPLIT", "BenchmarkInfo", "SubmissionInfo", "Viewer", "may_inspect_scene", "split_of"]
