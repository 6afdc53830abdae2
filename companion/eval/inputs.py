"""Reading the replay's outputs for scoring: trigger lists, ``signals.csv`` columns, latents."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import UserError
from companion.eval.annotations import read_json


def trigger_times(data: Any, source: str, variant: str = "comp") -> list[float]:
    """Trigger times from a plain ``{"triggers": [{"t_s": ...}]}`` or the replay's per-variant file."""
    if not isinstance(data, dict):
        raise UserError(f"{source}: expected a JSON object with 'triggers' or 'variants'")
    if "variants" in data:
        variants = data["variants"]
        if not isinstance(variants, dict) or variant not in variants:
            names = sorted(variants) if isinstance(variants, dict) else []
            raise UserError(f"{source}: no variant {variant!r} (valid: {', '.join(names)})")
        data, source = variants[variant], f"{source}: variants.{variant}"
    items = data.get("triggers") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise UserError(f"{source}: 'triggers' must be a list of objects with 't_s'")
    out = []
    for i, item in enumerate(items):
        t = item.get("t_s") if isinstance(item, dict) else None
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise UserError(f"{source}: triggers[{i}]: t_s must be a finite number >= 0, got {item!r}")
        out.append(float(t))
    return sorted(out)


def load_trigger_times(path: Path, variant: str = "comp") -> list[float]:
    return trigger_times(read_json(path), str(path), variant)


@dataclass(frozen=True)
class Signals:
    """Columns of a replay ``signals.csv`` as float arrays (``t_s`` always present)."""

    path: Path
    columns: dict[str, np.ndarray]

    @property
    def t_s(self) -> np.ndarray:
        return self.columns["t_s"]

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise UserError(f"{self.path}: no column {name!r} (columns: {', '.join(self.columns)})")
        return self.columns[name]


def load_signals(path: Path) -> Signals:
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    if not header or "t_s" not in header:
        raise UserError(f"{path}: expected a CSV header with 't_s', got {header}")
    try:
        arr = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    except ValueError as exc:
        raise UserError(f"{path}: non-numeric or ragged rows ({exc})") from None
    return Signals(path, {name: arr[:, k] for k, name in enumerate(header)})


def load_latents(path: Path, n_samples: int | None = None) -> np.ndarray:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except ValueError as exc:
        raise UserError(f"{path}: not a numpy array file ({exc})") from None
    if z.ndim != 2:
        raise UserError(f"{path}: latents must be a (T, D) array, got shape {z.shape}")
    if n_samples is not None and len(z) != n_samples:
        raise UserError(f"{path}: {len(z)} latent rows but {n_samples} analysis samples")
    return z.astype(np.float64)
