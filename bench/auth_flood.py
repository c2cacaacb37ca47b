"""Failed log-ins against ``suctionboard serve`` as shipped: the server's peak RSS growth, the RSS it
keeps afterwards, and leaderboard GET p50/max while 200 failed log-ins from 10 loopback addresses
(127.0.0.2-11, 20 each: the per-address limit) run, beside the same figures with no flood, measured
in the same run and on the same server. Then the same for 100 ``POST /auth/password`` from one token
(10 at a time), beside 100 ``GET /me`` of the same shape: a burst of cheap requests of any kind.

    python bench/auth_flood.py [--workers 1] [--logins-per-address 20] [--concurrency 2] [--json]

The last line with ``--json`` is one JSON object of every figure.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.fixtures.services import service_env  # noqa: E402 -- imported once the repository is on sys.path
from tests.security import auth_load as L  # noqa: E402 -- imported once the repository is on sys.path
from tests.security.stack import Meter, ServerProcess  # noqa: E402 -- imported once the repository is on sys.path

PASSWORD = "correct horse battery"


def populate(data_dir: Path) -> tuple[dict[str, object], str]:
    """A migrated SQLite database with a ``tiny`` benchmark and user alice (password + token)."""
    from server import accounts, db
    from server.db import session_scope
    from server.models import Benchmark, User
    from server.security import issue_token
    from server.settings import Settings

    values: dict[str, object] = {"data_dir": data_dir, "broker_url": "memory://", "leaderboard_cache_seconds": 0}
    data_dir.mkdir(parents=True, exist_ok=True)
    settings = Settings(**values)
    db.upgrade(settings.database_url)
    with session_scope(settings) as s:
        s.add(Benchmark(name="tiny", root=str(data_dir), manifest={"protocol": "suctionnet-v1"},
                        cameras=["realsense"], splits={"test_seen": [100]}, views_per_scene=1))
        alice = User(name="alice")
        s.add(alice)
        s.flush()
        accounts.set_password(s, alice, PASSWORD, settings)
        token = issue_token(s, alice, settings)
    db.dispose_engines()
    return values, token


def phase(server: ServerProcess, flood) -> dict[str, object]:  # type: ignore[no-untyped-def]
    pids = server.pids()
    meter = Meter({"server": server.pids})
    base = L.rss_mib(pids)
    meter.start()
    t0 = time.perf_counter()
    with L.Probe(server.url) as probe:
        codes = flood()
    seconds = time.perf_counter() - t0
    peak = meter.stop()["server"]
    return {**probe.summary(), "seconds": round(seconds, 2), "peak_growth_mib": peak,
            "kept_mib": L.settled_rss_growth(pids, base), "statuses": dict(sorted(codes.items()))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--addresses", type=int, default=10)
    ap.add_argument("--logins-per-address", type=int, default=20)
    ap.add_argument("--concurrency", type=int, default=2,
                    help="log-ins in flight per address (2 x 10 = 20: within the hashing queue, all hashed)")
    ap.add_argument("--password-changes", type=int, default=100)
    ap.add_argument("--quiet-seconds", type=float, default=3.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="sb-auth-flood-") as tmp:
        values, token = populate(Path(tmp) / "var")
        server = ServerProcess(service_env(values), Path(tmp) / "server.log", workers=args.workers)
        try:
            # warm-up from an address the floods do not use: dummy hash, one log-in, one render
            L.login(server.url, "alice", PASSWORD, source="127.0.0.200")
            L.failed_logins(server.url, ["127.0.0.200"], 2, tag="warm")
            quiet = phase(server, lambda: (time.sleep(args.quiet_seconds), L.Counter())[1])
            logins = phase(server, lambda: L.failed_logins(server.url, L.loopback(args.addresses),
                                                           args.logins_per_address, concurrency=args.concurrency,
                                                           tag="bench"))
            gets = phase(server, lambda: L.authenticated_gets(server.url, token, args.password_changes))
            changes = phase(server, lambda: L.password_changes(server.url, token, args.password_changes, PASSWORD))
        finally:
            server.stop()
    n = args.addresses * args.logins_per_address
    print(f"auth flood, suctionboard serve --workers {args.workers}")
    print(f"{'phase':34s} {'p50 ms':>8s} {'max ms':>8s} {'x p50':>6s} {'peak MiB':>9s} {'kept MiB':>9s}  statuses")
    for name, fig in ((f"no flood ({args.quiet_seconds:g} s)", quiet),
                      (f"{n} failed log-ins, {args.addresses} addresses", logins),
                      (f"{args.password_changes} GET /me, 1 token (reference)", gets),
                      (f"{args.password_changes} password changes, 1 token", changes)):
        ratio = fig["p50_ms"] / quiet["p50_ms"] if quiet["p50_ms"] else float("nan")  # type: ignore[operator]
        print(f"{name:34s} {fig['p50_ms']:8.1f} {fig['max_ms']:8.1f} {ratio:6.2f} {fig['peak_growth_mib']:9.1f} "
              f"{fig['kept_mib']:9.1f}  {fig['statuses']}")
    if args.json:
        print(json.dumps({"bench": "auth_flood", "workers": args.workers, "quiet": quiet, "logins": logins, "gets": gets,
                          "password_changes": changes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
