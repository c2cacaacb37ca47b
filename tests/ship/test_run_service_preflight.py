"""``bin/run-service`` checks the system packages before anything is imported: as root it installs
the missing ones with apt-get; otherwise it prints one line per missing package with the exact
command and exits 1 — never a traceback. Exercised with stand-in ``dpkg-query``, ``id`` and
``apt-get`` programs first on PATH (the real system is not touched)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fake_bin(tmp_path: Path, uid: int, installed: set[str], apt_rc: int) -> tuple[Path, Path]:
    bindir = tmp_path / "bin"
    bindir.mkdir()
    apt_log = tmp_path / "apt.log"
    ok = " ".join(sorted(installed))
    (bindir / "dpkg-query").write_text(
        "#!/bin/sh\n# dpkg-query -W -f=... PKG\nfor p in " + (ok or "none") + "; do\n"
        '  [ "$p" = "$3" ] && { printf "install ok installed"; exit 0; }\ndone\n'
        'printf "unknown ok not-installed"; exit 1\n')
    (bindir / "id").write_text(f"#!/bin/sh\necho {uid}\n")
    (bindir / "apt-get").write_text(f'#!/bin/sh\necho "$@" >> {apt_log}\n[ "$1" = update ] && exit 0\nexit {apt_rc}\n')
    for f in bindir.iterdir():
        f.chmod(0o755)
    return bindir, apt_log


def _run(tmp_path: Path, bindir: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ['PATH']}", PYTHON=sys.executable)
    return subprocess.run([str(ROOT / "bin" / "run-service"), "--help"], env=env, capture_output=True,
                          text=True, timeout=120)


def test_without_root_it_names_each_missing_package_and_the_command(tmp_path):
    bindir, apt_log = _fake_bin(tmp_path, uid=1000, installed={"gcc", "libc6-dev"}, apt_rc=0)
    r = _run(tmp_path, bindir)
    assert r.returncode == 1
    lines = r.stderr.splitlines()
    assert "missing system package: libusb-1.0-0 (required)   install it with: sudo apt-get install libusb-1.0-0" in lines
    assert any(line.startswith("missing system package: redis-server (recommended)") for line in lines)
    assert "or all at once: sudo apt-get install libusb-1.0-0 redis-server" in lines
    assert "Traceback" not in r.stdout + r.stderr
    assert not apt_log.exists()  # nothing was attempted without root


def test_only_recommended_missing_without_root_goes_on(tmp_path):
    bindir, _ = _fake_bin(tmp_path, uid=1000, installed={"libusb-1.0-0", "gcc", "libc6-dev"}, apt_rc=0)
    r = _run(tmp_path, bindir)
    assert "redis-server (recommended)" in r.stderr
    assert "(required)" not in r.stderr
    assert r.returncode == 0, r.stderr[-2000:]  # went on to `suctionboard up --help`
    assert "usage:" in r.stdout


def test_as_root_it_installs_the_missing_packages_with_apt_get(tmp_path):
    bindir, apt_log = _fake_bin(tmp_path, uid=0, installed={"gcc"}, apt_rc=1)
    r = _run(tmp_path, bindir)
    calls = apt_log.read_text().splitlines()
    assert calls[0] == "update -qq"
    assert calls[1].split()[-3:] == ["libusb-1.0-0", "redis-server", "libc6-dev"]
    assert "install" in calls[1].split()
    # the stand-in apt-get fails: one clear line, exit 1, no traceback
    assert r.returncode == 1
    assert "error: apt-get could not install: libusb-1.0-0 redis-server libc6-dev" in r.stderr
    assert "Traceback" not in r.stdout + r.stderr
