#!/usr/bin/env python3
"""Compare replays of the same video on two machines (scripts/check-arm64.sh: x86_64 vs arm64).

usage: compare_replays.py [--rtol R] REF_DIR OTHER_DIR [REF_DIR OTHER_DIR ...]

Each DIR is a ``dino-explorer replay --out`` folder (signals.csv, triggers.json). Passes when, for
every pair, every trigger variant has the same triggers (sample index; time equal) and every signal
column agrees within ``R`` of that column's range over the reference run (NaN where both are NaN).
Prints one table per pair; exit status 1 when a pair differs, 2 when a folder is unreadable.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import NoReturn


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


def compare(ref: Path, other: Path, rtol: float) -> bool:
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
    print(f"  {'column':<16} {'max |diff|':>11} {'range':>10} {'rel':>9}")
    for k, name in enumerate(h1):
        col1, col2 = [r[k] for r in s1], [r[k] for r in s2]
        nan_mismatch = sum(math.isnan(x) != math.isnan(y) for x, y in zip(col1, col2, strict=True))
        finite = [(x, y) for x, y in zip(col1, col2, strict=True) if not (math.isnan(x) or math.isnan(y))]
        if not finite:
            continue
        diff = max(abs(x - y) for x, y in finite)
        span = max(x for x, _ in finite) - min(x for x, _ in finite)
        rel = diff / span if span > 0 else (0.0 if diff == 0 else math.inf)
        bad = nan_mismatch > 0 or rel > rtol
        ok &= not bad
        flag = "  <-- over tolerance" if bad else ""
        print(f"  {name:<16} {diff:>11.3g} {span:>10.3g} {rel:>9.2g}{flag}")
    print(f"  => {f'SAME (triggers equal, signals within rtol {rtol:g})' if ok else 'DIFFERENT'}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", type=float, default=1e-3)
    ap.add_argument("dirs", nargs="+", type=Path)
    a = ap.parse_args()
    if len(a.dirs) % 2 or not (a.rtol >= 0 and math.isfinite(a.rtol)):
        ap.error("give pairs REF OTHER and a finite rtol >= 0")
    results = [compare(a.dirs[i], a.dirs[i + 1], a.rtol) for i in range(0, len(a.dirs), 2)]
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
