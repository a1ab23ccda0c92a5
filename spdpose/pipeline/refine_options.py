"""The ``--refine`` values and the settings of the pose refinement (:mod:`spdpose.pipeline.refine`).

Apart from the refinement itself, so that the CLI can offer and check the option without loading
Open3D at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

from spdpose.errors import InputError

#: ``--refine`` values: the paper's pipeline, rigid ICP, ICP with a free scale.
REFINE_NONE = "none"
REFINE_ICP = "icp"
REFINE_ICP_SCALE = "icp-scale"
REFINE_METHODS = (REFINE_NONE, REFINE_ICP, REFINE_ICP_SCALE)
#: What runs unless told otherwise: it measured better than none on held-out synthetic frames
#: and no worse on the real ones (docs/refine.md).
DEFAULT_REFINE = REFINE_ICP

@dataclass(frozen=True)
class RefineSettings:
    """How :func:`spdpose.pipeline.refine.refine_pose` works; the defaults are the shipped ones
    (docs/refine.md).

    Attributes:
        method: ``icp`` (rigid) or ``icp-scale`` (the scale free as well).
        stages: correspondence distances, coarse to fine, as fractions of the posed box diagonal.
        floors_m: the smallest distance of each stage, m (depth noise of real sensors).
        max_iterations: ICP iterations of the last stage (Open3D stops earlier when it
            converges).
        coarse_iterations: ICP iterations of each earlier stage.
        erode_px: mask erosion before the points are taken, px.
        voxel_fraction: voxel of the point down-sampling, fraction of the box diagonal.
        pre_voxel_factor: at most this many times ``max_points`` points go into the voxels
            (a seeded subset).
        max_points: cap of the refinement points after the voxels (a seeded subset); the
            coarse stages take every other one.
        min_gain: smallest relative fall of the fit measure that counts as better.
        min_inliers: smallest fraction of points within ``tau`` after refinement.
        max_shift: largest move of the object's centre, fraction of the box diagonal.
        max_scale_change: largest relative change of the scale (``icp-scale``).
        free_margin_m: depth tolerance of the free-space test, m.
        max_free_increase: largest rise of the fraction of model points in free space.
        flip_categories: categories also refined from their pose turned upside down (a bowl
            lying upside down is reconstructed the right way up by the network).
        flip_gain: the turned pose is kept when its fit measure is below the other's by at
            least this fraction.
    """

    method: str = REFINE_ICP
    stages: tuple[float, ...] = (0.08, 0.03)
    floors_m: tuple[float, ...] = (0.012, 0.006)
    max_iterations: int = 20
    coarse_iterations: int = 20
    erode_px: int = 1
    voxel_fraction: float = 0.02
    pre_voxel_factor: int = 3
    max_points: int = 600
    coarse_every: int = 2
    min_gain: float = 0.01
    min_inliers: float = 0.3
    max_shift: float = 0.25
    max_scale_change: float = 0.15
    free_margin_m: float = 0.02
    max_free_increase: float = 0.10
    flip_categories: tuple[str, ...] = ("bowl",)
    flip_gain: float = 0.1

    def __post_init__(self) -> None:
        if self.method not in REFINE_METHODS or self.method == REFINE_NONE:
            raise ValueError(f"refinement method must be one of {REFINE_METHODS[1:]}, "
                             f"got {self.method!r}")
        if len(self.stages) != len(self.floors_m) or not self.stages:
            raise ValueError("stages and floors_m need one entry per stage")


def refine_settings(refine: str | RefineSettings | None) -> RefineSettings | None:
    """The settings of a ``--refine`` value (None: :data:`DEFAULT_REFINE`); None for ``none``.

    Raises:
        InputError: an unknown method name.
    """
    if isinstance(refine, RefineSettings):
        return refine
    if refine is None:
        refine = DEFAULT_REFINE
    if refine == REFINE_NONE:
        return None
    if refine not in REFINE_METHODS:
        raise InputError("--refine", f"must be one of {', '.join(REFINE_METHODS)}, got {refine!r}")
    return RefineSettings(method=refine)
