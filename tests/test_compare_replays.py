"""scripts/compare_replays.py (the arm64 check's verdict) on hand-made replay folders."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "compare_replays.py"


def _replay(d: Path, s_comp: list[float], trigger_indices: list[int]) -> Path:
    d.mkdir()
    with (d / "signals.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "s_comp", "s_naive"])
        for k, v in enumerate(s_comp):
            w.writerow([k / 10, v, "nan"])
    trig = [{"index": i, "t_s": i / 10, "score": 1.0, "raw": 1.0, "threshold": 0.5} for i in trigger_indices]
    (d / "triggers.json").write_text(json.dumps({"variants": {"comp": {"triggers": trig}}}))
    return d


def _run(*dirs: Path, rtol: str = "1e-3") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--rtol", rtol, *map(str, dirs)], capture_output=True, text=True, timeout=60
    )


def test_same_within_tolerance_differs_beyond_it(tmp_path):
    ref = _replay(tmp_path / "ref", [0.0, 1.0, 2.0, 4.0], [3])
    close = _replay(tmp_path / "close", [0.0, 1.0, 2.003, 4.0], [3])  # 0.003 / range 4 = 7.5e-4
    far = _replay(tmp_path / "far", [0.0, 1.0, 2.01, 4.0], [3])  # 2.5e-3
    moved = _replay(tmp_path / "moved", [0.0, 1.0, 2.0, 4.0], [2])
    assert _run(ref, close).returncode == 0
    out = _run(ref, far)
    assert out.returncode == 1 and "over tolerance" in out.stdout
    assert _run(ref, close, ref, moved).returncode == 1  # one pair's triggers differ
    assert _run(ref, far, rtol="3e-3").returncode == 0


def test_unreadable_folder_is_a_one_line_error(tmp_path):
    ref = _replay(tmp_path / "ref", [0.0, 1.0], [])
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "signals.csv").write_text("t_s,s_comp\n0,1\n1\n")
    out = _run(ref, tmp_path / "broken")
    assert out.returncode == 2 and "compare_replays:" in out.stderr and "Traceback" not in out.stderr
