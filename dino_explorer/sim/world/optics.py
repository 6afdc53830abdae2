"""Underwater image formation (float32, vectorised; smooth terms computed on a coarse grid).

For each pixel with water path ``r`` (m) from the camera to the seabed along its ray:

``I_c = exposure * vignette * (J_c * E_c * T_c + B_c)`` (exposure per channel: a fixed, partial
white balance set once on the calm view), ``T_c = exp(-β_c r)``, ``B_c = B∞_c (1 - T_c)``

* ``J`` the seabed albedo (the warped texture map, animals drawn on it);
* ``E_c = (A_c (1 + caustic) + L_c) * light(t)``: ambient daylight at the seabed
  ``A_c = exp(-Kd_c z_seabed)`` (depth-dependent colour loss, red first) with caustic flicker,
  plus the vehicle's lights ``L_c = lights * exp(-β_c r) (2 m / r)^½ cos³θ`` (a wide
  diffuse source, far from a point's 1/r²);
* ``β_c = turbidity * β0_c + ρ β_plume_c``, with ``ρ`` the plume density (0 outside plumes);
* ``B∞_c`` the veiling light: water colour under the ambient light at the vehicle's depth, mixed
  towards a brown sediment colour by ``ρ``;
* vignetting ``1 - v (d / d_corner)²``; then marine snow, Gaussian sensor noise, 8-bit clipping.

``E``, ``T`` and ``B`` vary smoothly across the image, so they are evaluated on a grid of
``W/4 x H/4`` and upsampled bilinearly: the full-resolution work is one multiply-add.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from dino_explorer.sim.world.camera import Camera
from dino_explorer.sim.world.events import LightShift, Plume
from dino_explorer.sim.world.scenario import OpticsCfg

BETA0 = np.array([0.28, 0.09, 0.07], np.float32)
BETA_PLUME = np.array([0.45, 0.42, 0.48], np.float32)
KD = np.array([0.25, 0.06, 0.045], np.float32)
WATER = np.array([0.05, 0.40, 0.50], np.float32)
SEDIMENT = np.array([0.50, 0.46, 0.30], np.float32)
LAMP = np.array([1.0, 0.97, 0.92], np.float32)
SNOW_BOX = np.array([4.0, 4.0, 3.0])  # around a point 1.3 m along the optical axis
SNOW_AHEAD_M = 1.3
TARGET_MEAN = 0.42
WHITE_BALANCE = 0.6  # 0 = none, 1 = full grey-world balance of the calm view


class Optics:
    def __init__(self, cam: Camera, cfg: OpticsCfg, seabed_z: float, altitude: float, seed: int) -> None:
        self.cam, self.cfg, self.seabed_z, self.seed = cam, cfg, seabed_z, seed
        W, H = cam.width, cam.height
        self.lw, self.lh = max(8, W // 4), max(6, H // 4)
        us = (np.arange(self.lw) + 0.5) * W / self.lw - 0.5
        vs = (np.arange(self.lh) + 0.5) * H / self.lh - 0.5
        uu, vv = np.meshgrid(us, vs)
        self.rays = cam.pixel_rays(uu, vv)  # (lh, lw, 3)
        self.uu = (uu / max(W - 1, 1)).astype(np.float32)
        self.vv = (vv / max(H - 1, 1)).astype(np.float32)
        d2 = ((uu - cam.K[0, 2]) ** 2 + (vv - cam.K[1, 2]) ** 2) / (cam.K[0, 2] ** 2 + cam.K[1, 2] ** 2)
        self.vig = (1.0 - cfg.vignette * d2).astype(np.float32)[..., None]
        self.spot = (self.rays[..., 2] ** 3).astype(np.float32)[..., None]
        self.beta0 = BETA0 * np.float32(cfg.turbidity)
        self.ambient = np.exp(-KD * np.float32(seabed_z))
        rng = np.random.default_rng([seed, 0x0971C5])
        self.noise = rng.standard_normal((H + 16, W + 16, 3), dtype=np.float32) * np.float32(cfg.noise_sigma)
        n = cfg.marine_snow
        self.snow_p0 = rng.uniform(0, 1, (n, 3)) * SNOW_BOX
        self.snow_v = np.stack([rng.normal(0.02, 0.02, n), rng.normal(0.03, 0.02, n), rng.uniform(0.01, 0.05, n)], -1)
        self.snow_size = rng.uniform(0.002, 0.007, n)
        self.caustic_k = rng.normal(0, 1, (4, 2)) * 9.0
        self.caustic_w = rng.uniform(1.0, 2.5, 4) * np.where(rng.random(4) < 0.5, -1, 1)
        self.caustic_phi = rng.uniform(0, 2 * math.pi, 4)
        # fixed exposure and a partial white balance, set once for the nominal calm view (level,
        # heading north, nominal altitude): events change the image, the camera does not adapt
        self.exposure = np.ones(3, np.float32)
        g, b = self.coarse(cam.R_bc.T, seabed_z - altitude, 0.0, [], [])
        level = (0.5 * g + b).reshape(-1, 3).mean(0)
        wb = (level.mean() / level) ** WHITE_BALANCE
        self.exposure = (wb * TARGET_MEAN / (wb * level).mean()).astype(np.float32)

    def water_range(self, r_cw: np.ndarray, depth: float) -> np.ndarray:
        dz = self.rays @ r_cw[:, 2]
        return ((self.seabed_z - depth) / np.maximum(dz, 0.05)).astype(np.float32)[..., None]

    def caustic(self, t: float) -> np.ndarray:
        s = np.zeros((self.lh, self.lw), np.float32)
        for k in range(4):
            s += np.sin(
                self.caustic_k[k, 0] * self.uu
                + self.caustic_k[k, 1] * self.vv * 0.56
                + self.caustic_w[k] * t
                + self.caustic_phi[k]
            ).astype(np.float32)
        c = (1.0 - np.abs(s) / 4.0) ** 8
        return (c - 0.2).astype(np.float32)[..., None]

    def coarse(
        self, r_cw: np.ndarray, depth: float, t: float, plumes: list[Plume], lights: list[LightShift]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gain ``G`` and offset ``B`` maps (lh, lw, 3) so that ``I = J * G + B`` (J in [0, 1])."""
        r = self.water_range(r_cw, depth)
        rho = np.zeros((self.lh, self.lw, 1), np.float32)
        for pl in plumes:
            rho += pl.field(t, self.uu, self.vv)[..., None]
        beta = self.beta0 + rho * BETA_PLUME
        trans = np.exp(-beta * r)
        lamp = np.float32(self.cfg.lights) * LAMP * trans * np.sqrt(2.0 / r) * self.spot
        amb = self.ambient * (1.0 + np.float32(self.cfg.caustics) * self.caustic(t))
        mult = np.ones(3, np.float32)
        for ls in lights:
            mult = mult * ls.multiplier(t)
        veil_amb = np.exp(-KD * np.float32(depth)) * 0.6 + 0.25 * np.float32(self.cfg.lights) * LAMP
        mix = np.clip(rho, 0.0, 1.0)
        veil = veil_amb * (WATER * (1 - mix) + SEDIMENT * mix)
        ex = self.exposure * self.vig * mult
        return ex * (amb + lamp) * trans, ex * veil * (1.0 - trans)

    def draw_snow(
        self, out: np.ndarray, r_cw: np.ndarray, cam_pos: np.ndarray, t: float, max_range: float, white: np.ndarray
    ) -> None:
        """Marine snow: particles drifting in a box around the camera, drawn over the image in place."""
        if self.cfg.marine_snow == 0:
            return
        centre = cam_pos + SNOW_AHEAD_M * r_cw[2]  # r_cw's last row = optical axis in world coordinates
        rel = np.mod(self.snow_p0 + self.snow_v * t - centre, SNOW_BOX) - SNOW_BOX / 2 + (centre - cam_pos)
        pc = rel @ r_cw.T
        z = pc[:, 2]
        ok = (z > 0.15) & (z < max_range)
        pc, z, size = pc[ok], z[ok], self.snow_size[ok]
        f = self.cam.f
        u = f * pc[:, 0] / z + self.cam.K[0, 2]
        v = f * pc[:, 1] / z + self.cam.K[1, 2]
        rad = np.clip(f * size / z, 0.6, 8.0)
        inside = (u > -rad) & (u < self.cam.width + rad) & (v > -rad) & (v < self.cam.height + rad)
        bright = np.clip(1.2 / (0.6 + z), 0.15, 1.0) * np.minimum(1.0, 2.5 / rad)
        for uu, vv, rr, bb in zip(u[inside], v[inside], rad[inside], bright[inside]):
            level = white * (0.6 + 0.6 * float(bb))
            cv2.circle(
                out, (int(uu * 16), int(vv * 16)), max(1, int(rr * 16)), tuple(level.tolist()), -1, cv2.LINE_AA, 4
            )

    def apply(
        self,
        albedo: np.ndarray,
        r_cw: np.ndarray,
        cam_pos: np.ndarray,
        t: float,
        frame: int,
        plumes: list[Plume],
        lights: list[LightShift],
    ) -> np.ndarray:
        """Image formation for one frame: RGB uint8 albedo -> RGB uint8 camera image."""
        W, H = self.cam.width, self.cam.height
        g, b = self.coarse(r_cw, float(cam_pos[2]), t, plumes, lights)
        gain = cv2.resize(g, (W, H), interpolation=cv2.INTER_LINEAR)
        off = cv2.resize(b * np.float32(255.0), (W, H), interpolation=cv2.INTER_LINEAR)
        out = cv2.multiply(albedo, gain, dtype=cv2.CV_32F)
        cv2.add(out, off, dst=out)
        max_range = float(self.water_range(r_cw, float(cam_pos[2])).max())
        # a snow flake is a small white scatterer lit like the seabed: its level is that of a white
        # surface under the current light (mean gain) plus the veil
        white = (g.reshape(-1, 3).mean(0) + b.reshape(-1, 3).mean(0)) * 255.0
        self.draw_snow(out, r_cw, cam_pos, t, max_range, white)
        rng = np.random.default_rng([self.seed, 0x5EED, frame])
        dy, dx = rng.integers(0, 16, 2)
        cv2.add(out, self.noise[dy : dy + H, dx : dx + W], dst=out)
        np.clip(out, 0.0, 255.0, out=out)
        return out.astype(np.uint8)
