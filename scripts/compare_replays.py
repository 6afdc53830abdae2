#!/usr/bin/env python3
"""Compare replays of the same video on two machines (scripts/check-arm64.sh: x86_64 vs arm64).

usage: compare_replays.py [--rtol R] REF_DIR OTHER_DIR [REF_DIR OTHER_DIR ...]

Each DIR is a ``dino-explorer replay --out`` folder (signals.csv, triggers.json). Passes when, for
every pair, every trigger variant has the same triggers (sample index; time equal) and every signal
column agrees within its tolerance (NaN where both are NaN). The tolerances are per column, each
with its argument (:data:`TOLERANCES`, measured with scripts/arm64_stages.py: docs/blueos.md,
"arm64"): exact, absolute, or relative to the column's range over the reference run; ``--rtol``
replaces every range-relative one. For the configured detector it also prints the closest
approach of its smoothed score to its threshold, against how much their difference moved.
Prints one table per pair; exit status 1 when a pair differs, 2 when a folder is unreadable.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import NamedTuple, NoReturn


class Tolerance(NamedTuple):
    kind: str  # "exact", "abs" (|diff| <= value) or "range" (|diff| <= value x the column's range)
    value: float
    why: str


_PATCHES = "from the patch grids, bit-identical on both archs; float64 statistics"
_DIS = (
    "DIS flow on identical grey frames differs by float rounding in OpenCV's SIMD kernels, not "
    "by threads; measured mean flow <= 5.4e-4 px (3e-6 of the 320 x 180 flow image); the "
    "tolerance is 0.005 px at 320 px, 5x that and far below DIS's sub-pixel accuracy"
)
_AFFINE = "measured <= 1e-5 from the same DIS rounding on identical grey frames; 10x that"
_EXCESS = (
    "an error over its expected value, the expectation an online fit on the affine motion, which "
    "carries a DIS difference for its memory; measured <= 1e-6 of the range where DIS agrees (NOAA "
    "clip), no bound where DIS takes another solution (docs/blueos.md)"
)
_GRU = "online-adapted numpy GRU: OpenBLAS's sgemm rounds differently on NEON and AVX2, every step"
TOLERANCES: dict[str, Tolerance] = {
    "t_s": Tolerance("exact", 0.0, "the same frames of the same file"),
    "frame_index": Tolerance("exact", 0.0, "the same frames of the same file"),
    "raw_direct": Tolerance("range", 1e-9, _PATCHES),
    "raw_region": Tolerance("range", 1e-9, _PATCHES),
    "raw_region_slow": Tolerance("range", 1e-9, _PATCHES),
    "m_x": Tolerance("abs", 1.5e-5, _DIS),
    "m_y": Tolerance("abs", 1.5e-5, _DIS),
    "a_tx": Tolerance("abs", 1.5e-5, _DIS),
    "a_ty": Tolerance("abs", 1.5e-5, _DIS),
    "a_div": Tolerance("abs", 1e-4, _AFFINE),
    "a_curl": Tolerance("abs", 1e-4, _AFFINE),
    "a_sh1": Tolerance("abs", 1e-4, _AFFINE),
    "a_sh2": Tolerance("abs", 1e-4, _AFFINE),
    "s_comp": Tolerance("range", 1e-3, _EXCESS),
    "s_direct": Tolerance("range", 1e-3, _EXCESS),
    "smooth_comp": Tolerance("range", 1e-3, _EXCESS),
    "thr_comp": Tolerance("range", 1e-3, _EXCESS),
    "s_naive": Tolerance("range", 1e-3, _GRU),
    "raw_naive": Tolerance("range", 1e-3, _GRU),
    "raw_comp": Tolerance("range", 1e-3, _GRU),
}
DEFAULT = Tolerance("range", 1e-3, "no argument of its own: 1e-3 of its range")


def tolerance(column: str, rtol: float | None) -> Tolerance:
    """The column's tolerance; ``rtol`` (when given) replaces a range-relative one."""
    t = TOLERANCES.get(column, DEFAULT)
    return t._replace(value=rtol) if rtol is not None and t.kind == "range" else t


def _fail(msg: str) -> NoReturn:
    print(f"compare_replays: {msg}", file=sys.stderr)
    sys.exit(2)


def _load(d: Path) -> tuple[list[str], list[list[float]], dict[str, list[dict]]]:
    try:
        with (d / "signals.csv").open(newline="") as fh:
            rows = list(csv.reader(fh))
        header, body = rows[0], [[float(x) for x in r] for r in rows[1:]]
        variants = json.loads((d / "triggers.json").read_text())["variants"]
    except (OSError, ValueError, KeyError, IndexError) as exc:
        _fail(f"{d}: not a readable replay folder ({exc.__class__.__name__}: {exc})")
    if any(len(r) != len(header) for r in body):
        _fail(f"{d}/signals.csv: ragged rows")
    return header, body, {v: t["triggers"] for v, t in variants.items()}


def _margin(header: list[str], s1: list[list[float]], s2: list[list[float]]) -> str:
    """The configured detector's closest approach of smoothed score to threshold (reference run)
    and the largest change of that difference between the runs: a trigger can only move where the
    change reaches the margin."""
    if "smooth_comp" not in header or "thr_comp" not in header:
        return ""
    k, t = header.index("smooth_comp"), header.index("thr_comp")
    pairs = [(a[k] - a[t], b[k] - b[t]) for a, b in zip(s1, s2, strict=True)]
    finite = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y) and (x or y)]
    if not finite:
        return ""
    margin = min(abs(x) for x, _ in finite)
    moved = max(abs(x - y) for x, y in finite)
    return f"  comp: closest |smooth - threshold| {margin:.3g}, its largest change between the runs {moved:.3g}"


def compare(ref: Path, other: Path, rtol: float | None) -> bool:
    h1, s1, t1 = _load(ref)
    h2, s2, t2 = _load(other)
    ok = True
    print(f"\n{ref.name}  vs  {other.name}: {len(s1)} / {len(s2)} samples")
    if h1 != h2 or len(s1) != len(s2):
        print("  DIFFERENT: columns or sample counts differ")
        return False
    print(f"  {'variant':<8} {'triggers':>9} {'same':>5}  indices")
    for v in sorted(set(t1) | set(t2)):
        a, b = t1.get(v, []), t2.get(v, [])
        same = [x["index"] for x in a] == [x["index"] for x in b]
        ok &= same
        print(f"  {v:<8} {len(a):>4}/{len(b):<4} {'yes' if same else 'NO':>5}  {[x['index'] for x in a][:12]}")
    print(f"  {'column':<16} {'max |diff|':>11} {'range':>10} {'rel':>9} {'tolerance':>16} {'samples over':>13}")
    whys: dict[str, list[str]] = {}
    for k, name in enumerate(h1):
        col1, col2 = [r[k] for r in s1], [r[k] for r in s2]
        nan_mismatch = sum(math.isnan(x) != math.isnan(y) for x, y in zip(col1, col2, strict=True))
        finite = [(x, y) for x, y in zip(col1, col2, strict=True) if not (math.isnan(x) or math.isnan(y))]
        if not finite:
            continue
        diff = max(abs(x - y) for x, y in finite)
        span = max(x for x, _ in finite) - min(x for x, _ in finite)
        rel = diff / span if span > 0 else (0.0 if diff == 0 else math.inf)
        tol = tolerance(name, rtol)
        allowed = tol.value * span if tol.kind == "range" else tol.value
        over = sum(abs(x - y) > allowed for x, y in finite) + nan_mismatch
        ok &= over == 0
        flag = "  <-- over tolerance" if over else ""
        shown = "exact" if tol.kind == "exact" else f"{tol.value:.2g}{' x range' if tol.kind == 'range' else ' abs'}"
        print(f"  {name:<16} {diff:>11.3g} {span:>10.3g} {rel:>9.2g} {shown:>16} {over:>13}{flag}")
        whys.setdefault(tol.why, []).append(name)
    if margin := _margin(h1, s1, s2):
        print(margin)
    print("  tolerances' arguments:")
    for why, names in whys.items():
        print(f"    {', '.join(names)}: {why}")
    print(f"  => {'SAME (triggers equal, signals within their tolerances)' if ok else 'DIFFERENT'}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", type=float, help="replaces every range-relative tolerance")
    ap.add_argument("dirs", nargs="+", type=Path)
    a = ap.parse_args()
    if len(a.dirs) % 2 or not (a.rtol is None or (a.rtol >= 0 and math.isfinite(a.rtol))):
        ap.error("give pairs REF OTHER and a finite rtol >= 0")
    results = [compare(a.dirs[i], a.dirs[i + 1], a.rtol) for i in range(0, len(a.dirs), 2)]
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
