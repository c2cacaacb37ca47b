"""One ``suctionboard`` command with subcommands.

Each area contributes its subcommands through a ``register(subparsers)`` function in its own
``cli`` module; an area whose optional dependencies are not installed (e.g. the ``server``
extra) is listed with a hint instead of breaking the whole command.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: (module with a ``register(subparsers)`` function, extra that provides its dependencies)
AREAS: tuple[tuple[str, str], ...] = (
    ("evaluator.cli", "base"),
    ("evaluator.synth.cli", "synth"),
    ("evaluator.baselines.cli", "base"),
    ("server.cli", "server"),
    ("worker.cli", "server"),
    ("suctionboard.client", "server"),
    ("suctionboard.launcher", "server"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="suctionboard",
        description="SuctionNet-1Billion evaluation: offline scoring, synthetic benchmark, server and worker.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module_name, extra in AREAS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:  # optional area or missing extra
            if exc.name and (exc.name == module_name or module_name.startswith(exc.name + ".")):
                continue  # the area itself does not exist in this build
            _missing = exc.name
            hint = sub.add_parser(
                module_name.split(".")[0] + "-unavailable",
                help=f"(install suctionboard[{extra}]: missing {_missing})",
            )
            hint.set_defaults(func=lambda _a, m=_missing, e=extra: _fail_missing(m, e))
            continue
        module.register(sub)
    return parser


def _fail_missing(missing: str, extra: str) -> int:
    print(f"error: this command needs '{missing}'; install with: pip install 'suctionboard[{extra}]'", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    rc = args.func(args)
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
