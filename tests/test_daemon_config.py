"""config/default.toml: every key of every section is present, documented, and equals the default."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from dino_explorer.companion.config import Config, load_config

DEFAULT = Path(__file__).resolve().parent.parent / "config" / "default.toml"


def test_default_toml_lists_every_key_with_its_default() -> None:
    data = tomllib.loads(DEFAULT.read_text())
    sections = {f.name: f for f in dataclasses.fields(Config) if f.name != "source"}
    assert set(data) == set(sections)
    for name in sections:
        section_cls = type(getattr(Config(), name))
        keys = {f.name for f in dataclasses.fields(section_cls)}
        assert set(data[name]) == keys, (name, sorted(keys ^ set(data[name])))
    cfg = load_config(DEFAULT, env={})
    assert dataclasses.replace(cfg, source="<defaults>") == Config()


def test_every_key_has_a_comment_above_it() -> None:
    lines = DEFAULT.read_text().splitlines()
    undocumented = []
    for i, line in enumerate(lines):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("["):
            continue
        # a key is documented by the comment block directly above it (keys may share one block)
        j = i - 1
        while (
            j >= 0
            and lines[j].strip()
            and not lines[j].strip().startswith("#")
            and not lines[j].strip().startswith("[")
        ):
            j -= 1
        if j < 0 or not lines[j].strip().startswith("#"):
            undocumented.append(s.split("=")[0].strip())
    assert not undocumented, f"keys without a comment: {undocumented}"


def test_env_override_of_daemon_keys() -> None:
    cfg = load_config(
        DEFAULT,
        env={
            "DINO_EXPLORER_UPLINK_PORT": "5601",
            "DINO_EXPLORER_MAVLINK_ENABLED": "false",
            "DINO_EXPLORER_CAMERA_SOURCE": "/dev/video2",
        },
    )
    assert (cfg.uplink.port, cfg.mavlink.enabled, cfg.camera.source) == (5601, False, "/dev/video2")
