"""Bring any joint array to the evaluation convention: (T, 24, 3) float64, y-up, 60 fps.

Every metric in this package assumes that convention (facts.md §4). Other inputs are
converted explicitly here and nowhere else:

- up axis: ``up="z"`` rotates z-up data to y-up with `midget.skeleton.zup_to_yup`
  ((x, y, z) -> (x, z, -y)). The axis is never guessed from the data.
- frame rate: `midget.motion.resample` interpolates joint positions linearly in time
  onto the 60 fps grid t_k = k / 60 for every t_k inside the recording, i.e.
  floor((T - 1) · 60 / fps) + 1 frames (30 fps × 150 frames -> 299 frames: the originals plus their midpoints). Linear
  interpolation keeps every original pose on the grid when 60 is a multiple of fps and
  never overshoots; it makes velocity piecewise constant between original frames, which
  slightly lowers the acceleration-based energy of up-sampled data.
"""

from __future__ import annotations

import numpy as np

from midget.errors import MidgetError
from midget.motion import resample
from midget.skeleton import NUM_JOINTS, zup_to_yup

FPS = 60
UP_AXES = ("y", "z")


def prepare_joints(joints, fps: float = FPS, up: str = "y", name: str = "joints") -> np.ndarray:
    """Validate and convert joints to (T, 24, 3) float64, y-up, 60 fps.

    `name` (a file name, usually) goes into the error message of bad input.
    """
    arr = np.asarray(joints)
    if arr.ndim == 2 and arr.shape[1] == NUM_JOINTS * 3:
        arr = arr.reshape(len(arr), NUM_JOINTS, 3)
    if arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3):
        raise MidgetError(f"{name}: joints have shape {arr.shape}, expected (T, 24, 3)")
    if not np.issubdtype(arr.dtype, np.number):
        raise MidgetError(f"{name}: joints are {arr.dtype}, expected numbers")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise MidgetError(f"{name}: NaN or Inf in joints")
    if up not in UP_AXES:
        raise MidgetError(f"{name}: unknown up axis {up!r}; use 'y' or 'z'")
    if not (np.isfinite(fps) and fps > 0):
        raise MidgetError(f"{name}: frame rate must be positive, got {fps}")
    if up == "z":
        arr = zup_to_yup(arr)
    if fps != FPS:
        arr = resample(arr, float(fps), FPS)
    if len(arr) < 3:
        raise MidgetError(f"{name}: {len(arr)} frames at 60 fps; the metrics need at least 3")
    return arr
