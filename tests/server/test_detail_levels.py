"""The detail-level order (``server.models.detail_at_least``): checked against hand-written expectations."""

from __future__ import annotations

from server.models import detail_at_least


def test_detail_at_least_follows_none_per_scene_full() -> None:
    shown = {(level, least) for level in ("none", "per_scene", "full", "bogus")
             for least in ("none", "per_scene", "full") if detail_at_least(level, least)}  # type: ignore[arg-type]
    assert shown == {("none", "none"), ("per_scene", "none"), ("per_scene", "per_scene"),
                     ("full", "none"), ("full", "per_scene"), ("full", "full")}
