"""Typing aliases shared by every room: arrays of a fixed dtype and path-like arguments."""

from __future__ import annotations

import os
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["BoolArray", "FloatArray", "IntArray", "PathLike"]

FloatArray: TypeAlias = npt.NDArray[np.float64]
"""A float64 array (times in ns, lengths in mm, ...)."""

IntArray: TypeAlias = npt.NDArray[np.int64]
"""An int64 array (indices, ticks, counts)."""

BoolArray: TypeAlias = npt.NDArray[np.bool_]
"""A boolean mask."""

PathLike: TypeAlias = str | os.PathLike[str]
"""A file or folder path."""
