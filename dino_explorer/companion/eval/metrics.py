"""The paper's evaluation metrics (docs/design.md "Metrics"), as pure functions over plain values.

Conventions (documented in docs/eval.md):

- A trigger at ``t`` *hits* an event ``[a, b]`` when ``a - tol <= t <= b + tol`` (closed).
- Every ratio is a fraction in [0, 1]; a ratio whose denominator is zero is ``None``
  (SPCR without events, TCR without triggers, DR without Phase 1 events, LER with zero energy,
  FPSR when the naive variant has no false alarm), except peak F1, which is 0 when nothing matches.
- False alarm: a trigger that hits no reference event (Phase 1 consensus events plus Phase 2
  confirmed triggers). A false alarm *during a maneuver* also lies in ``[start - tol, end + tol]``
  of a maneuver.
- Phase 2 events that count as *new* (DR, SPCR P1+P2): confirmed triggers that hit no Phase 1
  consensus event (same tolerance).
- BSR counts camera frames ``k = 0 .. N_raw - 1`` at ``k / camera_fps`` with
  ``N_raw = round(duration_s * camera_fps)`` (half up): the base stream sends the first frame at or after
  every ``i / base_fps`` second; a frame within ``window_s`` (closed) of any trigger is sent too;
  each frame counts once.
- LER: 0-based samples ``s``; context ``μ_s = mean(z_{s-C} .. z_{s-1})`` exists for ``s >= C``;
  ``δ_s = 0`` for ``s < C`` and where a norm is zero; the median runs over ``s = C .. T-1``
  (the paper's ``j = C .. T``); ``w_s = 1`` within ``window_s`` of a trigger, else
  ``r_low = base_fps / camera_fps``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from dino_explorer.companion.eval.annotations import Annotations, Event, Maneuver, confirmed_triggers
from dino_explorer.companion.surprise.extractor import round_half_up

TOL_S = 2.0
WINDOW_S = 3.0
BASE_FPS = 1.0
CAMERA_FPS = 30.0
_EPS = 1e-9


def ratio(num: float, den: float) -> float | None:
    return None if den == 0 else float(num) / float(den)


# ----------------------------------------------------------------------------- reference


@dataclass(frozen=True)
class Reference:
    """What a trigger list is scored against, derived once per video from its annotations."""

    p1_events: tuple[Event, ...]
    p2_confirmed: tuple[float, ...] = ()
    p2_new: tuple[float, ...] = ()
    maneuvers: tuple[Maneuver, ...] = ()

    @property
    def peak_events(self) -> tuple[Event, ...]:
        """Peak-F1 reference: P1 consensus events plus each confirmed trigger as a point."""
        return self.p1_events + tuple(Event(t, t, "phase2") for t in self.p2_confirmed)


def hits(t: float, event: Event, tol: float) -> bool:
    return event.start_s - tol - _EPS <= t <= event.end_s + tol + _EPS


def hit_matrix(triggers: Sequence[float], events: Sequence[Event], tol: float) -> np.ndarray:
    """Boolean ``(n_triggers, n_events)`` matrix of :func:`hits`."""
    t = np.asarray(triggers, dtype=np.float64).reshape(-1, 1)
    a = np.array([e.start_s for e in events], dtype=np.float64).reshape(1, -1)
    b = np.array([e.end_s for e in events], dtype=np.float64).reshape(1, -1)
    return (a - tol - _EPS <= t) & (t <= b + tol + _EPS)


def build_reference(ann: Annotations, tol: float = TOL_S) -> Reference:
    p1 = tuple(ann.consensus())
    confirmed = confirmed_triggers(ann.phase2)
    new = tuple(t for t in confirmed if not hit_matrix([t], p1, tol).any())
    return Reference(p1, tuple(confirmed), new, ann.maneuvers)


# ----------------------------------------------------------------------------- consensus metrics


@dataclass(frozen=True)
class Consensus:
    n_events: int  # Phase 1 consensus events
    n_events_hit: int
    n_p2_new: int  # confirmed Phase 2 events outside every Phase 1 event
    n_p2_new_hit: int
    n_triggers: int
    n_triggers_p1: int  # triggers confirmed by Phase 1
    n_triggers_p1p2: int  # ... by Phase 1 or by a Phase 2 confirmation
    spcr_p1: float | None
    spcr_p1p2: float | None
    tcr_p1: float | None
    tcr_p1p2: float | None
    dr: float | None


def consensus_scores(triggers: Sequence[float], ref: Reference, tol: float = TOL_S) -> Consensus:
    p2_events = [Event(t, t, "phase2") for t in ref.p2_new]
    m1 = hit_matrix(triggers, ref.p1_events, tol)
    m2 = hit_matrix(triggers, p2_events, tol)
    mc = hit_matrix(triggers, [Event(t, t, "phase2") for t in ref.p2_confirmed], tol)
    ev_hit, p2_hit = int(m1.any(axis=0).sum()), int(m2.any(axis=0).sum())
    trig_p1 = m1.any(axis=1)
    trig_p12 = trig_p1 | mc.any(axis=1)
    n_ev, n_new, n_t = len(ref.p1_events), len(p2_events), len(triggers)
    return Consensus(
        n_events=n_ev,
        n_events_hit=ev_hit,
        n_p2_new=n_new,
        n_p2_new_hit=p2_hit,
        n_triggers=n_t,
        n_triggers_p1=int(trig_p1.sum()),
        n_triggers_p1p2=int(trig_p12.sum()),
        spcr_p1=ratio(ev_hit, n_ev),
        spcr_p1p2=ratio(ev_hit + p2_hit, n_ev + n_new),
        tcr_p1=ratio(int(trig_p1.sum()), n_t),
        tcr_p1p2=ratio(int(trig_p12.sum()), n_t),
        dr=ratio(n_new, n_ev),
    )


# ----------------------------------------------------------------------------- peak F1


@dataclass(frozen=True)
class PeakF1:
    n_matched: int
    n_triggers: int
    n_events: int
    precision: float
    recall: float
    f1: float


def f1_from_counts(n_matched: int, n_triggers: int, n_events: int) -> PeakF1:
    p = n_matched / n_triggers if n_triggers else 0.0
    r = n_matched / n_events if n_events else 0.0
    f1 = 2 * p * r / (p + r) if n_matched else 0.0
    return PeakF1(n_matched, n_triggers, n_events, p, r, f1)


def max_matching(adjacency: np.ndarray) -> int:
    """Size of a maximum one-to-one matching in a boolean bipartite adjacency matrix."""
    if adjacency.size == 0 or not adjacency.any():
        return 0
    # imported where a matching is computed: scipy.optimize takes 0.7 s to import
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(adjacency.astype(np.int64), maximize=True)
    return int(adjacency[rows, cols].sum())


def peak_f1(triggers: Sequence[float], events: Sequence[Event], tol: float = TOL_S) -> PeakF1:
    m = max_matching(hit_matrix(triggers, events, tol))
    return f1_from_counts(m, len(triggers), len(events))


# ----------------------------------------------------------------------------- false alarms


@dataclass(frozen=True)
class FalseAlarms:
    n_triggers: int
    n_false: int
    n_false_maneuver: int


def false_alarms(triggers: Sequence[float], ref: Reference, tol: float = TOL_S) -> FalseAlarms:
    false = ~hit_matrix(triggers, ref.peak_events, tol).any(axis=1)
    man_events = [Event(m.start_s, m.end_s, m.kind) for m in ref.maneuvers]
    in_man = hit_matrix(triggers, man_events, tol).any(axis=1)
    return FalseAlarms(len(triggers), int(false.sum()), int((false & in_man).sum()))


@dataclass(frozen=True)
class FPSR:
    n_false_comp: int
    n_false_naive: int
    fpsr: float | None


def fpsr(n_false_comp: int, n_false_naive: int) -> FPSR:
    """``1 - N_comp / N_naive``; ``None`` when the naive variant has no false alarm (not clipped)."""
    value = None if n_false_naive == 0 else 1.0 - n_false_comp / n_false_naive
    return FPSR(n_false_comp, n_false_naive, value)


# ----------------------------------------------------------------------------- bandwidth


@dataclass(frozen=True)
class Bandwidth:
    n_raw: int
    n_tx: int
    bsr: float | None


def n_raw_frames(duration_s: float, camera_fps: float = CAMERA_FPS) -> int:
    return round_half_up(duration_s * camera_fps)


def window_mask(times: np.ndarray, triggers: Sequence[float], window_s: float = WINDOW_S) -> np.ndarray:
    """True where a time lies within ``window_s`` (closed) of any trigger."""
    t = np.asarray(times, dtype=np.float64)
    mask = np.zeros(t.shape, dtype=bool)
    for trig in triggers:
        mask |= np.abs(t - trig) <= window_s + _EPS
    return mask


def transmit_mask(
    duration_s: float,
    triggers: Sequence[float],
    camera_fps: float = CAMERA_FPS,
    base_fps: float = BASE_FPS,
    window_s: float = WINDOW_S,
) -> np.ndarray:
    """Which camera frames the policy sends (base stream ∪ trigger windows)."""
    n = n_raw_frames(duration_s, camera_fps)
    k = np.arange(n)
    mask = window_mask(k / camera_fps, triggers, window_s)
    n_base = int(np.ceil(n * base_fps / camera_fps - _EPS))
    base = np.ceil(np.arange(n_base) * camera_fps / base_fps - _EPS).astype(np.int64)
    mask[base[base < n]] = True
    return mask


def bandwidth(
    duration_s: float,
    triggers: Sequence[float],
    camera_fps: float = CAMERA_FPS,
    base_fps: float = BASE_FPS,
    window_s: float = WINDOW_S,
) -> Bandwidth:
    mask = transmit_mask(duration_s, triggers, camera_fps, base_fps, window_s)
    n_tx = int(mask.sum())
    return Bandwidth(len(mask), n_tx, None if len(mask) == 0 else 1.0 - n_tx / len(mask))


# ----------------------------------------------------------------------------- LER


@dataclass(frozen=True)
class LatentEnergy:
    e_total: float
    e_captured: float
    ler: float | None


def latent_change_energy(latents: np.ndarray, context: int) -> np.ndarray:
    """Per-sample energy ``e_s`` of the paper's LER (see the module doc for the index range)."""
    z = np.asarray(latents, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"latents must be 2-D (T, D), got shape {z.shape}")
    if context < 1:
        raise ValueError(f"LER context must be >= 1 sample, got {context}")
    n = len(z)
    delta = np.zeros(n)
    if n <= context:
        return delta
    csum = np.vstack([np.zeros((1, z.shape[1])), np.cumsum(z, axis=0)])
    s = np.arange(context, n)
    mu = (csum[s] - csum[s - context]) / context
    num = np.einsum("ij,ij->i", z[s], mu)
    den = np.linalg.norm(z[s], axis=1) * np.linalg.norm(mu, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        delta[context:] = np.where(den > 0, 1.0 - num / np.where(den > 0, den, 1.0), 0.0)
    med = float(np.median(delta[context:]))
    e = np.maximum(delta - med, 0.0)
    e[:context] = 0.0
    return e


def ler(
    latents: np.ndarray,
    times: np.ndarray,
    triggers: Sequence[float],
    context: int,
    r_low: float = BASE_FPS / CAMERA_FPS,
    window_s: float = WINDOW_S,
) -> LatentEnergy:
    e = latent_change_energy(latents, context)
    w = np.where(window_mask(times, triggers, window_s), 1.0, r_low)
    total, captured = float(e.sum()), float((w * e).sum())
    return LatentEnergy(total, captured, None if total <= 0 else captured / total)


# ----------------------------------------------------------------------------- one full score


@dataclass(frozen=True)
class Score:
    """Everything measured for one trigger list on one video (or pooled over several)."""

    consensus: Consensus
    peak: PeakF1
    bandwidth: Bandwidth
    false_alarms: FalseAlarms
    energy: LatentEnergy | None = None

    def to_dict(self) -> dict[str, Any]:
        c, p, b, f = self.consensus, self.peak, self.bandwidth, self.false_alarms
        out: dict[str, Any] = asdict(c) | {
            "peak_matched": p.n_matched,
            "peak_events": p.n_events,
            "peak_precision": p.precision,
            "peak_recall": p.recall,
            "peak_f1": p.f1,
            "n_raw": b.n_raw,
            "n_tx": b.n_tx,
            "bsr": b.bsr,
            "n_false": f.n_false,
            "n_false_maneuver": f.n_false_maneuver,
        }
        if self.energy is not None:
            out |= {"e_total": self.energy.e_total, "e_captured": self.energy.e_captured, "ler": self.energy.ler}
        return out


def score(
    triggers: Sequence[float],
    ref: Reference,
    duration_s: float,
    *,
    camera_fps: float = CAMERA_FPS,
    tol: float = TOL_S,
    base_fps: float = BASE_FPS,
    window_s: float = WINDOW_S,
    latents: np.ndarray | None = None,
    latent_times: np.ndarray | None = None,
    context: int | None = None,
) -> Score:
    """All metrics for one trigger list. LER needs ``latents`` with their sample times and ``context``."""
    trig = sorted(float(t) for t in triggers)
    energy = None
    if latents is not None:
        if latent_times is None or context is None:
            raise ValueError("LER needs latent_times and context together with latents")
        energy = ler(latents, latent_times, trig, context, base_fps / camera_fps, window_s)
    return Score(
        consensus_scores(trig, ref, tol),
        peak_f1(trig, ref.peak_events, tol),
        bandwidth(duration_s, trig, camera_fps, base_fps, window_s),
        false_alarms(trig, ref, tol),
        energy,
    )


def pool(scores: Sequence[Score]) -> Score:
    """Micro-average over videos: counts and energies are summed, ratios recomputed."""
    if not scores:
        raise ValueError("pool() needs at least one score")

    def total(objs: Sequence[Any], name: str) -> Any:
        return sum(getattr(o, name) for o in objs)

    cs = [s.consensus for s in scores]
    n = {f.name: total(cs, f.name) for f in fields(Consensus) if f.name.startswith("n_")}
    cons = Consensus(
        **n,
        spcr_p1=ratio(n["n_events_hit"], n["n_events"]),
        spcr_p1p2=ratio(n["n_events_hit"] + n["n_p2_new_hit"], n["n_events"] + n["n_p2_new"]),
        tcr_p1=ratio(n["n_triggers_p1"], n["n_triggers"]),
        tcr_p1p2=ratio(n["n_triggers_p1p2"], n["n_triggers"]),
        dr=ratio(n["n_p2_new"], n["n_events"]),
    )
    ps = [s.peak for s in scores]
    peak = f1_from_counts(total(ps, "n_matched"), total(ps, "n_triggers"), total(ps, "n_events"))
    bs = [s.bandwidth for s in scores]
    n_raw, n_tx = total(bs, "n_raw"), total(bs, "n_tx")
    band = Bandwidth(n_raw, n_tx, None if n_raw == 0 else 1.0 - n_tx / n_raw)
    fa = [s.false_alarms for s in scores]
    alarms = FalseAlarms(total(fa, "n_triggers"), total(fa, "n_false"), total(fa, "n_false_maneuver"))
    energy = None
    if all(s.energy is not None for s in scores):
        es = [s.energy for s in scores]
        et, ec = total(es, "e_total"), total(es, "e_captured")
        energy = LatentEnergy(et, ec, None if et <= 0 else ec / et)
    return Score(cons, peak, band, alarms, energy)
