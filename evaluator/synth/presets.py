"""Generation presets: which official scene ids, how many views, image size, clutter."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Preset:
    """A benchmark size. ``splits`` maps split name -> official scene ids (PROTOCOL §1 ranges)."""

    name: str
    splits: dict[str, list[int]]
    views: int
    image_size: tuple[int, int]  # (width, height) pixels
    objects_per_scene: tuple[int, int]  # inclusive range
    all_objects: bool  # write the whole catalogue, not only the objects the scenes use
    noise: bool = True
    cameras: tuple[str, ...] = field(default=("realsense", "kinect"))


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        splits={"train": [0], "test_seen": [100], "test_similar": [130], "test_novel": [160]},
        views=6, image_size=(640, 360), objects_per_scene=(5, 6), all_objects=False,
    ),
    "mini": Preset(
        name="mini",
        splits={"train": [0, 1], "test_seen": [100, 101, 102], "test_similar": [130, 131, 132],
                "test_novel": [160, 161, 162]},
        views=16, image_size=(640, 360), objects_per_scene=(5, 10), all_objects=True,
    ),
    "standard": Preset(
        name="standard",
        splits={"train": list(range(0, 10)), "test_seen": list(range(100, 130)),
                "test_similar": list(range(130, 160)), "test_novel": list(range(160, 190))},
        views=8, image_size=(1280, 720), objects_per_scene=(5, 12), all_objects=True,
    ),
    # the official test set's real size: 90 test scenes x 256 views x both cameras (23,040 views per
    # camera); meant for ``--eval-only`` (no images: what the evaluator reads), see the synth README
    "full": Preset(
        name="full",
        splits={"train": [0], "test_seen": list(range(100, 130)),
                "test_similar": list(range(130, 160)), "test_novel": list(range(160, 190))},
        views=256, image_size=(1280, 720), objects_per_scene=(5, 12), all_objects=True,
    ),
}


def pool_of_split(split: str) -> str:
    """Object pool a split draws from: seen (train, test_seen), similar, novel."""
    return {"train": "seen", "test_seen": "seen", "test_similar": "similar", "test_novel": "novel"}[split]


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})") from None


def benchmark_name(preset: str | Preset) -> str:
    """The benchmark name a preset's manifest carries (``suctionboard-synth-<preset>``)."""
    return f"suctionboard-synth-{preset if isinstance(preset, str) else preset.name}"
