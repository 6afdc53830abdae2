"""Log volume under a MAVLink flood: rejected frames are counted, and reach the log as one summary
line per period at most -- pymavlink's own per-frame INFO lines ("new stream", "sig mismatch")
included."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import pytest

from dino_explorer.companion.mavlink.guard import RejectReport
from tests.test_mavlink_link import KEY, Peer, attitude, hb, start_link, wait
from tests.waiting import pace


def test_reject_report_is_one_line_per_period_hand_computed() -> None:
    rep = RejectReport(period_s=60.0)
    assert rep.add("badsig", 100.0) == "1 frame(s) (badsig:1)"  # the first at once
    assert [rep.add("badsig", 100.0 + i) for i in range(1, 59)] == [None] * 58
    assert rep.add("unsigned", 159.9) is None
    # at 160 s: the 58 + 1 since the last line, and this one
    assert rep.add("badsig", 160.0) == "60 frame(s) (badsig:59,unsigned:1) in the last 60 s"
    assert rep.add("crc", 1000.0) == "1 frame(s) (crc:1) in the last 840 s"


@pytest.mark.integration  # real sockets on 127.0.0.1, a few thousand frames
def test_a_wrong_key_flood_adds_a_few_log_lines_not_two_per_frame(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    link, port = start_link(signing_key_file=str(key_file))
    good = Peer(port, key=KEY)
    wrong = Peer(port, key=hashlib.sha256(b"guess").digest())
    unsigned = Peer(port)
    n = 3000
    try:
        with caplog.at_level(logging.DEBUG):
            good.send(hb())
            assert wait(lambda: link.link_up)
            for i in range(n):
                # a new (link, system, component) stream every frame: pymavlink's "new stream" line
                wrong.send(attitude(1000 + i), src=(1 + i % 250, 1 + (i // 250) % 250))
                unsigned.send(attitude(1000 + i))
                if i % 100 == 99:
                    pace(0.01)  # the flood's rate: loopback UDP buffers are small, let the link read
            good.send(attitude(99_000))
            assert wait(lambda: link.drops.get("badsig") + link.drops.get("unsigned") >= 0.9 * 2 * n, 10.0)
        rejected = link.drops.get("badsig") + link.drops.get("unsigned")
        by_pymavlink = [r for r in caplog.records if r.name.startswith("pymavlink")]
        ours = [
            r
            for r in caplog.records
            if r.name == "dino_explorer.companion.mavlink.link" and "rejected" in r.getMessage()
        ]
        assert by_pymavlink == [], by_pymavlink[:3]  # the probe saw 14,373 lines for 20,000 frames
        assert 1 <= len(ours) <= 2, [r.getMessage() for r in ours]  # the first at once; the next after 60 s
        total_bytes = sum(len(r.getMessage()) for r in caplog.records)
        assert total_bytes < 4000, total_bytes
        assert rejected >= 0.9 * 2 * n
        link.check()
    finally:
        link.stop()
        for p in (good, wrong, unsigned):
            p.close()
