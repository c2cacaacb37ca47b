"""docker-compose.yml stays in step with the settings class and the CLI (no Docker engine here)."""

from __future__ import annotations

from pathlib import Path

import yaml

from server.settings import Settings
from suctionboard.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_services_and_volumes():
    c = _compose()
    assert {"postgres", "redis", "server", "worker"} <= set(c["services"])
    for svc in ("server", "worker"):
        assert c["services"][svc]["build"] == "."
        mounts = [m.split(":")[1] for m in c["services"][svc]["volumes"]]
        assert "/data" in mounts and "/datasets" in mounts
    assert (ROOT / "Dockerfile").is_file()


def test_environment_names_are_settings_fields():
    c = _compose()
    fields = set(Settings.model_fields)
    for svc in ("server", "worker"):
        env = c["services"][svc]["environment"]
        assert env, svc
        for key in env:
            assert key.startswith("SUCTIONBOARD_"), key
            assert key.removeprefix("SUCTIONBOARD_").lower() in fields, f"{key} is not a Settings field"
        Settings(**{k.removeprefix("SUCTIONBOARD_").lower(): v for k, v in env.items()})


def test_commands_are_real_subcommands():
    c = _compose()
    parser = build_parser()
    for svc in ("server", "worker"):
        cmd = c["services"][svc]["command"]
        assert cmd[0] == "suctionboard"
        args = parser.parse_args(cmd[1:])
        assert callable(args.func)
