"""Column schema of a replay's ``signals.csv`` (shared by replay, plots and evaluation)."""

from __future__ import annotations

# s_* are the signals each variant's extractor runs on: with an excess detector each error
# over its expected value, with the "paper" detector the raw S_t; raw_* are the prediction errors.
SIGNAL_COLUMNS = (
    "t_s",
    "frame_index",
    "s_comp",
    "s_naive",
    "s_direct",
    "m_x",
    "m_y",
    "smooth_comp",
    "thr_comp",
    "raw_comp",
    "raw_naive",
    "raw_direct",
    "raw_region",
    "raw_region_slow",
    "a_tx",
    "a_ty",
    "a_div",
    "a_curl",
    "a_sh1",
    "a_sh2",
)
RAW_COLUMNS = {
    "comp": "raw_comp",
    "naive": "raw_naive",
    "direct": "raw_direct",
    "region": "raw_region",
    "region_slow": "raw_region_slow",
}
# the affine ego-motion of each step (dino_explorer.companion.surprise.excess.affine_motion), for recomputing
# the excess offline with other [surprise] settings
AFFINE_COLUMNS = ("a_tx", "a_ty", "a_div", "a_curl", "a_sh1", "a_sh2")
# trigger variant -> its surprise column
VARIANT_COLUMNS = {"comp": "s_comp", "naive": "s_naive", "direct": "s_direct"}


def variant_column(variant: str) -> str:
    """The ``signals.csv`` column of a variant's extractor input: the three above, or
    ``s_<detector>`` for any other baseline a replay was asked for."""
    return VARIANT_COLUMNS.get(variant, f"s_{variant}")
