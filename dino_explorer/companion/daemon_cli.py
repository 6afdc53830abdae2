"""``dino-explorer run --config config/default.toml``: the vehicle daemon."""

from __future__ import annotations

import argparse
import logging

from dino_explorer.companion.config import DEFAULT_CONFIG, load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", "-c", default=None, help=f"TOML configuration (default: built-in defaults, see {DEFAULT_CONFIG})"
    )


def main(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if not getattr(args, "verbose", 0):
        logging.getLogger().setLevel(cfg.logging.level.upper())
    from dino_explorer.companion.daemon import run  # after config validation: a bad file fails fast

    return run(cfg)
