"""The import graph points one way (README "Layout"): evaluator <- server <- web, worker -> server.

Static: every ``import``/``from ... import`` of every source file (module level and inside
functions, relative imports resolved) is checked against :data:`RULES`. The checker is tested on a
tiny synthetic tree first, so a violating file is known to fail the check. One run-time check
complements it: importing the app (``server.main``) and the web modules loads no scoring module.

The rules:

- ``evaluator/`` (the scoring core) imports nothing from ``server``, ``worker``, ``web``,
  ``suctionboard``;
- ``server/`` imports no ``web`` module except in the app factory (:data:`APP_FACTORY`), and no
  ``worker`` module at all: the Celery task names are defined in ``server/queue.py`` and the worker
  imports them from there;
- ``web/`` imports no ``worker`` module and no scoring module (:data:`SCORING`): the 3-D view's
  outcomes are computed by the worker (``worker/view3d.py``) and read from ``server/view_cache.py``;
  the image readers ``evaluator.baselines.views``/``png``/``depth_geometry`` (reading and
  back-projecting a depth image, no suction scored) are allowed for the point cloud;
- ``worker/`` imports no ``web`` module.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("evaluator", "server", "worker", "web", "suctionboard")
APP_FACTORY = "server/main.py"

#: modules that score suctions or propose them (baseline methods, the generator, GT loading)
SCORING = tuple(f"evaluator.{m}" for m in (
    "seal", "wrench", "collision", "nms", "association", "scene", "exact", "kernels", "_kernels", "precision",
    "aggregate", "evaluate", "reference", "spatial", "dataset", "synth", "baselines"))
#: the image readers under ``evaluator.baselines`` (no scoring): allowed in ``web/``
IMAGE_READERS = ("evaluator.baselines.views", "evaluator.baselines.png", "evaluator.baselines.depth_geometry")


@dataclass(frozen=True)
class Rule:
    """Files under ``source`` (a top-level package) may not import ``forbidden`` (module prefixes),
    except modules under ``allowed`` and files listed in ``exempt_files`` (paths relative to the root)."""

    source: str
    forbidden: tuple[str, ...]
    why: str
    allowed: tuple[str, ...] = ()
    exempt_files: tuple[str, ...] = ()


RULES: tuple[Rule, ...] = (
    Rule("evaluator", ("server", "worker", "web", "suctionboard"), "the scoring core depends on nothing above it"),
    Rule("server", ("web",), "the server composes the web pages only in the app factory", exempt_files=(APP_FACTORY,)),
    Rule("server", ("worker",), "the server sends tasks by name (server/queue.py), it never imports the worker"),
    Rule("web", ("worker",), "the web layer reads the worker's results through server/, never the worker"),
    Rule("web", SCORING, "no scoring or baseline code runs in a request (the worker computes it)",
         allowed=IMAGE_READERS),
    Rule("worker", ("web",), "the worker depends on server/ and evaluator/, not on the pages"),
)


@dataclass(frozen=True)
class Violation:
    file: str
    line: int
    module: str
    why: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line} imports {self.module} ({self.why})"


def _module_name(rel: Path) -> str:
    parts = list(rel.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path, module: str) -> list[tuple[int, str]]:
    """``(line, dotted module)`` of every import in ``path`` (the module ``module``); for
    ``from a import b`` both ``a`` and ``a.b`` are listed (``b`` may be a submodule)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".") if package else []
                base_parts = base_parts[: len(base_parts) - (node.level - 1)] if node.level > 1 else base_parts
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base:
                found.append((node.lineno, base))
            found.extend((node.lineno, f"{base}.{alias.name}" if base else alias.name)
                         for alias in node.names if alias.name != "*")
    return found


def _matches(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def check_tree(root: Path, rules: tuple[Rule, ...] = RULES) -> list[Violation]:
    """Every rule violation in the ``.py`` files under ``root``'s packages."""
    out: list[Violation] = []
    for rule in rules:
        base = root / rule.source
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(root)
            if rel.as_posix() in rule.exempt_files:
                continue
            for line, mod in imported_modules(path, _module_name(rel)):
                if _matches(mod, rule.forbidden) and not _matches(mod, rule.allowed):
                    out.append(Violation(rel.as_posix(), line, mod, rule.why))
    return out


def _write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_the_checker_finds_every_kind_of_violation(tmp_path: Path) -> None:
    for pkg in PACKAGES:
        _write(tmp_path, f"{pkg}/__init__.py", "")
    _write(tmp_path, "server/main.py", "def f():\n    from web.routes import router\n")  # the app factory: allowed
    _write(tmp_path, "server/bad.py", "import os\n\ndef g():\n    import web.routes as r\n")
    _write(tmp_path, "server/tasks.py", "from worker.app import PROCESS_TASK\n")
    _write(tmp_path, "web/ok.py", "from evaluator.protocol import TOP_K\nfrom evaluator.baselines.views import camera_folder\n"
                                  "from server.view_cache import read_cached\n")
    _write(tmp_path, "web/bad.py", "from evaluator import scene\nfrom evaluator.baselines.normal_std import normal_std_view\n")
    _write(tmp_path, "web/sub/__init__.py", "")
    _write(tmp_path, "web/sub/deep.py", "def h():\n    from worker import view3d\n")
    _write(tmp_path, "evaluator/core.py", "from . import protocol\nfrom suctionboard.client import upload_archive\n")
    _write(tmp_path, "evaluator/synth/__init__.py", "from ..dataset import Manifest\n")  # relative, allowed
    _write(tmp_path, "worker/view3d.py", "from web.scene_view import ViewRequest\nfrom server.queue import VIEW_TASK\n")
    found = {(v.file, v.module) for v in check_tree(tmp_path)}
    assert found == {
        ("server/bad.py", "web.routes"),
        ("server/tasks.py", "worker.app"), ("server/tasks.py", "worker.app.PROCESS_TASK"),
        ("web/bad.py", "evaluator.scene"), ("web/bad.py", "evaluator.baselines.normal_std"),
        ("web/bad.py", "evaluator.baselines.normal_std.normal_std_view"),
        ("web/sub/deep.py", "worker"), ("web/sub/deep.py", "worker.view3d"),
        ("evaluator/core.py", "suctionboard.client"), ("evaluator/core.py", "suctionboard.client.upload_archive"),
        ("worker/view3d.py", "web.scene_view"), ("worker/view3d.py", "web.scene_view.ViewRequest"),
    }
    line = next(v.line for v in check_tree(tmp_path) if v.file == "server/bad.py")
    assert line == 4  # an import inside a function counts, at its own line


def test_relative_imports_resolve_to_their_package(tmp_path: Path) -> None:
    _write(tmp_path, "evaluator/__init__.py", "")
    _write(tmp_path, "evaluator/a/__init__.py", "from . import b\nfrom .. import protocol\n")
    _write(tmp_path, "evaluator/a/b.py", "from ..c import d\nfrom .e import f\n")
    mods = {m for _, m in imported_modules(tmp_path / "evaluator/a/__init__.py", "evaluator.a")}
    assert mods == {"evaluator.a", "evaluator.a.b", "evaluator", "evaluator.protocol"}
    mods = {m for _, m in imported_modules(tmp_path / "evaluator/a/b.py", "evaluator.a.b")}
    assert mods == {"evaluator.c", "evaluator.c.d", "evaluator.a.e", "evaluator.a.e.f"}


@pytest.mark.parametrize("rule", RULES, ids=lambda r: f"{r.source}-not-{r.forbidden[0]}")
def test_the_repository_follows_the_rule(rule: Rule) -> None:
    assert (ROOT / rule.source).is_dir()
    violations = check_tree(ROOT, (rule,))
    assert not violations, "\n".join(map(str, violations))


def test_the_app_and_the_pages_load_no_scoring_module() -> None:
    """At run time too: importing the app, the web routes and the 3-D view loads none of
    :data:`SCORING` but the ground-truth manifest reader ``evaluator.dataset`` (the server's
    benchmark registration needs it), and no baseline method."""
    code = ("import sys, server.main, web.routes, web.scene_view, web.lookup\n"
            "print('\\n'.join(sorted(sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    loaded = set(out.split())
    assert "web.routes" in loaded and "server.view_cache" in loaded
    scoring = sorted(m for m in loaded if _matches(m, SCORING) and not _matches(m, IMAGE_READERS + ("evaluator.dataset",)))
    assert scoring == [], scoring
    assert not any(m == "worker" or m.startswith("worker.") for m in loaded)
