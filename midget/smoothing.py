"""PoseSmoother: a causal one-pole low-pass over generated poses, on the skeleton.

The decoder is causal at chunk granularity: each 8-frame chunk is decoded from its codes and
the past, and the first frames of a chunk jump against the last frames of the one before.
Measured on the default model's dances (docs/rig.md), the third difference of the joints
(jitter) is 2.5-3x higher at the first two frames of a chunk than inside one, and even inside
a chunk above real dance's. `PoseSmoother` runs after the decoder, one emitted chunk at a
time, and pulls each frame toward the previous smoothed frame:

    root_t = (1 - s) * root_raw_t + s * root_{t-1}                       (root position)
    R_t    = R_{t-1} · Exp((1 - s) · Log(R_{t-1}^T · R_raw_t))           (each local rotation)

with s = `smoothing` in [0, 1): an exponential moving average whose rotations move along the
shortest arc (a slerp toward the new frame), so bones keep SMPL's lengths exactly and the
joints are the forward kinematics of the smoothed rotations. s = 0 returns its input bit for
bit. The filter delays the motion by s / (1 - s) frames (group delay at low frequencies: one
frame, 17 ms, at s = 0.5) and damps what changes from frame to frame: a step of the raw pose
is followed as 1 - s^k after k frames. A relative rotation near a half turn (no shortest arc)
takes the raw frame as it is.

A `"joints"` model (no rotations) gets the same average on its joint positions.

Usage, once per emitted chunk (state per dancer, N fixed until reset):

    smoother = PoseSmoother(dancers=n, smoothing=0.5)
    joints, rotations = smoother(chunk.joints, chunk.rotations)   # (N, F, 24, 3), (N, F, 24, 3, 3) | None
    smoother.reset()                                              # a new dance (or reset(dancers=m))

Every step is per frame, so the result does not depend on how the frames are split into
calls. Like the foot lock, the output is for showing, recording and streaming; the model's
own state keeps the raw motion.
"""

from __future__ import annotations

import numpy as np
import torch

from midget import skeleton as sk
from midget.errors import MidgetError
from midget.skeleton import axis_angle_to_matrix_np as axis_angle_matrix

NEAR_HALF_TURN = np.pi - 1e-3   # a relative rotation this large has no reliable shortest arc


def _log(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle vectors (angle below pi)."""
    cos = np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    sin = np.sin(angle)
    small = sin < 1e-6
    factor = np.where(small, 0.5 + angle ** 2 / 12.0, angle / (2.0 * np.where(small, 1.0, sin)))
    return v * factor[..., None]


class PoseSmoother:
    """Causal exponential smoothing of root position and local rotations (module docstring)."""

    def __init__(self, dancers: int = 1, smoothing: float = 0.5):
        if not 0.0 <= smoothing < 1.0:
            raise MidgetError(f"smoothing must be at least 0 and below 1, got {smoothing}")
        self.smoothing = float(smoothing)
        self.reset(dancers)

    def reset(self, dancers: int | None = None) -> None:
        if dancers is not None:
            self.n = int(dancers)
        self.rot: np.ndarray | None = None    # (N, 24, 3, 3) the last smoothed frame's rotations
        self.pos: np.ndarray | None = None    # (N, 3) its root, or (N, 24, 3) joints for a joints model
        self.kind: str | None = None

    def __call__(self, joints: np.ndarray, rotations: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        joints = np.asarray(joints)
        if joints.ndim != 4 or joints.shape[0] != self.n or joints.shape[2:] != (24, 3):
            raise MidgetError(f"PoseSmoother: joints of shape {joints.shape}, expected ({self.n}, F, 24, 3)")
        kind = "joints" if rotations is None else "rotations"
        if self.kind not in (None, kind):
            raise MidgetError(f"PoseSmoother: got {kind} after {self.kind} (reset() between dances)")
        self.kind = kind
        if self.smoothing == 0.0:
            return joints, rotations
        if rotations is None:
            return self._positions(joints), None
        return self._rotations(joints, np.asarray(rotations))

    def _positions(self, joints: np.ndarray) -> np.ndarray:
        s, out = self.smoothing, np.empty(joints.shape, np.float64)
        for f in range(joints.shape[1]):
            raw = joints[:, f].astype(np.float64)
            self.pos = raw if self.pos is None else (1.0 - s) * raw + s * self.pos
            out[:, f] = self.pos
        return out.astype(joints.dtype)

    def _rotations(self, joints: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.smoothing
        rot_out = np.empty(rotations.shape, np.float64)
        root_out = np.empty(joints.shape[:2] + (3,), np.float64)
        rots, roots = rotations.astype(np.float64), joints[:, :, 0].astype(np.float64)
        for f in range(joints.shape[1]):
            raw_r, raw_p = rots[:, f], roots[:, f]
            if self.rot is None:
                self.rot, self.pos = raw_r, raw_p
            else:
                rel = np.swapaxes(self.rot, -1, -2) @ raw_r                       # (N, 24, 3, 3)
                w = _log(rel)                                                     # (N, 24, 3)
                step = self.rot @ axis_angle_matrix((1.0 - s) * w)
                far = np.linalg.norm(w, axis=-1) > NEAR_HALF_TURN
                self.rot = np.where(far[..., None, None], raw_r, step)
                self.pos = (1.0 - s) * raw_p + s * self.pos
            rot_out[:, f], root_out[:, f] = self.rot, self.pos
        rel_joints = sk.fk_levels(torch.from_numpy(rot_out)).numpy()             # (N, F, 24, 3), root at 0
        out_joints = rel_joints + root_out[:, :, None]
        return out_joints.astype(joints.dtype), rot_out.astype(rotations.dtype)
