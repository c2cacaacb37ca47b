"""Build the optional compiled evaluator loops (everything else is in pyproject.toml).

``evaluator._kernels`` is optional: without a C compiler the install still succeeds and the
evaluator uses its vectorised numpy path (same results, slower; ``suctionboard eval`` says so).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "evaluator._kernels",
            sources=["evaluator/_kernels.c"],
            # IEEE float64 with the numpy code's operation order: no FMA contraction, no fast-math
            extra_compile_args=["-O2", "-ftree-vectorize", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno", "-std=c99"],
            optional=True,
        )
    ]
)
