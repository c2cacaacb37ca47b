"""HTML page routes and the 3-D view JSON endpoint of the SuctionBoard web interface.

Pages are thin Jinja2 shells; their data comes from the JSON API (``/api/v1``) through ``fetch()``
in ``static/js``. The one endpoint the API lacks is the 3-D view data
(``GET /web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse
from fastapi.templating import Jinja2Templates

from web.access import may_inspect_scene, split_of
from web.lookup import WebLookup, get_lookup, request_viewer
from web.scene_view import ViewDataMissing, ViewRequest, baseline_rows, build_view_payload

PACKAGE_DIR = Path(__file__).resolve().parent
STATIC_DIR = PACKAGE_DIR / "static"
TEMPLATES_DIR = PACKAGE_DIR / "templates"
API_PREFIX = "/api/v1"


def _asset_version() -> str:
    """Cache-busting query for the static files: their newest modification time."""
    times = [p.stat().st_mtime for p in STATIC_DIR.rglob("*") if p.is_file()]
    return str(int(max(times, default=0)))


ASSET_VERSION = _asset_version()

templates = Jinja2Templates(directory=str(TEMPLATES_DIR))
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


@router.get("/", response_class=HTMLResponse)
def index_page(request: Request) -> HTMLResponse:
    """Leaderboard of the first registered benchmark (chosen in the browser)."""
    return _page(request, "leaderboard.html", "Leaderboard", benchmark="", nav="leaderboard")


@router.get("/leaderboard/{benchmark}", response_class=HTMLResponse)
def leaderboard_page(request: Request, benchmark: str) -> HTMLResponse:
    return _page(request, "leaderboard.html", f"Leaderboard · {benchmark}", benchmark=benchmark, nav="leaderboard")


@router.get("/submit", response_class=HTMLResponse)
def upload_page(request: Request) -> HTMLResponse:
    return _page(request, "upload.html", "Submit", nav="submit")


@router.get("/my-submissions", response_class=HTMLResponse)
def my_submissions_page(request: Request) -> HTMLResponse:
    return _page(request, "my_submissions.html", "My submissions", nav="mine")


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request) -> HTMLResponse:
    return _page(request, "login.html", "Log in", nav="login")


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


def load_view_rows(archive_path: str, scene_id: int, camera: str, view: int, split: str | None = None) -> np.ndarray | None:
    """The submission's (N, >=7) rows for one view (camera frame, metres), or ``None`` if absent."""
    from evaluator.submission import open_submission, view_member

    member = view_member(scene_id, camera, view, split)
    with open_submission(archive_path) as reader:
        if member not in set(reader.members()):
            return None
        return np.asarray(reader.load(member), dtype=np.float64)


@router.get("/web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}")
def view3d_data(
    request: Request,
    benchmark: str,
    scene_id: int,
    camera: str,
    view: int,
    submission: int | None = Query(None, description="submission whose suctions to show (default: Normal-STD baseline)"),
    max_points: int = Query(20_000, ge=100, le=200_000),
    top: int = Query(50, ge=1, le=500),
    lookup: WebLookup = Depends(get_lookup),
) -> JSONResponse:
    """Point cloud (camera frame, metres) of one view + the top suctions, with outcomes if allowed."""
    bench = lookup.benchmark(benchmark)
    if bench is None:
        raise HTTPException(404, f"unknown benchmark {benchmark!r}")
    if bench.cameras and camera not in bench.cameras:
        raise HTTPException(404, f"benchmark {benchmark!r} has no camera {camera!r}")
    viewer = request_viewer(request, lookup)
    if not may_inspect_scene(bench, scene_id, viewer):
        raise HTTPException(
            403,
            f"scene {scene_id} is a hidden test scene and benchmark {benchmark!r} does not allow the 3-D view "
            f"(detail level {bench.detail_level!r})",
        )
    rows = None
    source = None
    if submission is not None:
        sub = lookup.visible_submission(submission, viewer)
        if sub is None:
            raise HTTPException(404, f"submission {submission} not found")
        if sub.benchmark != bench.name or sub.camera != camera:
            raise HTTPException(400, f"submission {submission} is for {sub.benchmark}/{sub.camera}")
        if not sub.archive_path:
            raise HTTPException(404, f"submission {submission} has no stored archive")
        try:
            rows = load_view_rows(sub.archive_path, scene_id, camera, view, split_of(bench, scene_id))
        except (OSError, ValueError) as exc:
            raise HTTPException(422, f"submission {submission}: cannot read scene {scene_id} view {view}: {exc}") from exc
        if rows is None:
            raise HTTPException(404, f"submission {submission} has no file for scene {scene_id} view {view}")
        source = f"submission {submission}"
    req = ViewRequest(Path(bench.root), scene_id, camera, view, max_points=max_points, top=top)
    if rows is None:
        try:
            rows = baseline_rows(req.root, scene_id, camera, view)
            source = "the Normal-STD baseline"
        except (OSError, ValueError, LookupError, RuntimeError):
            rows = None  # no images (load_cloud below reports it) or a view the baseline cannot handle
    try:
        payload = build_view_payload(req, rows, with_outcomes=True)
    except ViewDataMissing as exc:
        raise HTTPException(404, str(exc)) from exc
    payload.update(benchmark=bench.name, split=split_of(bench, scene_id), source=source)
    return JSONResponse(payload)
