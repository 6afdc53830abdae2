"""``dino-explorer review export|import``: the two-phase review kit."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import load_annotations, read_json
from dino_explorer.companion.eval.inputs import load_trigger_times
from dino_explorer.companion.eval.review import export_review, merge_verdicts, read_form
from dino_explorer.companion.video import probe


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="review_verb", metavar="{export,import}")
    sub.required = True
    e = sub.add_parser("export", help="clips ±3 s around triggers outside reviewers' Phase 1 intervals + a CSV form")
    e.add_argument("--video", type=Path, required=True, help="the video the triggers came from")
    e.add_argument("--annotations", type=Path, required=True, help="annotation JSON with the Phase 1 intervals")
    e.add_argument("--triggers", type=Path, required=True, help='triggers.json of replay or {"triggers": [...]}')
    e.add_argument("--variant", default="comp", help="variant in a replay triggers.json (default comp)")
    e.add_argument("--out", type=Path, required=True, help="folder for the clips and review_form.csv")
    e.add_argument("--window", type=float, default=3.0, help="clip half-width in s (default 3)")
    e.add_argument("--tol", type=float, default=0.0, help="widen Phase 1 intervals by this many s (default 0)")
    i = sub.add_parser("import", help="merge a filled review form into the annotation file as phase2")
    i.add_argument("--annotations", type=Path, required=True, help="annotation JSON to update")
    i.add_argument("--form", type=Path, required=True, help="filled review_form.csv (verdict: agree/reject)")
    i.add_argument("--out", type=Path, default=None, help="write here instead of updating --annotations in place")


def main(args: argparse.Namespace) -> int:
    if args.review_verb == "export":
        if args.window <= 0 or args.tol < 0:
            raise UserError(f"--window must be > 0 and --tol >= 0, got {args.window} and {args.tol}")
        info = probe(args.video)
        duration = info.n_frames / info.fps if info.n_frames and info.fps else info.duration_s or None
        ann = load_annotations(args.annotations, duration)
        triggers = load_trigger_times(args.triggers, args.variant)
        res = export_review(args.video, ann, triggers, args.out, args.window, args.tol)
        rows = sum(len(it.reviewers) for it in res.items)
        print(
            f"{len(res.items)} of {len(triggers)} triggers need review ({rows} form rows); "
            f"wrote {len(res.items)} clips and {res.form}"
        )
        return 0
    ann = load_annotations(args.annotations)
    verdicts, blank = read_form(args.form)
    merged = merge_verdicts(ann, verdicts)
    out = args.out or args.annotations
    doc = read_json(args.annotations)  # keep every other key of the file as it was
    doc["phase2"] = merged.to_dict()["phase2"]
    Path(out).write_text(json.dumps(doc, indent=2) + "\n")
    print(
        f"merged {len(verdicts)} verdicts ({blank} blank rows skipped) into {out}: {len(merged.phase2)} phase2 entries"
    )
    return 0
