"""scripts/compare_replays.py's per-column tolerances (exact, absolute, range-relative) and the
trigger margin it reports, on hand-made replay folders."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "compare_replays.py"
COLUMNS = ["t_s", "m_x", "raw_region", "smooth_comp", "thr_comp"]
BASE = {
    "t_s": [0.0, 0.1, 0.2, 0.3],
    "m_x": [0.0, 1e-3, 2e-3, 1e-3],
    "raw_region": [1.0, 2.0, 3.0, 5.0],
    "smooth_comp": [0.5, 1.0, 3.0, 1.0],
    "thr_comp": [2.0, 2.0, 2.0, 2.0],
}


def _replay(d: Path, **changes: tuple[int, float]) -> Path:
    cols = {k: list(v) for k, v in BASE.items()}
    for name, (i, delta) in changes.items():
        cols[name][i] += delta
    d.mkdir()
    with (d / "signals.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(zip(*(cols[c] for c in COLUMNS), strict=True))
    (d / "triggers.json").write_text(json.dumps({"variants": {"comp": {"triggers": [{"index": 2}]}}}))
    return d


def _run(ref: Path, other: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(SCRIPT), *extra, str(ref), str(other)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def test_each_column_has_its_own_kind_of_tolerance(tmp_path: Path) -> None:
    ref = _replay(tmp_path / "ref")
    # m_x: absolute 1.5e-5, whatever its range (here 2e-3: 1e-5 is 5e-3 of it, over 1e-3 x range)
    assert _run(ref, _replay(tmp_path / "mx_in", m_x=(1, 1e-5))).returncode == 0
    out = _run(ref, _replay(tmp_path / "mx_out", m_x=(1, 2e-5)))
    assert out.returncode == 1 and "m_x" in out.stdout.split("over tolerance")[0].splitlines()[-1]
    # t_s: exact; raw_region: 1e-9 of its range (4): 1e-8 is over
    assert _run(ref, _replay(tmp_path / "t", t_s=(3, 1e-9))).returncode == 1
    assert _run(ref, _replay(tmp_path / "r", raw_region=(2, 1e-8))).returncode == 1
    assert _run(ref, _replay(tmp_path / "r2", raw_region=(2, 1e-9))).returncode == 0
    # --rtol replaces the range-relative ones only: raw_region passes, m_x still fails
    assert _run(ref, _replay(tmp_path / "r3", raw_region=(2, 1e-3)), "--rtol", "1e-3").returncode == 0
    assert _run(ref, _replay(tmp_path / "mx2", m_x=(1, 2e-5)), "--rtol", "1").returncode == 1


def test_reports_the_margin_and_every_argument(tmp_path: Path) -> None:
    ref = _replay(tmp_path / "ref")
    out = _run(ref, _replay(tmp_path / "o", smooth_comp=(1, 1e-3)))
    # closest approach of smooth to threshold: |1.0 - 2.0| at samples 1 and 3; moved by 1e-3
    assert "closest |smooth - threshold| 1, its largest change between the runs 0.001" in out.stdout
    assert "m_x: DIS flow on identical grey frames" in out.stdout
    assert "t_s: the same frames of the same file" in out.stdout
