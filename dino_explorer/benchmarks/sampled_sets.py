"""The sampled dive sets (issue 20): tuning, validation and test drawn from the scenario sampler.

Each set takes event dives with consecutive seeds from its own base until the dives hold at least
``MIN_EVENTS`` ground-truth events (counted from the world's realised events, before rendering),
plus ``QUIET_DIVES`` event-free dives from the same distribution (their own seeds). The seed blocks
are disjoint: tuning 1000+ / 1500+, validation 2000+ / 2500+, test 3000+ / 3500+, second test
4000+ / 4500+. A dive's world seed is also its scenario's sampler seed. Ranges: :mod:`dino_explorer.sim.world.sampler`,
docs/eval.md ("Scenario sampler").
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path

MIN_EVENTS = 40
QUIET_DIVES = 2
MINUTES = 3.0
# rendered at the analysis rate: the replay analyses the same frames as from a 30 FPS video, and
# rendering and decoding cost a third; BSR is scored for a 30 FPS camera (detection.py)
WIDTH, HEIGHT, FPS = 640, 360, 10.0
BSR_CAMERA_FPS = 30.0
BASES: dict[str, tuple[int, int]] = {  # set -> (first event-dive seed, first event-free seed)
    "s-tune": (1000, 1500),
    "s-val": (2000, 2500),
    "s-test": (3000, 3500),
    # a second test set, drawn after s-test had been scored: untouched until the choice of issue 20's item 6
    "s-test2": (4000, 4500),
}


@dataclass(frozen=True)
class SampledDive:
    name: str
    seed: int
    events: bool

    @property
    def kind(self) -> str:
        # every sampled event dive has the sampled maneuver mix: all count for the maneuver figure
        return "maneuvers" if self.events else "quiet"


def world_of(seed: int, events: bool):
    from dino_explorer.sim.world import World
    from dino_explorer.sim.world.sampler import sample_scenario

    return World(
        seed=seed, minutes=MINUTES, scenario=sample_scenario(seed, events), width=WIDTH, height=HEIGHT, fps=FPS
    )


@cache
def sampled_set(name: str, min_events: int = MIN_EVENTS, quiet: int = QUIET_DIVES) -> tuple[SampledDive, ...]:
    base, quiet_base = BASES[name]
    dives, n_events, seed = [], 0, base
    while n_events < min_events:
        w = world_of(seed, True)
        n_events += len(w.events)
        w.close()
        dives.append(SampledDive(f"e{seed}", seed, True))
        seed += 1
    dives += [SampledDive(f"q{s}", s, False) for s in range(quiet_base, quiet_base + quiet)]
    return tuple(dives)


def render_one(dive: SampledDive, out: Path) -> Path:
    d = out / dive.name
    if (d / "done").is_file():
        return d
    w = world_of(dive.seed, dive.events)
    try:
        w.write(d, progress=False)
    finally:
        w.close()
    (d / "done").write_text("")
    return d


def render_set(dives: tuple[SampledDive, ...], out: Path, jobs: int = 1) -> list[Path]:
    """Render each dive into ``out/<name>/`` (skipping finished ones), ``jobs`` processes at once."""
    if jobs <= 1:
        return [render_one(d, out) for d in dives]
    with ProcessPoolExecutor(jobs) as ex:
        return list(ex.map(render_one, dives, [out] * len(dives)))
