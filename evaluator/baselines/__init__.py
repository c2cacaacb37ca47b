"""Reference submissions in the official dump layout: Normal-STD (the paper's heuristic), random, oracle.

``run_baseline(name, data, camera, scenes=None, out=..., workers=1, progress=True, seed=0) -> Path``.
The oracle reads the hidden ground truth: it is an upper-bound sanity entry, not a method.
"""

from evaluator.baselines.run import BASELINES, run_baseline

__all__ = ["BASELINES", "run_baseline"]
