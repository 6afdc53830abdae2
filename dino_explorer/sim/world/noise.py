"""Seamless procedural noise on a global pixel grid (pure numpy + cv2.resize).

Values are defined by hashing integer lattice coordinates, so any rectangle of the infinite
grid can be generated on its own and two overlapping rectangles agree exactly: a lattice with
spacing ``s`` pixels is upsampled by ``s`` with bicubic interpolation, and because rectangle
origins are multiples of ``s`` the pixel <-> lattice alignment, ``(R + 0.5)/s - 0.5``, does not
depend on the rectangle.
"""

from __future__ import annotations

import cv2
import numpy as np

_PAD = 2


def hash01(ii: np.ndarray, jj: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) float32 from integer coordinates (broadcasting) and a seed."""
    with np.errstate(over="ignore"):
        h = (ii.astype(np.int64).astype(np.uint32) * np.uint32(0x8DA6B343)) ^ (
            jj.astype(np.int64).astype(np.uint32) * np.uint32(0xD8163841)
        )
        h ^= np.uint32((seed * 0x9E3779B1 + 0x7F4A7C15) & 0xFFFFFFFF)
        h ^= h >> np.uint32(16)
        h *= np.uint32(0x7FEB352D)
        h ^= h >> np.uint32(15)
        h *= np.uint32(0x846CA68B)
        h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def white(r0: int, q0: int, nr: int, nq: int, seed: int) -> np.ndarray:
    """Per-pixel hash noise in [0, 1) for rows r0.., columns q0.. of the global grid."""
    return hash01(np.arange(r0, r0 + nr)[:, None], np.arange(q0, q0 + nq)[None, :], seed)


def octave(r0: int, q0: int, nr: int, nq: int, spacing: int, seed: int) -> np.ndarray:
    """Bicubic value noise with lattice spacing ``spacing`` px; r0, q0 must be multiples of it."""
    if r0 % spacing or q0 % spacing:
        raise ValueError(f"origin ({r0}, {q0}) is not a multiple of the spacing {spacing}")
    i0, j0 = r0 // spacing - _PAD, q0 // spacing - _PAD
    ni, nj = -(-nr // spacing) + 2 * _PAD + 1, -(-nq // spacing) + 2 * _PAD + 1
    lat = hash01(np.arange(i0, i0 + ni)[:, None], np.arange(j0, j0 + nj)[None, :], seed)
    up = cv2.resize(lat, (nj * spacing, ni * spacing), interpolation=cv2.INTER_CUBIC)
    o = _PAD * spacing
    return up[o : o + nr, o : o + nq]


def fbm(r0: int, q0: int, nr: int, nq: int, spacings: tuple[int, ...], seed: int) -> np.ndarray:
    """Sum of octaves with weights proportional to spacing, normalised to roughly [0, 1]."""
    acc = np.zeros((nr, nq), np.float32)
    total = 0.0
    for k, s in enumerate(spacings):
        acc += np.float32(s) * octave(r0, q0, nr, nq, s, seed * 131 + k)
        total += s
    return acc / np.float32(total)
