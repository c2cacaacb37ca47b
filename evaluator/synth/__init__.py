"""Synthetic SuctionNet-style benchmark generator (official layout, deterministic from a seed).

``generate(out_dir, preset="tiny", seed=0, progress=True) -> Path`` builds a benchmark;
``suctionboard synth`` is the command line (see :mod:`evaluator.synth.cli`).
"""

from evaluator.synth.builder import generate

__all__ = ["generate"]
