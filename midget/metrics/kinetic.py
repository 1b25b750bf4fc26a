"""Kinetic features: 72 values = 24 joints × (horizontal KE, vertical KE, energy expenditure).

The definitions are those of the AIST++ / Bailando evaluation code (facts.md §4), so the
numbers are comparable with published FID_k and Div_k:

- windowed velocity at frame i (i = 1..T-1): the mean of the one-frame displacements
  p[m] - p[m-1] over m = i-2..i+2, keeping only terms with 1 <= m <= T-1 (so edge frames
  average fewer terms), divided by the frame time;
- kinetic energy: mean over i = 1..T-1 of the squared speed (no 1/2), horizontal (the two
  non-up axes) and vertical (the up axis) separately;
- energy expenditure: mean over i = 1..T-1 of the norm of the windowed mean over
  m = i-2..i+2, 1 <= m <= T-2, of (v2 - v1) / dt with v2 = (p[m+1] - p[m]) / dt.

In the reference code v1 is written ``p[m] - p[m-1] / dt``: the division binds only to
the second term, so the "acceleration" mixes absolute position into the value. Published
numbers include that slip, so ``energy="faithful"`` (the default) reproduces it;
``energy="corrected"`` uses v1 = (p[m] - p[m-1]) / dt, a true mean acceleration norm.
"""

from __future__ import annotations

import numpy as np

WINDOW = 2                     # terms on each side of frame i
FRAME_TIME = 1.0 / 60.0
ENERGY_MODES = ("faithful", "corrected")
_AXES = {"y": 1, "z": 2}


def _window_mean(terms: np.ndarray, first: int, last: int, t_len: int) -> np.ndarray:
    """Mean of terms[m] over m in [i-2, i+2] ∩ [first, last], for i = 1..T-1.

    terms: (T, ...) indexed by m (rows outside [first, last] are ignored).
    Returns (T-1, ...), row r for frame i = r + 1.
    """
    valid = np.zeros_like(terms)
    valid[first:last + 1] = terms[first:last + 1]
    csum = np.concatenate([np.zeros_like(valid[:1]), np.cumsum(valid, axis=0)])  # (T+1, ...)
    i = np.arange(1, t_len)
    lo = np.maximum(i - WINDOW, first)
    hi = np.minimum(i + WINDOW, last)
    count = (hi - lo + 1).astype(np.float64)                   # >= 1 for T >= 3
    total = csum[hi + 1] - csum[lo]
    return total / count.reshape((-1,) + (1,) * (terms.ndim - 1))


def windowed_velocity(joints: np.ndarray, frame_time: float = FRAME_TIME) -> np.ndarray:
    """Windowed velocity (T-1, J, 3) at frames 1..T-1 of joints (T, J, 3)."""
    p = np.asarray(joints, dtype=np.float64)
    disp = np.zeros_like(p)
    disp[1:] = p[1:] - p[:-1]                                  # disp[m] = p[m] - p[m-1]
    return _window_mean(disp, 1, len(p) - 1, len(p)) / frame_time


def windowed_acceleration(joints: np.ndarray, frame_time: float = FRAME_TIME,
                          energy: str = "faithful") -> np.ndarray:
    """Windowed (v2 - v1) / dt (T-1, J, 3) at frames 1..T-1; see the module doc for `energy`."""
    if energy not in ENERGY_MODES:
        raise ValueError(f"energy must be one of {ENERGY_MODES}, got {energy!r}")
    p = np.asarray(joints, dtype=np.float64)
    dt = frame_time
    terms = np.zeros_like(p)
    v2 = (p[2:] - p[1:-1]) / dt                                # m = 1..T-2
    if energy == "faithful":
        v1 = p[1:-1] - p[:-2] / dt                             # the reference's precedence
    else:
        v1 = (p[1:-1] - p[:-2]) / dt
    terms[1:-1] = (v2 - v1) / dt
    return _window_mean(terms, 1, len(p) - 2, len(p))


def kinetic_features(joints: np.ndarray, frame_time: float = FRAME_TIME, up: str = "y",
                     energy: str = "faithful") -> np.ndarray:
    """72 kinetic features of joints (T, 24, 3), T >= 3: per joint (KE_h, KE_v, EE)."""
    up_axis = _AXES[up]
    horiz = [a for a in range(3) if a != up_axis]
    vel = windowed_velocity(joints, frame_time)                # (T-1, J, 3)
    ke_h = np.mean(np.sum(vel[..., horiz] ** 2, axis=-1), axis=0)   # (J,)
    ke_v = np.mean(vel[..., up_axis] ** 2, axis=0)                  # (J,)
    acc = windowed_acceleration(joints, frame_time, energy)    # (T-1, J, 3)
    ee = np.mean(np.linalg.norm(acc, axis=-1), axis=0)         # (J,)
    return np.stack([ke_h, ke_v, ee], axis=-1).reshape(-1)     # (J*3,)
