"""``dino-explorer extract SIGNAL.csv --column NAME [...] --json``: the causal extractor on a CSV."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract
from dino_explorer.companion.surprise.params import extractor_params

# defaults: the default configuration's extractor (with the default excess detector "region"
# the floor and refractory interval are [surprise.excess]'s; the paper's are --tau-min 0.005
# --refractory-sec 0.5, for a raw S_t column such as raw_comp)
D = extractor_params(Config())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("csv", type=Path, help="CSV file with a header row")
    p.add_argument("--column", required=True, help="column holding the surprise signal")
    p.add_argument("--rate", type=float, default=10.0, help="sample rate in Hz (default 10)")
    p.add_argument("--sigma", type=float, default=D.sigma)
    p.add_argument("--window-sec", type=float, default=D.window_sec)
    p.add_argument("--alpha", type=float, default=D.alpha)
    p.add_argument("--tau-min", type=float, default=D.tau_min)
    p.add_argument("--warmup", type=int, default=D.warmup)
    p.add_argument("--refractory-sec", type=float, default=D.refractory_sec)
    p.add_argument("--json", action="store_true", help="print JSON")


def read_column(path: Path, column: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Values of ``column`` and of ``t_s`` (if present), with errors naming file/row/value."""
    try:
        fh = path.open(newline="", encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        with fh:
            return _read_column(path, csv.reader(fh), column)
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not a UTF-8 text CSV (byte {exc.start}: {exc.reason})") from None
    except csv.Error as exc:  # e.g. NUL bytes: a binary file
        raise UserError(f"{path}: not a CSV file ({exc})") from None


def _read_column(path: Path, reader, column: str) -> tuple[np.ndarray, np.ndarray | None]:
    header = next(reader, None)
    if not header:
        raise UserError(f"{path}: empty file, expected a header row")
    header = [h.strip() for h in header]
    if column not in header:
        raise UserError(f"{path}: no column {column!r}; columns: {', '.join(header)}")
    ci = header.index(column)
    ti = header.index("t_s") if "t_s" in header else None
    vals: list[float] = []
    times: list[float] = []
    for row_no, row in enumerate(reader):
        if not row:
            continue
        for idx, name, out in ((ci, column, vals), (ti, "t_s", times)):
            if idx is None:
                continue
            cell = row[idx].strip() if idx < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise UserError(f"{path}: data row {row_no} column {name!r} has non-numeric value {cell!r}")
            out.append(v)
    return np.asarray(vals), (np.asarray(times) if ti is not None else None)


def main(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise UserError(f"--rate must be a finite number > 0, got {args.rate}")
    for name in ("sigma", "window_sec", "alpha", "tau_min", "refractory_sec"):
        if not math.isfinite(getattr(args, name)):
            raise UserError(f"--{name.replace('_', '-')} must be a finite number, got {getattr(args, name)}")
    try:
        params = ExtractorParams(
            args.sigma, args.window_sec, args.alpha, args.tau_min, args.warmup, args.refractory_sec
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    values, times = read_column(args.csv, args.column)
    trigs = extract(values, args.rate, params, times=times)
    out = [{"index": t.index, "t_s": t.t_s, "score": t.score, "raw": t.raw, "threshold": t.threshold} for t in trigs]
    if args.json:
        print(json.dumps({"triggers": out}))
    else:
        print(f"{len(out)} triggers in {args.csv} column {args.column!r}")
        for t in out:
            print(f"  #{t['index']:6d}  t={t['t_s']:9.3f} s  S̄={t['score']:.5g}  τ={t['threshold']:.5g}")
    return 0
