"""``DIR/index.html``: the archive's static review page (no server, no network).

Per video: the surprise trace (the replay's ``surprise.png``), each trigger's thumbnail with the
changed region boxed, a link to its clip, and a verdict (agree / reject) for the review kit's
Phase 2 form. ``review.js`` (copied beside the page) keeps the verdicts in the browser's
``localStorage`` and exports them as ``review_form.csv`` -- the columns of
``dino_explorer.companion.eval.review.FORM_COLUMNS``, so ``dino-explorer review import`` reads a video's file
as it is (the all-videos file adds a ``video`` column).
"""

from __future__ import annotations

import html
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dino_explorer.companion.eval.review import FORM_COLUMNS

ASSETS = ("review.js", "review.css")


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _trigger(video: str, n: int, tr: dict[str, Any]) -> str:
    thumb, clip = tr.get("thumbnail"), tr.get("clip")
    region = tr.get("region") or {}
    where = (
        ("whole frame" if region.get("row", -1) < 0 else f"region row {region['row']}, col {region['col']}")
        if region
        else "no picture"
    )
    img = (
        f'<img src="videos/{_e(video)}/{_e(thumb)}" alt="trigger {n} at {tr["t_s"]:.2f} s" loading="lazy">'
        if thumb
        else '<div class="nothumb">no frame</div>'
    )
    link = f'<a href="videos/{_e(video)}/{_e(clip)}">clip</a>' if clip else ""
    return (
        f'<figure class="trigger" data-video="{_e(video)}" data-t="{tr["t_s"]:.3f}" '
        f'data-clip="{_e(f"videos/{video}/{clip}" if clip else "")}">{img}'
        f"<figcaption>t = {tr['t_s']:.2f} s · score {tr['score']:.3g} / τ {tr['threshold']:.3g} · {where} {link}"
        f'<select class="verdict" aria-label="verdict"><option value="">–</option>'
        '<option value="agree">agree</option><option value="reject">reject</option></select>'
        "</figcaption></figure>"
    )


def _video(o: dict[str, Any]) -> str:
    name = o["name"]
    head = f'<h2 id="v-{_e(name)}">{_e(name)}</h2><p class="path">{_e(o["video"])}</p>'
    if o["status"] == "error":
        err = f'<p class="error">{_e(o["error"])}</p>'
        return f'<section class="video failed" data-video="{_e(name)}">{head}{err}</section>'
    trs = o.get("triggers", [])
    meta = (
        f"{o['duration_s']:.1f} s · {o['encoder']} / {o['motion']} · {o['detector']} · "
        f"{len(trs)} {o['variant']} trigger(s)" + (" · finished by an earlier run" if o["status"] == "skipped" else "")
    )
    warn = f'<p class="warning">{_e(o["warning"])}</p>' if o.get("warning") else ""
    body = "".join(_trigger(name, n, tr) for n, tr in enumerate(trs))
    return (
        f'<section class="video" data-video="{_e(name)}">{head}<p>{_e(meta)}</p>{warn}'
        f'<img class="trace" src="videos/{_e(name)}/{_e(o["plot"])}" alt="surprise trace of {_e(name)}">'
        f'<div class="triggers">{body}</div>'
        f'<button type="button" class="export-video" data-video="{_e(name)}">export this video\'s form</button>'
        "</section>"
    )


def render(outcomes: Sequence[dict[str, Any]]) -> str:
    n_trig = sum(len(o.get("triggers", ())) for o in outcomes)
    n_fail = sum(o["status"] == "error" for o in outcomes)
    toc = "".join(
        f'<li><a href="#v-{_e(o["name"])}">{_e(o["name"])}</a> ({len(o.get("triggers", ()))}'
        + (", failed" if o["status"] == "error" else "")
        + ")</li>"
        for o in outcomes
    )
    form = {"columns": list(FORM_COLUMNS)}
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        "<title>DINO-Explorer archive review</title>"
        '<link rel="stylesheet" href="review.css"></head>'
        f'<body data-videos="{len(outcomes)}" data-triggers="{n_trig}">'
        "<header><h1>Archive review</h1>"
        f"<p>{len(outcomes)} video(s), {n_trig} trigger(s), {n_fail} failed. Catalogue: "
        '<a href="catalogue.csv">catalogue.csv</a>, <a href="catalogue.parquet">catalogue.parquet</a>.</p>'
        '<p><label>reviewer <input id="reviewer" autocomplete="off"></label> '
        '<button type="button" id="export-all">export all forms</button> '
        '<span id="status"></span></p>'
        f"<nav><ul>{toc}</ul></nav></header>"
        f"<main>{''.join(_video(o) for o in outcomes)}</main>"
        f'<script type="application/json" id="form-spec">{json.dumps(form)}</script>'
        '<script src="review.js"></script></body></html>\n'
    )


def write_page(out_dir: Path, outcomes: Sequence[dict[str, Any]]) -> Path:
    here = Path(__file__).parent
    for name in ASSETS:
        shutil.copyfile(here / name, out_dir / name)
    tmp = out_dir / ".index.html.tmp"
    tmp.write_text(render(outcomes), encoding="utf-8")
    os.replace(tmp, out_dir / "index.html")
    return out_dir / "index.html"
