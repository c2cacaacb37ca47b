"""The constants of protocol ``suctionnet-v1`` (PROTOCOL.md), in one place.

Every other module imports its numbers from here; nothing else hard-codes them.
"""

from __future__ import annotations

import math

PROTOCOL_ID = "suctionnet-v1"

# --- §1 layout --------------------------------------------------------------------------
CAMERAS: tuple[str, ...] = ("realsense", "kinect")
ARRAY_KEY = "arr_0"
MIN_COLUMNS = 7
COL_SCORE = 0
COL_DIR = slice(1, 4)
COL_POINT = slice(4, 7)

#: split name -> scene ids (the official benchmark).
OFFICIAL_SPLITS: dict[str, tuple[int, ...]] = {
    "train": tuple(range(0, 100)),
    "test_seen": tuple(range(100, 130)),
    "test_similar": tuple(range(130, 160)),
    "test_novel": tuple(range(160, 190)),
}
TEST_SPLITS: tuple[str, ...] = ("test_seen", "test_similar", "test_novel")
OFFICIAL_VIEWS = 256

# --- §3 per scene -----------------------------------------------------------------------
VOXEL_SIZE = 0.005  # m, model down-sampling
TABLE_X = (0.0, 1.0, 100, -0.5)  # linspace(start, stop, num) + offset
TABLE_Y = (0.0, 1.0, 100, -0.5)
TABLE_Z = (0.0, 0.05, 5, -0.05)

# --- §4.1 NMS -----------------------------------------------------------------------------
NMS_DIST = 0.02  # m, strict
NMS_DOT_MIN = -1.0
NMS_DOT_MAX = 1.0

# --- §4.3 cap ---------------------------------------------------------------------------
MAX_PER_OBJECT = 10

# --- §4.4 collision -----------------------------------------------------------------------
COLLISION_BOX_MARGIN = 0.05  # m, around the assigned object's model
CUP_RADIUS = 0.01  # m, cylinder radius for collision
CUP_MIN_DEPTH = 0.01  # m, strict, along the approach axis
CUP_MAX_DEPTH = 0.1  # m, strict

# --- §4.5 seal ----------------------------------------------------------------------------
SEAL_BINS = 72
SEAL_RADIUS = 0.01  # m, ideal cup rim radius
SEAL_RING_INNER = 0.009  # m, strict
SEAL_RING_OUTER = 0.011  # m, strict
SEAL_INSIDE_HEIGHT = 0.005  # m, a point inside the cup higher than this fails the seal
SEAL_Z_OFFSET = 10.0  # subtracted from ring z (kept: it changes rounding)
SEAL_FIT_SCALE = 1e5

# --- §4.6 wrench ------------------------------------------------------------------------
GRAVITY = 9.8
WRENCH_LIMIT = 15.6 * 0.01 * math.pi  # N·m

# --- §4.7 precision ---------------------------------------------------------------------
TOP_K = 50
THRESHOLDS: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8)

# --- §5 metrics names (the golden summary.json names) -----------------------------------
METRIC_NAMES: tuple[str, ...] = (
    "AP", "AP_0.2", "AP_0.4", "AP_0.6", "AP_0.8",
    "AP_top1", "AP_top1_0.2", "AP_top1_0.4", "AP_top1_0.6", "AP_top1_0.8",
)
#: the paper's table columns
PAPER_METRICS: tuple[str, ...] = ("AP", "AP_0.8", "AP_0.4", "AP_top1", "AP_top1_0.8", "AP_top1_0.4")

# --- per-suction outcomes (failure causes; the 3-D view's colours) ------------------------
#: outcome of one scored suction, best first (``evaluator.scene.classify_outcomes``): the names of
#: ``SceneResult.failures()``, of the worker's 3-D view cache and of the web pages
OUTCOMES: tuple[str, ...] = ("success", "below_threshold", "wrench_failed", "seal_failed", "collided")
#: the failure count of top-50 slots with no kept suction at all
NO_SUCTION = "missing"

# --- §6 validation policy ---------------------------------------------------------------
DEFAULT_MAX_ROWS = 4096
DIRECTION_NORM_TOL = 1e-3
#: widest accepted view array (columns beyond the first 7 are ignored by the scorer)
MAX_COLUMNS = 64
#: accepted element types of a view array (numpy ``dtype.str`` without byte order)
ARRAY_DTYPES: tuple[str, ...] = ("f2", "f4", "f8")
#: longest accepted ``.npy`` header (magic + version + length + dict), bytes (numpy's own default cap)
MAX_NPY_HEADER_BYTES = 10_000
#: largest accepted expanded/compressed size ratio of one ``.npy`` inside an ``.npz``
MAX_NPY_RATIO = 200.0
#: an ``.npy`` smaller than this (bytes) is not judged by its compression ratio
NPY_RATIO_MIN_BYTES = 1 << 20
#: most entries accepted in one ``.npz`` (a view file holds one array)
MAX_NPZ_ENTRIES = 16
#: most entries accepted in a submission archive's directory (every view of every split fits)
MAX_ARCHIVE_MEMBERS = 300_000


def split_of_scene(scene_id: int) -> str:
    """Official split name of a scene id (0–189)."""
    for name, ids in OFFICIAL_SPLITS.items():
        if scene_id in ids:
            return name
    raise ValueError(f"scene id {scene_id} is outside the official range 0-189")


def view_name(view: int) -> str:
    """File stem of a view, ``%04d``."""
    return f"{view:04d}"


def scene_dir(scene_id: int) -> str:
    return f"scene_{scene_id:04d}"
