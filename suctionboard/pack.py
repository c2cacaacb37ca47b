"""``suctionboard pack``: the ground-truth-free part of scoring done client-side, to shrink uploads.

Each view is sorted by score (stable) and reduced to its NMS survivors (PROTOCOL §4.1) and the
seven protocol columns. NMS is idempotent — survivors never suppress each other — so the server's
own NMS then changes nothing and the scores are identical to those of the unpacked submission.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from evaluator import protocol as P
from evaluator.nms import nms, order_by_score
from evaluator.submission import open_submission, parse_member


def pack_view(arr: np.ndarray) -> np.ndarray:
    """NMS survivors of one view, score order, columns 0–6, in the array's own dtype."""
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] < P.MIN_COLUMNS:
        return arr  # left for the validator to report
    rows = arr[:, : P.MIN_COLUMNS]
    ordered = rows[order_by_score(rows[:, P.COL_SCORE])]
    keep = nms(ordered.astype(np.float64))
    return np.ascontiguousarray(ordered[keep])


def pack_submission(dump: str | Path, out: str | Path, *, camera: str | None = None,
                    on_file: Callable[[int, int], None] | None = None, max_rows: int = P.DEFAULT_MAX_ROWS) -> dict:
    """Write ``out`` (.zip, deflated) with every view of ``dump`` packed. Returns size figures.

    ``max_rows``: the row limit each view is read with (the server's, ``GET /benchmarks`` ``max_rows``,
    when packing for an upload; a view beyond it is refused before any allocation).
    Only layout-conforming view files (of ``camera`` when given) are packed; others are dropped.
    The zip is written to a temporary name and renamed, so a failure leaves nothing behind.
    """
    out = Path(out)
    tmp = out.with_name(out.name + ".part")
    rows_in = rows_out = files = 0
    try:
        with open_submission(dump, max_rows=max_rows) as reader, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            members = [m for m in reader.members() if parse_member(m) and (camera is None or parse_member(m)[2] == camera)]
            for i, m in enumerate(members):
                arr = reader.load(m)
                packed = pack_view(arr)
                rows_in += arr.shape[0] if arr.ndim == 2 else 0
                rows_out += packed.shape[0] if packed.ndim == 2 else 0
                buf = io.BytesIO()
                np.savez(buf, packed)
                zf.writestr(m, buf.getvalue())
                files += 1
                if on_file is not None:
                    on_file(i + 1, len(members))
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    src = Path(dump)
    size_in = src.stat().st_size if src.is_file() else sum(p.stat().st_size for p in src.rglob("*") if p.is_file())
    return {"files": files, "rows_in": rows_in, "rows_out": rows_out, "bytes_in": size_in,
            "bytes_out": out.stat().st_size}
