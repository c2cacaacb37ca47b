"""One ``suctionboard`` command with subcommands.

Each area contributes its subcommands through a ``register(subparsers)`` function in its own
``cli`` module. The table :data:`COMMANDS` names every subcommand, its area and a one-line
description, so ``suctionboard --help`` lists them all without importing any area, and a command
imports only its own area: ``suctionboard eval`` loads the evaluator, never the server or the
worker. A command whose optional dependencies are not installed (e.g. the ``server`` extra)
still appears in the list and, when run, says which extra to install.

Exit codes (every subcommand): 0 ok; 1 invalid input or a failed result (an invalid submission,
a failed evaluation); 2 usage errors (argparse) or a missing extra; 3 the server or the network
could not be reached.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

EXIT_OK, EXIT_INVALID, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3

#: subcommand -> (module with its ``register(subparsers)``, the extra that provides its
#: dependencies, one-line description shown by ``suctionboard --help``)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "eval": ("evaluator.cli", "base", "validate and score a submission offline (res.npy, summary.json)"),
    "validate": ("evaluator.cli", "base", "check a submission's layout and contents against the protocol"),
    "compare": ("evaluator.cli", "base", "paired comparison of two result folders (ΔAP with a bootstrap CI)"),
    "synth": ("evaluator.synth.cli", "synth", "generate, export or describe a synthetic benchmark"),
    "baseline": ("evaluator.baselines.cli", "base", "run a baseline method and write an official dump"),
    "pack": ("suctionboard.client", "server", "apply the ground-truth-free NMS step and zip a dump (smaller upload)"),
    "submit": ("suctionboard.client", "server", "validate locally, upload a submission, optionally wait for its scores"),
    "status": ("suctionboard.client", "server", "a submission's status, progress and results"),
    "leaderboard": ("suctionboard.client", "server", "print a leaderboard"),
    "db": ("server.cli", "server", "database migrations"),
    "admin": ("server.cli", "server", "accounts and benchmarks (on the server's machine)"),
    "serve": ("server.cli", "server", "run the HTTP server (uvicorn)"),
    "worker": ("worker.cli", "server", "run a Celery worker (and optionally the periodic sweep)"),
    "up": ("suctionboard.launcher", "server", "run the whole service locally (broker, worker, server, demo data)"),
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("suctionboard")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


def _top_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(
        prog="suctionboard",
        description="SuctionNet-1Billion evaluation: offline scoring, synthetic benchmark, server and worker.",
        epilog="Exit codes: 0 ok, 1 invalid input or failed result, 2 usage or missing extra, "
               "3 server or network unreachable. 'suctionboard COMMAND --help' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"suctionboard {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    return parser, sub


class _MissingExtra(Exception):
    def __init__(self, command: str, missing: str, extra: str) -> None:
        super().__init__(missing)
        self.command, self.missing, self.extra = command, missing, extra


def _load_area(command: str):
    module_name, extra, _help = COMMANDS[command]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise _MissingExtra(command, exc.name or str(exc), extra) from exc


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: every area's subcommands (``command=None``), or only the area that
    provides ``command`` (plus a one-line entry for every other command)."""
    parser, sub = _top_parser()
    modules = [COMMANDS[command][0]] if command else list(dict.fromkeys(m for m, _, _ in COMMANDS.values()))
    registered: set[str] = set()
    for module_name in modules:
        cmd = next(c for c, (m, _, _) in COMMANDS.items() if m == module_name)
        try:
            module = _load_area(cmd)
        except _MissingExtra:
            if command:
                raise
            continue
        before = set(sub.choices)
        module.register(sub)
        registered |= set(sub.choices) - before
    for name, (_m, extra, text) in COMMANDS.items():  # listed even when not loaded
        if name not in registered:
            sub.add_parser(name, help=text, add_help=False)
    for action in sub._choices_actions:  # one-line descriptions from the table
        if action.dest in COMMANDS:
            action.help = COMMANDS[action.dest][2]
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: its first argument that is not an option."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    try:
        parser = build_parser(command) if command else _listing_parser()
    except _MissingExtra as exc:
        print(f"error: 'suctionboard {exc.command}' needs the '{exc.extra}' extra (missing module "
              f"'{exc.missing}'); install it with: pip install 'suctionboard[{exc.extra}]'", file=sys.stderr)
        return EXIT_USAGE
    args = parser.parse_args(argv)
    rc = args.func(args)
    return int(rc or 0)


def _listing_parser() -> argparse.ArgumentParser:
    """``suctionboard``, ``--help``, ``--version`` or an unknown command: the table, no imports."""
    parser, sub = _top_parser()
    for name, (_m, _extra, text) in COMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return parser


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
