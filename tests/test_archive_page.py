"""The archive's review page in Debian's headless Chromium, driven over the DevTools protocol
(``--remote-debugging-pipe``: NUL-separated JSON on fds 3/4): it opens from disk without an
error, shows every trigger, its images load, and the exported form is what the review kit reads."""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from dino_explorer.companion.archive.executor import SerialExecutor
from dino_explorer.companion.archive.runner import run_archive
from dino_explorer.companion.eval.review import read_form
from tests.archive_support import config, cut_frames
from tests.conftest import write_video

CHROMIUM = shutil.which("chromium")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
    pytest.mark.timeout(900),
    pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (scripts/setup.sh installs it)"),
]


class DevTools:
    """The DevTools protocol over Chromium's pipe: commands out on its fd 3, replies and events on fd 4."""

    def __init__(self, profile: Path) -> None:
        to_chrome_r, self._to = os.pipe()
        self._from, from_chrome_w = os.pipe()
        flags = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={profile}",
            "--remote-debugging-pipe",
            "--window-size=1280,900",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            ["bash", "-c", f'exec "$@" 3<&{to_chrome_r} 4>&{from_chrome_w}', "_", str(CHROMIUM), *flags],
            pass_fds=(to_chrome_r, from_chrome_w),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._next = 0
        self.events: list[dict[str, Any]] = []

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from], [], [], left)[0]:
                raise TimeoutError("chromium did not answer in time")
            chunk = os.read(self._from, 1 << 16)
            if not chunk:
                raise EOFError("chromium closed its DevTools pipe")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(
        self, method: str, params: dict[str, Any] | None = None, session: str | None = None, timeout: float = 60.0
    ) -> dict[str, Any]:
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            m = self._read(deadline)
            if m.get("id") == self._next:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]
            self.events.append(m)

    def wait_event(self, method: str, timeout: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        for m in self.events:
            if m.get("method") == method:
                return m
        while True:
            m = self._read(deadline)
            self.events.append(m)
            if m.get("method") == method:
                return m

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (OSError, EOFError, TimeoutError, RuntimeError):
            pass
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        os.close(self._to)
        os.close(self._from)


def _eval(dt: DevTools, session: str, expr: str) -> Any:
    r = dt.call("Runtime.evaluate", {"expression": expr, "awaitPromise": True, "returnByValue": True}, session)
    if "exceptionDetails" in r:
        raise AssertionError(f"{expr}: {r['exceptionDetails']}")
    return r["result"].get("value")


@pytest.fixture(scope="module")
def archive_dir(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    write_video(src / "dive one.mp4", cut_frames(1, 150, 100))  # 5 s, a cut at 3.33 s
    write_video(src / "dive,two.mp4", cut_frames(5, 120, 84))  # 4 s, a cut at 2.8 s
    (src / "corrupt.mp4").write_bytes(b"\x00" * 4096)
    out = tmp_path_factory.mktemp("archive")
    run_archive([src], out, config(), SerialExecutor(), progress=False)
    return out


def test_review_page_in_headless_chromium(archive_dir: Path, tmp_path: Path) -> None:
    doc = json.loads((archive_dir / "archive.json").read_text())
    expected = [(v["name"], t["t_s"], t["clip"]) for v in doc["videos"] for t in v.get("triggers", [])]
    assert len(expected) >= 2
    dt = DevTools(tmp_path / "profile")
    try:
        target = dt.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = dt.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            dt.call(f"{domain}.enable", session=session)
        url = (archive_dir / "index.html").as_uri() + "?reviewer=alice"
        dt.call("Page.navigate", {"url": url}, session)
        dt.wait_event("Page.loadEventFired")
        assert _eval(dt, session, "document.querySelectorAll('figure.trigger').length") == len(expected)
        assert _eval(dt, session, "window.reviewForm.count") == len(expected)
        assert _eval(dt, session, "document.querySelectorAll('section.failed').length") == 1
        # every image (trace plots, thumbnails; lazy ones forced) decodes
        broken = _eval(
            dt,
            session,
            """Promise.all(Array.from(document.images).map(i => {
            i.loading = 'eager'; return i.decode().then(() => null, () => i.src); })).then(r => r.filter(Boolean))""",
        )
        assert broken == []
        assert _eval(dt, session, "document.images.length") == 2 + len(expected)
        # fill the form: agree, reject, agree, ...; one left blank
        filled = _eval(
            dt,
            session,
            """(() => {
            const sels = Array.from(document.querySelectorAll('select.verdict'));
            sels.forEach((s, k) => { s.value = k === sels.length - 1 ? '' : (k % 2 ? 'reject' : 'agree');
                                     s.dispatchEvent(new Event('change')); });
            return document.getElementById('status').textContent; })()""",
        )
        assert filled == f"{len(expected) - 1} of {len(expected)} trigger(s) judged"
        all_csv = _eval(dt, session, "window.reviewForm.csv(null)")
        one_csv = _eval(dt, session, "window.reviewForm.csv('dive_one')")
        size = dt.call("Page.getLayoutMetrics", session=session)["cssContentSize"]
        clip = {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1}
        shot = dt.call(
            "Page.captureScreenshot", {"format": "png", "clip": clip, "captureBeyondViewport": True}, session
        )["data"]
        errors = [
            m
            for m in dt.events
            if m.get("method") == "Runtime.exceptionThrown"
            or (m.get("method") == "Log.entryAdded" and m["params"]["entry"]["level"] == "error")
            or (m.get("method") == "Runtime.consoleAPICalled" and m["params"]["type"] == "error")
        ]
        assert errors == []
    finally:
        dt.close()
    (tmp_path / "review_page.png").write_bytes(base64.b64decode(shot))
    assert (tmp_path / "review_page.png").stat().st_size > 10_000  # kept beside the test's other files
    # the review kit reads the exported forms as they are
    (tmp_path / "all.csv").write_text(all_csv)
    verdicts, blank = read_form(tmp_path / "all.csv")
    assert blank == 1
    want = [("alice", t, "reject" if k % 2 else "agree") for k, (_v, t, _c) in enumerate(expected[:-1])]
    assert [(v.reviewer, v.trigger_s, v.verdict) for v in verdicts] == want
    (tmp_path / "one.csv").write_text(one_csv)
    ones, _ = read_form(tmp_path / "one.csv")
    assert len(ones) == sum(v == "dive_one" for v, _t, _c in expected)
    rows = all_csv.splitlines()
    assert rows[0] == "reviewer,trigger_s,verdict,clip,video"
    for (video, _t, clip), row in zip(expected, rows[1:], strict=True):
        assert row.endswith(f",videos/{video}/{clip},{video}") and (archive_dir / "videos" / video / clip).is_file()
