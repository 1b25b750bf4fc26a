"""Training windows, motion features and their normalisation statistics.

Motion features (what the VQ-VAE sees)
--------------------------------------
Joints (T, 24, 3), y-up metres, become a "raw feature" array of the same shape:

- slot 0 (the pelvis) holds the root's world-frame velocity and height,
  ``(vx, y, vz)`` with ``v[t] = root[t] - root[t-1]`` in metres per frame
  (``v[0] = 0`` at the start of a sequence, the real previous-frame difference
  inside a window);
- slots 1..23 hold the joints relative to the root, in the world frame.

Everything stays in the world frame (no heading normalisation): the velocity is
integrated back with a plain running sum, and the two augmentations act on the
raw array exactly as on joints: a rotation about the vertical axis rotates every
3-vector (it turns the root velocity and keeps the height), a left/right mirror
swaps the joints and negates x (including vx).

The model's feature vector (T, 72) is ``[upper (45) | lower (27)]``: the 15 upper
joints of `skeleton.UPPER`, then the 9 lower joints of `skeleton.LOWER`, whose
first slot is the pelvis, i.e. the root velocity/height.

Decoding integrates the root back: ``root_xz[t] = origin_xz + sum_{s<=t} v_xz[s]``,
so ``origin_xz`` is the root's position *before* frame 0 (the root at frame 0
when ``v[0] = 0``).

Windows
-------
`MotionWindows` holds the raw features of a split, the window starts
(``window`` frames every ``stride`` frames; shorter sequences are skipped), and
draws augmented, normalised batches from a `torch.Generator` (whose state is part
of a training checkpoint). Normalisation statistics are per-dimension mean/std of
the 72 features over every frame of the training split, as the augmentation turns
and mirrors them when training augments (`feature_stats`); the model stores them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from midget import skeleton
from midget.data.aistpp import AISTDataset
from midget.data.mix import window_probabilities
from midget.errors import MidgetError

UP_DIM = 3 * len(skeleton.UPPER)      # 45
DOWN_DIM = 3 * len(skeleton.LOWER)    # 27
FEAT_DIM = UP_DIM + DOWN_DIM          # 72
STD_FLOOR = 1e-4                      # a dimension that barely moves is not blown up

_UPPER = list(skeleton.UPPER)
_LOWER = list(skeleton.LOWER)
_MIRROR = list(skeleton.MIRROR)


# ----------------------------------------------------------------------------- features

def joints_to_raw(joints: torch.Tensor, prev_root: torch.Tensor | None = None) -> torch.Tensor:
    """Joints (..., T, 24, 3) -> raw features (..., T, 24, 3) (see the module docstring).

    prev_root (..., 3): the root one frame before frame 0; None gives v[0] = 0.
    """
    root = joints[..., :, 0, :]  # (..., T, 3)
    first = root[..., :1, :] if prev_root is None else prev_root[..., None, :]
    vel = torch.diff(root, dim=-2, prepend=first)  # (..., T, 3)
    raw = joints - joints[..., :, :1, :]  # (..., T, 24, 3) root-relative
    root_slot = torch.stack([vel[..., 0], root[..., 1], vel[..., 2]], -1)  # (..., T, 3)
    return torch.cat([root_slot[..., None, :], raw[..., 1:, :]], -2)


def raw_to_joints(raw: torch.Tensor, origin_xz: torch.Tensor | None = None) -> torch.Tensor:
    """Raw features (..., T, 24, 3) -> joints, integrating the root velocity from origin_xz (..., 2)."""
    vel_xz = raw[..., :, 0, [0, 2]].double()  # (..., T, 2), summed in float64: long walks stay exact
    root_xz = torch.cumsum(vel_xz, dim=-2)  # (..., T, 2)
    if origin_xz is not None:
        root_xz = root_xz + origin_xz[..., None, :].double()
    root_xz = root_xz.to(raw.dtype)
    root = torch.stack([root_xz[..., 0], raw[..., :, 0, 1], root_xz[..., 1]], -1)  # (..., T, 3)
    rel = torch.cat([torch.zeros_like(raw[..., :1, :]), raw[..., 1:, :]], -2)
    return rel + root[..., None, :]


def raw_to_features(raw: torch.Tensor) -> torch.Tensor:
    """(..., T, 24, 3) -> (..., T, 72) = [upper 45 | lower 27]."""
    up = raw[..., _UPPER, :].flatten(-2)  # (..., T, 45)
    down = raw[..., _LOWER, :].flatten(-2)  # (..., T, 27)
    return torch.cat([up, down], -1)


def features_to_raw(feats: torch.Tensor) -> torch.Tensor:
    """(..., T, 72) -> (..., T, 24, 3), the inverse of `raw_to_features`."""
    up = feats[..., :UP_DIM].unflatten(-1, (len(_UPPER), 3))
    down = feats[..., UP_DIM:].unflatten(-1, (len(_LOWER), 3))
    raw = feats.new_zeros(*feats.shape[:-1], skeleton.NUM_JOINTS, 3)
    raw[..., _UPPER, :] = up
    raw[..., _LOWER, :] = down
    return raw


def root_relative(joints: torch.Tensor) -> torch.Tensor:
    """Joints with the root subtracted per frame (for MPJPE)."""
    return joints - joints[..., :, :1, :]


# ----------------------------------------------------------------------------- augmentation

def mirror_raw(raw: torch.Tensor) -> torch.Tensor:
    """Left/right mirror of raw features: swap joints, negate x (vx for the root slot)."""
    out = raw[..., _MIRROR, :].clone()
    out[..., 0] = -out[..., 0]
    return out


def rotate_raw(raw: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate raw features (B, T, 24, 3) about +y by angle (B,) radians (right-handed)."""
    c, s = torch.cos(angle)[:, None, None], torch.sin(angle)[:, None, None]  # (B, 1, 1)
    x, y, z = raw.unbind(-1)
    return torch.stack([c * x + s * z, y, -s * x + c * z], -1)


def _draw_augmentation(raw: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    b = raw.shape[0]
    flip = (torch.rand(b, generator=generator) < 0.5).to(raw.device)  # (B,)
    angle = (torch.rand(b, generator=generator, dtype=raw.dtype) * (2 * math.pi)).to(raw.device)  # (B,)
    return flip, angle


def augment(raw: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random mirror (p = 0.5) and a uniform rotation about the vertical axis, per window."""
    flip, angle = _draw_augmentation(raw, generator)
    raw = torch.where(flip[:, None, None, None], mirror_raw(raw), raw)
    return rotate_raw(raw, angle)


def augment_with_rotations(raw: torch.Tensor, rot: torch.Tensor,
                           generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """`augment` (the same draws) applied to raw features (B, T, 24, 3) and to the same
    motion's local rotations (B, T, 24, 3, 3): the mirror conjugates and swaps them
    (`skeleton.mirror_rotations`), the turn rotates the global orientation (joint 0) only."""
    flip, angle = _draw_augmentation(raw, generator)
    raw = rotate_raw(torch.where(flip[:, None, None, None], mirror_raw(raw), raw), angle)
    rot = torch.where(flip[:, None, None, None, None], skeleton.mirror_rotations(rot), rot)
    turn = skeleton.yaw_matrix(angle.to(rot.dtype))[:, None]  # (B, 1, 3, 3)
    rot = torch.cat([(turn @ rot[:, :, 0])[:, :, None], rot[:, :, 1:]], 2)
    return raw, rot


# ----------------------------------------------------------------------------- statistics

@dataclass
class Normalisation:
    mean: torch.Tensor  # (72,)
    std: torch.Tensor   # (72,)

    def apply(self, feats: torch.Tensor) -> torch.Tensor:
        return (feats - self.mean) / self.std

    def invert(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean


def feature_stats(raws: list[torch.Tensor], augmented: bool = False) -> Normalisation:
    """Per-dimension mean/std of the features over every frame of the given sequences.

    `augmented`: the statistics of what `augment` makes of those frames, the inputs the
    model is trained on: a mirror swaps each joint with its partner (x negated) half the
    time and a uniform turn about +y spreads every horizontal pair over the circle, so
    each joint's y takes the pooled mean/variance of the joint and its partner, and its x
    and z have mean 0 and the pooled mean square of (x^2 + z^2) / 2. Statistics of the
    unturned frames would instead blow up the horizontal coordinates of dancers who face
    one way (a hip's x barely moves until the window is turned), and the L1 loss in that
    space would spend the model on them.
    """
    raw = torch.cat([r.double() for r in raws], 0)                      # (N, 24, 3)
    if augmented:
        sq = raw.square().mean(0)                                       # (24, 3) E[c^2]
        mean_y = (raw[..., 1].mean(0) + raw[..., _MIRROR, 1].mean(0)) / 2  # (24,)
        msq_y = (sq[:, 1] + sq[_MIRROR, 1]) / 2
        msq_h = (sq[:, 0] + sq[:, 2] + sq[_MIRROR, 0] + sq[_MIRROR, 2]) / 4
        mean = torch.stack([torch.zeros_like(mean_y), mean_y, torch.zeros_like(mean_y)], -1)
        var = torch.stack([msq_h, msq_y - mean_y.square(), msq_h], -1)
        mean, std = raw_to_features(mean[None])[0], raw_to_features(var.clamp_min(0).sqrt()[None])[0]
    else:
        feats = raw_to_features(raw)                                    # (N, 72)
        mean, std = feats.mean(0), feats.std(0, unbiased=False)
    return Normalisation(mean.float(), std.clamp_min(STD_FLOOR).float())


# ----------------------------------------------------------------------------- windows

def window_starts(length: int, window: int, stride: int) -> list[int]:
    """Start frames of every full window of a sequence (none when it is too short)."""
    return list(range(0, length - window + 1, stride)) if length >= window else []


class MotionWindows:
    """Windows of raw motion features over one split.

    raws: one (T_i, 24, 3) raw-feature tensor per sequence (float32); rotations: None, or
    one (T_i, 24, 3) axis-angle tensor per sequence, the local rotations whose forward
    kinematics are those joints (the SMPL poses of a motion pickle), for the rotation term
    of a "rotations" VQ-VAE (`midget.models.vqvae`).
    """

    def __init__(self, raws: list[torch.Tensor], names: list[str], window: int, stride: int,
                 where: str = "data", rotations: list[torch.Tensor] | None = None):
        if window % 8:
            raise MidgetError(f"{where}: window {window} is not a multiple of 8 frames")
        if stride < 1:
            raise MidgetError(f"{where}: stride must be at least 1 frame, got {stride}")
        self.window, self.stride, self.names = window, stride, list(names)
        self.raws = [r.float() for r in raws]
        self.rotations = None if rotations is None else [r.float() for r in rotations]
        if self.rotations is not None and [len(r) for r in self.rotations] != [len(r) for r in self.raws]:
            raise MidgetError(f"{where}: the rotations do not have one frame per motion frame")
        self.index = [(i, s) for i, r in enumerate(self.raws) for s in window_starts(len(r), window, stride)]
        self.weights: torch.Tensor | None = None  # (N,) per-window sampling probabilities; None = uniform
        if not self.index:
            longest = max((len(r) for r in self.raws), default=0)
            raise MidgetError(f"{where}: no sequence is at least {window} frames long "
                              f"(longest {longest}, {len(self.raws)} sequences)")

    def __len__(self) -> int:
        return len(self.index)

    @classmethod
    def from_joints(cls, joints: list[np.ndarray], names: list[str], window: int, stride: int,
                    where: str = "data") -> "MotionWindows":
        raws = [joints_to_raw(torch.as_tensor(np.asarray(j, dtype=np.float64))).float() for j in joints]
        return cls(raws, names, window, stride, where)

    def stats(self, augmented: bool = False) -> Normalisation:
        return feature_stats(self.raws, augmented)

    def to(self, device) -> "MotionWindows":
        """Keep the sequences on `device` (a GPU: batches are cut and augmented there, so
        no host work or copy stands between two training steps)."""
        self.raws = [r.to(device) for r in self.raws]
        if self.rotations is not None:
            self.rotations = [r.to(device) for r in self.rotations]
        return self

    def raw_window(self, k: int) -> torch.Tensor:
        i, s = self.index[k]
        return self.raws[i][s:s + self.window]  # (W, 24, 3)

    def raw_batch(self, ks) -> torch.Tensor:
        return torch.stack([self.raw_window(int(k)) for k in ks])  # (B, W, 24, 3)

    def draw(self, batch: int, generator: torch.Generator) -> torch.Tensor:
        """Random window indices (B,), with replacement: uniform, or by `weights` (a mixed corpus)."""
        if self.weights is None:
            return torch.randint(len(self.index), (batch,), generator=generator)
        return torch.multinomial(self.weights, batch, replacement=True, generator=generator)

    def rotation_batch(self, ks) -> torch.Tensor:
        """Local rotation matrices (B, W, 24, 3, 3) of the windows ks (needs `rotations`)."""
        out = []
        for k in ks:
            i, s = self.index[int(k)]
            out.append(self.rotations[i][s:s + self.window])
        return skeleton.axis_angle_to_matrix(torch.stack(out))

    def sample(self, batch: int, generator: torch.Generator, norm: Normalisation,
               augmentation: bool = True) -> torch.Tensor:
        """A random batch (with replacement) of normalised features (B, W, 72)."""
        return self.sample_with_rotations(batch, generator, norm, augmentation)[0]

    def sample_with_rotations(self, batch: int, generator: torch.Generator, norm: Normalisation,
                              augmentation: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """`sample` (the same draws) and the windows' local rotations (B, W, 24, 3, 3),
        augmented alike; None when the windows have no rotations."""
        ks = self.draw(batch, generator)
        raw = self.raw_batch(ks)
        rot = None if self.rotations is None else self.rotation_batch(ks)
        if augmentation and rot is None:
            raw = augment(raw, generator)
        elif augmentation:
            raw, rot = augment_with_rotations(raw, rot, generator)
        return norm.apply(raw_to_features(raw)), rot

    def batches(self, batch: int):
        """Every window in order, as raw-feature batches (B, W, 24, 3) (for validation)."""
        for i in range(0, len(self.index), batch):
            yield self.raw_batch(range(i, min(i + batch, len(self.index))))


def load_split(root, split: str, window: int, stride: int, rotations: bool = False) -> MotionWindows:
    """Windows of one split of an AIST++-layout directory; with `rotations`, the sequences'
    SMPL poses too (`MotionWindows.rotations`)."""
    ds = AISTDataset(root)
    names = ds.names(split)
    if not names:
        raise MidgetError(f"{Path(root) / 'splits' / f'crossmodal_{split}.txt'}: the {split} split is empty")
    seqs = [ds.load(n) for n in names]
    windows = MotionWindows.from_joints([s.joints for s in seqs], names, window, stride,
                                        where=f"{root} ({split} split)")
    if rotations:
        windows.rotations = [torch.as_tensor(s.poses, dtype=torch.float32).view(len(s.poses), -1, 3)
                             for s in seqs]
    windows.weights = window_probabilities(root, names, [i for i, _ in windows.index])
    return windows
