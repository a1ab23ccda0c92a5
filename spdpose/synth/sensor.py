"""A depth-sensor model for active stereo / structured-light cameras, and camera image noise.

Depth: noise on the disparity (so it grows with the square of the distance), sub-pixel disparity
quantisation, a smooth low-frequency error field, holes at grazing angles, on dark surfaces and in
the projector's shadow beside depth edges, mixed ("flying") pixels on edges, random dropouts and a
working range. Colour: a little blur, Gaussian (grey) noise, gain jitter.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SensorModel:
    """Parameters of the depth and colour noise.

    Attributes:
        baseline_m: stereo / projector baseline, m (disparity = fx * baseline / z).
        disparity_sigma_px: white disparity noise, px.
        disparity_step_px: disparity quantisation step, px.
        smooth_sigma_px: amplitude of the smooth disparity error field, px.
        grazing_deg: (start, full) incidence angles from which holes start / are certain.
        dark_albedo: luminance below which dark-surface holes start (certain at 0).
        edge_jump_m: depth jump that counts as an edge.
        edge_hole_prob: chance that an edge pixel is a hole (else it takes a mixed depth).
        shadow_px: width of the projector-shadow band behind depth edges, px.
        dropout_prob: chance of a random missing pixel.
        range_m: (near, far) working range; depth outside is missing.
        rgb_sigma: colour noise, in units of full scale.
    """

    baseline_m: float = 0.05
    disparity_sigma_px: float = 0.06
    disparity_step_px: float = 1.0 / 16.0
    smooth_sigma_px: float = 0.04
    grazing_deg: tuple[float, float] = (72.0, 86.0)
    dark_albedo: float = 0.06
    edge_jump_m: float = 0.03
    edge_hole_prob: float = 0.5
    shadow_px: int = 4
    dropout_prob: float = 0.002
    range_m: tuple[float, float] = (0.2, 5.0)
    rgb_sigma: float = 0.004

    def depth(self, depth_m: np.ndarray, cos_incidence: np.ndarray, albedo_luma: np.ndarray,
              fx: float, rng: np.random.Generator) -> np.ndarray:
        """Apply the depth model.

        Args:
            depth_m: (H, W) exact depth, m (0 = no hit).
            cos_incidence: (H, W) |cos| of the incidence angle.
            albedo_luma: (H, W) surface albedo luminance in [0, 1].
            fx: focal length, px.
            rng: the frame's random generator.

        Returns:
            (H, W) float32 measured depth, m (0 = missing).
        """
        h, w = depth_m.shape
        z = depth_m.astype(np.float32)
        valid = z > 0
        fb = np.float32(fx * self.baseline_m)
        disp = fb / np.where(valid, z, np.float32(1e4))
        small = rng.standard_normal((max(2, h // 32), max(2, w // 32)), dtype=np.float32)
        field = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        white = rng.standard_normal((h, w), dtype=np.float32)
        disp += white * np.float32(self.disparity_sigma_px) + field * np.float32(
            self.smooth_sigma_px)
        step = np.float32(self.disparity_step_px)
        disp = np.round(disp / step) * step
        valid &= disp > 0
        meas = fb / np.where(valid, disp, np.float32(1.0))

        # Edges: a depth jump within the 3x3 neighbourhood of the exact depth.
        far = np.where(valid, z, np.float32(0.0))
        near = np.where(valid, z, np.float32(1e4))
        kernel = np.ones((3, 3), np.uint8)
        z_max = cv2.dilate(far, kernel)
        z_min = cv2.erode(near, kernel)
        edge = valid & ((z_max - z_min) > self.edge_jump_m)
        u = rng.random((h, w), dtype=np.float32)
        mixed = z_min + (u / np.float32(self.edge_hole_prob) - 1.0).clip(0.0, 1.0) * (
            z_max - z_min)
        meas = np.where(edge, mixed, meas)
        holes = edge & (u < self.edge_hole_prob)
        # Projector shadow: pixels with a much nearer surface a few pixels to their left.
        if self.shadow_px > 0:
            shadow_kernel = np.ones((1, self.shadow_px + 1), np.uint8)
            left_min = cv2.erode(near, shadow_kernel, anchor=(self.shadow_px, 0))
            holes |= valid & (z - left_min > 2 * self.edge_jump_m)
        # Grazing angles, dark surfaces and random dropouts: one draw for their joint chance.
        c0, c1 = np.cos(np.radians(self.grazing_deg)).astype(np.float32)
        keep = np.clip((cos_incidence - c1) / (c0 - c1), 0.0, 1.0)
        keep *= 1.0 - 0.9 * np.clip(1.0 - albedo_luma / np.float32(self.dark_albedo), 0.0, 1.0)
        keep *= np.float32(1.0 - self.dropout_prob)
        holes |= rng.random((h, w), dtype=np.float32) >= keep
        lo, hi = self.range_m
        holes |= ~valid | (meas < lo) | (meas > hi)
        return np.where(holes, np.float32(0.0), meas).astype(np.float32)

    def color(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Apply colour noise to (H, W, 3) float RGB in [0, 1]; returns float32 (unclipped)."""
        h, w, _ = rgb.shape
        out = cv2.GaussianBlur(rgb.astype(np.float32), (3, 3), 0.6)
        gain = (1.0 + rng.normal(0.0, 0.04, 3)).astype(np.float32)
        noise = rng.standard_normal((h, w, 1), dtype=np.float32) * np.float32(self.rgb_sigma)
        out *= gain
        out += noise
        return out
