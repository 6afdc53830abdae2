"""One concept: the extractor's parameters are the config's [extractor] section."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from dino_explorer.companion.config import config_from_dict, load_config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.params import extractor_params


def test_the_extractor_section_is_the_extractors_params() -> None:
    cfg = load_config(None, env={})
    assert type(cfg.extractor) is ExtractorParams and cfg.extractor == ExtractorParams()
    # every key has the loader's bounds on the one definition
    assert all("range" in f.metadata for f in dataclasses.fields(ExtractorParams))


def test_extractor_keys_are_bounded_with_one_line_errors(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[extractor]\nsigma = 0.0\n")
    with pytest.raises(UserError) as err:
        load_config(path, env={})
    assert str(err.value) == f"{path} [extractor].sigma = 0.0 is out of range [0.01, 1000.0]"
    with pytest.raises(UserError, match=r"\[extractor\].warmup = 1.5 must be an integer"):
        config_from_dict({"extractor": {"warmup": 1.5}}, "x.toml", env={})
    with pytest.raises(UserError, match=r"\[extractor\].tau_min = -1.0 is out of range \[0.0, "):
        config_from_dict({"extractor": {"tau_min": -1.0}}, "x.toml", env={})
    env = {"DINO_EXPLORER_EXTRACTOR_ALPHA": "1.5"}
    assert config_from_dict({}, "x.toml", env=env).extractor == ExtractorParams(alpha=1.5)


def test_the_surprise_mode_picks_floor_and_refractory() -> None:
    section = {"sigma": 1.5, "window_sec": 8.0, "alpha": 2.0, "tau_min": 0.01, "warmup": 30, "refractory_sec": 0.7}
    paper = config_from_dict({"extractor": section, "surprise": {"detector": "paper"}}, "x", env={})
    assert extractor_params(paper) is paper.extractor
    excess = config_from_dict(
        {"extractor": section, "surprise": {"detector": "region", "excess": {"floor": 3.0, "refractory_sec": 4.0}}},
        "x",
        env={},
    )
    assert extractor_params(excess) == ExtractorParams(1.5, 8.0, 2.0, 3.0, 30, 4.0)


def test_surprise_section_defaults_are_the_excess_params_defaults() -> None:
    """[surprise.excess] is ExcessParams, completed from the keys it follows (score from the
    detector, slow_s from [surprise.region]): the defaults agree."""
    from dino_explorer.companion.surprise.excess import ExcessParams
    from dino_explorer.companion.surprise.params import excess_params

    assert excess_params(load_config(None, env={})) == ExcessParams()
