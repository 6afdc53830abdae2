"""Thin command-line front end: ``dino-explorer <verb> ...``.

Each verb lives in its own module exposing ``add_arguments(parser)`` and ``main(args) -> int``;
they are imported lazily so that e.g. ``dino-explorer extract`` does not pay for torch.
Only :func:`entry` calls ``sys.exit``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from types import ModuleType

from dino_explorer.companion.errors import UserError

# verb -> (module, one-line help). Sub-verbs (``sim world``, ``export dinov3``) are handled
# inside the verb's module.
VERBS: dict[str, tuple[str, str]] = {
    "replay": ("dino_explorer.companion.replay_cli", "replay a recorded video through the surprise pipeline"),
    "extract": ("dino_explorer.companion.extract_cli", "apply the causal trigger extractor to a CSV column"),
    "run": ("dino_explorer.companion.daemon_cli", "run the vehicle daemon (camera, MAVLink, uplink)"),
    "sim": ("dino_explorer.sim.cli", "simulator: synthetic dives (world) and an ArduSub-like vehicle"),
    "ground": ("dino_explorer.ground.station_cli", "ground-station listener with a live terminal view"),
    "demo": ("dino_explorer.sim.demo", "one-command loopback demo: vehicle + daemon + ground station"),
    "export": (
        "dino_explorer.export.cli",
        "export DINOv3, the PyPI pretrained encoders, RAFT, the GRU predictor to ONNX",
    ),
    "train": ("dino_explorer.export.train_cli", "pre-train the naive and compensated predictors"),
    "metrics": ("dino_explorer.companion.eval.metrics_cli", "score one trigger list against annotations"),
    "archive": (
        "dino_explorer.companion.archive.cli",
        "a whole video archive through replay on Ray: catalogue and review page",
    ),
    "bench": ("dino_explorer.companion.eval.score_videos_cli", "replay benchmark over a folder of annotated videos"),
    "review": ("dino_explorer.companion.eval.review_cli", "two-phase review kit (export clips / import verdicts)"),
    "bench-speed": ("dino_explorer.benchmarks.speed_cli", "stage-by-stage latency benchmark"),
}


def build_parser(argv: Sequence[str]) -> tuple[argparse.ArgumentParser, ModuleType | None]:
    parser = argparse.ArgumentParser(prog="dino-explorer", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    # Only import the module of the verb actually asked for.
    wanted = next((a for a in argv if not a.startswith("-")), None)
    module = None
    for verb, (modname, helptext) in VERBS.items():
        p = sub.add_parser(verb, help=helptext, description=helptext)
        if verb == wanted:
            try:
                module = importlib.import_module(modname)
            except ModuleNotFoundError as exc:
                raise UserError(f"verb {verb!r} is not available in this install: {exc}") from exc
            module.add_arguments(p)
    return parser, module


def configure_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser, module = build_parser(argv)
        args = parser.parse_args(argv)
        configure_logging(args.verbose)
        assert module is not None
        return int(module.main(args) or 0)
    except UserError as exc:
        print(f"dino-explorer: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt:
        return 130


def entry() -> None:
    sys.exit(main())
