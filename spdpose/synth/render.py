"""Ray-cast rendering on the CPU and simple shading.

One ray per pixel centre, through ``((u - cx) / fx, (v - cy) / fy, 1)`` from the camera origin, so
the hit distance is the depth z in metres and back-projection of the depth recovers the hit point
exactly (docs/reference.md, "Canonical frame (NOCS)"). Meshes go through Open3D's RaycastingScene
(Embree), only for the pixels inside their projected boxes; the large planes (table, floor, wall)
are intersected analytically (1/z is affine in the pixel coordinates) and textured through their
homography. Shading: Lambert + Blinn-Phong (meshes) with one directional light and ambient light,
no shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from spdpose.geometry.camera import Intrinsics
from spdpose.synth.mesh import vertex_normals
from spdpose.synth.scene import Lighting, SceneItem


@dataclass(frozen=True)
class RenderResult:
    """Per-pixel output of :meth:`Renderer.render`; H x W images, camera frame.

    Attributes:
        depth_m: (H, W) float32 exact depth z, m; 0 where the ray hits nothing.
        item: (H, W) int16 index of the item hit (into the list given), -1 for none.
        nocs: (H, W, 3) float32 NOCS coordinates of object hits, 0 elsewhere.
        rgb: (H, W, 3) float32 shaded linear RGB, roughly in [0, 1] (not clipped).
        albedo_luma: (H, W) float32 albedo luminance in [0, 1] (0 for no hit).
        handle: (H, W) bool, pixels on a part named ``handle``.
        cos_incidence: (H, W) float32 ``|cos|`` of the angle between the ray and the surface's
            geometric normal (0 for no hit).
    """

    depth_m: np.ndarray
    item: np.ndarray
    nocs: np.ndarray
    rgb: np.ndarray
    albedo_luma: np.ndarray
    handle: np.ndarray
    cos_incidence: np.ndarray


_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


class Renderer:
    """Renders scenes seen by one camera; reuse it for all frames of that camera.

    Args:
        intrinsics: the camera; width, height: image size, px.
        threads: threads Open3D may use for casting (0: all cores).
    """

    def __init__(self, intrinsics: Intrinsics, width: int, height: int, threads: int = 0):
        self.intrinsics = intrinsics
        self.width = width
        self.height = height
        self.threads = threads
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        x = ((u - intrinsics.cx) / intrinsics.fx).reshape(-1)
        y = ((v - intrinsics.cy) / intrinsics.fy).reshape(-1)
        #: (H*W, 3) float32 ray directions with z = 1.
        self.directions = np.stack([x, y, np.ones_like(x)], axis=1).astype(np.float32)
        self._cols_px = np.arange(width, dtype=np.float32)
        self._rows_px = np.arange(height, dtype=np.float32)
        inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
        self._inv_norm = inv.astype(np.float32)
        #: (H*W, 3) float32 unit vectors from the surface towards the camera.
        self.view = (-self.directions * inv[:, None]).astype(np.float32)
        rows = np.repeat(np.linspace(0.0, 1.0, height, dtype=np.float32), width)
        self._rows = rows[:, None]

    def _mesh_pixels(self, items: list[SceneItem], mesh_ids: list[int]) -> np.ndarray:
        """Flat indices of the pixels inside the union of the meshes' projected 2-D boxes."""
        h, w = self.height, self.width
        sel = np.zeros((h, w), bool)
        k = self.intrinsics
        for i in mesh_ids:
            it = items[i]
            v = it.scale * it.mesh.vertices @ it.rotation.T + it.translation
            if (v[:, 2] < 1e-3).any():
                return np.arange(h * w)
            u = k.fx * v[:, 0] / v[:, 2] + k.cx
            r = k.fy * v[:, 1] / v[:, 2] + k.cy
            c0, c1 = int(np.floor(u.min())), int(np.ceil(u.max())) + 1
            r0, r1 = int(np.floor(r.min())), int(np.ceil(r.max())) + 1
            sel[max(0, r0):max(0, min(h, r1)), max(0, c0):max(0, min(w, c1))] = True
        return np.flatnonzero(sel)

    def _planes(self, items: list[SceneItem], plane_ids: list[int], light: np.ndarray
                ) -> dict[str, np.ndarray]:
        """Rectangles seen by the camera, without ray casting.

        Depth is 1/z affine in the pixel coordinates; the albedo is the material evaluated on a
        texture grid over the rectangle and warped into the image by the plane's homography
        (bilinear). Returns flat (H*W) arrays: ``t`` depth (inf: none), ``item`` (-1: none),
        ``albedo`` (H*W, 3), ``cos`` |cos incidence| and ``lam`` clipped n.l.
        """
        h, w = self.height, self.width
        n = h * w
        out = {"t": np.full(n, np.inf, np.float32), "item": np.full(n, -1, np.int16),
               "albedo": np.zeros((n, 3), np.float32), "cos": np.zeros(n, np.float32),
               "lam": np.zeros(n, np.float32)}
        kinv = np.linalg.inv(self.intrinsics.matrix)
        for i in plane_ids:
            it = items[i]
            ex, nrm, ez = (it.rotation[:, j] for j in range(3))
            t = np.asarray(it.translation, np.float64)
            nt = float(nrm @ t)
            if nt >= 0:  # the camera is behind the plane
                continue
            row_n = nrm @ kinv  # n.d = row_n . (u, v, 1)
            # n.d = A u + B v + C over the pixel grid: one outer sum
            denom = np.add.outer(self._rows_px * np.float32(row_n[1]) + np.float32(row_n[2]),
                                 self._cols_px * np.float32(row_n[0])).reshape(n)
            with np.errstate(divide="ignore"):
                depth = np.float32(nt) / denom
            a, b = it.plane_half
            size = 256 if it.kind == "table" else 128
            grid = (np.arange(size, dtype=np.float32) + 0.5) / size * 2.0 - 1.0
            gx, gz = np.meshgrid(grid * a, grid * b)
            local = np.stack([gx.ravel(), np.zeros(gx.size, np.float32), gz.ravel()], axis=1)
            tex = np.concatenate([it.material.albedo(local), np.ones((gx.size, 1), np.float32)],
                                 axis=1).reshape(size, size, 4)
            m = np.stack([
                size / (2 * a) * (nt * (ex @ kinv) - (ex @ t) * row_n) + (size / 2 - 0.5) * row_n,
                size / (2 * b) * (nt * (ez @ kinv) - (ez @ t) * row_n) + (size / 2 - 0.5) * row_n,
                row_n,
            ])
            warped = cv2.warpPerspective(tex, m, (w, h), flags=cv2.INTER_LINEAR
                                         | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=(0, 0, 0, 0)).reshape(n, 4)
            win = (denom < -1e-9) & (warped[:, 3] > 0.5) & (depth < out["t"])
            np.copyto(out["t"], depth, where=win)
            out["item"][win] = i
            np.copyto(out["albedo"], warped[:, :3], where=win[:, None])
            np.copyto(out["cos"], -denom * self._inv_norm, where=win)
            out["lam"][win] = max(0.0, float(nrm @ light))
        return out

    def render(self, items: list[SceneItem], lighting: Lighting) -> RenderResult:
        """Ray-cast and shade the items (already placed in the camera frame)."""
        h, w = self.height, self.width
        n = h * w
        mesh_ids = [i for i, it in enumerate(items) if it.mesh is not None]
        plane_ids = [i for i, it in enumerate(items) if it.mesh is None]
        light = lighting.direction.astype(np.float32)
        planes = self._planes(items, plane_ids, light)
        t_hit, geom = planes["t"], planes["item"]
        prim = np.zeros(n, np.int64)
        uvs = np.zeros((n, 2), np.float32)
        fnorm = np.zeros((n, 3), np.float32)
        if mesh_ids:
            pix = self._mesh_pixels(items, mesh_ids)
            scene = o3d.t.geometry.RaycastingScene(nthreads=1)  # single-threaded build
            for i in mesh_ids:
                it = items[i]
                v = it.scale * it.mesh.vertices @ it.rotation.T + it.translation
                scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                                    o3d.core.Tensor(it.mesh.triangles.astype(np.uint32)))
            dirs = self.directions[pix]
            rays = o3d.core.Tensor(np.concatenate([np.zeros_like(dirs), dirs], axis=1))
            ans = scene.cast_rays(rays, nthreads=self.threads)
            t_m = ans["t_hit"].numpy()
            closer = np.flatnonzero(t_m < t_hit[pix])
            px = pix[closer]
            t_hit[px] = t_m[closer]
            geom[px] = np.asarray(mesh_ids, np.int16)[ans["geometry_ids"].numpy()[closer]]
            prim[px] = ans["primitive_ids"].numpy()[closer]
            uvs[px] = ans["primitive_uvs"].numpy()[closer]
            fnorm[px] = ans["primitive_normals"].numpy()[closer]

        hit_idx = np.flatnonzero(geom >= 0)
        g = geom[hit_idx]
        order = np.argsort(g, kind="stable")
        sorted_idx = hit_idx[order]
        bounds = np.concatenate([[0], np.cumsum(np.bincount(g, minlength=len(items)))])

        depth = np.zeros(n, np.float32)
        depth[hit_idx] = t_hit[hit_idx]
        nocs = np.zeros((n, 3), np.float32)
        albedo = planes["albedo"]  # plane pixels done; meshes below overwrite theirs
        lam = planes["lam"]  # n.l, clipped at 0
        spec = np.zeros(n, np.float32)  # specular term (meshes only)
        handle = np.zeros(n, bool)
        cos_inc = planes["cos"]
        for k in mesh_ids:
            it = items[k]
            pix = sorted_idx[bounds[k]:bounds[k + 1]]
            if pix.size == 0:
                continue
            tk = t_hit[pix]
            p = self.directions[pix] * tk[:, None]
            local = (p - it.translation.astype(np.float32)) @ it.rotation.astype(np.float32)
            if it.scale != 1.0:
                local /= np.float32(it.scale)
            view = self.view[pix]
            fn = fnorm[pix]
            nk = fn
            pk = prim[pix]
            smooth = ~it.mesh.flat[pk]
            if smooth.any():
                vn = (vertex_normals(it.mesh) @ it.rotation.T).astype(np.float32)
                sel = np.flatnonzero(smooth)
                tri = it.mesh.triangles[pk[sel]]
                uv = uvs[pix[sel]]
                interp = (vn[tri[:, 0]] * (1.0 - uv[:, :1] - uv[:, 1:])
                          + vn[tri[:, 1]] * uv[:, :1] + vn[tri[:, 2]] * uv[:, 1:])
                nk = fn.copy()
                nk[sel] = interp / np.maximum(np.linalg.norm(interp, axis=1, keepdims=True),
                                              1e-12)
            cos_v = np.einsum("ij,ij->i", nk, view)
            flip = np.where(cos_v < 0, np.float32(-1.0), np.float32(1.0))
            cos_v *= flip
            cos_inc[pix] = np.abs(np.einsum("ij,ij->i", fn, view))
            n_dot_l = (nk @ light) * flip
            lam[pix] = np.clip(n_dot_l, 0.0, None)
            albedo[pix] = it.material.albedo(local)
            if it.material.specular > 0:
                # Blinn-Phong with unit view and light vectors: n.h = (n.v + n.l) / |v + l|.
                vl = view @ light
                nh = np.clip((cos_v + n_dot_l) / np.sqrt(2.0 + 2.0 * vl), 0.0, 1.0)
                ks = np.float32(it.material.specular) * nh ** np.float32(it.material.shininess)
                spec[pix] = ks * (n_dot_l > 0)
            if it.kind == "object":
                nocs[pix] = np.clip(local, -0.5, 0.5)
                if "handle" in it.mesh.parts:
                    a, b = it.mesh.parts["handle"]
                    handle[pix] = (pk >= a) & (pk < b)
        light_col = lighting.color.astype(np.float32)
        rgb = albedo * (np.float32(lighting.ambient) + lam[:, None] * light_col)
        rgb += spec[:, None] * light_col
        miss = np.flatnonzero(geom < 0)
        if miss.size:
            top, bottom = lighting.background.astype(np.float32)
            rgb[miss] = top + self._rows[miss] * (bottom - top)
        luma = albedo @ _LUMA
        return RenderResult(depth.reshape(h, w), geom.reshape(h, w), nocs.reshape(h, w, 3),
                            rgb.reshape(h, w, 3), luma.reshape(h, w), handle.reshape(h, w),
                            cos_inc.reshape(h, w))
