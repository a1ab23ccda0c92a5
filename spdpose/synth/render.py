"""Ray-cast rendering on the CPU and simple shading.

One ray per pixel centre, through ``((u - cx) / fx, (v - cy) / fy, 1)`` from the camera origin,
so the hit distance is the depth z in metres and back-projection of the depth recovers the hit
point exactly (reference-facts.md). Meshes go through Open3D's RaycastingScene (Embree), only for
the pixels inside their projected boxes; the large planes (table, floor, wall) are intersected
analytically. Shading: Lambert + Blinn-Phong with one directional light and ambient light, no
shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from spdpose.camera import Intrinsics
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
        self._x = self.directions[:, 0].copy()
        self._y = self.directions[:, 1].copy()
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

    def _plane_local(self, it: SceneItem, cand: np.ndarray, t: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Local in-plane coordinates (x, z), m, of the hits ``t`` along rays ``cand``."""
        rot = it.rotation.astype(np.float32)
        tx, ty, tz = (np.float32(c) for c in it.translation)
        px = self._x[cand] * t - tx
        py = self._y[cand] * t - ty
        pz = t - tz
        lx = px * rot[0, 0] + py * rot[1, 0] + pz * rot[2, 0]
        lz = px * rot[0, 2] + py * rot[1, 2] + pz * rot[2, 2]
        return lx, lz

    def _planes(self, items: list[SceneItem], plane_ids: list[int]
                ) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ray-rectangle hits: (H*W,) float32 depth (inf: none), (H*W,) int16 item."""
        n = self.height * self.width
        best = np.full(n, np.inf, np.float32)
        which = np.full(n, -1, np.int16)
        for i in plane_ids:
            it = items[i]
            nx, ny, nz = (np.float32(c) for c in it.rotation[:, 1])
            denom = self._x * nx
            denom += self._y * ny
            denom += nz
            num = np.float32(it.rotation[:, 1] @ it.translation)
            cand = np.flatnonzero(denom < -1e-6)
            t = num / denom[cand]
            keep = (t > 0) & (t < best[cand])
            cand, t = cand[keep], t[keep]
            lx, lz = self._plane_local(it, cand, t)
            a, b = it.plane_half
            inside = (np.abs(lx) < a) & (np.abs(lz) < b)
            cand = cand[inside]
            best[cand] = t[inside]
            which[cand] = i
        return best, which

    def render(self, items: list[SceneItem], lighting: Lighting) -> RenderResult:
        """Ray-cast and shade the items (already placed in the camera frame)."""
        h, w = self.height, self.width
        n = h * w
        mesh_ids = [i for i, it in enumerate(items) if it.mesh is not None]
        plane_ids = [i for i, it in enumerate(items) if it.mesh is None]
        t_hit, geom = self._planes(items, plane_ids)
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
        albedo = np.zeros((n, 3), np.float32)
        lam = np.zeros(n, np.float32)  # n.l, clipped at 0
        spec = np.zeros(n, np.float32)  # specular term
        handle = np.zeros(n, bool)
        cos_inc = np.zeros(n, np.float32)
        light = lighting.direction.astype(np.float32)
        v_dot_l = self.view @ light
        for k, it in enumerate(items):
            pix = sorted_idx[bounds[k]:bounds[k + 1]]
            if pix.size == 0:
                continue
            tk = t_hit[pix]
            if it.mesh is None:  # a plane facing the camera: one normal
                lx, lz = self._plane_local(it, pix, tk)
                local = np.zeros((pix.size, 3), np.float32)
                local[:, 0] = lx
                local[:, 2] = lz
                normal = it.rotation[:, 1].astype(np.float32)
                cos_v = -(self._x[pix] * normal[0] + self._y[pix] * normal[1] + normal[2])
                cos_v *= self._inv_norm[pix]
                cos_inc[pix] = cos_v
                n_dot_l = np.float32(max(0.0, float(normal @ light)))
                lam[pix] = n_dot_l
            else:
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
            if it.material.specular > 0 and (np.ndim(n_dot_l) or n_dot_l > 0):
                # Blinn-Phong with unit view and light vectors: n.h = (n.v + n.l) / |v + l|.
                vl = v_dot_l[pix]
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
