"""Upload throughput and server memory for a large archive (default 700 MB) over real HTTP.

Starts ``suctionboard serve`` (1 uvicorn worker) on a throw-away SQLite data dir, builds a tar
archive of incompressible members, streams it as multipart/form-data with httpx and samples the
server's RSS every 20 ms. Prints MB/s, RSS before / peak / after (MiB). Not a timed test.

    python bench/upload_throughput.py [--mb 700] [--raw]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from suctionboard.launcher import free_port  # noqa: E402 -- imported once the repository is on sys.path




def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def make_archive(path: Path, megabytes: int) -> None:
    """A tar of incompressible 7 MB members named like a submission (content is random bytes)."""
    member = 7 * 1000 * 1000
    n = max(1, megabytes * 1000 * 1000 // member)
    block = os.urandom(member)
    with tarfile.open(path, "w") as tf:
        for i in range(n):
            ti = tarfile.TarInfo(f"test_seen/scene_{100 + i // 256:04d}/realsense/suction/{i % 256:04d}.npz")
            ti.size = member
            import io

            tf.addfile(ti, io.BytesIO(block[i % 7:] + block[: i % 7]))


def setup(data_dir: Path) -> tuple[dict[str, str], str]:
    from server import db
    from server.db import session_scope
    from server.models import Benchmark, User
    from server.security import issue_token
    from server.settings import Settings

    settings = Settings(data_dir=data_dir, broker_url="memory://", max_upload_bytes=4 * 1024**3,
                        max_archive_members=300_000)
    db.upgrade(settings.database_url)
    with session_scope(settings) as s:
        u = User(name="bench", is_admin=True)
        s.add(u)
        s.flush()
        token = issue_token(s, u, settings)
        s.add(Benchmark(name="bench", root=str(data_dir), manifest={"protocol": "suctionnet-v1"}, gt_sha256=None,
                        cameras=["realsense"], splits={"test_seen": list(range(100, 130))}, views_per_scene=256))
    env = {**os.environ, "SUCTIONBOARD_DATA_DIR": str(data_dir), "SUCTIONBOARD_BROKER_URL": "memory://",
           "SUCTIONBOARD_MAX_UPLOAD_BYTES": str(4 * 1024**3), "PYTHONPATH": str(REPO)}
    return env, token


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=int, default=700, help="archive size in MB (1e6 bytes)")
    ap.add_argument("--raw", action="store_true", help="send the raw archive body instead of multipart")
    args = ap.parse_args()
    import httpx

    with tempfile.TemporaryDirectory(prefix="sb-upload-bench-") as tmp:
        tmpd = Path(tmp)
        archive = tmpd / "submission.tar"
        t0 = time.perf_counter()
        make_archive(archive, args.mb)
        size = archive.stat().st_size
        print(f"archive: {size / 1e6:.0f} MB built in {time.perf_counter() - t0:.1f} s")
        env, token = setup(tmpd / "var")
        port = free_port()
        proc = subprocess.Popen([sys.executable, "-m", "suctionboard.cli", "serve", "--port", str(port), "--no-upgrade"],
                                env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            base = f"http://127.0.0.1:{port}"
            for _ in range(200):
                try:
                    if httpx.get(base + "/api/v1/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            idle = rss_mib(proc.pid)
            samples: list[float] = []
            stop = threading.Event()

            def sample() -> None:
                while not stop.is_set():
                    samples.append(rss_mib(proc.pid))
                    time.sleep(0.02)

            th = threading.Thread(target=sample, daemon=True)
            th.start()
            headers = {"Authorization": f"Bearer {token}"}
            t0 = time.perf_counter()
            with open(archive, "rb") as fh:
                if args.raw:
                    def chunks():  # type: ignore[no-untyped-def]
                        while block := fh.read(1 << 20):
                            yield block

                    r = httpx.post(base + "/api/v1/submissions",
                                   params={"benchmark": "bench", "camera": "realsense", "method_name": "big"},
                                   headers={**headers, "Content-Type": "application/x-tar"}, content=chunks(),
                                   timeout=600)
                else:
                    r = httpx.post(base + "/api/v1/submissions", headers=headers, timeout=600,
                                   data={"benchmark": "bench", "camera": "realsense", "method_name": "big"},
                                   files={"file": ("submission.tar", fh, "application/x-tar")})
            dt = time.perf_counter() - t0
            stop.set()
            th.join()
            after = rss_mib(proc.pid)
            print(f"response: {r.status_code} {r.text[:200]}")
            print(f"upload ({'raw body' if args.raw else 'multipart'}): {size / 1e6:.0f} MB in {dt:.2f} s = "
                  f"{size / 1e6 / dt:.0f} MB/s (incl. sha256, fsync, archive checks)")
            print(f"server RSS: idle {idle:.0f} MiB, peak during upload {max(samples, default=idle):.0f} MiB, "
                  f"after {after:.0f} MiB (growth {max(samples, default=idle) - idle:+.0f} MiB)")
            return 0 if r.status_code == 202 else 1
        finally:
            proc.terminate()
            proc.wait(timeout=20)


if __name__ == "__main__":
    sys.exit(main())
