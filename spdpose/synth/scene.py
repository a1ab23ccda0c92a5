"""Scene sampling: a camera looking down at a textured table with objects and clutter.

World frame: metres, +y up, the table top is the plane y = 0 and the camera looks at the world
origin. Everything the renderer needs is handed over in the camera frame (OpenCV: x right,
y down, z forward) as :class:`SceneItem` records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.geometry.camera import Intrinsics
from spdpose.synth.materials import Material, random_color, random_material
from spdpose.synth.mesh import Mesh, box, lathe
from spdpose.synth.shapes import Shape, make_shape

#: Metric diagonal of the tight box (m per NOCS unit), per category: (low, high).
SCALE_RANGE_M: dict[str, tuple[float, float]] = {
    "bottle": (0.17, 0.34),
    "bowl": (0.13, 0.26),
    "camera": (0.11, 0.22),
    "can": (0.10, 0.20),
    "laptop": (0.34, 0.55),
    "mug": (0.11, 0.18),
}

#: Probability that an object lies tipped over instead of standing upright.
TIP_PROBABILITY: dict[str, float] = {
    "bottle": 0.2, "bowl": 0.1, "camera": 0.1, "can": 0.2, "laptop": 0.0, "mug": 0.15,
}


@dataclass(frozen=True)
class SceneConfig:
    """What scenes look like.

    Attributes:
        min_objects, max_objects: number of labelled objects per frame (1..6 by default).
        max_distractors: clutter items per frame (0..this many).
        distance_m: (low, high) camera distance to the look-at point on the table.
        elevation_deg: (low, high) angle of the viewing direction below the horizon.
        segments: ring resolution of the generated models.
    """

    min_objects: int = 1
    max_objects: int = 6
    max_distractors: int = 5
    distance_m: tuple[float, float] = (0.4, 1.5)
    elevation_deg: tuple[float, float] = (20.0, 70.0)
    segments: int = 40


@dataclass(frozen=True)
class SceneItem:
    """One surface of the scene, placed in the camera frame: ``p_cam = scale * R @ p_local + t``.

    Attributes:
        kind: ``object``, ``distractor``, ``table``, ``floor`` or ``wall``.
        mesh: the mesh in local units (NOCS units for objects, metres otherwise); None for a
            plane.
        scale: m per local unit.
        rotation: (3, 3) local -> camera.
        translation: (3,) m, camera frame.
        material: its surface.
        shape: the model (objects only).
        tipped: the object lies on its side (objects only).
        plane_half: for a plane (mesh None): the rectangle ``|x| < a, |z| < b`` of the local
            plane y = 0, facing local +y, as (a, b) in metres.
    """

    kind: str
    mesh: Mesh | None
    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    material: Material
    shape: Shape | None = None
    tipped: bool = False
    plane_half: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Lighting:
    """Shading set-up, camera frame.

    Attributes:
        direction: (3,) unit vector towards the light.
        color: (3,) light colour times intensity.
        ambient: ambient term.
        background: (2, 3) RGB at the top and bottom rows where rays hit nothing.
    """

    direction: np.ndarray
    color: np.ndarray
    ambient: float
    background: np.ndarray


@dataclass(frozen=True)
class Scene:
    """A sampled scene.

    Attributes:
        items: the meshes, objects first (in label order).
        lighting: the lights.
        world_to_camera: (4, 4) rigid transform from the world (table) frame to the camera.
        distance_m, elevation_deg: the sampled viewpoint.
    """

    items: list[SceneItem]
    lighting: Lighting
    world_to_camera: np.ndarray
    distance_m: float
    elevation_deg: float


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_axis(axis: np.ndarray, a: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def look_at(distance: float, elevation_deg: float, azimuth: float, roll: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Camera looking at the world origin.

    Returns:
        rotation (3, 3) world -> camera and the camera centre (3,) in world metres.
    """
    el = np.radians(elevation_deg)
    centre = distance * np.array(
        [np.cos(el) * np.sin(azimuth), np.sin(el), np.cos(el) * np.cos(azimuth)]
    )
    f = -centre / np.linalg.norm(centre)
    right = np.cross(f, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    rot = np.stack([right, down, f])
    return _rot_axis(np.array([0.0, 0.0, 1.0]), roll) @ rot, centre


def _distractor_mesh(rng: np.random.Generator) -> Mesh:
    kind = int(rng.integers(0, 5))
    size = rng.uniform(0.03, 0.2)
    if kind == 0:
        return box(np.array([size, size * rng.uniform(0.1, 1.2), size * rng.uniform(0.4, 1.5)]))
    if kind == 1:  # cylinder
        r, h = size / 2, size * rng.uniform(0.3, 2.0)
        return lathe(np.array([(0, -h / 2), (r, -h / 2), (r, h / 2), (0, h / 2)]), 24)
    if kind == 2:  # sphere / ellipsoid
        t = np.linspace(-np.pi / 2, np.pi / 2, 12)
        prof = np.stack([size / 2 * np.cos(t), size / 2 * rng.uniform(0.5, 1.2) * np.sin(t)], 1)
        prof[0, 0] = prof[-1, 0] = 0.0
        return lathe(prof, 24)
    if kind == 3:  # cone
        r, h = size / 2, size * rng.uniform(0.5, 1.5)
        return lathe(np.array([(0, -h / 2), (r, -h / 2), (r * 0.05, h / 2), (0, h / 2)]), 24)
    # thin flat item (book, plate-like slab)
    return box(np.array([size * 1.5, rng.uniform(0.005, 0.03), size * rng.uniform(0.8, 1.5)]))


def _rest_on_table(mesh: Mesh, scale: float, rot: np.ndarray) -> tuple[np.ndarray, float]:
    """Offset (3,) that puts the rotated, scaled mesh on y = 0 centred at the origin in x/z,
    and the radius of its footprint.
    """
    v = scale * mesh.vertices @ rot.T
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo + hi) / 2.0
    offset = np.array([-centre[0], -lo[1], -centre[2]])
    radius = float(np.linalg.norm(v[:, [0, 2]] - centre[[0, 2]], axis=1).max())
    return offset, radius


def sample_scene(rng: np.random.Generator, intrinsics: Intrinsics, width: int, height: int,
                 config: SceneConfig, id_prefix: str) -> Scene:
    """Draw one scene.

    Args:
        rng: the frame's random generator.
        intrinsics: the camera; width, height: image size, px.
        config: scene parameters.
        id_prefix: prefix of the model ids of this scene's objects.

    Returns:
        A :class:`Scene`; its items list the labelled objects first.
    """
    distance = float(rng.uniform(*config.distance_m))
    elevation = float(rng.uniform(*config.elevation_deg))
    rot_wc, centre = look_at(distance, elevation, float(rng.uniform(0, 2 * np.pi)),
                             float(np.radians(rng.normal(0, 3.0))))
    kinv = np.linalg.inv(intrinsics.matrix)
    table_half = np.array([rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.4)]) * max(1.0, distance)
    table_yaw = float(rng.uniform(0, np.pi))
    table_rot = _rot_y(table_yaw)

    def on_table(p: np.ndarray, r: float) -> bool:
        q = table_rot.T @ p
        return bool(abs(q[0]) + r < table_half[0] and abs(q[2]) + r < table_half[1])

    placed: list[tuple[np.ndarray, float]] = []

    def place(mesh: Mesh, scale: float, rot: np.ndarray, tries: int = 25
              ) -> np.ndarray | None:
        offset, radius = _rest_on_table(mesh, scale, rot)
        for _ in range(tries):
            u = rng.uniform(0.1, 0.9) * width
            v = rng.uniform(0.3, 0.92) * height
            ray = rot_wc.T @ (kinv @ np.array([u, v, 1.0]))
            if ray[1] > -1e-3:
                continue
            hit = centre + ray * (-centre[1] / ray[1])
            hit[1] = 0.0
            if np.linalg.norm(hit - centre) > distance + 1.0 or not on_table(hit, radius):
                continue
            if all(np.linalg.norm(hit[[0, 2]] - p[[0, 2]]) > radius + r + 0.005
                   for p, r in placed):
                placed.append((hit, radius))
                return hit + offset
        return None

    def to_camera(rot_w: np.ndarray, t_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return rot_wc @ rot_w, rot_wc @ (t_w - centre)

    items: list[SceneItem] = []
    n_obj = int(rng.integers(config.min_objects, config.max_objects + 1))
    for k in range(n_obj):
        cat = CATEGORIES[int(rng.integers(0, len(CATEGORIES)))]
        shape = make_shape(cat, rng, f"{id_prefix}-{k}-{cat}", config.segments)
        scale = float(rng.uniform(*SCALE_RANGE_M[cat]))
        tipped = bool(rng.random() < TIP_PROBABILITY[cat])
        rot = _rot_y(float(rng.uniform(0, 2 * np.pi)))
        if tipped:
            if cat == "bowl":
                rot = rot @ _rot_axis(np.array([1.0, 0.0, 0.0]), np.pi)
            else:
                axis = np.array([1.0, 0.0, 0.0]) if rng.random() < 0.5 else np.array([0, 0, 1.0])
                rot = rot @ _rot_axis(axis, float(np.pi / 2 * rng.choice([-1, 1])))
        t_w = place(shape.mesh, scale, rot)
        if t_w is None:
            continue
        r_c, t_c = to_camera(rot, t_w)
        items.append(SceneItem("object", shape.mesh, scale, r_c, t_c,
                               random_material(rng, "object"), shape, tipped))

    for _ in range(int(rng.integers(0, config.max_distractors + 1))):
        mesh = _distractor_mesh(rng)
        rot = _rot_y(float(rng.uniform(0, 2 * np.pi)))
        t_w = place(mesh, 1.0, rot, tries=10)
        if t_w is None:
            continue
        r_c, t_c = to_camera(rot, t_w)
        items.append(SceneItem("distractor", mesh, 1.0, r_c, t_c,
                               random_material(rng, "distractor")))

    r_c, t_c = to_camera(table_rot, np.zeros(3))
    items.append(SceneItem("table", None, 1.0, r_c, t_c, random_material(rng, "table"),
                           plane_half=(float(table_half[0]), float(table_half[1]))))
    floor_y = -float(rng.uniform(0.6, 0.9))
    r_c, t_c = to_camera(np.eye(3), np.array([0.0, floor_y, 0.0]))
    items.append(SceneItem("floor", None, 1.0, r_c, t_c, random_material(rng, "floor"),
                           plane_half=(8.0, 8.0)))
    # A wall behind the table, facing the camera: local y = towards the camera, local z = up.
    back = -centre.copy()
    back[1] = 0.0
    back /= max(1e-9, np.linalg.norm(back))
    wall_dist = float(np.max(table_half) + rng.uniform(0.2, 1.5))
    up = np.array([0.0, 1.0, 0.0])
    wall_rot = np.stack([np.cross(-back, up), -back, up], axis=1)
    r_c, t_c = to_camera(wall_rot, back * wall_dist + up * (floor_y + 2.0))
    items.append(SceneItem("wall", None, 1.0, r_c, t_c, random_material(rng, "wall"),
                           plane_half=(8.0, 2.0)))

    el = np.radians(rng.uniform(25, 85))
    az = rng.uniform(0, 2 * np.pi)
    light_w = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    tint = 1.0 + rng.normal(0, 0.05, 3)
    lighting = Lighting(rot_wc @ light_w, tint * rng.uniform(0.6, 1.0),
                        float(rng.uniform(0.25, 0.5)),
                        np.stack([random_color(rng), random_color(rng)]))
    w2c = np.eye(4)
    w2c[:3, :3] = rot_wc
    w2c[:3, 3] = -rot_wc @ centre
    return Scene(items, lighting, w2c, distance, elevation)
