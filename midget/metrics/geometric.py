"""Geometric features: 32 boolean pose relations averaged over frames 1..T-1.

These are the "manual" features of the AIST++ / Bailando evaluation code (facts.md §4),
reproduced relation by relation so FID_g and Div_g are comparable with published numbers:
frame i is judged together with frame i-1; velocities are one-frame differences divided
by a frame time of 1/120 s (the reference default, kept for 60 fps data); the floor of a
frame is the lowest y of its joints; angle ranges are open; a NaN comparison is false.
The mirrored pairs keep the reference's cross-product order, so some are not symmetric.
"""

from __future__ import annotations

import numpy as np

FRAME_TIME = 1.0 / 120.0
HL = 0.2568381   # humerus length (m)
SW = 0.3908484   # shoulder width (m)
HW = 0.1192471   # hip width (m)

# (kind, SMPL joint indices, threshold or open angle range in degrees)
RELATIONS = (
    ("nmove", (12, 2, 1, 21), 1.8 * HL),
    ("nmove", (12, 1, 2, 20), 1.8 * HL),
    ("nplane", (9, 12, 12, 21), 0.2 * HL),
    ("nplane", (9, 12, 12, 20), 0.2 * HL),
    ("move", (3, 9, 9), 1.8 * HL),
    ("move", (3, 9, 9), 1.8 * HL),
    ("angle", (19, 17, 19, 21), (0.0, 110.0)),
    ("angle", (18, 16, 18, 20), (0.0, 110.0)),
    ("nplane", (16, 17, 20, 21), 2.5 * SW),
    ("move", (20, 21, 21), 1.4 * HL),
    ("move", (21, 0, 20), 1.4 * HL),
    ("move", (20, 0, 21), 1.4 * HL),
    ("fast", (21,), 2.5 * HL),
    ("fast", (20,), 2.5 * HL),
    ("plane", (0, 1, 10, 8), 0.38 * HL),
    ("plane", (0, 2, 11, 7), 0.38 * HL),
    ("above_floor", (8,), 1.2 * HL),
    ("above_floor", (7,), 1.2 * HL),
    ("nplane", (1, 2, 7, 8), 2.1 * HW),
    ("angle", (5, 2, 5, 8), (0.0, 110.0)),
    ("angle", (4, 1, 4, 7), (0.0, 110.0)),
    ("fast", (8,), 2.5 * HL),
    ("fast", (7,), 2.5 * HL),
    ("angle", (12, 0, 17, 19), (25.0, 180.0)),
    ("angle", (12, 0, 16, 18), (25.0, 180.0)),
    ("angle", (12, 0, 2, 5), (50.0, 180.0)),
    ("angle", (12, 0, 1, 4), (50.0, 180.0)),
    ("plane", (8, 12, 7, 0), 0.5 * HL),
    ("angle_y", (12, 0), (70.0, 110.0)),
    ("below_floor", (21,), 1.2 * HL),
    ("below_floor", (20,), 1.2 * HL),
    ("fast", (0,), 2.3 * HL),
)
NUM_FEATURES = len(RELATIONS)
assert NUM_FEATURES == 32


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _project(v: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """v · direction / |direction| per frame (NaN or ±Inf for a zero direction)."""
    return _dot(v, direction) / np.linalg.norm(direction, axis=-1)


def _nmove(c, p, j, thr, dt):
    j1, j2, j3, j4 = j
    vel = (c[:, j4] - c[:, j1]) - (p[:, j4] - p[:, j1])
    normal = np.cross(c[:, j3] - c[:, j1], c[:, j2] - c[:, j1])
    return _project(vel, normal) / dt > thr


def _move(c, p, j, thr, dt):
    j1, j2, j3 = j
    vel = (c[:, j3] - c[:, j1]) - (p[:, j3] - p[:, j1])
    return _project(vel, c[:, j2] - c[:, j1]) / dt > thr


def _plane(c, p, j, thr, dt):
    a, b, cc, q = j
    normal = np.cross(c[:, cc] - c[:, a], c[:, b] - c[:, a])
    return _project(c[:, q] - c[:, a], normal) > thr


def _nplane(c, p, j, thr, dt):
    n1, n2, a, q = j
    return _project(c[:, q] - c[:, a], c[:, n2] - c[:, n1]) > thr


def _in_open_range(u, v, rng):
    cos = _dot(u, v) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    angle = np.degrees(np.arccos(cos))
    return (angle > rng[0]) & (angle < rng[1])


def _angle(c, p, j, rng, dt):
    j1, j2, k1, k2 = j
    return _in_open_range(c[:, j2] - c[:, j1], c[:, k2] - c[:, k1], rng)


def _angle_y(c, p, j, rng, dt):
    j1, j2 = j
    up = np.broadcast_to([0.0, 1.0, 0.0], c[:, j1].shape)
    return _in_open_range(c[:, j2] - c[:, j1], up, rng)


def _fast(c, p, j, thr, dt):
    return np.linalg.norm(c[:, j[0]] - p[:, j[0]], axis=-1) / dt > thr


def _above_floor(c, p, j, thr, dt):
    return c[:, j[0], 1] - c[:, :, 1].min(axis=1) > thr


def _below_floor(c, p, j, thr, dt):
    return c[:, j[0], 1] - c[:, :, 1].min(axis=1) < thr


_KINDS = {"nmove": _nmove, "move": _move, "plane": _plane, "nplane": _nplane,
          "angle": _angle, "angle_y": _angle_y, "fast": _fast,
          "above_floor": _above_floor, "below_floor": _below_floor}


def geometric_relations(joints: np.ndarray, frame_time: float = FRAME_TIME) -> np.ndarray:
    """Boolean relations (T-1, 32) for frames 1..T-1 of joints (T, 24, 3), y-up."""
    j = np.asarray(joints, dtype=np.float64)
    cur, prev = j[1:], j[:-1]                                  # (T-1, 24, 3) each
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = [_KINDS[kind](cur, prev, idx, arg, frame_time) for kind, idx, arg in RELATIONS]
    return np.stack(cols, axis=-1)                             # (T-1, 32) bool


def geometric_features(joints: np.ndarray, frame_time: float = FRAME_TIME) -> np.ndarray:
    """32 geometric features: the fraction of frames 1..T-1 where each relation holds."""
    return geometric_relations(joints, frame_time).mean(axis=0)
