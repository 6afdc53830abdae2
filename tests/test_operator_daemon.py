"""The daemon feeds the operator page: every analysis step into the trace, every trigger with its
regions (event log and feed alike) and a thumbnail of its own frame; the status at the status rate."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np

from dino_explorer.companion.daemon import Daemon
from dino_explorer.companion.eventlog import EventLog
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames, wait_analysis, wait_until


def test_daemon_feeds_trace_triggers_where_and_thumbnails(tmp_path: Path) -> None:
    video = make_video(tmp_path / "dive.mp4", seconds=10.0, fps=10, change_every_s=3.0)
    cfg = daemon_config(tmp_path, video, surprise={"excess": {"refractory_sec": 1.0}}, mavlink={"status_hz": 5.0})
    frames = video_frames(video)
    src = ListSource(frames, fps=10)
    daemon = Daemon(cfg, src)
    stop = threading.Event()
    th = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
    th.start()
    try:
        src.release.set()
        assert wait_until(lambda: src.delivered >= len(frames), 60.0)
        wait_analysis(daemon)
        feed = daemon.services.operator
        snap = wait_until(lambda: (s := feed.snapshot(-1))["status"].get("analysed") == daemon.steps and s, 5.0)
        assert snap, "status not pushed"
    finally:
        stop.set()
        th.join(30)
    assert [p[0] for p in snap["trace"]] == list(range(daemon.steps))  # every step, in order
    with EventLog(tmp_path / "state" / "events.jsonl") as log:
        recs = list(log.iter_records())
    assert recs, "the scene changes should trigger"
    assert [t["seq"] for t in snap["triggers"]] == [r.seq for r in reversed(recs)]
    for rec, view in zip(reversed(recs), snap["triggers"], strict=True):
        assert rec.where is not None and view["where"] == rec.where.to_dict()
        assert (rec.where.rows, rec.where.cols) == (3, 4)
        assert view["thumb"] is True
        jpeg = feed.thumbnail(rec.seq)
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        # the thumbnail is the trigger's own frame (frame k*10 of the 10 fps video at t = k / 10 s)
        k = round(rec.t_s * 10)
        want = cv2.cvtColor(
            cv2.resize(frames[k][1], (img.shape[1], img.shape[0]), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2BGR
        )
        # compare away from the drawn boxes (and their labels): the pixels outside all of them
        h, w = img.shape[:2]
        outside = np.ones((h, w), bool)
        for bx0, by0, bx1, by1 in rec.where.boxes:
            outside[max(0, int(by0 * h) - 4) : int(by1 * h) + 5, max(0, int(bx0 * w) - 4) : int(bx1 * w) + 5] = False
        assert outside.sum() > 0.2 * h * w
        diff = np.abs(img[outside].astype(int) - want[outside].astype(int)).mean()
        other = np.abs(img[outside].astype(int) - cv2.resize(frames[k - 10][1], (w, h))[..., ::-1][outside]).mean()
        assert diff < 12 < other, f"thumbnail of #{rec.seq}: diff {diff:.1f} to its frame, {other:.1f} to 1 s before"
