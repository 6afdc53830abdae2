"""Column schema of a replay's ``signals.csv`` (shared by replay, plots and evaluation)."""

from __future__ import annotations

SIGNAL_COLUMNS = (
    "t_s", "frame_index", "s_comp", "s_naive", "s_direct", "m_x", "m_y", "smooth_comp", "thr_comp",
)
# trigger variant -> its surprise column
VARIANT_COLUMNS = {"comp": "s_comp", "naive": "s_naive", "direct": "s_direct"}
