"""Synthetic world: determinism, ground truth vs rendering, motion vs pose, scenario validation, files."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.sim.world import Pose, World, load_scenario
from dino_explorer.sim.world.scenario import DEFAULT_SCENARIO, scenario_keys
from dino_explorer.sim.world.seabed import SeabedMap

SMALL = {"width": 160, "height": 90}


def scenario(tmp_path: Path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_scenario(p)


ONLY_PLUME = """
[dive]
calm_s = 3.0
tail_s = 1.0
[events]
rate_per_min = 8.0
min_gap_s = 2.0
[events.weights]
habitat = 0.0
object = 0.0
animal = 0.0
plume = 1.0
light = 0.0
fish_turn = 0.0
[events.plume]
ramp_in_s = [3.0, 3.0]
hold_s = [3.0, 3.0]
ramp_out_s = [3.0, 3.0]
density = [0.8, 0.8]
[maneuvers]
rate_per_min = 0.0
"""

ONLY_HABITAT = ONLY_PLUME.replace("habitat = 0.0", "habitat = 1.0").replace("plume = 1.0", "plume = 0.0")

MANEUVERS_ONLY = """
[dive]
calm_s = 2.0
tail_s = 1.0
[events]
rate_per_min = 0.0
[maneuvers]
rate_per_min = 12.0
[maneuvers.weights]
yaw_turn = 1.0
sway = 1.0
surge = 0.0
heave = 0.0
drift = 0.0
[maneuvers.sway]
speed_mps = [0.4, 0.4]
"""


# --- determinism ------------------------------------------------------------------------------


def test_same_seed_same_frames_and_random_access_matches_sequential() -> None:
    a = World(seed=3, minutes=0.1, **SMALL)
    b = World(seed=3, minutes=0.1, **SMALL)
    seq = [a.render(i) for i in range(0, 40)]
    for i in (39, 0, 17):  # random order on a fresh world
        assert np.array_equal(b.render(i), seq[i])
    assert a.annotations() == b.annotations()
    c = World(seed=4, minutes=0.1, **SMALL)
    assert not np.array_equal(c.render(0), seq[0])
    assert seq[0].shape == (90, 160, 3) and seq[0].dtype == np.uint8


def test_seabed_chunks_are_seamless() -> None:
    sb = SeabedMap(
        seed=1, ppm=40.0, first_habitat=0, boundaries=[], objects=[], y_range=(-3.0, 3.0), core_m=6.0, margin_m=3.0
    )
    c0, c1 = sb.chunk(0), sb.chunk(1)
    r0, _ = sb.chunk_origin(0)
    r1, _ = sb.chunk_origin(1)
    overlap = c0.shape[0] - (r1 - r0)
    assert overlap > 0
    assert np.array_equal(c0[r1 - r0 :], c1[:overlap])


@pytest.mark.slow  # many seeds: 2.1 s on the 2-core box (load 2.3)
def test_schedule_invariants_over_seeds() -> None:
    scn = load_scenario(None)
    gap_e, gap_m = scn.events.min_gap_s, scn.events.maneuver_gap_s
    n_events = n_man = 0
    for seed in range(6):
        w = World(seed=seed, minutes=4, **SMALL)
        ev, man = w.events, w.maneuvers
        n_events += len(ev)
        n_man += len(man)
        assert all(e.start_s >= scn.dive.calm_s for e in ev)
        assert all(m.start_s >= scn.dive.calm_s for m in man)
        assert all(x.end_s <= w.duration_s - scn.dive.tail_s + 1e-9 for x in [*ev, *man])
        for e1, e2 in zip(ev, ev[1:]):
            assert e2.start_s >= e1.end_s + gap_e - 1e-9
        for m in man:
            for e in ev:
                assert m.end_s + gap_m <= e.start_s + 1e-9 or m.start_s >= e.end_s + gap_m - 1e-9
        for m1, m2 in zip(man, man[1:]):
            assert m2.start_s >= m1.end_s
        ann = w.annotations()
        assert {p["category"] for p in ann["phase1"]} <= {"spatial", "environmental", "behavior"}
        assert ann["phase2"] == [] and len(ann["maneuvers"]) == len(man)
    assert n_events >= 12 and n_man >= 12  # 24 minutes of dives at the default rates


# --- ground truth lines up with what is rendered ----------------------------------------------


def _stats(frames: list[np.ndarray]) -> tuple[np.ndarray, float]:
    f = np.stack(frames).astype(np.float64)
    mean = f.reshape(-1, 3).mean(0)
    contrast = float(np.mean([cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).std() for x in frames]))
    return mean, contrast


def test_plume_interval_matches_haze(tmp_path: Path) -> None:
    w = World(seed=2, minutes=0.4, scenario=scenario(tmp_path, ONLY_PLUME), **SMALL)
    assert w.events and all(e.kind == "plume" for e in w.events)
    e = w.events[0]
    fps = w.fps
    before = [w.render(int((e.start_s - 1.5) * fps) + k) for k in range(0, 30, 5)]
    base = [w.render(int((e.start_s - 2.5) * fps) + k) for k in range(0, 30, 5)]
    mid = 0.5 * (e.start_s + e.end_s)
    inside = [w.render(int((mid - 0.5) * fps) + k) for k in range(0, 30, 5)]
    m_b, c_b = _stats(before)
    m_0, c_0 = _stats(base)
    m_i, c_i = _stats(inside)
    # sediment haze: contrast drops, red/blue ratio rises (brown veil over blue-green water)
    assert c_i < 0.75 * c_b
    assert (m_i[0] / m_i[2]) > 1.3 * (m_b[0] / m_b[2])
    # just before the interval nothing has happened yet: the two calm windows agree closely
    assert abs(c_b - c_0) < 0.1 * c_0
    assert np.all(np.abs(m_b - m_0) < 4.0)


def test_habitat_interval_matches_texture_change(tmp_path: Path) -> None:
    w = World(seed=1, minutes=0.5, scenario=scenario(tmp_path, ONLY_HABITAT), **SMALL)
    assert w.events and w.events[0].kind == "habitat"
    e = w.events[0]
    fps = w.fps
    pre = [w.render(int((e.start_s - s) * fps)) for s in (3.0, 2.0, 1.0, 0.2)]
    post = [w.render(min(w.n_frames - 1, int((e.end_s + s) * fps))) for s in (0.2, 1.0, 2.0)]
    m_pre, c_pre = _stats(pre[:2])
    m_pre2, c_pre2 = _stats(pre[2:])
    m_post, c_post = _stats(post)
    shift_across = np.abs(m_post - m_pre).max() + abs(c_post - c_pre)
    shift_before = np.abs(m_pre2 - m_pre).max() + abs(c_pre2 - c_pre)
    assert shift_across > 8.0
    assert shift_before < 0.35 * shift_across


def _centre_motion(w: World, i: int, dis: cv2.DISOpticalFlow) -> tuple[float, float]:
    """Horizontal flow at the image centre and curl (px/frame, rad/frame) between frames i-1, i."""
    a = cv2.cvtColor(w.render(i - 1), cv2.COLOR_RGB2GRAY)
    b = cv2.cvtColor(w.render(i), cv2.COLOR_RGB2GRAY)
    flow = dis.calc(a, b, None)
    h, wd = a.shape
    ys, xs = np.mgrid[0:h, 0:wd]
    cx, cy = (wd - 1) / 2, (h - 1) / 2
    win = (np.abs(xs - cx) < 0.15 * wd) & (np.abs(ys - cy) < 0.15 * h)
    X = np.stack([np.ones(int(win.sum())), xs[win] - cx, ys[win] - cy], 1)
    au = np.linalg.lstsq(X, flow[..., 0][win], rcond=None)[0]
    av_ = np.linalg.lstsq(X, flow[..., 1][win], rcond=None)[0]
    return float(au[0]), float(av_[1] - au[2])


def test_maneuver_image_motion_matches_pose_log(tmp_path: Path) -> None:
    """Camera model: a point on the optical axis at range Z moves by -f(ω_y + v_x/Z) per second,
    with ω = camera-frame angular rate (ω_y = r sin τ - p cos τ, ω_z = r cos τ + p sin τ for a
    camera tilted τ forward of nadir) and v_x the sway speed; the curl of the flow at the centre is
    -2 ω_z. Both hold exactly for the rotation and to first order in the window half-size (15 %)
    for the flat-seabed parallax, so the tolerance is 10 % of the expected value + DIS noise."""
    w = World(seed=5, minutes=0.5, scenario=scenario(tmp_path, MANEUVERS_ONLY), width=320, height=180)
    kinds = {m.kind for m in w.maneuvers}
    assert {"yaw_turn", "sway"} <= kinds
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    f, tau = w.cam.f, w.cam.tilt_rad
    checked = set()
    for m in w.maneuvers:
        if m.kind in checked:
            continue
        checked.add(m.kind)
        meas_tx, meas_curl, exp_tx, exp_curl = [], [], [], []
        # τ in [0.1, 0.4]: yaw rate (sin 2πτ) and sway speed (sin πτ) keep one sign there
        for tau_m in np.linspace(0.1, 0.4, 8):
            i = int((m.start_s + tau_m * (m.end_s - m.start_s)) * w.fps)
            tx, curl = _centre_motion(w, i, dis)
            p0, p1 = w.pose(i - 1), w.pose(i)
            r, p = 0.5 * (p0.yawspeed + p1.yawspeed), 0.5 * (p0.rollspeed + p1.rollspeed)
            yaw, vx, vy = 0.5 * (p0.yaw + p1.yaw), 0.5 * (p0.vx + p1.vx), 0.5 * (p0.vy + p1.vy)
            sway = -math.sin(yaw) * vx + math.cos(yaw) * vy
            z = (w.scenario.dive.seabed_depth_m - 0.5 * (p0.depth + p1.depth)) / math.cos(tau)
            exp_tx.append(-f * ((r * math.sin(tau) - p * math.cos(tau)) + sway / z) / w.fps)
            exp_curl.append(-2.0 * (r * math.cos(tau) + p * math.sin(tau)) / w.fps)
            meas_tx.append(tx)
            meas_curl.append(curl)
        et, mt = np.array(exp_tx), np.array(meas_tx)
        assert np.all(np.sign(mt) == np.sign(et)), (m.kind, mt, et)
        assert np.median(np.abs(mt - et) / np.abs(et)) < 0.10, (m.kind, mt, et)
        if m.kind == "yaw_turn":
            ec, mc = np.array(exp_curl), np.array(meas_curl)
            assert np.all(np.sign(mc) == np.sign(ec))
            assert np.median(np.abs(mc - ec) / np.abs(ec)) < 0.15, (mc, ec)
    assert checked == {"yaw_turn", "sway"}


def test_pose_rates_are_derivatives_of_the_pose() -> None:
    w = World(seed=0, minutes=1.0, **SMALL)
    t = w.track
    dt = 1.0 / w.fps
    assert np.allclose(np.gradient(t.x, dt)[5:-5], t.vx[5:-5], atol=2e-3)
    assert np.allclose(np.gradient(t.y, dt)[5:-5], t.vy[5:-5], atol=2e-3)
    # small roll/pitch: r ≈ dψ/dt
    assert np.allclose(np.gradient(t.yaw, dt)[5:-5], t.r[5:-5], atol=0.01 * np.abs(t.r).max() + 1e-3)
    p = w.pose(10)
    assert isinstance(p, Pose) and p.t_s == pytest.approx(10 / w.fps)
    with pytest.raises(IndexError):
        w.pose(w.n_frames)


# --- scenario validation --------------------------------------------------------------------


def test_default_scenario_documents_every_key() -> None:
    text = DEFAULT_SCENARIO.read_text()
    for key in scenario_keys():
        leaf = key.rsplit(".", 1)[-1]
        lines = [ln for ln in text.splitlines() if ln.strip().startswith(f"{leaf} =")]
        assert lines and all("#" in ln for ln in lines), key


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[events]\nrate_per_minute = 2\n", ["events.rate_per_minute", "rate_per_min", "min_gap_s"]),
        ("[optics]\nfog = 1\n", ["optics.fog", "turbidity"]),
        ("[camera2]\nx = 1\n", ["camera2", "dive", "optics"]),
        ("[events.plume]\ndensity = [0.9, 0.2]\n", ["events.plume.density", "min is larger"]),
        ("[dive]\naltitude_m = 50.0\n", ["dive.altitude_m", "out of range"]),
        ('[dive]\nstart_habitat = "mud"\n', ["dive.start_habitat", "sand", "reef"]),
        ("[optics]\nmarine_snow = 1.5\n", ["optics.marine_snow", "integer"]),
        ("[maneuvers.yaw_turn]\nangle_deg = 40\n", ["maneuvers.yaw_turn.angle_deg", "[min, max]"]),
        ("[dive\n", ["not valid TOML"]),
    ],
)
def test_scenario_errors_name_the_key(tmp_path: Path, text: str, needles: list[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(UserError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg and "\n" not in msg
    for n in needles:
        assert n in msg


def test_partial_scenario_merges_over_default(tmp_path: Path) -> None:
    scn = scenario(tmp_path, "[optics]\nturbidity = 2.5\n")
    assert scn.optics.turbidity == 2.5
    assert scn.dive == load_scenario(None).dive
    with pytest.raises(UserError, match="scenario file not found"):
        load_scenario(tmp_path / "missing.toml")


def test_bad_world_arguments() -> None:
    with pytest.raises(UserError, match="width"):
        World(minutes=0.1, width=161, height=90)
    with pytest.raises(UserError, match="minutes"):
        World(minutes=0, **SMALL)


# --- files ------------------------------------------------------------------------------------


def test_write_produces_decodable_video_and_logs(tmp_path: Path) -> None:
    w = World(seed=7, minutes=0.05, **SMALL)
    paths = w.write(tmp_path / "dive", progress=False)
    with av.open(str(paths["video"])) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264" and (s.width, s.height) == (160, 90)
        frames = list(c.decode(video=0))
    assert len(frames) == w.n_frames == 90
    assert frames[0].format.name == "yuv420p"
    # decoded frame 10 is rendered frame 10 (lossy: PSNR > 25 dB, and much closer than frame 60)
    dec = frames[10].to_ndarray(format="rgb24").astype(float)
    mse = float(((dec - w.render(10).astype(float)) ** 2).mean())
    assert 10 * math.log10(255.0**2 / mse) > 25.0
    assert mse < 0.5 * float(((dec - w.render(60).astype(float)) ** 2).mean())
    ann = json.loads(paths["annotations"].read_text())
    assert set(ann) == {"phase1", "phase2", "maneuvers", "video"}
    assert ann["video"] == {"duration_s": 3.0, "fps": 30.0, "width": 160, "height": 90, "seed": 7}
    with paths["vehicle_state"].open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [
        "frame_index",
        "t_s",
        "x",
        "y",
        "depth",
        "roll",
        "pitch",
        "yaw",
        "vx",
        "vy",
        "vz",
        "rollspeed",
        "pitchspeed",
        "yawspeed",
    ]
    assert len(rows) == 1 + w.n_frames
    p = w.pose(42)
    assert int(rows[43][0]) == 42
    assert [float(v) for v in rows[43][1:]] == pytest.approx(
        [p.t_s, p.x, p.y, p.depth, p.roll, p.pitch, p.yaw, p.vx, p.vy, p.vz, p.rollspeed, p.pitchspeed, p.yawspeed],
        abs=1e-5,
    )
    assert "events" in json.loads(paths["events"].read_text())


def test_cli_world_and_missing_subverb(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import dino_explorer.sim.cli
    from dino_explorer.companion.cli import main

    rc = main(
        [
            "sim",
            "world",
            "--seed",
            "1",
            "--minutes",
            "0.02",
            "--out",
            str(tmp_path / "o"),
            "--width",
            "96",
            "--height",
            "64",
            "--no-progress",
        ]
    )
    assert rc == 0 and (tmp_path / "o" / "dive.mp4").stat().st_size > 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[dive]\nspeed = 1\n")
    rc = main(["sim", "world", "--minutes", "0.02", "--out", str(tmp_path / "p"), "--scenario", str(bad)])
    assert rc == 2 and "'dive.speed'" in capsys.readouterr().err
    monkeypatch.setitem(dino_explorer.sim.cli.SUBVERBS, "vehicle", ("dino_explorer.sim.no_such_vehicle_module", "x"))
    rc = main(["sim", "vehicle", "--port", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "'sim vehicle' is not available" in err and "dino_explorer.sim.no_such_vehicle_module" in err
    rc = main(
        [
            "sim",
            "world",
            "--minutes",
            "0.02",
            "--out",
            str(tmp_path / "q"),
            "--width",
            "96",
            "--height",
            "64",
            "--no-progress",
        ]
    )
    assert rc == 0


ONLY_SWIMMERS = (
    ONLY_PLUME.replace("animal = 0.0", "animal = 1.0")
    .replace("fish_turn = 0.0", "fish_turn = 1.0")
    .replace("plume = 1.0", "plume = 0.0")
)


def _animal_mask(w: World, i: int) -> np.ndarray:
    """Pixels that change when the animals are removed from frame i (a counterfactual render)."""
    with_animals = w.render(i).astype(int)
    movers, w.movers = w.movers, []
    try:
        without = w.render(i).astype(int)
    finally:
        w.movers = movers
    return np.abs(with_animals - without).max(-1) > 20


def test_swimmer_intervals_match_visibility_and_fish_reverses(tmp_path: Path) -> None:
    w = World(seed=4, minutes=1.0, scenario=scenario(tmp_path, ONLY_SWIMMERS), **SMALL)
    kinds = {e.kind for e in w.events}
    assert kinds == {"animal", "fish_turn"}, kinds
    for e in w.events:
        i0, i1 = round(e.start_s * w.fps), round(e.end_s * w.fps)
        assert not _animal_mask(w, i0 - 2).any() and not _animal_mask(w, i1 + 2).any()
        mid = _animal_mask(w, (i0 + i1) // 2)
        assert mid.mean() > 0.04  # a big animal covers a noticeable part of the frame
        if e.kind == "fish_turn":
            assert e.key_s is not None and e.start_s < e.key_s < e.end_s
            k = round(e.key_s * w.fps)
            xs = []
            for i in (k - 30, k - 15, k + 15, k + 30):
                m = _animal_mask(w, i)
                assert m.any()
                xs.append(np.nonzero(m)[1].mean())
            before, after = xs[1] - xs[0], xs[3] - xs[2]
            assert before * after < 0 and min(abs(before), abs(after)) > 1.0  # trajectory reversed


ONLY_SEABED = (
    ONLY_PLUME.replace("habitat = 0.0", "habitat = 1.0")
    .replace("object = 0.0", "object = 1.0")
    .replace("plume = 1.0", "plume = 0.0")
)


@pytest.mark.slow  # renders the dive twice: 1.2 s CPU, 1.8 s wall (20:02, load 7 on the 2-core box)
def test_seabed_event_intervals_match_a_counterfactual_render(tmp_path: Path) -> None:
    """Re-render with the event's boundary/object removed from the map: the frames must be
    identical just outside the annotated interval and differ inside it."""
    import copy
    from collections import OrderedDict

    w = World(seed=6, minutes=1.5, scenario=scenario(tmp_path, ONLY_SEABED), **SMALL)
    assert {e.kind for e in w.events} == {"habitat", "object"}
    real = w.seabed
    for e in w.events:
        cf = copy.copy(real)
        cf._cache = OrderedDict()
        if e.kind == "habitat":
            cf.boundaries = [b for b in real.boundaries if b.x != e.detail["x_m"]]
            # later boundaries keep their habitats; only frames up to the end of this one are compared
        else:
            cf.objects = [o for o in real.objects if o.x != e.detail["x_m"]]
        assert len(cf.boundaries) + len(cf.objects) == len(real.boundaries) + len(real.objects) - 1

        def differs(i: int) -> float:
            w.seabed = real
            a = w.render(i).astype(int)
            w.seabed = cf
            b = w.render(i).astype(int)
            w.seabed = real
            return float((np.abs(a - b).max(-1) > 0).mean())

        i0, i1 = round(e.start_s * w.fps), round(e.end_s * w.fps)
        assert differs(i0 - 3) == 0.0
        assert differs((i0 + i1) // 2) > 0.05
        if e.kind == "object":
            assert differs(i1 + 3) == 0.0
        else:  # after the crossing the whole view shows the new habitat
            assert differs(i1 + 3) > 0.95
