"""Time the Normal-STD baseline on a 1280×720 view: prints ms/view (target ≤ 500 ms on one core).

    python bench/baseline_speed.py                       # analytic table + boxes + sphere view
    python bench/baseline_speed.py --data DATA --scene 100 --camera realsense --view 0

The analytic view is ray-cast by ``tests/baselines/analytic.py`` with 1 mm depth noise. Image reading is
not timed (only ``normal_std_view``), unless ``--with-io`` is given for a dataset view.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluator.baselines.normal_std import normal_std_view
from evaluator.baselines.views import ViewImages, load_view_images


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None)
    parser.add_argument("--scene", type=int, default=100)
    parser.add_argument("--camera", default="realsense")
    parser.add_argument("--view", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--with-io", action="store_true", help="include reading the PNGs (dataset views only)")
    args = parser.parse_args()
    if args.data is None:
        from tests.baselines.analytic import render

        scene = render(1280, 720, noise=0.001)
        load = lambda: ViewImages(scene.depth, scene.label, scene.intrinsics)  # noqa: E731 -- a named one-line key/helper reads better than a def here
        what = "analytic 1280x720"
    else:
        cached = load_view_images(args.data, args.scene, args.camera, args.view)
        load = (lambda: load_view_images(args.data, args.scene, args.camera, args.view)) if args.with_io else (lambda: cached)
        what = f"{args.data} scene {args.scene} {args.camera} view {args.view} {cached.depth.shape[1]}x{cached.depth.shape[0]}"
    normal_std_view(load())  # warm-up
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        rows = normal_std_view(load())
        times.append(time.perf_counter() - start)
    times.sort()
    print(f"normal-std on {what}: median {1000 * times[len(times) // 2]:.1f} ms/view, "
          f"min {1000 * times[0]:.1f} ms, {rows.shape[0]} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
