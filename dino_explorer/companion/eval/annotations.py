"""Reviewer annotations: load / validate / import / write, and the Phase 1 / Phase 2 consensus.

File format (docs/design.md, "Metrics")::

    {"phase1":   [{"reviewer": "r1", "start_s": 1.0, "end_s": 4.5, "category": "spatial"}, ...],
     "phase2":   [{"reviewer": "r1", "trigger_s": 12.3, "verdict": "agree"}, ...],     # optional
     "maneuvers": [{"start_s": 30.0, "end_s": 34.0, "kind": "yaw"}, ...]}               # optional

An optional top-level ``"reviewers": [...]`` names the whole Phase 1 pool (including reviewers
who marked nothing); without it the pool is everyone who appears in ``phase1``. Other top-level
keys (a simulator's ground truth, say) are ignored.

Consensus rules (decided here, documented in docs/eval.md):

- *Majority* means a **strict** majority: more than ``N / 2`` of the ``N`` Phase 1 reviewers of
  the pool (2 of 3, 3 of 4, 3 of 5). A reviewer's own overlapping intervals of one
  category count once.
- A Phase 1 consensus event is a maximal span, per category, where the number of reviewers
  covering it is at least that majority. Intervals are half-open ``[start, end)`` for this
  count: intervals that only touch do not overlap, and a zero-length mark never makes consensus.
  Events of different categories are separate events even where they overlap in time.
- A Phase 2 trigger (verdicts grouped by ``trigger_s`` rounded to the millisecond) is confirmed
  when more than half of the reviewers who gave a verdict on it said ``agree``.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dino_explorer.companion.errors import UserError

CATEGORIES: tuple[str, ...] = ("spatial", "environmental", "behavior")
VERDICTS: tuple[str, ...] = ("agree", "reject")
CSV_COLUMNS: tuple[str, ...] = ("reviewer", "start_s", "end_s", "category")


@dataclass(frozen=True)
class Interval:
    reviewer: str
    start_s: float
    end_s: float
    category: str


@dataclass(frozen=True)
class Verdict:
    reviewer: str
    trigger_s: float
    verdict: str


@dataclass(frozen=True)
class Maneuver:
    start_s: float
    end_s: float
    kind: str = ""


@dataclass(frozen=True)
class Event:
    """A reference event ``[start_s, end_s]``; Phase 2 confirmations have ``start_s == end_s``."""

    start_s: float
    end_s: float
    category: str = ""


@dataclass(frozen=True)
class Annotations:
    phase1: tuple[Interval, ...] = ()
    phase2: tuple[Verdict, ...] = ()
    maneuvers: tuple[Maneuver, ...] = ()
    declared_reviewers: tuple[str, ...] = ()
    source: str = field(default="<memory>", compare=False)

    @property
    def reviewers(self) -> tuple[str, ...]:
        """The Phase 1 reviewer pool: the optional top-level ``reviewers`` list (which may name
        reviewers who marked nothing), else everyone who appears in ``phase1``."""
        return self.declared_reviewers or tuple(sorted({iv.reviewer for iv in self.phase1}))

    def consensus(self) -> list[Event]:
        return consensus_events(self.phase1, len(self.reviewers))

    def to_dict(self) -> dict[str, Any]:
        head: dict[str, Any] = {"reviewers": list(self.declared_reviewers)} if self.declared_reviewers else {}
        return head | {
            "phase1": [
                {"reviewer": i.reviewer, "start_s": i.start_s, "end_s": i.end_s, "category": i.category}
                for i in self.phase1
            ],
            "phase2": [{"reviewer": v.reviewer, "trigger_s": v.trigger_s, "verdict": v.verdict} for v in self.phase2],
            "maneuvers": [{"start_s": m.start_s, "end_s": m.end_s, "kind": m.kind} for m in self.maneuvers],
        }


# ----------------------------------------------------------------------------- parsing


def _number(value: Any, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UserError(f"{where}: {key} must be a finite number, got {value!r}")
    return float(value)


def _text(value: Any, where: str, key: str) -> str:
    if not isinstance(value, (str, int)) or isinstance(value, bool) or str(value) == "":
        raise UserError(f"{where}: {key} must be a non-empty string, got {value!r}")
    return str(value)


def _entry(raw: Any, where: str, keys: Sequence[str]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise UserError(f"{where}: expected an object with keys {list(keys)}, got {raw!r}")
    missing = [k for k in keys if k not in raw]
    if missing:
        raise UserError(f"{where}: missing key(s) {missing} (entry {raw!r})")
    return raw


def _span(start: float, end: float, where: str, duration_s: float | None) -> None:
    if start < 0:
        raise UserError(f"{where}: start_s {start} is negative")
    if end < start:
        raise UserError(f"{where}: end_s {end} < start_s {start}")
    if duration_s is not None and end > duration_s + 1e-6:
        raise UserError(f"{where}: end_s {end} is past the video duration {duration_s} s")


def parse_interval(raw: Any, where: str, duration_s: float | None = None) -> Interval:
    d = _entry(raw, where, CSV_COLUMNS)
    start, end = _number(d["start_s"], where, "start_s"), _number(d["end_s"], where, "end_s")
    category = str(d["category"]).strip().lower()
    if category not in CATEGORIES:
        raise UserError(f"{where}: unknown category {d['category']!r} (valid: {', '.join(CATEGORIES)})")
    _span(start, end, where, duration_s)
    return Interval(_text(d["reviewer"], where, "reviewer"), start, end, category)


def parse_verdict(raw: Any, where: str, duration_s: float | None = None) -> Verdict:
    d = _entry(raw, where, ("reviewer", "trigger_s", "verdict"))
    t = _number(d["trigger_s"], where, "trigger_s")
    verdict = str(d["verdict"]).strip().lower()
    if verdict not in VERDICTS:
        raise UserError(f"{where}: unknown verdict {d['verdict']!r} (valid: {', '.join(VERDICTS)})")
    _span(t, t, where, duration_s)
    return Verdict(_text(d["reviewer"], where, "reviewer"), t, verdict)


def parse_maneuver(raw: Any, where: str, duration_s: float | None = None) -> Maneuver:
    d = _entry(raw, where, ("start_s", "end_s"))
    start, end = _number(d["start_s"], where, "start_s"), _number(d["end_s"], where, "end_s")
    _span(start, end, where, duration_s)
    return Maneuver(start, end, str(d.get("kind", "")))


def parse_annotations(data: Any, source: str, duration_s: float | None = None) -> Annotations:
    """Validate a decoded annotation document; every error names ``source`` and the entry."""
    if not isinstance(data, dict):
        raise UserError(f"{source}: expected a JSON object with 'phase1', got {type(data).__name__}")
    if "phase1" not in data:
        raise UserError(f"{source}: missing key 'phase1'")
    out: dict[str, list[Any]] = {}
    for key, parser in (("phase1", parse_interval), ("phase2", parse_verdict), ("maneuvers", parse_maneuver)):
        items = data.get(key, [])
        if items is None:
            items = []
        if not isinstance(items, list):
            raise UserError(f"{source}: '{key}' must be a list, got {type(items).__name__}")
        out[key] = [parser(item, f"{source}: {key}[{i}]", duration_s) for i, item in enumerate(items)]
    declared = data.get("reviewers") or []
    if not isinstance(declared, list):
        raise UserError(f"{source}: 'reviewers' must be a list of names, got {declared!r}")
    pool = tuple(_text(r, f"{source}: reviewers[{i}]", "reviewer") for i, r in enumerate(declared))
    for i, iv in enumerate(out["phase1"]):
        if pool and iv.reviewer not in pool:
            raise UserError(f"{source}: phase1[{i}]: reviewer {iv.reviewer!r} is not in 'reviewers' {list(pool)}")
    return Annotations(tuple(out["phase1"]), tuple(out["phase2"]), tuple(out["maneuvers"]), pool, source)


def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON: {exc}") from None


def load_annotations(path: Path, duration_s: float | None = None) -> Annotations:
    return parse_annotations(read_json(path), str(path), duration_s)


def import_csv(path: Path, duration_s: float | None = None) -> Annotations:
    """Phase 1 intervals from a CSV with a header ``reviewer,start_s,end_s,category``."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in CSV_COLUMNS if c not in header]
            if missing:
                raise UserError(f"{path}: missing column(s) {missing}; header is {header}")
            rows = [{k.strip(): v for k, v in row.items() if k is not None} for row in reader]
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    intervals = []
    for n, row in enumerate(rows, start=2):  # line 1 is the header
        where = f"{path}: line {n}"
        conv = dict(row)
        for key in ("start_s", "end_s"):
            try:
                conv[key] = float(str(row[key]).strip())
            except (TypeError, ValueError):
                raise UserError(f"{where}: {key} must be a number, got {row[key]!r}") from None
        intervals.append(parse_interval(conv, where, duration_s))
    return Annotations(phase1=tuple(intervals), source=str(path))


def write_annotations(ann: Annotations, path: Path) -> None:
    Path(path).write_text(json.dumps(ann.to_dict(), indent=2) + "\n")


# ----------------------------------------------------------------------------- consensus


def strict_majority(n_reviewers: int) -> int:
    """Smallest count that is more than half of ``n_reviewers`` (``N // 2 + 1``)."""
    return n_reviewers // 2 + 1


def _union(spans: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    """Union of half-open spans (positive length only)."""
    out: list[tuple[float, float]] = []
    for s, e in sorted(sp for sp in spans if sp[1] > sp[0]):
        if out and s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], e))
        else:
            out.append((s, e))
    return out


def consensus_events(phase1: Sequence[Interval], n_reviewers: int | None = None) -> list[Event]:
    """Phase 1 consensus events, sorted by (start, category). See the module doc for the rules."""
    reviewers = {iv.reviewer for iv in phase1}
    n = len(reviewers) if n_reviewers is None else n_reviewers
    if n <= 0:
        return []
    need = strict_majority(n)
    events: list[Event] = []
    for cat in CATEGORIES:
        edges: list[tuple[float, int]] = []
        for r in reviewers:
            for s, e in _union((iv.start_s, iv.end_s) for iv in phase1 if iv.reviewer == r and iv.category == cat):
                edges += [(s, +1), (e, -1)]
        edges.sort(key=lambda x: (x[0], x[1]))  # ends (-1) before starts at the same time: half-open
        count, open_at = 0, None
        for t, d in edges:
            count += d
            if open_at is None and count >= need:
                open_at = t
            elif open_at is not None and count < need:
                if t > open_at:
                    if events and events[-1].category == cat and events[-1].end_s == open_at:
                        open_at = events.pop().start_s  # maximal: merge spans that touch
                    events.append(Event(open_at, t, cat))
                open_at = None
    return sorted(events, key=lambda ev: (ev.start_s, ev.end_s, ev.category))


def confirmed_triggers(phase2: Sequence[Verdict]) -> list[float]:
    """Times of Phase 2 triggers where ``agree`` is a strict majority of the verdicts on it."""
    votes: dict[float, list[str]] = defaultdict(list)
    times: dict[float, float] = {}
    for v in phase2:
        key = round(v.trigger_s, 3)
        votes[key].append(v.verdict)
        times.setdefault(key, v.trigger_s)
    return sorted(times[k] for k, vs in votes.items() if sum(x == "agree" for x in vs) >= strict_majority(len(vs)))
