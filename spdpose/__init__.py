"""spdpose: category-level 6D pose, metric size and shape from one RGB-D image (SPD, ECCV 2020)."""

__version__ = "0.1.0"

from spdpose.errors import InputError, SpdposeError  # noqa: E402

__all__ = ["__version__", "InputError", "SpdposeError"]
