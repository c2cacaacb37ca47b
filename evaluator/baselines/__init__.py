"""Reference submissions in the official dump layout: Normal-STD (the paper's heuristic), random, oracle.

``run_baseline(name, data, camera, scenes=None, out=..., workers=1, progress=True, seed=0) -> Path``.
The oracle reads the hidden ground truth: it is an upper-bound sanity entry, not a method.

``BASELINES`` and ``run_baseline`` are loaded on first use, so importing the image readers
(``views``, ``png``, ``depth_geometry``; the web's 3-D view uses them) loads no baseline method.
"""

from typing import Any

__all__ = ["BASELINES", "run_baseline"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from evaluator.baselines import run

        return getattr(run, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
