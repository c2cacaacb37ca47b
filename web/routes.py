"""HTML page routes and the 3-D view JSON endpoint of the SuctionBoard web interface.

Pages are thin Jinja2 shells; their data comes from the JSON API (``/api/v1``) through ``fetch()``
in ``static/js``. The one endpoint the API lacks is the 3-D view data
(``GET /web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}``): rate-limited, finished
submissions only, rows through the evaluator's header and content checks, outcomes read from the
worker's cache (``server.view_cache``), never computed in the request.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse
from fastapi.templating import Jinja2Templates

from evaluator.protocol import DEFAULT_MAX_ROWS, PAPER_METRICS, THRESHOLDS
from server.leaderboard import RULE as LEADERBOARD_RULE, SORT_FIELDS as LEADERBOARD_SORTS
from web.access import TRAIN_SPLIT, may_inspect_scene, split_of
from web.constants import page_constants
from web.lookup import WebLookup, get_lookup, request_viewer
from server.api.deps import get_rate_limits
from server.security import client_address
from web.redirects import safe_next
from server.queue import VIEW_TASK
from server.view_cache import OutcomeKey, claim_pending, read_cached, scored_from_cache, view_cache_dir as settings_cache_dir
from web.scene_view import ViewDataMissing, ViewRequest, build_view_payload, require_view_images

PACKAGE_DIR = Path(__file__).resolve().parent
STATIC_DIR = PACKAGE_DIR / "static"
TEMPLATES_DIR = PACKAGE_DIR / "templates"
API_PREFIX = "/api/v1"
#: seconds a view-outcomes request to the worker (``server.queue.VIEW_TASK``, sent by NAME) stays valid
VIEW_TASK_EXPIRES_S = 600


def _asset_version() -> str:
    """Cache-busting query for the static files: their newest modification time."""
    times = [p.stat().st_mtime for p in STATIC_DIR.rglob("*") if p.is_file()]
    return str(int(max(times, default=0)))


ASSET_VERSION = _asset_version()

templates = Jinja2Templates(directory=str(TEMPLATES_DIR))
templates.env.globals["sb_constants"] = page_constants()  # base.html -> window.SB (web/constants.py)
router = APIRouter(include_in_schema=False)


def session_viewer(request: Request) -> dict[str, Any] | None:
    """The logged-in user of the ``sb_session`` cookie as ``{id, name, is_admin, csrf_token}``, else None.

    Pages use it for the header and the CSRF token (``<meta name="csrf-token">``); the data itself
    comes from the API, which applies the same session rules."""
    cookie = request.cookies.get("sb_session")
    maker = getattr(request.app.state, "sessionmaker", None)
    if not cookie or maker is None:
        return None
    from server.security import find_session

    with maker() as s:
        found = find_session(s, cookie)
        if found is None:
            return None
        row, user = found
        return {"id": user.id, "name": user.name, "is_admin": bool(user.is_admin), "csrf_token": row.csrf_token}


def _page(request: Request, template: str, title: str, status_code: int = 200, **context: Any) -> HTMLResponse:
    viewer = context.pop("viewer", None) or session_viewer(request)
    return templates.TemplateResponse(
        request,
        template,
        {"title": title, "api_prefix": API_PREFIX, "asset_version": ASSET_VERSION, "viewer": viewer,
         "csrf_token": viewer["csrf_token"] if viewer else "", **context},
        status_code=status_code,
        headers={"Cache-Control": "no-store"} if viewer else None,
    )


def _login_redirect(request: Request) -> RedirectResponse:
    from urllib.parse import quote

    return RedirectResponse(f"/login?next={quote(request.url.path)}", status_code=303)


def metric_label(name: str) -> dict[str, str]:
    """Column header of a metric: ``{name, text, sub}``, e.g. ``AP_top1_0.8`` -> ``top-1 AP`` with subscript ``0.8``."""
    parts = name.split("_")[1:]
    top1 = "top1" in parts
    threshold = next((p for p in parts if p != "top1"), "")
    text = ("top-1 AP" if threshold else "AP top-1") if top1 else "AP"
    return {"name": name, "text": text, "sub": threshold}


def _leaderboard(request: Request, title: str, benchmark: str) -> HTMLResponse:
    """The leaderboard page; its columns, thresholds and rule come from ``evaluator.protocol`` and
    ``server.leaderboard`` (the script reads ``lb_config``), never from hard-coded copies."""
    return _page(request, "leaderboard.html", title, benchmark=benchmark, nav="leaderboard",
                 metrics=[metric_label(m) for m in PAPER_METRICS], thresholds=[f"{t:g}" for t in THRESHOLDS],
                 rule=LEADERBOARD_RULE,
                 lb_config={"sorts": list(LEADERBOARD_SORTS)})


@router.get("/", response_class=HTMLResponse)
def index_page(request: Request) -> HTMLResponse:
    """Leaderboard of the first registered benchmark (chosen in the browser)."""
    return _leaderboard(request, "Leaderboard", "")


@router.get("/leaderboard/{benchmark}", response_class=HTMLResponse)
def leaderboard_page(request: Request, benchmark: str) -> HTMLResponse:
    return _leaderboard(request, f"Leaderboard · {benchmark}", benchmark)


@router.get("/submit", response_class=HTMLResponse)
def upload_page(request: Request) -> HTMLResponse:
    return _page(request, "upload.html", "Submit", nav="submit")


@router.get("/my-submissions", response_class=HTMLResponse)
def my_submissions_page(request: Request) -> HTMLResponse:
    return _page(request, "my_submissions.html", "My submissions", nav="mine")


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request) -> HTMLResponse:
    """The log-in form; ``next`` (where to go afterwards) is rendered only when it stays on this site."""
    return _page(request, "login.html", "Log in", nav="login", next=safe_next(request.query_params.get("next")))


@router.get("/signup", response_class=HTMLResponse)
def signup_page(request: Request) -> HTMLResponse:
    settings = getattr(request.app.state, "settings", None)
    return _page(request, "signup.html", "Sign up", nav="signup",
                 signup_enabled=bool(getattr(settings, "signup_enabled", True)),
                 needs_approval=bool(getattr(settings, "signup_requires_approval", True)))


@router.get("/account", response_class=HTMLResponse, response_model=None)
def account_page(request: Request) -> HTMLResponse | RedirectResponse:
    """Profile, password and API tokens of the logged-in user (log in first)."""
    viewer = session_viewer(request)
    if viewer is None:
        return _login_redirect(request)
    return _page(request, "account.html", "Account", nav="account", viewer=viewer)


@router.get("/admin", response_class=HTMLResponse, response_model=None)
def admin_page(request: Request) -> HTMLResponse | RedirectResponse:
    """The admin console (admins only: others get 403, anonymous visitors the login page)."""
    viewer = session_viewer(request)
    if viewer is None:
        return _login_redirect(request)
    if not viewer["is_admin"]:
        return _page(request, "forbidden.html", "Forbidden", status_code=403, nav="", viewer=viewer)
    return _page(request, "admin.html", "Admin console", nav="admin", viewer=viewer)


@router.get("/submissions/{submission_id}", response_class=HTMLResponse)
def submission_page(request: Request, submission_id: int) -> HTMLResponse:
    return _page(request, "submission.html", f"Submission {submission_id}", submission_id=submission_id, nav="")


@router.get("/view3d", response_class=HTMLResponse)
def view3d_page(request: Request) -> HTMLResponse:
    return _page(request, "view3d.html", "3-D view", nav="view3d")


def load_view_rows(archive_path: str, scene_id: int, camera: str, view: int, split: str | None = None,
                   max_rows: int = DEFAULT_MAX_ROWS) -> np.ndarray | None:
    """The submission's (N, >=7) rows for one view (camera frame, metres), or ``None`` if absent.

    Read through the evaluator's header check (``read_npy_header`` limits, before any allocation)
    and the validator's content checks; a refused file raises ``ValueError`` naming the member.
    """
    from evaluator.submission import open_submission, view_member
    from evaluator.validate import check_rows

    member = view_member(scene_id, camera, view, split)
    with open_submission(archive_path, max_rows=max_rows) as reader:
        if member not in set(reader.members()):
            return None
        rows = reader.load(member)
    problems = check_rows(rows, member, max_rows)
    if problems:
        raise ValueError("; ".join(f"{f.message} ({', '.join(f.files[:1])})" for f in problems))
    return np.asarray(rows, dtype=np.float64)


def _setting(request: Request, name: str, default: Any) -> Any:
    settings = getattr(request.app.state, "settings", None)
    return getattr(settings, name, default) if settings is not None else default


def view_cache_dir(request: Request) -> Path | None:
    """Where the worker stores 3-D view outcomes (``<data_dir>/view3d``; tests may set ``app.state.view_cache_dir``)."""
    explicit = getattr(request.app.state, "view_cache_dir", None)
    if explicit is not None:
        return Path(explicit)
    settings = getattr(request.app.state, "settings", None)
    return settings_cache_dir(settings) if settings is not None else None


def _send_to_worker(request: Request, key: OutcomeKey) -> None:
    enqueue = getattr(request.app.state, "view_enqueuer", None)
    if enqueue is not None:
        enqueue(key)
        return
    settings = getattr(request.app.state, "settings", None)
    if settings is None:
        raise RuntimeError("no worker queue configured")
    from server.queue import celery_client

    celery_client(settings).send_task(VIEW_TASK, kwargs={"key": key.to_dict()}, expires=VIEW_TASK_EXPIRES_S)


PENDING_NOTE = "outcomes are being computed by the worker; reload in a few seconds"


def cached_outcomes(request: Request, key: OutcomeKey) -> tuple[dict[str, Any] | None, str | None]:
    """``(cached entry, note)``: the worker's entry for ``key``; when missing it is requested (once
    per :data:`server.view_cache.PENDING_RETRY_S`) and ``note`` is :data:`PENDING_NOTE`."""
    cache_dir = view_cache_dir(request)
    if cache_dir is None:
        return None, "outcomes unavailable: no worker cache configured"
    entry = read_cached(cache_dir, key)
    if entry is not None:
        return entry, entry.get("note")
    if claim_pending(cache_dir, key):
        try:
            _send_to_worker(request, key)
        except Exception:  # noqa: BLE001 -- broker down: say so, try again on a later request
            (cache_dir / (key.file_name() + ".pending")).unlink(missing_ok=True)
            return None, "outcomes unavailable: the worker queue is unreachable"
    return None, PENDING_NOTE


def _rate_limit(request: Request, viewer: Any) -> None:
    """429 + Retry-After beyond the per-minute budget (per user when signed in, per address otherwise);
    the app's one limiter (``server.ratelimit``), as for log-ins."""
    rl = get_rate_limits(request)
    if viewer is not None:
        limit, key = rl.limits.view3d_user, str(viewer.user_id)
    else:
        limit, key = rl.limits.view3d_anonymous, client_address(request)
    retry_after = rl.limiter.hit(limit, key)
    if retry_after:
        raise HTTPException(429, f"too many 3-D view requests (limit {limit.amount} per minute); retry in {retry_after} s",
                            headers={"Retry-After": str(retry_after)})


@router.get("/web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}")
def view3d_data(
    request: Request,
    benchmark: str,
    scene_id: int = PathParam(ge=0, le=9999),
    camera: str = PathParam(max_length=64),
    view: int = PathParam(ge=0, le=9999),
    submission: int | None = Query(None, ge=1, le=2**31 - 1,
                                   description="submission whose suctions to show (default: Normal-STD baseline)"),
    max_points: int = Query(20_000, ge=100, le=50_000),
    top: int = Query(50, ge=1, le=500),
    lookup: WebLookup = Depends(get_lookup),
) -> JSONResponse:
    """Point cloud (camera frame, metres) of one view + the top suctions, with the outcomes the
    worker computed (never computed in this request). Only finished submissions are shown."""
    viewer = request_viewer(request, lookup)
    _rate_limit(request, viewer)
    bench = lookup.benchmark(benchmark)
    if bench is None:
        raise HTTPException(404, f"unknown benchmark {benchmark!r}")
    if bench.cameras and camera not in bench.cameras:
        raise HTTPException(404, f"benchmark {benchmark!r} has no camera {camera!r}")
    split = split_of(bench, scene_id)
    if not may_inspect_scene(bench, scene_id, viewer):
        if split is None:
            raise HTTPException(403, f"scene {scene_id} is not a scene of benchmark {benchmark!r} (its public "
                                     "scenes are the ones its manifest lists as train)")
        raise HTTPException(
            403,
            f"scene {scene_id} is a hidden test scene and benchmark {benchmark!r} does not allow the 3-D view "
            f"(detail level {bench.detail_level!r})",
        )
    # a hidden scene shown to an admin is scored for that admin only (the worker checks who asked)
    requester = viewer.user_id if viewer is not None and viewer.is_admin and split != TRAIN_SPLIT else None
    req = ViewRequest(Path(bench.root), scene_id, camera, view, max_points=max_points, top=top)
    try:
        require_view_images(req)  # before anything is asked of the worker
    except ViewDataMissing as exc:
        raise HTTPException(404, str(exc)) from exc
    rows = None
    source = None
    entry: dict[str, Any] | None = None
    note: str | None = None
    if submission is not None:
        sub = lookup.visible_submission(submission, viewer)
        if sub is None:
            raise HTTPException(404, f"submission {submission} not found")
        if sub.benchmark != bench.name or sub.camera != camera:
            raise HTTPException(400, f"submission {submission} is for {sub.benchmark}/{sub.camera}")
        if sub.status != "finished":
            raise HTTPException(409, f"submission {submission} is {sub.status}: only finished submissions "
                                     "(which passed validation) can be viewed")
        if not sub.archive_path:
            raise HTTPException(404, f"submission {submission} has no stored archive")
        max_rows = int(_setting(request, "max_rows_per_view", DEFAULT_MAX_ROWS))
        try:
            rows = load_view_rows(sub.archive_path, scene_id, camera, view, split, max_rows)
        except (OSError, ValueError) as exc:
            raise HTTPException(422, f"submission {submission}: cannot show scene {scene_id} view {view}: {exc}") from exc
        if rows is None:
            raise HTTPException(404, f"submission {submission} has no file for scene {scene_id} view {view}")
        source = f"submission {submission}"
        if len(rows):
            entry, note = cached_outcomes(request, OutcomeKey(bench.name, scene_id, camera, view, sub.id, sub.run,
                                                                  requester))
    if submission is None:
        entry, note = cached_outcomes(request, OutcomeKey(bench.name, scene_id, camera, view, requester=requester))
        source = "the Normal-STD baseline"
        if entry is not None:
            rows = np.asarray(entry.get("rows") or [], dtype=np.float64).reshape(-1, 7)
    try:
        payload = build_view_payload(req, rows, scored=scored_from_cache(entry) if entry else None, note=note)
    except ViewDataMissing as exc:
        raise HTTPException(404, str(exc)) from exc
    payload.update(benchmark=bench.name, split=split or "hidden", source=source, pending=note == PENDING_NOTE)
    return JSONResponse(payload)
