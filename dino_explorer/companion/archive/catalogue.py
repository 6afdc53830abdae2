"""The archive's catalogue: one row per trigger (and one per video that failed), CSV and Parquet.

Paths (``thumbnail``, ``clip``, ``plot``) are relative to the archive's output folder, so the
folder can be moved or served as it is. Both files are written to a temporary name and renamed.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

COLUMNS: tuple[tuple[str, str], ...] = (  # (name, arrow type)
    ("video", "string"),
    ("video_path", "string"),
    ("status", "string"),  # done | skipped (finished by an earlier run) | error
    ("error", "string"),
    ("warning", "string"),
    ("duration_s", "float64"),
    ("variant", "string"),
    ("trigger", "int64"),  # 0-based number of the trigger in its video
    ("index", "int64"),  # its analysis sample
    ("t_s", "float64"),
    ("score", "float64"),  # smoothed surprise at the peak
    ("raw", "float64"),
    ("threshold", "float64"),
    ("encoder", "string"),
    ("motion", "string"),
    ("detector", "string"),
    ("config_sha256", "string"),
    ("video_sha256", "string"),
    ("thumbnail", "string"),
    ("clip", "string"),
    ("plot", "string"),
    ("region_row", "int64"),  # -1: the whole frame
    ("region_col", "int64"),
    ("region_x0", "int64"),
    ("region_y0", "int64"),
    ("region_x1", "int64"),
    ("region_y1", "int64"),
)
NAMES = tuple(n for n, _ in COLUMNS)


def _rel(name: str, path: object) -> str | None:
    return None if path is None else f"videos/{name}/{path}"


def rows(outcomes: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for o in outcomes:
        base = dict.fromkeys(NAMES) | {
            "video": o["name"],
            "video_path": o["video"],
            "status": o["status"],
            "error": o.get("error"),
        }
        if o["status"] == "error":
            out.append(base)
            continue
        base |= {k: o.get(k) for k in ("warning", "duration_s", "variant", "encoder", "motion", "detector")}
        base |= {"config_sha256": o["config_sha256"], "video_sha256": o["video_sha256"]}
        base["plot"] = _rel(o["name"], o.get("plot"))
        for n, tr in enumerate(o["triggers"]):
            region = tr.get("region") or {}
            out.append(
                base
                | {k: tr[k] for k in ("index", "t_s", "score", "raw", "threshold")}
                | {
                    "trigger": n,
                    "thumbnail": _rel(o["name"], tr.get("thumbnail")),
                    "clip": _rel(o["name"], tr.get("clip")),
                }
                | {f"region_{k}": region.get(k) for k in ("row", "col", "x0", "y0", "x1", "y1")}
            )
    return out


def write_csv(path: Path, table: list[dict[str, Any]]) -> Path:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, NAMES)
        w.writeheader()
        for r in table:
            w.writerow({k: ("" if v is None else f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    os.replace(tmp, path)
    return path


def write_parquet(path: Path, table: list[dict[str, Any]]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([(n, getattr(pa, t)()) for n, t in COLUMNS])
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.Table.from_pylist(table, schema=schema), tmp)
    os.replace(tmp, path)
    return path
