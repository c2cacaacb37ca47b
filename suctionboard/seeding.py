"""The background half of ``suctionboard up``: prepare the demo while the server already answers.

Run by the launcher as its own process (``python -m suctionboard.seeding``), so Ctrl-C stops it
with the rest. Steps, each reported to ``<data_dir>/setup-status.json`` (:mod:`server.setup_status`,
shown on every page and at ``GET /api/v1/setup``):

1. ``generating`` — the synthetic benchmark, if its folder has no ``benchmark.json`` yet;
2. ``registering`` — :func:`server.bootstrap.bootstrap` registers it unless it is (once);
3. ``baselines`` — each baseline (normal-std, random, oracle × camera) computed (cached on disk)
   and uploaded through the public API as a baseline entry (once: ``<data_dir>/.seeded-<name>``);
4. ``evaluating`` — until every seeded entry has left the queue;
5. ``done`` (or ``failed`` with the reason).

The admin token comes in the environment (``SUCTIONBOARD_SEED_TOKEN``), never on the command line.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from server.setup_status import write_status

BASELINES = {
    "normal-std": ("Normal-STD (baseline)", "The paper's heuristic: 1 − normalised std of depth normals on object pixels."),
    "random": ("Random (baseline)", "1024 random valid depth pixels with image normals and random scores."),
    "oracle": ("Ground-truth oracle (sanity bound)",
               "Not a method: visible ground-truth surface points scored with the evaluator itself."),
}
TERMINAL = ("finished", "failed", "cancelled")
GENERATE_STAGES = {"settle": "settling scenes", "objects": "writing objects", "render": "rendering scenes"}


def seed_baselines(server: str, token: str, benchmark: str, data_root: Path, cameras: list[str],
                   out_dir: Path, workers: int = 1, on_step=None) -> list[int]:
    """Run the three baselines per camera (cached on disk) and upload each as a baseline entry.

    Returns the new submission ids (an entry uploaded by an earlier run answers 409 and is skipped).
    ``on_step(done, total, what)`` reports progress.
    """
    from evaluator.baselines import run_baseline

    from .client import ClientError, _client, benchmark_info, server_max_rows, upload_archive
    from .pack import pack_submission

    ids = []
    with _client(server, token) as c:
        max_rows = server_max_rows(benchmark_info(c, benchmark))  # the server's row limit per view
    jobs = [(camera, name) for camera in cameras for name in BASELINES]
    for i, (camera, name) in enumerate(jobs):
        method, description = BASELINES[name]
        if on_step:
            on_step(i, len(jobs), f"{method} [{camera}]")
        dump = out_dir / f"{name}-{camera}"
        marker = dump.with_name(dump.name + ".complete")
        if not marker.is_file():
            print(f"  computing baseline {name} / {camera} ...", flush=True)
            run_baseline(name, data=data_root, camera=camera, out=dump, workers=workers, progress=False)
            marker.write_text("ok\n")
        archive = out_dir / f"{name}-{camera}.zip"
        if not archive.is_file():
            pack_submission(dump, archive, camera=camera, max_rows=max_rows)
        with _client(server, token) as c:
            try:
                sid = upload_archive(c, archive, {"benchmark": benchmark, "camera": camera, "method_name": method,
                                                  "description": description, "is_public": "true"},
                                     retry_for=60)["id"]
            except ClientError as exc:
                if exc.status == 409:
                    continue  # already submitted in an earlier run
                raise
            c.patch(f"/api/v1/submissions/{sid}", json={"is_baseline": True}).raise_for_status()
        ids.append(sid)
        print(f"  uploaded {method} [{camera}] as submission {sid}", flush=True)
    if on_step:
        on_step(len(jobs), len(jobs), "uploaded")
    return ids


def wait_evaluated(server: str, token: str, ids: list[int], on_step=None, timeout: float = 3600) -> dict[int, str]:
    """Poll the submissions until each is finished, failed or cancelled; their final statuses."""
    import httpx

    headers = {"Authorization": f"Bearer {token}"}
    final: dict[int, str] = {}
    deadline = time.monotonic() + timeout
    while len(final) < len(ids) and time.monotonic() < deadline:
        for sid in ids:
            if sid in final:
                continue
            try:
                status = httpx.get(f"{server}/api/v1/submissions/{sid}", headers=headers, timeout=30).json()["status"]
            except (httpx.HTTPError, ValueError, KeyError):
                continue
            if status in TERMINAL:
                final[sid] = status
        if on_step:
            on_step(len(final), len(ids))
        if len(final) < len(ids):
            time.sleep(2)
    return final


def write_first_stage(data_dir: Path, bench_root: Path, name: str) -> None:
    """Record the set-up's first stage: ``generating`` when the benchmark is missing, else ``registering``.

    ``suctionboard up`` calls this before it prints the URL, so the first page already shows the
    set-up (never the ``none`` of a deployment without one, nor a previous run's final stage).
    """
    if (bench_root / "benchmark.json").is_file():
        write_status(data_dir, "registering", name, benchmark=name)
    else:
        write_status(data_dir, "generating", "starting", benchmark=name)


def run(args: argparse.Namespace) -> int:
    data_dir = Path(args.data_dir)
    token = os.environ["SUCTIONBOARD_SEED_TOKEN"]
    bench_root = Path(args.benchmark_root)
    name = args.benchmark
    try:
        write_first_stage(data_dir, bench_root, name)
        if not (bench_root / "benchmark.json").is_file():
            from evaluator.synth import generate

            print(f"generating the synthetic '{args.preset}' benchmark in {bench_root} (first run only) ...", flush=True)

            def gen_step(stage: str, done: int, total: int) -> None:
                write_status(data_dir, "generating", GENERATE_STAGES.get(stage, stage), done, total, benchmark=name)

            generate(bench_root, preset=args.preset, seed=args.seed, progress=False, on_step=gen_step)
            write_status(data_dir, "registering", name, benchmark=name)
        from server.bootstrap import bootstrap
        from server.settings import get_settings

        bootstrap(get_settings(), admin=None, benchmark=name, root=bench_root, migrate=False)  # no-op once registered
        marker = data_dir / f".seeded-{name}"
        if args.no_seed or marker.is_file():
            write_status(data_dir, "done", "ready", benchmark=name)
            return 0
        from evaluator.dataset import load_manifest

        cameras = list(load_manifest(bench_root).cameras)
        ids = seed_baselines(args.server, token, name, bench_root, cameras, data_dir / "baselines", workers=args.workers,
                             on_step=lambda d, t, what: write_status(data_dir, "baselines", what, d, t, benchmark=name))
        marker.write_text("ok\n")
        final = wait_evaluated(args.server, token, ids,
                               on_step=lambda d, t: write_status(data_dir, "evaluating", "", d, t, benchmark=name))
        bad = {sid: s for sid, s in final.items() if s != "finished"}
        write_status(data_dir, "done", f"{len(final) - len(bad)} baseline entries evaluated"
                     + (f", {len(bad)} did not finish: {bad}" if bad else ""), benchmark=name)
        print(f"demo ready: {len(final) - len(bad)} baseline entries on the leaderboard", flush=True)
        return 0
    except Exception as exc:  # noqa: BLE001 -- reported to the page and the log, then the process ends
        write_status(data_dir, "failed", f"{type(exc).__name__}: {exc}"[:500], benchmark=name)
        print(f"demo set-up failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m suctionboard.seeding", description=__doc__.splitlines()[0])
    p.add_argument("--data-dir", required=True)
    p.add_argument("--benchmark-root", required=True)
    p.add_argument("--benchmark", required=True)
    p.add_argument("--preset", default="mini")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--server", required=True, help="the running server's base URL")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--no-seed", action="store_true")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
