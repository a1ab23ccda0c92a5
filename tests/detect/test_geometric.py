"""The geometric detector: proposals on ray-cast scenes with known instances, the categoriser on
held-out synthetic views, and the real frame's hand masks."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np
import pytest

from spdpose.categories import CATEGORIES, category_of
from spdpose.detect.categorise import categorise, classifier_probabilities, size_likelihoods
from spdpose.detect.detection import Detection, detections_from_files
from spdpose.detect.geometric import (
    GeometricDetector,
    NoSupportPlane,
    floor_mask,
    full_resolution,
    merge_pieces,
    scene_geometry,
    segment_of_mask,
    working_frame,
)
from spdpose.detect.laptop import lid_over_edge
from spdpose.detect.planes import ScenePlane, find_planes, standing_extent, support_and_walls
from spdpose.detect.segments import subset
from spdpose.evaluation.gt_masks import masks_from_boxes
from spdpose.geometry.camera import Intrinsics, preset
from spdpose.io.nocs_files import read_instance_mask
from spdpose.io.safe_pickle import load_pickle
from spdpose.pipeline.predictor import load_frame
from spdpose.pipeline.preprocess import mask_bbox
from spdpose.synth.generate import GeneratorConfig, generate_scenes

from ..conftest import shared_data

CAMERA = Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)
HAND_MASKS = "tests/data/real275-cppf-demo"


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder on the table (or on a shelf ``base`` over it): centre (x, z) in the
    table's frame, m."""

    x: float
    z: float
    radius: float
    height: float
    base: float = 0.0


@dataclass(frozen=True)
class Cup:
    """An upright open cup (a mug without handle, a deep bowl): outer radius, wall, height, m."""

    x: float
    z: float
    radius: float
    height: float
    wall: float = 0.005
    floor: float = 0.015


@dataclass(frozen=True)
class Block:
    """An axis-aligned box on the table: centre (x, z), half sizes, height, m."""

    x: float
    z: float
    half_x: float
    half_z: float
    height: float


def camera_pose(distance: float, elevation_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera rotation and the camera's centre for a camera looking at the table's
    origin from ``distance`` at ``elevation_deg`` above the table (world y up)."""
    e = np.radians(elevation_deg)
    centre = np.array([0.0, distance * np.sin(e), -distance * np.cos(e)])
    forward = -centre / np.linalg.norm(centre)
    right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward]), centre


def render(shapes, *, table: bool = True, distance: float = 1.0, elevation_deg: float = 45.0,
           wall_z: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth (H, W) metres and instance ids (0: none, k + 1: shapes[k]) of upright
    cylinders, cups and blocks on a table (the plane y = 0, 1.2 m square) and an optional wall (the
    plane z = wall_z facing the camera)."""
    rot, centre = camera_pose(distance, elevation_deg)
    v, u = np.mgrid[0:CAMERA.height, 0:CAMERA.width].astype(np.float64)
    rays_cam = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy,
                         np.ones_like(u)], axis=-1)
    d = rays_cam @ rot  # world directions, z_cam = 1 per unit t: t is the depth
    o = centre
    best = np.full(u.shape, np.inf)
    ids = np.zeros(u.shape, np.int32)

    def take(t, hit, k):
        hit = hit & (t > 0) & (t < best)
        best[hit] = t[hit]
        ids[hit] = k

    with np.errstate(divide="ignore", invalid="ignore"):
        if table:
            t = -o[1] / d[..., 1]
            p = o + t[..., None] * d
            take(t, (np.abs(p[..., 0]) < 0.6) & (np.abs(p[..., 2]) < 0.6), 0)
        if wall_z is not None:
            t = (wall_z - o[2]) / d[..., 2]
            take(t, np.isfinite(t), 0)
        for k, s in enumerate(shapes, start=1):
            if isinstance(s, Cup):
                ox, oz = o[0] - s.x, o[2] - s.z
                a = d[..., 0] ** 2 + d[..., 2] ** 2
                b = 2 * (ox * d[..., 0] + oz * d[..., 2])
                disc = b * b - 4 * a * (ox ** 2 + oz ** 2 - s.radius ** 2)
                t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
                y = o[1] + t * d[..., 1]
                take(t, (disc >= 0) & (y >= 0) & (y <= s.height), k)
                # Through the opening: the far inner wall, or the inner floor.
                t_top = (s.height - o[1]) / d[..., 1]
                p = o + t_top[..., None] * d
                r2 = (p[..., 0] - s.x) ** 2 + (p[..., 2] - s.z) ** 2
                inner = s.radius - s.wall
                take(t_top, (r2 <= s.radius ** 2) & (r2 > inner ** 2), k)
                opening = r2 <= inner ** 2
                disc_in = b * b - 4 * a * (ox ** 2 + oz ** 2 - inner ** 2)
                t_far = (-b + np.sqrt(np.maximum(disc_in, 0))) / (2 * a)
                y_far = o[1] + t_far * d[..., 1]
                t_floor = (s.floor - o[1]) / d[..., 1]
                t_in = np.where(y_far >= s.floor, t_far, t_floor)
                take(t_in, opening & (disc_in >= 0), k)
            elif isinstance(s, Cylinder):
                ox, oz = o[0] - s.x, o[2] - s.z
                a = d[..., 0] ** 2 + d[..., 2] ** 2
                b = 2 * (ox * d[..., 0] + oz * d[..., 2])
                c = ox ** 2 + oz ** 2 - s.radius ** 2
                disc = b * b - 4 * a * c
                t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
                y = o[1] + t * d[..., 1]
                take(t, (disc >= 0) & (y >= s.base) & (y <= s.base + s.height), k)
                t = (s.base + s.height - o[1]) / d[..., 1]
                p = o + t[..., None] * d
                take(t, (p[..., 0] - s.x) ** 2 + (p[..., 2] - s.z) ** 2 <= s.radius ** 2, k)
            else:
                lo = np.array([s.x - s.half_x, 0.0, s.z - s.half_z])
                hi = np.array([s.x + s.half_x, s.height, s.z + s.half_z])
                t1, t2 = (lo - o) / d, (hi - o) / d
                tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
                tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
                take(tmin, tmax >= tmin, k)
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    return depth, ids


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def matched(masks: list[np.ndarray], ids: np.ndarray, n: int) -> list[float]:
    """Per true instance 1..n, the best IoU of a proposal."""
    return [max((iou(m, ids == k) for m in masks), default=0.0) for k in range(1, n + 1)]


@pytest.fixture(scope="module")
def detector() -> GeometricDetector:
    return GeometricDetector()


def test_plane_with_boxes_and_cylinders(detector):
    shapes = [Cylinder(-0.2, 0.0, 0.035, 0.12),   # a can
              Cylinder(0.1, 0.15, 0.08, 0.07),    # a bowl-sized drum
              Block(0.15, -0.15, 0.06, 0.04, 0.09)]
    depth, ids = render(shapes)
    proposals = detector.propose(depth, CAMERA)
    assert len(proposals) == 3
    assert min(matched([m for m, _ in proposals], ids, 3)) >= 0.8
    plane = detector.last["support"]
    assert plane.up > 0.6  # the table faces up in the camera frame
    assert abs(plane.offset - np.sin(np.radians(45.0))) < 0.01  # the camera's height, m


def test_touching_objects_separate(detector):
    # A block and a cylinder side by side in the image, the cylinder 1 cm behind: the depth
    # jumps between them.
    shapes = [Block(0.0, 0.0, 0.05, 0.05, 0.10), Cylinder(0.04, 0.10, 0.04, 0.14)]
    depth, ids = render(shapes)
    proposals = detector.propose(depth, CAMERA)
    assert len(proposals) == 2
    assert min(matched([m for m, _ in proposals], ids, 2)) >= 0.7


def test_rim_and_body_stay_one(detector):
    # Open cups: the inside, seen over the rim, lies behind a depth edge.
    shapes = [Cup(-0.1, 0.0, 0.045, 0.10), Cup(0.15, 0.05, 0.08, 0.07)]
    depth, ids = render(shapes)
    proposals = detector.propose(depth, CAMERA)
    assert len(proposals) == 2
    assert min(matched([m for m, _ in proposals], ids, 2)) >= 0.8


def test_an_object_on_a_shelf_is_measured_from_the_shelf(detector):
    # A can on a 70 cm wide shelf 8.5 cm high (too wide to be an object), another on the table.
    shelf = Block(0.0, 0.25, 0.35, 0.06, 0.085)
    shapes = [Cylinder(0.1, 0.25, 0.033, 0.12, base=0.085), shelf, Cylinder(-0.2, -0.1, 0.033, 0.12)]
    depth, ids = render(shapes)
    proposals = detector.propose(depth, CAMERA)
    by_shape = {}
    for mask, seg in proposals:
        k = int(np.bincount(ids[mask]).argmax())
        by_shape[k] = seg
    assert set(by_shape) == {1, 3}  # the shelf is no object
    assert by_shape[1].step_m == pytest.approx(0.085, abs=0.01)
    assert by_shape[1].top - by_shape[1].step_m == pytest.approx(0.12, abs=0.015)
    assert by_shape[3].step_m == 0.0 and by_shape[3].top == pytest.approx(0.12, abs=0.015)


def test_empty_table_gives_nothing(detector):
    depth, _ = render([])
    assert detector.propose(depth, CAMERA) == []
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    assert detector.detect(rgb, depth, intrinsics=CAMERA) == []


def test_flat_things_on_the_table_are_dropped(detector):
    # A printed marker board lying on the table (5 mm) and a standing board (a marker board).
    shapes = [Block(0.0, 0.0, 0.1, 0.1, 0.005), Block(0.2, 0.1, 0.09, 0.004, 0.18)]
    depth, _ = render(shapes)
    assert detector.propose(depth, CAMERA) == []


def test_low_objects_are_proposed(detector):
    # A shallow bowl 2.6 cm tall, and a laptop's base lying flat (35 x 25 cm, 2.5 cm) whose lid
    # the camera sees edge-on: flat and wide, but lying, so no standing board or lid.
    shapes = [Cup(-0.2, -0.05, 0.06, 0.026), Block(0.15, 0.05, 0.175, 0.125, 0.025)]
    depth, ids = render(shapes)
    proposals = detector.propose(depth, CAMERA)
    assert len(proposals) == 2
    assert min(matched([m for m, _ in proposals], ids, 2)) >= 0.8
    base = max((seg for _, seg in proposals), key=lambda g: g.diam)
    assert base.tilt_cos > 0.99


@pytest.mark.parametrize("floor_m", [0.005, 0.002])
def test_a_bowls_mask_takes_its_floor(detector, floor_m):
    # A bowl 18 cm wide whose inner floor lies 5 or 2 mm over the table: no candidate, so the
    # proposal is its wall alone (IoU 0.57 with the truth); taken for a bowl, its mask is
    # filled with the floor (0.96; with only the points 4 mm up, as before, 0.60 for the
    # 2 mm floor), and no table pixel around it.
    depth, ids = render([Cup(0.0, 0.0, 0.09, 0.06, floor=floor_m)])
    ((mask, seg),) = detector.propose(depth, CAMERA)
    truth = ids == 1
    filled = floor_mask(seg, detector.last["geometry"], detector.last["claimed"],
                        detector.settings, depth.shape)
    assert iou(mask, truth) < 0.65
    assert iou(filled, truth) > 0.9
    assert (filled & ~truth).sum() < 0.01 * truth.sum()


def synthetic_object(folder, seed: int, k: int, category: str):
    """Frame ``k`` of generator seed ``seed`` and the true mask of its first ``category``."""
    generate_scenes(folder, GeneratorConfig(preset("camera25"), seed=seed), frames=1, start=k)
    label = json.loads((folder / f"{k:04d}_label.json").read_text())
    frame = load_frame(folder / f"{k:04d}_color.png", folder / f"{k:04d}_depth.png",
                       Intrinsics(**label["intrinsics"]))
    ids = read_instance_mask(folder / f"{k:04d}_mask.png")
    own = next(i["instance_id"] for i in label["instances"] if i["category"] == category)
    return frame, ids == own


def test_a_bottle_seen_from_above_stands_on_the_table(detector, tmp_path):
    # Frame 46 of seed 40: a bottle seen steeply from above, its lower body under the
    # shoulder's overhang; about 1 % of its pixels reach down to the table, so its 2nd
    # percentile height (5 cm) said it stood on nothing, and it was dropped.
    frame, truth = synthetic_object(tmp_path, 40, 46, "bottle")
    proposals = detector.propose(frame.depth.metres, frame.intrinsics)
    best = max(proposals, key=lambda p: iou(p[0], truth))
    assert iou(best[0], truth) > 0.9
    assert best[1].base < 0.03 and np.percentile(best[1].heights, 2) > 0.045


def test_a_leaning_lid_is_one_piece(detector, tmp_path):
    # Frames 42 and 75 of seed 98: an open laptop whose keyboard lies under a centimetre over
    # the table, so its lid stands out alone; the lid's footprint (its shadow on the table)
    # used to split it into two or three pieces, each then taken for a board.
    for k in (42, 75):
        frame, truth = synthetic_object(tmp_path, 98, k, "laptop")
        dets = detector.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
        best = max(dets, key=lambda d: iou(d.mask, truth))
        assert best.category == "laptop" and iou(best.mask, truth) > 0.8, k


def plate_and(other, detector):
    """A keyboard plate (32 x 22 cm, 1.2 cm: flat on the table) and ``other`` behind its back
    edge: the geometry, the plate's segment and the other shape's candidate pixels."""
    depth, ids = render([Block(0.0, 0.0, 0.16, 0.11, 0.012), other])
    geo = scene_geometry(*working_frame(depth, CAMERA, detector.settings.work_stride),
                         detector.settings)
    small = ids[::2, ::2]
    return geo, segment_of_mask(geo, small == 1), geo.candidate & (small == 2)


def test_a_lid_on_a_plates_edge_makes_a_laptop(detector):
    # A lid (8 mm thick, 20 cm tall) standing on the plate's back edge: it spans the whole
    # edge in one thin plane, so the plate and the lid (its points over 4 cm) are one laptop.
    geo, plate, lid = plate_and(Block(0.0, 0.114, 0.16, 0.004, 0.2), detector)
    laptop = lid_over_edge(plate, geo, geo.candidate)
    assert laptop is not None
    got = np.zeros(geo.valid.size, bool)
    got[laptop.pixels] = True
    upper = lid & (geo.heights > 0.04)
    assert got[upper.ravel()].mean() > 0.98
    assert len(laptop.pixels) - len(plate.pixels) <= upper.sum()


@pytest.mark.parametrize("other", [
    Cylinder(0.0, 0.15, 0.035, 0.12),     # a can behind the edge: 7 of its 32 cm
    Block(0.0, 0.17, 0.15, 0.05, 0.15),   # a box as wide as the edge: its top and front
])
def test_what_stands_behind_a_plate_is_no_lid(detector, other):
    geo, plate, behind = plate_and(other, detector)
    assert behind.sum() > 100
    assert lid_over_edge(plate, geo, geo.candidate) is None


@pytest.mark.parametrize("seed, k, without, min_iou", [
    # Frame 61 of seed 32: a small laptop whose lid, partly behind a bottle, shows 17.5 cm of
    # its length, under the 20 cm from which a board is tested as a lid in any case; it was
    # dropped as a standing board. With the keyboard in front of it, it is a laptop.
    (32, 61, {"lid_min_m": 0.2}, 0.85),
    # Frame 50 of seed 33: a laptop whose base (under 2 cm) is all that stands out; its lid,
    # seen from behind at a grazing angle, is a sliver cut into pieces of a few pixels.
    (33, 50, {"plate_min_m": None}, 0.7),
])
def test_a_laptop_seen_in_part(detector, tmp_path, seed, k, without, min_iou):
    frame, truth = synthetic_object(tmp_path, seed, k, "laptop")
    for settings, found in ((detector.settings, True),
                            (replace(detector.settings, **without), False)):
        dets = GeometricDetector(detector.classifier, settings=settings).detect(
            frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
        best = max((iou(d.mask, truth) for d in dets if d.category == "laptop"), default=0.0)
        assert best > min_iou if found else best < 0.5


def test_pieces_of_one_object_are_joined(detector):
    # A can 12 cm tall cut at mid-height into two detections of "can": one object's pieces,
    # joined into one (IoU 0.92 with the truth; the pieces 0.27 and 0.66). Two cans touching
    # side by side are two footprints and stay two.
    depth, ids = render([Cylinder(0.0, 0.0, 0.033, 0.12)])
    ((_, seg),) = detector.propose(depth, CAMERA)
    low = seg.heights < 0.06
    pieces = []
    for k, part in enumerate((subset(seg, low), subset(seg, ~low)), start=1):
        mask = full_resolution(part.mask, depth.shape)
        pieces.append((Detection(k, "can", 0.9 - 0.1 * k, mask, mask_bbox(mask)), part))
    assert max(iou(d.mask, ids == 1) for d, _ in pieces) < 0.7
    ((joined, _),) = merge_pieces(pieces, detector.settings)
    assert iou(joined.mask, ids == 1) > 0.9 and joined.score == pieces[0][0].score
    depth, ids = render([Cylinder(-0.034, 0.0, 0.033, 0.12), Cylinder(0.034, 0.0, 0.033, 0.12)])
    two = [(Detection(k, "can", 0.9, m, mask_bbox(m)), g)
           for k, (m, g) in enumerate(detector.propose(depth, CAMERA), start=1)]
    assert len(two) == 2 and len(merge_pieces(two, detector.settings)) == 2


def test_no_plane_raises(detector):
    # The camera looks at a wall: no plane faces up.
    depth, _ = render([], table=False, wall_z=0.5)
    assert (depth > 0).all()
    rgb = np.zeros(depth.shape + (3,), np.uint8)
    with pytest.raises(NoSupportPlane):
        detector.detect(rgb, depth, intrinsics=CAMERA)
    assert detector.last["support"] is None


def test_walls_are_not_support():
    depth, _ = render([], wall_z=0.5)
    small, intr = working_frame(depth, CAMERA, 2)
    geo_points = scene_geometry(small, intr, GeometricDetector().settings)
    assert geo_points is not None
    assert geo_points.support.up > 0.6
    assert len(geo_points.walls) == 1 and geo_points.walls[0].up < 0.3
    assert not geo_points.candidate.any()  # the wall's foot is not an object


def test_a_lid_is_no_wall():
    # The plane x-y at z = 1 m, the table y = 0.3 m below the camera, points every centimetre:
    # a 30 cm lid standing 22 cm over the table; where the plane meets the table, a band of
    # table points 0-2 cm up all across the frame (1.2 m); a slice of another object 45 cm
    # away. Over all its inliers the plane is a wall's 1.2 m wide; standing over the table in
    # one piece it is the lid's 0.29 m (2nd-98th percentile of 0.30 m). A wall standing
    # 0.5 m over the table is 1.15 m.
    xs, ys = np.meshgrid(np.arange(-0.6, 0.605, 0.01), np.arange(-0.2, 0.305, 0.01))
    grid = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    height = 0.3 - ys
    lid = (np.abs(xs) <= 0.15) & (height <= 0.22)
    band = height <= 0.02
    other = (np.abs(xs - 0.46) <= 0.01) & (height >= 0.05) & (height <= 0.12)
    plane = ScenePlane(np.array([0.0, 0.0, -1.0]), 1.0, int((lid | band | other).sum()), 1.2)
    table = ScenePlane(np.array([0.0, -1.0, 0.0]), 0.3, 10_000, 2.0)
    assert standing_extent(plane, grid, lid | band | other, table) == pytest.approx(0.288, abs=0.011)
    assert standing_extent(plane, grid, np.ones_like(lid), table) == pytest.approx(1.152, abs=0.011)
    assert support_and_walls([table, plane])[1] == [plane]  # the inliers' extent alone
    measured = lambda p, t: standing_extent(p, grid, lid | band | other, t)  # noqa: E731
    assert support_and_walls([table, plane], extent=measured)[1] == []


def test_find_planes_known_plane_and_repeatable():
    # A table 0.7 m below the camera, tilted 30 degrees towards it, with 3 mm noise and 30 %
    # clutter: the plane comes back within a degree and 5 mm, the same on every run.
    rng = np.random.default_rng(3)
    normal = np.array([0.0, -np.cos(np.radians(30.0)), -np.sin(np.radians(30.0))])
    a = np.cross(normal, [1.0, 0.0, 0.0])
    b = np.cross(normal, a)
    uv = rng.uniform(-0.6, 0.6, (3000, 2))
    table = -0.7 * normal + uv[:, :1] * a + uv[:, 1:] * b + rng.normal(0, 0.003, (3000, 1)) * normal
    clutter = rng.uniform([-0.5, -0.5, 0.5], [0.5, 0.5, 1.5], (1300, 3))
    pts = np.concatenate([table, clutter])
    first, again = find_planes(pts, max_planes=1, seed=5), find_planes(pts, max_planes=1, seed=5)
    assert np.array_equal(first[0].normal, again[0].normal)
    assert np.degrees(np.arccos(min(1.0, abs(first[0].normal @ normal)))) < 1.0
    assert abs(first[0].offset - 0.7) < 0.005


def test_find_planes_largest_first():
    depth, _ = render([], wall_z=0.3)
    valid = depth > 0
    v, u = np.nonzero(valid)
    z = depth[v, u]
    pts = np.stack([(u - CAMERA.cx) * z / CAMERA.fx, (v - CAMERA.cy) * z / CAMERA.fy, z], 1)
    planes = find_planes(pts[::50], seed=0)
    assert planes[0].n_inliers >= planes[1].n_inliers
    support, walls = support_and_walls(planes)
    assert support is not None and walls


def test_size_likelihoods_known_answers():
    # (top height, footprint width) -> the most likely category, from real objects' sizes.
    cases = {"can": (0.12, 0.066), "bowl": (0.07, 0.17), "laptop": (0.22, 0.34),
             "bottle": (0.25, 0.08)}
    for category, (h, w) in cases.items():
        like = size_likelihoods(h, w)
        assert like[CATEGORIES.index(category)] == like.max(), category
    # Nothing is 1 m tall on a table.
    assert size_likelihoods(1.0, 0.3).max() < 0.2


def test_categorise_product():
    probs = np.array([[0.5, 0.0, 0.0, 0.45, 0.05, 0.0]])  # bottle or can?
    likes = size_likelihoods(0.12, 0.066)[None]           # can-sized
    assert categorise(probs, likes)[0][0] == "can"


@pytest.fixture(scope="module")
def heldout_frames(tmp_path_factory):
    """Six synthetic frames of the held-out seed 97 (the benchmark's set)."""
    out = tmp_path_factory.mktemp("synth97")
    generate_scenes(out, GeneratorConfig(preset("camera25"), seed=97), frames=6)
    frames = []
    for k in range(6):
        label = json.loads((out / f"{k:04d}_label.json").read_text())
        frame = load_frame(out / f"{k:04d}_color.png", out / f"{k:04d}_depth.png",
                           Intrinsics(**label["intrinsics"]))
        ids = read_instance_mask(out / f"{k:04d}_mask.png")
        objs = [(i["category"], ids == i["instance_id"]) for i in label["instances"]
                if not i["tipped"] and (ids == i["instance_id"]).sum() > 0]
        frames.append((frame, objs))
    return frames


def test_categoriser_on_heldout_synthetic_views(detector, heldout_frames):
    s = detector.settings
    right = total = 0
    for frame, objs in heldout_frames:
        geo = scene_geometry(*working_frame(frame.depth.metres, frame.intrinsics,
                                            s.work_stride), s)
        dets, segs = [], []
        for k, (cat, mask) in enumerate(objs, start=1):
            seg = segment_of_mask(geo, mask[::s.work_stride, ::s.work_stride])
            if seg is not None:
                dets.append(Detection(k, cat, 1.0, mask, mask_bbox(mask)))
                segs.append(seg)
        probs = classifier_probabilities(detector.classifier, frame.rgb, frame.depth.metres,
                                         frame.intrinsics, dets)
        likes = np.stack([size_likelihoods(g.top, g.diam) for g in segs])
        for d, (cat, _) in zip(dets, categorise(probs, likes), strict=True):
            right += cat == d.category
            total += 1
    assert total >= 15
    assert right / total >= 0.9  # measured: 170 of 172 on the 60 frames of the benchmark


def test_detections_on_heldout_synthetic_reject_scenery(detector, heldout_frames):
    # The scenes' cones, boxes and tubes stand on the table too; the detector's classifier
    # learnt them as no category. Measured on these six frames: 18 of the 21 standing objects
    # found with the right category, 3 false objects.
    right = total = false = 0
    for frame, objs in heldout_frames:
        dets = detector.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
        false += sum(all(iou(d.mask, m) < 0.5 for _, m in objs) for d in dets)
        for cat, mask in objs:
            total += 1
            right += any(d.category == cat and iou(d.mask, mask) >= 0.5 for d in dets)
    assert right >= 15 and total == 21
    assert false <= 8


def test_proposals_on_heldout_synthetic(detector, heldout_frames):
    found = total = 0
    for frame, objs in heldout_frames:
        masks = [m for m, _ in detector.propose(frame.depth.metres, frame.intrinsics)]
        for _, mask in objs:
            total += 1
            found += max((iou(m, mask) for m in masks), default=0.0) >= 0.5
    assert found / total >= 0.7  # measured on the 60 frames of the benchmark: 0.92


def cppf_frame():
    folder = shared_data("real", "real275-cppf-demo")
    frame = load_frame(folder / "0000_color.png", folder / "0000_depth.png", preset("real275"))
    dets = detections_from_files(f"{HAND_MASKS}/0000_mask.png", (frame.height, frame.width),
                                 labels_path=f"{HAND_MASKS}/0000_labels.json")
    return frame, dets


def test_real_frame_hand_masks_categories(detector):
    frame, dets = cppf_frame()
    s = detector.settings
    geo = scene_geometry(*working_frame(frame.depth.metres, frame.intrinsics, s.work_stride), s)
    assert geo is not None and geo.support.up > 0.8
    segs = [segment_of_mask(geo, d.mask[::2, ::2]) for d in dets]
    probs = classifier_probabilities(detector.classifier, frame.rgb, frame.depth.metres,
                                     frame.intrinsics, dets)
    likes = np.stack([size_likelihoods(g.top, g.diam) for g in segs])
    right = sum(c == d.category for d, (c, _) in zip(dets, categorise(probs, likes), strict=True))
    assert right >= 5  # of 6


def test_real_frame_detections(detector):
    frame, truth = cppf_frame()
    dets = detector.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
    right = 0
    for t in truth:
        right += any(d.category == t.category and iou(d.mask, t.mask) >= 0.5 for d in dets)
    # Measured 6 of 6 and no false object (the can on the back ledge was a bottle to the
    # classifier trained on generator 1.2's cans, at most 2.25 times as tall as wide).
    assert right == 6
    assert len(dets) <= 7


def test_scene5_frame_detections(detector):
    # The REAL275 frame with ground truth (held out: not tuned on before this test was written).
    folder = shared_data("real", "real275-scene5-0001")
    frame = load_frame(folder / "0001_color.png", folder / "0001_depth.png", preset("real275"))
    label = load_pickle(folder / "0001_label.pkl")
    ids = masks_from_boxes(frame.depth.metres, frame.intrinsics, label["poses"], label["size"])
    truth = [(category_of(int(c)), ids == k + 1) for k, c in enumerate(label["class_ids"])]
    dets = detector.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
    valid = frame.depth.metres > 0
    right, used = 0, set()
    for cat, mask in truth:
        hits = [i for i, d in enumerate(dets) if i not in used and d.category == cat
                and iou(d.mask & valid, mask) >= 0.5]
        if hits:
            used.add(hits[0])
            right += 1
    assert right >= 5  # of 6: measured 5 (the small white bottle is taken for a mug)
    # False: on no object, whatever the category (measured 0; 1, the books, with the
    # segmenter's classifier).
    false = [d for d in dets if all(iou(d.mask & valid, m) < 0.5 for _, m in truth)]
    assert len(false) <= 1


def test_primesense_frames_few_false_objects(detector):
    folder = shared_data("real", "primesense-open3d")
    from spdpose.io.intrinsics import load_intrinsics

    camera = load_intrinsics(folder / "camera_primesense.json")
    false = 0
    for k in range(5):
        frame = load_frame(folder / "color" / f"{k:05d}.jpg", folder / "depth" / f"{k:05d}.png",
                           camera)
        try:
            false += len(detector.detect(frame.rgb, frame.depth.metres,
                                         intrinsics=frame.intrinsics))
        except NoSupportPlane:
            pass
    assert false <= 3  # measured 2 in 5 frames (the chair's seat and runner, as a laptop)
