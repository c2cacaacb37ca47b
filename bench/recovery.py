"""Recovery times: the fault matrix (``tests/worker/test_fault_matrix.py``) run for its figures.

Runs the matrix with pytest (real redis-server, worker processes, a server process, SQLite and
PostgreSQL), collects each run's ``RECOVERY`` record (fault -> submission finished, or failed for
the validation OOM loop) and prints the table, the worst case per fault and overall. Runs
marked ``defaults`` use the DEFAULT lease/sweep settings (lease 15 s, renewal 5 s, sweep every
10 s); the others use 3 s leases and a 1 s sweep.

    python bench/recovery.py                    # the whole matrix (22 runs in 11 groups, a few minutes)
    python bench/recovery.py -k redis           # only some groups (pytest -k)
    python bench/recovery.py --from FILE.jsonl  # print the table of an earlier run's records
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
MATRIX = "tests/worker/test_fault_matrix.py"


def run_matrix(log: Path, select: str | None) -> int:
    """Run the matrix; every run appends its JSON record to ``log``. Returns pytest's exit code."""
    cmd = [sys.executable, "-m", "pytest", MATRIX, "-q", "-p", "no:cacheprovider"]
    if select:
        cmd += ["-k", select]
    env = {**os.environ, "SB_RECOVERY_LOG": str(log)}
    return subprocess.call(cmd, cwd=REPO_ROOT, env=env)


def load(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.exists() else []


def table(records: list[dict[str, Any]]) -> str:
    """The recovery table (markdown), one row per run, then the worst case per fault."""
    lines = ["| fault | kill point | database | settings | recovery (s) |", "|---|---|---|---|---:|"]
    for r in sorted(records, key=lambda r: (r["fault"], r["point"], r["db"], not r["defaults"])):
        lines.append(f"| {r['fault']} | {r['point']} | {r['db']} | {'default' if r['defaults'] else 'short leases'} "
                     f"| {r['recovery_s']:.1f} |")
    lines += ["", "| fault | runs | worst at default settings (s) | worst overall (s) |", "|---|---:|---:|---:|"]
    for fault in sorted({r["fault"] for r in records}):
        mine = [r for r in records if r["fault"] == fault]
        at_defaults = [r["recovery_s"] for r in mine if r["defaults"]]
        lines.append(f"| {fault} | {len(mine)} | {max(at_defaults):.1f} |" if at_defaults else f"| {fault} | {len(mine)} | – |")
        lines[-1] += f" {max(r['recovery_s'] for r in mine):.1f} |"
    if records:
        worst = max(records, key=lambda r: r["recovery_s"])
        lines += ["", f"{len(records)} runs; worst case {worst['recovery_s']:.1f} s ({worst['run']})"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-k", dest="select", default=None, help="only the groups matching this pytest -k expression")
    p.add_argument("--from", dest="source", type=Path, default=None, help="print the table of these records")
    args = p.parse_args(argv)
    if args.source is not None:
        print(table(load(args.source)))
        return 0
    with tempfile.TemporaryDirectory(prefix="suctionboard-recovery-") as tmp:
        log = Path(tmp) / "recovery.jsonl"
        code = run_matrix(log, args.select)
        records = load(log)
    print(table(records))
    return code


if __name__ == "__main__":
    sys.exit(main())
