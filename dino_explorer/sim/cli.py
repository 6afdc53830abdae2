"""``dino-explorer sim <world|vehicle>``: the simulator verbs.

Each sub-verb is a module with ``add_arguments(parser)`` and ``main(args) -> int``; a sub-verb whose
module is missing is reported as a one-line error when asked for, so ``sim world`` works
without the vehicle simulator.
"""

from __future__ import annotations

import argparse
import importlib

from dino_explorer.companion.errors import UserError

SUBVERBS: dict[str, tuple[str, str]] = {
    "world": ("dino_explorer.sim.world_cli", "render a synthetic dive (dive.mp4 + annotations + vehicle state)"),
    "vehicle": ("dino_explorer.sim.vehicle_cli", "ArduSub-like MAVLink vehicle streaming a synthetic world"),
}


def _load(name: str) -> object:
    modname = SUBVERBS[name][0]
    try:
        return importlib.import_module(modname)
    except ModuleNotFoundError as exc:
        if exc.name == modname:
            raise UserError(f"'sim {name}' is not available in this install (module {modname} is missing)") from exc
        raise


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_verb", metavar="SUBVERB")
    sub.required = True
    for name, (_, helptext) in SUBVERBS.items():
        try:
            module = _load(name)
        except UserError:
            # missing module: accept any arguments so that main() reports it in one clear line
            p = sub.add_parser(name, help=helptext + " [not installed]", prefix_chars="\x00", add_help=False)
            p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
        else:
            p = sub.add_parser(name, help=helptext, description=helptext)
            module.add_arguments(p)  # type: ignore[attr-defined]
        p.set_defaults(sim_module=name)


def main(args: argparse.Namespace) -> int:
    return int(_load(args.sim_module).main(args) or 0)  # type: ignore[attr-defined]
