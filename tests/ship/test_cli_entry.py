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
