"""A tiny stand-in for the ``/api/v1`` JSON API (shapes per the server/worker contract), serving the
real web pages, so the pages can be driven in Chromium without the server, worker or database.

Submissions advance one state per poll (uploaded → validating → queued → running with scenes done
0..N → finished), so the page's live progress is exercised for real.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles

from evaluator.protocol import METRIC_NAMES, PAPER_METRICS, TEST_SPLITS, THRESHOLDS
from evaluator.results import ALL_SPLIT, Results
from server.leaderboard import order_and_rank, pick_shown
from web.access import BenchmarkInfo, SubmissionInfo, Viewer
from tests.web.png_writer import write_png
from web.lookup import InvalidToken, get_lookup
from web.routes import STATIC_DIR, router

TOKEN = "sb_test_token_0123456789"
BENCHMARK = "synth-tiny"
SCENES = {"test_seen": [100, 101], "test_similar": [130], "test_novel": [160]}


def curve_for(strength: float) -> list[list[float]]:
    """A plausible (50, 4) precision@k curve: decreasing in k and in the threshold."""
    k = np.arange(1, 51)[:, None]
    t = np.array(THRESHOLDS)[None, :]
    c = strength * (1.0 - t) * (0.55 + 0.45 * np.exp(-k / 15.0))
    return np.clip(c, 0, 1).round(6).tolist()


def metrics_of(curve: list[list[float]]) -> dict[str, float]:
    """The 10 METRIC_NAMES of a (50, 4) curve (PROTOCOL §5)."""
    c = np.asarray(curve)
    m = {"AP": float(c.mean()), "AP_top1": float(c[:1].mean())}
    for j, t in enumerate(THRESHOLDS):
        m[f"AP_{t}"] = float(c[:, j].mean())
        m[f"AP_top1_{t}"] = float(c[:1, j].mean())
    return {name: m[name] for name in METRIC_NAMES}


def ci_of(metrics: dict[str, float]) -> dict[str, list[float]]:
    return {k: [max(0.0, v - 0.02), min(1.0, v + 0.02)] for k, v in metrics.items()}


def split_block(strength: float, n_scenes: int = 1) -> dict[str, Any]:
    curve = curve_for(strength)
    m = metrics_of(curve)
    fails = {"collided": 120, "seal_failed": 300, "wrench_failed": 80, "below_threshold": 150, "success": int(600 * strength)}
    return {"metrics": m, "ci": ci_of(m), "curve": curve, "failures": fails, "n_scenes": n_scenes}


@dataclass
class FakeSubmission:
    id: int
    method_name: str
    camera: str
    owner: str = "alice"
    is_baseline: bool = False
    strength: float = 0.5
    paper_url: str | None = None
    code_url: str | None = None
    script: list[str] = field(default_factory=lambda: ["finished"])
    polls: int = 0
    validation_report: dict[str, Any] | None = None
    reason: str | None = None
    submitted_at: str = "2026-12-01T10:00:00Z"
    upload_bytes: int = 0


def _script(n_scenes: int) -> list[str]:
    """States served on successive polls: validating, queued, running with 0, 2, ... scenes done, finished."""
    return ["validating", "queued"] + [f"running:{i}" for i in range(0, n_scenes, 2)] + ["finished"]


class FakeApi:
    """In-memory state of the fake API (thread-safe; one lock)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.n_scenes = sum(len(v) for v in SCENES.values())
        self.subs: dict[int, FakeSubmission] = {}
        self.uploads: list[dict[str, Any]] = []
        for s in [
            FakeSubmission(1, "Normal-STD", "realsense", owner="organisers", is_baseline=True, strength=0.35,
                           paper_url="https://arxiv.org/abs/2103.12311", code_url="https://github.com/example/normal-std"),
            FakeSubmission(2, "DeepSuction", "realsense", strength=0.62, paper_url="https://example.org/paper",
                           submitted_at="2026-12-05T09:00:00Z"),
            FakeSubmission(3, "RandomSuction", "realsense", owner="bob", strength=0.08, submitted_at="2026-12-07T12:00:00Z"),
            FakeSubmission(4, "KinectNet", "kinect", owner="carol", strength=0.44),
            FakeSubmission(5, "Normal-STD", "kinect", owner="organisers", is_baseline=True, strength=0.30),
        ]:
            self.subs[s.id] = s
        self.subs[6] = FakeSubmission(
            6, "Broken", "realsense", script=["failed"],
            reason="validation failed: 2 errors (3 missing view files, 1 file with NaN)",
            validation_report={
                "ok": False,
                "errors": [
                    {"code": "missing_files", "message": "view files are missing", "count": 3,
                     "files": ["test_seen/scene_0100/realsense/suction/0003.npz",
                               "test_seen/scene_0100/realsense/suction/0004.npz",
                               "test_novel/scene_0160/realsense/suction/0000.npz"]},
                    {"code": "non_finite", "message": "NaN or Inf in columns 0-6", "count": 1,
                     "files": ["test_seen/scene_0101/realsense/suction/0002.npz"]},
                ],
                "warnings": [{"code": "tied_scores", "message": "tied scores", "count": 12, "files": []}],
                "counts": {"files": 30, "views_expected": 32},
            },
        )
        self.subs[7] = FakeSubmission(7, "LiveOne", "realsense", script=_script(self.n_scenes), strength=0.5)
        self.subs[8] = FakeSubmission(8, "SlowOne", "realsense", script=["queued"])

    # --- state machine -------------------------------------------------------------------
    def advance(self, sub: FakeSubmission) -> str:
        with self.lock:
            state = sub.script[min(sub.polls, len(sub.script) - 1)]
            sub.polls += 1
            return state

    def current(self, sub: FakeSubmission) -> str:
        """The state last served (the first one before any poll)."""
        return sub.script[min(max(sub.polls - 1, 0), len(sub.script) - 1)]

    def submission_json(self, sub: FakeSubmission, state: str | None = None) -> dict[str, Any]:
        state = state or sub.script[-1]
        status, _, done = state.partition(":")
        done_n = int(done) if done else (self.n_scenes if status == "finished" else 0)
        out: dict[str, Any] = {
            "id": sub.id, "status": status, "status_reason": sub.reason if status in ("failed", "cancelled") else None,
            "progress": {"done": done_n, "total": self.n_scenes}, "benchmark": BENCHMARK, "camera": sub.camera,
            "method_name": sub.method_name, "description": "fake", "paper_url": sub.paper_url, "code_url": sub.code_url,
            "owner": sub.owner, "submitted_at": sub.submitted_at,
            "finished_at": "2026-12-01T10:05:00Z" if status in ("finished", "failed") else None,
            "events": [{"from_status": None, "to_status": "uploaded", "reason": None, "at": sub.submitted_at}],
            "validation_report": sub.validation_report, "evaluator_version": "0.1.0", "protocol_id": "suctionnet-v1",
            "gt_sha256": "ab" * 32, "reused_from": None, "is_baseline": sub.is_baseline, "results": None,
            "summary": None,
        }
        if status == "finished":
            splits = {"all": split_block(sub.strength, sum(len(v) for v in SCENES.values()))}
            for i, name in enumerate(TEST_SPLITS):
                splits[name] = split_block(sub.strength * (1.0 - 0.15 * i), len(SCENES.get(name, ())))
            scenes = []
            for split, ids in SCENES.items():
                for sid in ids:
                    blk = split_block(sub.strength * (0.8 + 0.1 * (sid % 3)))
                    scenes.append({"scene_id": sid, "split": split, "metrics": blk["metrics"], "failures": blk["failures"]})
            # through the one results model, as the real API serves it
            results = Results(evaluator_version="0.1.0", benchmark=BENCHMARK, camera=sub.camera, gt_sha256="ab" * 32,
                              run=1, splits=splits, scenes=scenes)
            out["results"], out["summary"] = results.model_dump(mode="json"), results.brief()
        return out

    def leaderboard_rows(self, camera: str, split: str, sort: str, order: str) -> list[dict[str, Any]]:
        """The board by the server's own rule: which submission each method shows
        (``server.leaderboard.pick_shown``) and the order and ranks (``order_and_rank``)."""
        finished = {sub.id: sub for sub in self.subs.values()
                    if sub.camera == camera and self.current(sub) == "finished"}
        blocks = {sid: self.submission_json(sub)["results"]["splits"] for sid, sub in finished.items()}
        owner_ids = {name: i for i, name in enumerate(sorted({sub.owner for sub in self.subs.values()}), start=1)}
        shown = pick_shown(
            (sid, owner_ids[sub.owner], sub.method_name, _when(sub.submitted_at), None,
             blocks[sid][ALL_SPLIT]["metrics"]) for sid, sub in finished.items())
        rows = []
        for sid, pinned in shown.items():
            sub, blk = finished[sid], blocks[sid]
            rows.append({
                "submission_id": sub.id, "method_name": sub.method_name, "owner": sub.owner,
                "paper_url": sub.paper_url, "code_url": sub.code_url, "is_baseline": sub.is_baseline,
                "pinned": pinned, "submitted_at": sub.submitted_at, "evaluator_version": "0.1.0",
                "splits": {name: {m: {"value": b["metrics"][m], "ci": b["ci"][m]} for m in PAPER_METRICS}
                           for name, b in blk.items()},
                "_raw": {name: b["metrics"] for name, b in blk.items()},
            })
        ranked = order_and_rank(rows, sort, split, order)
        for row in ranked:
            row.pop("_raw")
        return ranked


def _when(text: str) -> dt.datetime:
    """A fake ``submitted_at`` (``...Z``) as an aware datetime."""
    return dt.datetime.fromisoformat(text.replace("Z", "+00:00"))


def build_app(state: FakeApi, lookup: Any = None) -> FastAPI:
    """The fake API + the real web router and static files."""
    app = FastAPI()
    app.mount("/static", StaticFiles(directory=str(STATIC_DIR)), name="static")
    app.include_router(router)
    if lookup is not None:
        app.dependency_overrides[get_lookup] = lambda: lookup

    def user(request: Request) -> str:
        if request.headers.get("authorization") != f"Bearer {TOKEN}":
            raise HTTPException(401, "missing or invalid token")
        return "alice"

    @app.get("/api/v1/benchmarks")
    def benchmarks() -> list[dict[str, Any]]:
        return [{"name": BENCHMARK, "cameras": ["realsense", "kinect"], "detail_level": "per_scene", "splits": SCENES}]

    @app.get("/api/v1/benchmarks/{name}")
    def benchmark(name: str) -> dict[str, Any]:
        found = [b for b in benchmarks() if b["name"] == name]
        if not found:
            raise HTTPException(404, "unknown benchmark")
        return found[0]

    @app.get("/api/v1/leaderboards/{benchmark}")
    def leaderboard(benchmark: str, camera: str = "realsense", split: str = "all", sort: str = "AP",
                    order: str = "desc", format: str = "json"):
        if benchmark != BENCHMARK:
            raise HTTPException(404, "unknown benchmark")
        rows = state.leaderboard_rows(camera, split, sort, order)
        if format == "csv":
            buf = io.StringIO()
            w = csv.writer(buf)
            w.writerow(["rank", "method_name", *PAPER_METRICS])
            for r in rows:
                w.writerow([r["rank"], r["method_name"], *(r["splits"][split][m]["value"] for m in PAPER_METRICS)])
            return PlainTextResponse(buf.getvalue(), media_type="text/csv")
        return {"benchmark": benchmark, "camera": camera, "split": split, "sort": sort, "order": order, "rows": rows}

    @app.get("/api/v1/submissions/{sid}")
    def submission(sid: int):
        sub = state.subs.get(sid)
        if sub is None:
            raise HTTPException(404, "submission not found")
        return state.submission_json(sub, state.advance(sub))

    @app.post("/api/v1/submissions/{sid}/cancel")
    def cancel(sid: int, request: Request):
        owner = user(request)
        sub = state.subs.get(sid)
        if sub is None or sub.owner != owner:
            raise HTTPException(404, "submission not found")
        with state.lock:
            sub.script = ["cancelled"]
            sub.reason = f"cancelled by {owner}"
            sub.polls = 1
        return state.submission_json(sub, "cancelled")

    @app.get("/api/v1/submissions")
    def mine(request: Request):
        owner = user(request)
        return [state.submission_json(s, state.current(s)) for s in state.subs.values() if s.owner == owner]

    @app.post("/api/v1/submissions", status_code=202)
    async def upload(request: Request):
        owner = user(request)
        form = await request.form()
        f = form.get("file")
        if f is None or not hasattr(f, "read"):
            raise HTTPException(422, "file is required")
        data = await f.read()
        fields = {k: v for k, v in form.items() if k != "file"}
        with state.lock:
            sid = max(state.subs) + 1
            state.subs[sid] = FakeSubmission(sid, str(fields.get("method_name", "")), str(fields.get("camera", "realsense")),
                                             owner=owner, script=_script(state.n_scenes), strength=0.4, upload_bytes=len(data))
            state.uploads.append({"id": sid, "fields": fields, "filename": f.filename, "size": len(data)})
        return JSONResponse({"id": sid, "status": "uploaded"}, status_code=202)

    return app


@dataclass
class StaticLookup:
    """A ``WebLookup`` over fixed objects (for the 3-D view endpoint)."""

    benchmarks: dict[str, BenchmarkInfo]
    submissions: dict[int, SubmissionInfo] = field(default_factory=dict)
    tokens: dict[str, Viewer] = field(default_factory=dict)

    def benchmark(self, name: str) -> BenchmarkInfo | None:
        return self.benchmarks.get(name)

    def viewer(self, token: str | None) -> Viewer | None:
        if not token:
            return None
        if token not in self.tokens:
            raise InvalidToken()
        return self.tokens[token]

    def visible_submission(self, submission_id: int, viewer: Viewer | None) -> SubmissionInfo | None:
        sub = self.submissions.get(submission_id)
        if sub is None:
            return None
        if viewer is not None and (viewer.is_admin or viewer.user_id == sub.owner_id):
            return sub
        return sub if sub.is_public and not sub.hidden else None


def write_view_images(root: Path, scene_id: int, camera: str, view: int, size: tuple[int, int] = (160, 120)) -> None:
    """A synthetic depth/rgb pair in the dataset image layout: a table plane with a box on it."""
    w, h = size
    d = root / "scenes" / f"scene_{scene_id:04d}" / camera
    (d / "depth").mkdir(parents=True, exist_ok=True)
    (d / "rgb").mkdir(parents=True, exist_ok=True)
    fx = fy = 0.9 * w
    np.save(d / "camK.npy", np.array([[fx, 0, w / 2], [0, fy, h / 2], [0, 0, 1]], dtype=np.float64))
    vs, us = np.mgrid[0:h, 0:w]
    depth = 700 + 0.8 * (vs - h / 2)  # tilted table, mm
    box = (abs(us - w / 2) < w / 8) & (abs(vs - h / 2) < h / 8)
    depth = np.where(box, depth - 60, depth)
    depth[:4, :4] = 0  # a few pixels without return
    write_png(d / "depth" / f"{view:04d}.png", depth.astype(np.uint16))
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = np.where(box, 200, 90)
    rgb[..., 1] = np.where(box, 60, 110)
    rgb[..., 2] = (255 * us / w).astype(np.uint8)
    write_png(d / "rgb" / f"{view:04d}.png", rgb)
