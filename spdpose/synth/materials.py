"""Procedural surface materials: an albedo pattern evaluated in an object's own coordinates.

Patterns are solid colours, stripes, checkers, a label band and wavy "wood/marble" mixes of two
colours; shading parameters (specular strength and exponent) travel with the material.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

PATTERNS: tuple[str, ...] = ("solid", "stripes", "checker", "band", "waves")


@dataclass(frozen=True)
class Material:
    """A two-colour procedural material.

    Attributes:
        pattern: one of :data:`PATTERNS`.
        color0, color1: (3,) float RGB albedo in [0, 1].
        frequency: pattern cycles per local unit (NOCS unit for objects, metre otherwise).
        direction: (3,) unit vector the stripes/waves run across.
        phase: pattern phase, radians.
        band: (2,) local y range of the ``band`` pattern.
        specular: specular strength in [0, 1]; shininess: Blinn-Phong exponent.
    """

    pattern: str
    color0: np.ndarray
    color1: np.ndarray
    frequency: float
    direction: np.ndarray
    phase: float
    band: tuple[float, float] = (0.0, 0.0)
    specular: float = 0.1
    shininess: float = 16.0

    def albedo(self, local: np.ndarray) -> np.ndarray:
        """Albedo at points.

        Args:
            local: (N, 3) points in the material's local frame.

        Returns:
            (N, 3) float32 RGB in [0, 1].
        """
        q = np.asarray(local, np.float32)
        c0 = self.color0.astype(np.float32)
        if self.pattern == "solid" or q.shape[0] == 0:
            return np.broadcast_to(c0, q.shape).copy()
        along = q @ self.direction.astype(np.float32)
        if self.pattern == "stripes":
            w = (np.sin(2 * np.pi * self.frequency * along + self.phase) > 0).astype(np.float32)
        elif self.pattern == "checker":
            cells = np.floor(q * self.frequency).astype(np.int64).sum(axis=1)
            w = (cells % 2).astype(np.float32)
        elif self.pattern == "band":
            y = q[:, 1]
            w = ((y > self.band[0]) & (y < self.band[1])).astype(np.float32)
        else:  # waves
            warp = 1.5 * np.sin(2.3 * np.pi * self.frequency * q[:, 1] + 2.0 * self.phase)
            w = 0.5 + 0.5 * np.sin(2 * np.pi * self.frequency * along + warp + self.phase)
        c1 = self.color1.astype(np.float32)
        return c0 + w[:, None] * (c1 - c0)


def random_color(rng: np.random.Generator, value: tuple[float, float] = (0.05, 0.95),
                 saturation: tuple[float, float] = (0.0, 0.9)) -> np.ndarray:
    """(3,) float64 RGB drawn in HSV space."""
    h = rng.random()
    s = rng.uniform(*saturation)
    v = rng.uniform(*value)
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def random_material(rng: np.random.Generator, kind: str) -> Material:
    """Draw a material for ``kind``: ``object``, ``distractor``, ``table``, ``floor`` or ``wall``.

    Objects get patterns in NOCS units (frequency 2-12 cycles per unit); the large surfaces get
    patterns in metres.
    """
    if kind in ("object", "distractor"):
        probs = np.array([0.35, 0.2, 0.1, 0.15, 0.2])
        freq = rng.uniform(2.0, 12.0) if kind == "object" else rng.uniform(10.0, 60.0)
        spec = rng.uniform(0.0, 0.6)
    elif kind == "table":
        probs = np.array([0.2, 0.1, 0.25, 0.0, 0.45])
        freq = rng.uniform(2.0, 12.0)
        spec = rng.uniform(0.0, 0.3)
    else:
        probs = np.array([0.5, 0.15, 0.1, 0.0, 0.25])
        freq = rng.uniform(0.5, 4.0)
        spec = rng.uniform(0.0, 0.1)
    pattern = PATTERNS[int(rng.choice(len(PATTERNS), p=probs / probs.sum()))]
    c0 = random_color(rng)
    if rng.random() < 0.5:
        c1 = np.clip(c0 * rng.uniform(0.4, 1.6) + rng.normal(0, 0.05, 3), 0.0, 1.0)
    else:
        c1 = random_color(rng)
    d = rng.normal(size=3)
    if kind == "object" and rng.random() < 0.5:
        d = np.array([0.0, 1.0, 0.0]) + 0.2 * rng.normal(size=3)
    d /= np.linalg.norm(d)
    lo = rng.uniform(-0.35, 0.1)
    band = (float(lo), float(lo + rng.uniform(0.1, 0.4)))
    return Material(pattern, c0, c1, float(freq), d, float(rng.uniform(0, 2 * np.pi)), band,
                    float(spec), float(rng.uniform(6.0, 64.0)))
