"""Submission client subcommands against a running server: ``submit``, ``status``,
``leaderboard`` and ``pack``. Each prints a readable table, or JSON with ``--json``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from evaluator import protocol as P
from evaluator.jsonsafe import nan_for_null

API = "/api/v1"


class ClientError(RuntimeError):
    """The server answered with an error (``status`` is the HTTP status)."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


def _client(server: str, token: str | None):
    import httpx

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=server.rstrip("/"), headers=headers, timeout=httpx.Timeout(60.0, read=600.0))


#: HTTP answers worth asking again (a proxy or the server restarting); never used for the upload
#: POST, whose 503 means "stored but failed" and is final
RETRY_STATUSES = (502, 503, 504)
RETRY_FIRST_S = 0.5
RETRY_MAX_S = 10.0


def _transport_error(exc: BaseException) -> bool:
    import httpx

    return isinstance(exc, httpx.TransportError)


def with_retries(call, retry_for: float, *, what: str, retry_statuses: tuple[int, ...] = RETRY_STATUSES,
                 sleep=time.sleep):
    """``call()`` -> response, asked again on network errors (and ``retry_statuses``) with
    backoff 0.5 s doubling to 10 s, for up to ``retry_for`` seconds; then the last error is raised
    (or the last response returned)."""
    deadline = time.monotonic() + retry_for
    delay = RETRY_FIRST_S
    while True:
        try:
            resp = call()
        except Exception as exc:  # only network errors are retried
            if not _transport_error(exc) or time.monotonic() + delay > deadline:
                raise
            print(f"warning: {what}: {type(exc).__name__}: {exc}; retrying in {delay:.1f} s", file=sys.stderr)
        else:
            if resp.status_code not in retry_statuses or time.monotonic() + delay > deadline:
                return resp
            print(f"warning: {what}: HTTP {resp.status_code}; retrying in {delay:.1f} s", file=sys.stderr)
        sleep(delay)
        delay = min(delay * 2, RETRY_MAX_S)


def _check(resp) -> dict:
    if resp.status_code >= 400:
        try:
            detail = resp.json().get("detail")
        except ValueError:
            detail = resp.text
        raise ClientError(f"HTTP {resp.status_code}: {detail}", resp.status_code)
    return resp.json()


class _ProgressFile:
    """A file object whose reads advance a progress bar (httpx streams multipart from it)."""

    def __init__(self, path: Path, bar) -> None:
        self._fh = open(path, "rb")
        self._bar = bar

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        if self._bar is not None:
            self._bar.update(len(data))
        return data

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> _ProgressFile:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def _archive_of(dump: Path, camera: str, quiet: bool = False, max_rows: int = P.DEFAULT_MAX_ROWS) -> tuple[Path, bool]:
    """The dump as an archive: a folder is packed (the ground-truth-free NMS step applied, then
    zipped, :mod:`suctionboard.pack`, each view read with the server's ``max_rows``) into a
    temporary file; (path, is_temporary). A file must be an archive the server accepts."""
    if dump.is_file():
        from evaluator.submission import ARCHIVE_KINDS, archive_kind

        if archive_kind(dump) is None:
            raise ClientError(f"{dump.name}: not a {', '.join(ARCHIVE_KINDS)} archive (by its content); "
                              "the server accepts only those (or give the dump folder)")
        return dump, False
    from .pack import pack_submission

    if not quiet:
        print("packing the dump before upload: applying the ground-truth-free NMS step (scores are "
              "unchanged, see 'suctionboard pack') and zipping ...", file=sys.stderr)
    fd, name = tempfile.mkstemp(suffix=".zip", prefix="suctionboard-")
    os.close(fd)
    pack_submission(dump, name, camera=camera, max_rows=max_rows)
    return Path(name), True


def benchmark_info(client, benchmark: str) -> dict:
    """``GET /benchmarks/{name}``: cameras, splits, views per scene and the server's ``max_rows``."""
    return _check(client.get(f"{API}/benchmarks/{benchmark}"))


def server_max_rows(info: dict) -> int:
    """The server's row limit per view from :func:`benchmark_info` (the protocol's default from a
    server too old to say)."""
    return int(info.get("max_rows") or P.DEFAULT_MAX_ROWS)


def _scene_views(client, benchmark: str, camera: str, info: dict | None = None) -> tuple[dict[int, int], object]:
    from evaluator.dataset import Manifest

    info = info if info is not None else benchmark_info(client, benchmark)
    views = int(info.get("views_per_scene") or P.OFFICIAL_VIEWS)
    splits = info.get("splits") or {}
    manifest = Manifest(name=info.get("name", benchmark), splits={k: list(v) for k, v in splits.items()},
                        views_per_scene=views)
    if camera not in info.get("cameras", P.CAMERAS):
        raise ClientError(f"benchmark {benchmark} has no camera {camera!r} (has {', '.join(info.get('cameras', []))})")
    return {s: views for ids in splits.values() for s in ids}, manifest


def print_results(sub: dict) -> None:
    splits = (sub.get("results") or {}).get("splits") or {}
    if not splits:
        return
    names = P.PAPER_METRICS
    print(f"{'split':<14}" + "".join(f"{n:>13}" for n in names))
    for split, r in splits.items():
        m = r.get("metrics") or {}
        print(f"{split:<14}" + "".join(f"{100 * nan_for_null(m.get(n)):>13.2f}" for n in names))


def cmd_submit(args: argparse.Namespace) -> int:
    from evaluator.validate import validate_submission

    dump = Path(args.dump)
    quiet = args.json or args.quiet
    with _client(args.server, args.token) as c:
        info = benchmark_info(c, args.benchmark)
        max_rows = server_max_rows(info)  # the server's limit, not a constant of ours
        scenes, manifest = _scene_views(c, args.benchmark, args.camera, info)
        report = validate_submission(dump, camera=args.camera, scenes=scenes, manifest=manifest, max_rows=max_rows)
        if not report.ok:
            print(report.format_text(), file=sys.stderr)
            print("error: the submission is invalid; nothing was uploaded", file=sys.stderr)
            return 1
        archive, temporary = _archive_of(dump, args.camera, quiet, max_rows)
        try:
            size = archive.stat().st_size
            bar = None
            if not quiet:
                from tqdm import tqdm

                bar = tqdm(total=size, unit="B", unit_scale=True, desc="uploading")
            fields = {"benchmark": args.benchmark, "camera": args.camera, "method_name": args.method,
                      "description": args.description or "", "is_public": "false" if args.private else "true"}
            if args.paper:
                fields["paper_url"] = args.paper
            if args.code:
                fields["code_url"] = args.code
            try:
                created = upload_archive(c, archive, fields, retry_for=args.retry_for, bar=bar)
            finally:
                if bar is not None:
                    bar.close()
        finally:
            if temporary:
                archive.unlink(missing_ok=True)
        sid = created["id"]
        if not quiet:
            print(f"submission {sid}: {created.get('message', created.get('status'))}")
        if not args.wait:
            print(json.dumps(created) if args.json else f"status: {args.server.rstrip('/')}{API}/submissions/{sid}")
            return 0
        sub = _wait(c, sid, quiet=quiet, timeout=args.timeout, retry_for=args.retry_for)
    if args.json:
        print(json.dumps(sub, indent=1))
    else:
        print(f"submission {sid}: {sub['status']}" + (f" — {sub.get('status_reason')}" if sub.get("status_reason") else ""))
        print_results(sub)
    return 0 if sub["status"] == "finished" else 1


def upload_archive(c, archive: Path, fields: dict[str, str], *, retry_for: float, bar=None) -> dict:
    """POST ``archive`` with the form ``fields`` to ``/submissions`` through the client ``c``; the
    created submission's JSON. Network errors are retried with backoff for ``retry_for`` seconds
    (a fresh stream per try: the server may have died mid-upload); an error answer raises
    :class:`ClientError` with its status. ``bar``: an optional tqdm bar fed as bytes are sent.
    The part's content type follows the archive's detected type (:func:`evaluator.submission.archive_kind`)."""
    from evaluator.submission import ARCHIVE_KINDS, archive_kind

    kind = archive_kind(archive)
    content_type = ARCHIVE_KINDS[kind][1] if kind is not None else "application/octet-stream"
    tries = []

    def post():
        if bar is not None:
            bar.reset()
        tries.append(1)
        with _ProgressFile(archive, bar) as fh:
            return c.post(f"{API}/submissions", data=fields, files={"file": (archive.name, fh, content_type)})

    resp = with_retries(post, retry_for, what="upload", retry_statuses=())
    return _created_or_earlier_try(resp, retried=len(tries) > 1)


def _created_or_earlier_try(resp, *, retried: bool) -> dict:
    """The upload's answer. After a retry, a 409 naming the identical archive means an earlier try
    reached the server before the connection broke: that submission is the one to follow."""
    import re

    if retried and resp.status_code == 409:
        try:
            detail = str(resp.json().get("detail", ""))
        except ValueError:
            detail = ""
        found = re.search(r"already submitted as submission (\d+)", detail)
        if found:
            return {"id": int(found.group(1)), "status": "uploaded",
                    "message": f"an earlier try of this upload was stored as submission {found.group(1)}"}
    return _check(resp)


def _get(c, url: str, retry_for: float) -> dict:
    """GET ``url`` as JSON, riding out network blips and restarts for up to ``retry_for`` s."""
    return _check(with_retries(lambda: c.get(url), retry_for, what=f"GET {url}"))


def _wait(c, sid: int, *, quiet: bool, timeout: float, retry_for: float = 120.0) -> dict:
    bar = None
    deadline = time.monotonic() + timeout
    try:
        while True:
            sub = _get(c, f"{API}/submissions/{sid}", retry_for)
            prog = sub.get("progress") or {}
            if not quiet:
                if bar is None and prog.get("total"):
                    from tqdm import tqdm

                    bar = tqdm(total=prog["total"], unit="scene", desc="evaluating")
                if bar is not None:
                    bar.n = prog.get("done", 0)
                    bar.set_postfix_str(sub["status"])
                    bar.refresh()
            if sub["status"] in ("finished", "failed", "cancelled"):
                return sub
            if time.monotonic() > deadline:
                raise ClientError(f"submission {sid} still {sub['status']} after {timeout:.0f} s")
            time.sleep(1.0)
    finally:
        if bar is not None:
            bar.close()


def cmd_status(args: argparse.Namespace) -> int:
    with _client(args.server, args.token) as c:
        sub = _get(c, f"{API}/submissions/{args.id}", args.retry_for)
    if args.json:
        print(json.dumps(sub, indent=1))
        return 0
    prog = sub.get("progress") or {}
    print(f"submission {sub['id']} ({sub.get('method_name')}) on {sub.get('benchmark')}/{sub.get('camera')}: "
          f"{sub['status']} {prog.get('done', 0)}/{prog.get('total', 0)} scenes")
    if sub.get("status_reason"):
        print(f"reason: {sub['status_reason']}")
    print_results(sub)
    return 1 if sub["status"] == "failed" else 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    params = {"camera": args.camera, "split": args.split, "sort": args.sort}
    with _client(args.server, args.token) as c:
        board = _check(c.get(f"{API}/leaderboards/{args.benchmark}", params=params))
    if args.json:
        print(json.dumps(board, indent=1))
        return 0
    rows = board.get("rows", []) if isinstance(board, dict) else board
    split = args.split
    names = P.PAPER_METRICS
    print(f"{'#':>3} {'method':<28}" + "".join(f"{n:>13}" for n in names))
    for r in rows:
        m = (r.get("splits") or {}).get(split) or {}
        vals = "".join(f"{100 * nan_for_null((m.get(n) or {}).get('value')):>13.2f}" for n in names)
        flag = " (baseline)" if r.get("is_baseline") else ""
        print(f"{r.get('rank', ''):>3} {(r.get('method_name', '') + flag)[:28]:<28}{vals}")
    return 0


def cmd_pack(args: argparse.Namespace) -> int:
    from evaluator.validate import validate_submission
    from evaluator.dataset import load_manifest

    from .pack import pack_submission

    bar = None
    if not (args.quiet or args.json):
        from tqdm import tqdm

        bar = tqdm(unit="file", desc="packing")

    def on_file(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.update(1)

    max_rows = args.max_rows
    if args.server:  # the server's limit for this benchmark, as submit uses
        with _client(args.server, None) as c:  # public endpoint: no token
            max_rows = server_max_rows(benchmark_info(c, args.benchmark))
    figures = pack_submission(args.dump, args.out, camera=args.camera, on_file=on_file, max_rows=max_rows)
    if bar is not None:
        bar.close()
    if args.root:
        manifest = load_manifest(args.root)
        cams = [args.camera] if args.camera else list(manifest.cameras)
        for cam in cams:
            report = validate_submission(args.out, camera=cam, scenes={s: manifest.views_per_scene
                                                                        for s in manifest.test_scenes()},
                                         manifest=manifest, max_rows=max_rows)
            if not report.ok:
                print(report.format_text(), file=sys.stderr)
                return 1
    ratio = figures["bytes_out"] / max(figures["bytes_in"], 1)
    if args.json:
        print(json.dumps({"out": str(args.out), **figures, "ratio": ratio}))
        return 0
    print(f"packed {figures['files']} views: rows {figures['rows_in']} -> {figures['rows_out']}, "
          f"bytes {figures['bytes_in']} -> {figures['bytes_out']} ({100 * ratio:.1f} %) into {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    def server_args(p: argparse.ArgumentParser, token_required: bool = False) -> None:
        p.add_argument("--server", default=os.environ.get("SUCTIONBOARD_SERVER", "http://127.0.0.1:8000"))
        p.add_argument("--token", default=os.environ.get("SUCTIONBOARD_TOKEN"), required=False)
        p.add_argument("--json", action="store_true", help="machine-readable output")
        p.add_argument("--retry-for", type=float, default=120.0, metavar="SECONDS",
                       help="keep retrying network errors (and 502/503/504 on reads) with backoff this long")

    p = sub.add_parser("submit", help="validate locally, upload a submission, optionally wait for its scores")
    server_args(p)
    p.add_argument("--benchmark", required=True)
    p.add_argument("--camera", required=True, choices=P.CAMERAS)
    p.add_argument("--dump", required=True, help="dump folder or archive")
    p.add_argument("--method", required=True, help="method name shown on the leaderboard")
    p.add_argument("--description", default="")
    p.add_argument("--paper", default=None, help="paper URL")
    p.add_argument("--code", default=None, help="code URL")
    p.add_argument("--private", action="store_true", help="keep it off the public leaderboard")
    p.add_argument("--wait", action="store_true", help="wait for the evaluation and print the results")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait with --wait")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_guard(cmd_submit))

    p = sub.add_parser("status", help="a submission's status, progress and results")
    server_args(p)
    p.add_argument("id", type=int)
    p.set_defaults(func=_guard(cmd_status))

    p = sub.add_parser("leaderboard", help="print a leaderboard")
    server_args(p)
    p.add_argument("--benchmark", required=True)
    p.add_argument("--camera", default=None, choices=P.CAMERAS)
    p.add_argument("--split", default="all", choices=("all",) + P.TEST_SPLITS)
    p.add_argument("--sort", default="AP")
    p.set_defaults(func=_guard(cmd_leaderboard))

    p = sub.add_parser("pack", help="apply the ground-truth-free NMS step and zip a dump (smaller upload)")
    p.add_argument("--dump", required=True)
    p.add_argument("--out", required=True, help="FILE.zip")
    p.add_argument("--camera", default=None, choices=P.CAMERAS, help="only this camera's views")
    p.add_argument("--root", default=None, help="dataset (manifest) to validate the packed result against")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object (implies --quiet)")
    p.add_argument("--max-rows", type=int, default=P.DEFAULT_MAX_ROWS,
                   help="row limit per view file (default: the protocol's; with --server: the server's)")
    p.add_argument("--server", default=None, help="take --max-rows from this server's benchmark (needs --benchmark)")
    p.add_argument("--benchmark", default=None, help="the benchmark whose limit --server gives")
    p.set_defaults(func=_pack_args_checked)


def _pack_args_checked(args: argparse.Namespace) -> int:
    if args.server and not args.benchmark:
        print("error: pack --server needs --benchmark (whose row limit to use)", file=sys.stderr)
        return 2
    if args.server:
        return _guard(cmd_pack)(args)
    return cmd_pack(args)


def _guard(fn):
    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except ClientError as exc:  # the server refused: invalid input or a failed request
            print(f"error: {exc}", file=sys.stderr)
            return 1
        except Exception as exc:  # network errors: say so plainly
            import httpx

            if isinstance(exc, httpx.HTTPError):
                print(f"error: cannot reach {args.server}: {exc}", file=sys.stderr)
                return 3
            raise
    return run
