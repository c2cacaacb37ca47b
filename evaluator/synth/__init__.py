"""Synthetic SuctionNet-style benchmark generator (official layout, deterministic from a seed).

``generate(out_dir, preset="tiny", seed=0, progress=True) -> Path`` builds a benchmark;
``suctionboard synth`` is the command line (see :mod:`evaluator.synth.cli`). ``VERSION`` changes
whenever the same (preset, seed) would produce different files (use it to key caches).
"""

from evaluator.synth.builder import GENERATOR_VERSION, generate
from evaluator.synth.catalogue import CATALOGUE_VERSION

VERSION = f"{GENERATOR_VERSION}.{CATALOGUE_VERSION}"

__all__ = ["VERSION", "generate"]
