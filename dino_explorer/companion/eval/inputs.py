"""Reading the replay's outputs for scoring: trigger lists, ``signals.csv`` columns, latents."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import read_json
from dino_explorer.companion.signal_columns import AFFINE_COLUMNS, RAW_COLUMNS, VARIANT_COLUMNS
from dino_explorer.companion.surprise.excess import excess_series
from dino_explorer.companion.surprise.params import excess_params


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


def trigger_signals(signals: Signals, config: Config, rate_hz: float, channels: np.ndarray | None = None) -> Signals:
    """The replay's signals with each variant's ``s_*`` column recomputed for ``config``'s
    ``[surprise]`` mode from the stored prediction errors (``raw_*``) and affine motion: one replay
    serves the paper mode and every excess setting. ``channels`` ``(N, k)``: region channels
    computed offline, used in place of the stored region score columns. A CSV without those
    columns (an older replay) is returned unchanged."""
    cols = signals.columns
    if not all(c in cols for c in (RAW_COLUMNS["comp"], RAW_COLUMNS["direct"], *AFFINE_COLUMNS)):
        return signals
    raw = {v: cols[c] for v, c in RAW_COLUMNS.items() if c in cols}
    params = excess_params(config)
    if (
        params is not None
        and params.score == "region"
        and channels is None
        and not all(RAW_COLUMNS[k] in cols for k in ("region", "region_slow"))
    ):
        raise UserError(
            f"{signals.path}: no region score columns (raw_region, raw_region_slow): a replay "
            'made before them; replay it again, or set [surprise] detector = "pooled"'
        )
    affine = np.stack([cols[c] for c in AFFINE_COLUMNS], 1)
    new = raw if params is None else excess_series(raw, affine, rate_hz, params, channels)
    out = dict(cols)
    out.update({VARIANT_COLUMNS[v]: x for v, x in new.items() if v in VARIANT_COLUMNS})
    return Signals(signals.path, out)
