"""Service throughput: one camera's full submission uploaded and scored through server + workers.

For each worker count N (default 1 and 2) this starts, in a fresh temp dir: a ``redis-server``, a
migrated SQLite database, ``suctionboard serve`` (uvicorn) and N ``suctionboard worker
--concurrency 1`` processes; registers the benchmark, uploads the Normal-STD baseline of the
synthetic dataset over HTTP and waits until the submission is finished. It prints the wall time
(upload start -> finished), views/s, scenes/s and the speed-up of 2 worker processes over 1, and
checks that every run gives identical metrics (with ``--check``, also identical to
``evaluator.evaluate.evaluate`` on the same files).

    python bench/service_throughput.py                     # standard preset (90 test scenes)
    python bench/service_throughput.py --preset mini       # 9 test scenes, quick
    python bench/service_throughput.py --preset full       # real size: 90 scenes x 256 views, eval-only
    python bench/service_throughput.py --data DIR          # an existing dataset folder

The ``full`` preset is generated ``--eval-only`` (no images), so its submission comes from the
``surface-noise`` generator (1,024 rows per view, ~0.66 GB for one camera); other presets use the
Normal-STD baseline (``--baseline`` picks another). The worker processes' peak RSS (the main
process and its pool children, sampled) is reported, and the last line printed is one JSON object:
``{"views", "seconds", "views_per_s", "identical", "worker_peak_rss_mib", ...}`` for the last run
(``identical``: the service's metrics equal ``evaluator.evaluate.evaluate`` on the same files;
``null`` without ``--check``).

Datasets and baseline submissions are cached under ``--cache`` (default
``/tmp/suctionboard-bench``) keyed by preset and seed. The benchmark is registered with
``admin add-benchmark --build-index`` (the scorer's on-disk index cache, :mod:`evaluator.index_cache`,
built before the timed part; ``SUCTIONBOARD_INDEX_CACHE`` picks its folder, e.g. for a read-only
dataset); ``--no-build-index`` leaves it to the first scoring, inside the timed part.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from tests.fixtures.services import RedisServer, free_port, service_env, start_worker, wait_for  # noqa: E402 -- imported once the repository is on sys.path


def _cli(env: dict[str, str], *args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "suctionboard.cli", *args], env=env, cwd=REPO_ROOT,
                         check=True, capture_output=True, text=True)
    return out.stdout


def ensure_dataset(preset: str, seed: int, cache: Path, data: Path | None, progress: bool,
                   camera: str, full: bool, eval_only: bool = False) -> Path:
    """The dataset folder: ``data``, or the preset generated once into the cache. Unless ``full``,
    only what the service scores is generated — the preset's TEST scenes for ``camera`` (same
    scenes, views, image size and clutter; no train scenes, no second camera)."""
    if data is not None:
        return data
    import dataclasses

    from evaluator.synth import generate
    from evaluator.synth.presets import get_preset

    cfg = get_preset(preset)
    if not full:
        cfg = dataclasses.replace(cfg, splits={k: v for k, v in cfg.splits.items() if k != "train"},
                                  cameras=(camera,))
    out = cache / ((f"synth-{preset}-seed{seed}" if full else f"synth-{preset}-{camera}-test-seed{seed}")
                   + ("-eval-only" if eval_only else ""))
    if not (out / "benchmark.json").is_file():
        print(f"generating the {preset!r} synthetic dataset into {out} (once) ...", flush=True)
        t0 = time.perf_counter()
        generate(out, preset=cfg, seed=seed, progress=progress, eval_only=eval_only)
        print(f"  generated in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def ensure_submission(dataset: Path, camera: str, cache: Path, progress: bool, baseline: str = "normal-std") -> Path:
    folder = cache / f"sub-{dataset.name}-{baseline}-{camera}"
    archive = folder.with_suffix(".zip")
    if archive.is_file():
        return archive
    from evaluator.baselines import run_baseline

    print(f"writing the {baseline} submission into {folder} (once) ...", flush=True)
    t0 = time.perf_counter()
    run_baseline(baseline, data=dataset, camera=camera, out=folder, workers=2, progress=progress)
    print(f"  written in {time.perf_counter() - t0:.0f} s", flush=True)
    tmp = archive.with_suffix(".zip.part")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
        for path in sorted(folder.rglob("*.npz")):
            zf.write(path, path.relative_to(folder).as_posix())
    tmp.replace(archive)
    return archive


def _tree_pids(pid: int) -> list[int]:
    """``pid`` and all its descendants (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo.extend(int(c) for c in f.read().split())
        except OSError:
            pass
    return out


def _rss_kib(pid: int, field: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class PeakRSS:
    """Samples the largest resident set of any process in some process trees (MiB), every 0.2 s;
    each process's own high-water mark (VmHWM) is read, so short peaks between samples count."""

    def __init__(self, pids: list[int]) -> None:
        self.pids, self.peak_kib, self._stop = pids, 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            for root in self.pids:
                for p in _tree_pids(root):
                    self.peak_kib = max(self.peak_kib, _rss_kib(p, "VmHWM"))
            self._stop.wait(0.2)

    def __enter__(self) -> PeakRSS:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    @property
    def mib(self) -> float:
        return self.peak_kib / 1024


def _phases(body: dict[str, Any]) -> dict[str, float | None]:
    """Seconds of the validation (validating -> queued) and scoring (queued -> finished) phases,
    from the submission's timestamps."""
    import datetime as dt

    def at(key: str) -> dt.datetime | None:
        v = body.get(key)
        return dt.datetime.fromisoformat(v.replace("Z", "+00:00")) if v else None

    validating, queued, finished = at("validating_at"), at("queued_at"), at("finished_at")
    return {"validation_s": (queued - validating).total_seconds() if validating and queued else None,
            "scoring_s": (finished - queued).total_seconds() if queued and finished else None}


def run_once(n_workers: int, dataset: Path, archive: Path, camera: str, timeout: float,
             keep: bool, build_index: bool = True) -> dict[str, Any]:
    """Server + ``n_workers`` worker processes in a fresh temp dir; returns timings and the summary."""
    import httpx

    base = Path(tempfile.mkdtemp(prefix=f"sb-bench-{n_workers}w-"))
    redis = RedisServer(base, free_port())
    redis.start()
    port = free_port()
    settings = {"data_dir": base / "var", "broker_url": redis.url(0)}
    env = service_env(settings)
    workers = []
    server = None
    try:
        _cli(env, "db", "upgrade")
        token = _cli(env, "admin", "create-user", "bench").strip().splitlines()[-1].strip()
        t_add = time.perf_counter()
        _cli(env, "admin", "add-benchmark", "--name", "bench", "--root", str(dataset),
             *(["--build-index"] if build_index else []))
        add_s = time.perf_counter() - t_add
        server_log = open(base / "server.log", "wb")
        server = subprocess.Popen([sys.executable, "-m", "suctionboard.cli", "serve", "--port", str(port),
                                   "--no-upgrade"], env=env, cwd=REPO_ROOT, stdout=server_log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
        url = f"http://127.0.0.1:{port}"
        wait_for(lambda: httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200, 60, 0.2, "the server")
        for i in range(n_workers):
            workers.append(start_worker(env, base / f"worker-{i}.log", concurrency=1, beat=(i == 0)))
        headers = {"Authorization": f"Bearer {token}"}
        meter = PeakRSS([w.proc.pid for w in workers])
        server_meter = PeakRSS([server.pid])
        with meter, server_meter:
            t0 = time.perf_counter()
            with open(archive, "rb") as fh:
                r = httpx.post(f"{url}/api/v1/submissions", headers=headers, timeout=1800,
                               files={"file": (archive.name, fh, "application/zip")},
                               data={"benchmark": "bench", "camera": camera, "method_name": "bench"})
            r.raise_for_status()
            sid = r.json()["id"]
            t_uploaded = time.perf_counter()

            def done() -> dict[str, Any] | None:
                body = httpx.get(f"{url}/api/v1/submissions/{sid}", headers=headers, timeout=10).json()
                return body if body["status"] in ("finished", "failed", "cancelled") else None

            body = wait_for(done, timeout, 0.5, f"submission {sid} to finish")
            wall = time.perf_counter() - t0
        if body["status"] != "finished":
            raise SystemExit(f"submission ended {body['status']}: {body.get('status_reason')}")
        n_scenes = int(body["progress"]["total"])
        phases = _phases(body)
        views = n_scenes * int(json.loads((dataset / "benchmark.json").read_text())["views_per_scene"])
        return {"workers": n_workers, "wall_s": wall, "upload_s": t_uploaded - t0, "scenes": n_scenes,
                "views": views, "views_per_s": views / wall, "scenes_per_s": n_scenes / wall,
                "worker_peak_rss_mib": meter.mib, "server_peak_rss_mib": server_meter.mib, "add_benchmark_s": add_s,
                "overall": body["results"]["splits"]["all"]["metrics"], "dir": str(base), **phases}
    finally:
        for w in workers:
            w.kill()
        if server is not None:
            server.terminate()
            server.wait(timeout=20)
        redis.stop()
        if not keep:
            shutil.rmtree(base, ignore_errors=True)


def _secs(v: float | None) -> str:
    return "?" if v is None else f"{v:.1f} s"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="standard", help="synthetic preset (default standard)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data", type=Path, default=None, help="use this dataset folder instead of generating one")
    p.add_argument("--camera", default="realsense")
    p.add_argument("--workers", default="1,2", help="comma-separated worker-process counts (default 1,2)")
    p.add_argument("--cache", type=Path, default=Path(os.environ.get("SUCTIONBOARD_BENCH_CACHE", "/tmp/suctionboard-bench")))
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait per run")
    p.add_argument("--keep", action="store_true", help="keep each run's temp dir (logs, database)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--full-dataset", action="store_true",
                   help="generate the whole preset (train scenes, both cameras), not only the scored test scenes")
    p.add_argument("--check", action="store_true", help="also compare with evaluator.evaluate.evaluate (offline)")
    p.add_argument("--eval-only", action="store_true",
                   help="generate the dataset without images (default for --preset full)")
    p.add_argument("--baseline", default=None,
                   help="the submission's generator (default normal-std; surface-noise for eval-only datasets)")
    p.add_argument("--no-build-index", action="store_true",
                   help="register the benchmark without building the index cache (the first scoring builds it; "
                        "timed). Default: add-benchmark --build-index, untimed (an already built cache is reused)")
    args = p.parse_args(argv)

    args.cache.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    eval_only = args.eval_only or args.preset == "full"
    dataset = ensure_dataset(args.preset, args.seed, args.cache, args.data, progress, args.camera, args.full_dataset,
                             eval_only=eval_only)
    if args.baseline is None:
        lean = json.loads((dataset / "benchmark.json").read_text()).get("extra", {}).get("eval_only", False)
        args.baseline = "surface-noise" if lean else "normal-std"
    archive = ensure_submission(dataset, args.camera, args.cache, progress, args.baseline)
    print(f"dataset {dataset}\nsubmission {archive} ({archive.stat().st_size / 1e6:.1f} MB)\n", flush=True)
    runs = []
    for n in [int(x) for x in args.workers.split(",") if x.strip()]:
        r = run_once(n, dataset, archive, args.camera, args.timeout, args.keep, not args.no_build_index)
        runs.append(r)
        print(f"{n} worker process(es): wall {r['wall_s']:.1f} s (upload {r['upload_s']:.1f} s; add-benchmark "
              f"{r['add_benchmark_s']:.1f} s before, untimed), "
              f"{r['views']} views, {r['scenes']} scenes -> {r['views_per_s']:.2f} views/s, "
              f"{r['scenes_per_s']:.3f} scenes/s, AP {r['overall']['AP']:.6f}; validation "
              f"{_secs(r['validation_s'])}, queued -> finished {_secs(r['scoring_s'])}; peak RSS worker "
              f"{r['worker_peak_rss_mib']:.0f} MiB, server {r['server_peak_rss_mib']:.0f} MiB", flush=True)
    aps = {json.dumps(r["overall"], sort_keys=True) for r in runs}
    if len(aps) != 1:
        print("ERROR: runs disagree on the metrics", file=sys.stderr)
        return 1
    identical = None
    if args.check:
        from evaluator.evaluate import evaluate

        folder = archive.with_suffix("")
        t0 = time.perf_counter()
        ev = evaluate(dataset, folder, args.camera, workers=2, progress=progress, n_boot=10)
        offline_s = time.perf_counter() - t0
        offline = ev.results.splits["all"].metrics
        diff = max(abs(offline[k] - runs[0]["overall"][k]) for k in offline)
        identical = diff == 0.0
        print(f"offline evaluate() (2 processes, same machine): {offline_s:.1f} s, AP {offline['AP']:.6f}; "
              f"max |difference| {diff:.3g}")
        if diff > 1e-12:
            print("ERROR: the service disagrees with evaluate()", file=sys.stderr)
            return 1
    by_n = {r["workers"]: r for r in runs}
    if 1 in by_n and 2 in by_n:
        print(f"speed-up of 2 worker processes over 1: {by_n[1]['wall_s'] / by_n[2]['wall_s']:.2f}x")
    last = runs[-1]
    print(json.dumps({"views": last["views"], "seconds": round(last["wall_s"], 2),
                      "views_per_s": round(last["views_per_s"], 1), "identical": identical,
                      "worker_peak_rss_mib": round(last["worker_peak_rss_mib"], 1),
                      "server_peak_rss_mib": round(last["server_peak_rss_mib"], 1),
                      "workers": last["workers"], "upload_s": round(last["upload_s"], 2),
                      "validation_s": last["validation_s"], "scoring_s": last["scoring_s"],
                      "archive_mb": round(archive.stat().st_size / 1e6, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
