"""The six NOCS categories, their class ids and symmetry."""

from __future__ import annotations

from spdpose.errors import InputError

#: Category names in NOCS order; class id = index + 1 (0 is background).
CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

#: Categories symmetric about the NOCS y axis (a mug is too when its handle is hidden).
SYMMETRIC: frozenset[str] = frozenset({"bottle", "bowl", "can"})


#: Box diagonals (m) beyond which an object of the category is implausible: half the smallest
#: and twice the largest diagonal of the synthetic scenes' objects
#: (``spdpose.synth.scene.SCALE_RANGE_M``), which span the NOCS datasets' real objects. Used for
#: a warning only; no result is changed.
PLAUSIBLE_DIAGONAL_M: dict[str, tuple[float, float]] = {
    "bottle": (0.085, 0.68),
    "bowl": (0.065, 0.52),
    "camera": (0.055, 0.44),
    "can": (0.05, 0.40),
    "laptop": (0.17, 1.10),
    "mug": (0.055, 0.36),
}


def implausible_size(category: str, size_m) -> str | None:
    """Why a box of ``size_m`` (3,) metres is implausible for ``category``, or None.

    The test is on the box diagonal against :data:`PLAUSIBLE_DIAGONAL_M`.
    """
    low, high = PLAUSIBLE_DIAGONAL_M[category]
    diagonal = float(sum(float(v) ** 2 for v in size_m) ** 0.5)
    if low <= diagonal <= high:
        return None
    return (f"its box diagonal {diagonal:.2f} m is outside {low:.2f}-{high:.2f} m, the range "
            f"of any real {category}")


def class_id(category: str) -> int:
    """NOCS class id (1..6) of a category name."""
    try:
        return CATEGORIES.index(category) + 1
    except ValueError:
        raise InputError(
            None, f"unknown category {category!r} (known: {', '.join(CATEGORIES)})"
        ) from None


def category_of(class_id_: int) -> str:
    """Category name of a NOCS class id (1..6)."""
    if not 1 <= int(class_id_) <= len(CATEGORIES):
        raise InputError(None, f"class id {class_id_} is not one of 1..{len(CATEGORIES)}")
    return CATEGORIES[int(class_id_) - 1]
