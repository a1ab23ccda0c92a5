"""The six NOCS categories, their class ids and symmetry."""

from __future__ import annotations

from spdpose.errors import InputError

#: Category names in NOCS order; class id = index + 1 (0 is background).
CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

#: Categories symmetric about the NOCS y axis (a mug is too when its handle is hidden).
SYMMETRIC: frozenset[str] = frozenset({"bottle", "bowl", "can"})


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
