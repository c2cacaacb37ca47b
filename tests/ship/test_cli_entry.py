"""The one ``suctionboard`` command: ``--version``, a one-line description for every subcommand,
evaluator commands that import nothing of the server or the worker, and a clear line (exit 2)
for a command whose extra is not installed."""

from __future__ import annotations

import subprocess
import sys

import pytest

from suctionboard import cli


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"suctionboard {cli._version()}"


def test_help_lists_every_command_with_its_description(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps long lines
    for name, (_module, _extra, text) in cli.COMMANDS.items():
        assert f"{name} {text}" in out, name
    assert "unavailable" not in out


@pytest.mark.parametrize("command", ["eval", "validate", "compare", "baseline"])
def test_evaluator_commands_import_nothing_of_the_service(command):
    code = ("import sys\nfrom suctionboard.cli import main\n"
            f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & "
            "{'server', 'worker', 'web', 'sqlalchemy', 'fastapi', 'celery', 'uvicorn', 'httpx', 'open3d', 'pybullet'})\n"
            "print('HEAVY', heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "HEAVY []"


def test_missing_extra_is_one_clear_line(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "frobnicate", ("suctionboard_no_such_area.cli", "frob", "a command"))
    assert cli.main(["frobnicate"]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.strip() == ("error: 'suctionboard frobnicate' needs the 'frob' extra (missing module "
                           "'suctionboard_no_such_area'); install it with: pip install 'suctionboard[frob]'")


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["eval", "--root", "R", "--dump", "D", "--camera", "realsense"],
    ["synth", "--preset", "tiny"],
    ["baseline", "random", "--data", "D", "--camera", "realsense", "--out", "O"],
    ["pack", "--dump", "D", "--out", "O.zip"],
])
def test_one_quiet_flag_everywhere(argv):
    """``--quiet`` (and ``-q``) means no progress output on every long-running command; the older
    ``--no-progress`` still works where it existed."""
    command = argv[0]
    for flag in ("--quiet", "-q"):
        assert cli.build_parser(command).parse_args(argv + [flag]).quiet is True
    assert cli.build_parser(command).parse_args(argv).quiet is False
    if command in ("synth", "baseline", "eval"):
        assert cli.build_parser(command).parse_args(argv + ["--no-progress"]).quiet is True


def test_pack_and_baseline_print_json(golden_dir, tiny_dataset, tmp_path, capsys):
    import json

    sub = golden_dir / "tiny" / "submissions" / "clean"
    assert cli.main(["pack", "--dump", str(sub), "--out", str(tmp_path / "p.zip"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["files"] == 64 and out["rows_out"] < out["rows_in"] and 0 < out["ratio"] < 1
    assert cli.main(["baseline", "random", "--data", str(tiny_dataset), "--camera", "realsense", "--scenes", "100",
                     "--out", str(tmp_path / "rand"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (out["method"], out["camera"], out["views"]) == ("random", "realsense", 6)
