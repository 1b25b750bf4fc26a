"""Physical plausibility of a dance: checks that real dance passes and generated dance may fail.

Every function takes joints (T, 24, 3) float, metres, **y-up, 60 fps** (the evaluation
convention, `midget.metrics.prepare`). The floor is the plane **y = 0**: the synthetic
corpus and the imported real motion put a planted foot's toe joint (SMPL joint 10/11,
"left_foot"/"right_foot") on it, and the models decode the root's absolute height, so a
generated dance is held to the same floor. Data in another frame (AIST++'s own joints
stand about 0.9 m higher) passes `floor=` a height, or ``"auto"``: per sequence, the
median height of its lowest resting foot joint (`midget.data.realmotion.floor_height`).

- `pfc`: EDGE's Physical Foot Contact score of one sequence, on its 30 fps frames
  (every second frame): root acceleration a = second difference of joint 0 over
  dt = 1/30, its up (y) component clamped to >= 0, a = ‖a‖ / max over the sequence;
  per side the smaller per-frame horizontal displacement (x, z; metres per 30 fps frame,
  not divided by dt) of ankle and toe (7, 10 left; 8, 11 right), taken from frame k+1 to
  k+2 against the acceleration of frames k..k+2; PFC = mean over frames of
  left · right · a, times 10000. A root whose acceleration never exceeds
  `PFC_MIN_ACCEL` (1e-3 m/s², above the float32 rounding of a still or uniformly moving
  root) scores 0, where EDGE's formula would divide rounding noise by itself. EDGE
  averaged this over 5 s clips (`pfc_clips`); the score depends on the length scored,
  since a is divided by its maximum.
- `bone_length_cv`: per bone (the 23 joint-parent pairs) the coefficient of variation of
  its length over time, population std / mean (0 for a rigid skeleton).
- `foot_sliding`: a toe joint is on the floor over the frame step t -> t+1 when its height
  is at most `CONTACT_HEIGHT` (3 cm) at both frames and its vertical speed
  |y[t+1] - y[t]| · 60 is at most `CONTACT_VSPEED` (0.3 m/s: a foot passing through the
  band on its way up or down is not standing on it). Sliding = mean horizontal speed
  ‖(p[t+1] - p[t])_xz‖ · 60 (m/s) over the on-floor steps of both toes; also the share of
  toe steps on the floor. The corpus's planted toes are exactly at y = 0 and still; its
  step lifts (4-6 cm) leave the band.
- `ground_penetration`: per frame, depth = max(0, -min_j y_j) (how far the lowest joint is
  below the floor); mean over frames and maximum, metres.
- `jitter`: mean over frames t = 0..T-4 and joints of the norm of the third difference
  p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t], times 60³ (m/s³): for a cubic path c·t³ it is 6‖c‖.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from midget.errors import MidgetError
from midget.skeleton import NUM_JOINTS, PARENTS

FPS = 60
PFC_FPS = 30
PFC_SCALE = 10000.0
PFC_CLIP_SECONDS = 5.0          # EDGE's evaluation clips
PFC_MIN_ACCEL = 1e-3            # m/s²
PFC_FEET = ((7, 10), (8, 11))   # (ankle, toe) left, right
TOES = (10, 11)
CONTACT_HEIGHT = 0.03           # m above the floor
CONTACT_VSPEED = 0.3            # m/s, vertical
UP = 1
FLAT = (0, 2)
BONES = tuple((j, p) for j, p in enumerate(PARENTS) if p >= 0)          # 23 (child, parent)


def _check(joints, min_frames: int = 2) -> np.ndarray:
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3):
        raise MidgetError(f"physical metrics: joints have shape {arr.shape}, expected (T, 24, 3)")
    if len(arr) < min_frames:
        raise MidgetError(f"physical metrics: {len(arr)} frames, need at least {min_frames}")
    return arr


def pfc(joints) -> float:
    """EDGE's Physical Foot Contact score (x 10000) of one sequence at 60 fps (module doc)."""
    j = _check(joints, 5)[::FPS // PFC_FPS]                                 # 30 fps
    if len(j) < 3:
        raise MidgetError(f"PFC: {len(j)} frames at 30 fps, need at least 3")
    dt = 1.0 / PFC_FPS
    vel = (j[1:, 0] - j[:-1, 0]) / dt                                       # (S-1, 3)
    acc = (vel[1:] - vel[:-1]) / dt                                         # (S-2, 3)
    acc[:, UP] = np.maximum(acc[:, UP], 0.0)
    acc = np.linalg.norm(acc, axis=-1)                                      # (S-2,)
    top = acc.max()
    if top <= PFC_MIN_ACCEL:
        return 0.0
    acc = acc / top
    sides = []
    for ankle, toe in PFC_FEET:
        step = j[2:][:, [ankle, toe]][..., FLAT] - j[1:-1][:, [ankle, toe]][..., FLAT]
        sides.append(np.linalg.norm(step, axis=-1).min(axis=1))             # (S-2,)
    return float((sides[0] * sides[1] * acc).mean() * PFC_SCALE)


def pfc_clips(joints, seconds: float = PFC_CLIP_SECONDS) -> list[float]:
    """`pfc` of each whole consecutive `seconds`-long clip (EDGE scored 5 s clips); a
    sequence shorter than one clip is scored whole."""
    j = _check(joints, 5)
    n = int(round(seconds * FPS))
    if len(j) < n:
        return [pfc(j)]
    return [pfc(j[k:k + n]) for k in range(0, len(j) - n + 1, n)]


def bone_lengths(joints) -> np.ndarray:
    """(T, 23) length of each bone (child joint to parent), in `BONES` order."""
    j = _check(joints, 1)
    child = [c for c, _ in BONES]
    parent = [p for _, p in BONES]
    return np.linalg.norm(j[:, child] - j[:, parent], axis=-1)


def bone_length_cv(joints) -> np.ndarray:
    """(23,) coefficient of variation over time of each bone's length (population std / mean)."""
    lengths = bone_lengths(joints)
    mean = lengths.mean(axis=0)
    if (mean <= 0).any():
        raise MidgetError("bone length CV: a bone has zero mean length (joints on top of each other)")
    return lengths.std(axis=0) / mean


@dataclass
class Sliding:
    speed: float | None       # mean horizontal toe speed on the floor, m/s; None: never on it
    contact_share: float      # share of toe frame steps on the floor, 0..1


def floor_of(joints, floor=0.0) -> float:
    """The floor height: `floor` itself, or with ``"auto"`` where the sequence's lowest foot
    joint rests (`midget.data.realmotion.floor_height`)."""
    if isinstance(floor, str):
        if floor != "auto":
            raise MidgetError(f"floor must be a height in metres or 'auto', got {floor!r}")
        # slow to import (the capture importer pulls scipy.signal), and only floor="auto" needs it:
        # `midget.metrics` stays light for the command line, which imports it to build its parser
        from midget.data.realmotion import floor_height
        return floor_height(_check(joints), FPS)
    return float(floor)


def foot_contact(joints, floor=0.0) -> np.ndarray:
    """(T-1, 2) bool: toe joint k (left, right) on the floor over the step t -> t+1."""
    y = _check(joints)[:, TOES, UP] - floor_of(joints, floor)              # (T, 2)
    low = (y[:-1] <= CONTACT_HEIGHT) & (y[1:] <= CONTACT_HEIGHT)
    still = np.abs(y[1:] - y[:-1]) * FPS <= CONTACT_VSPEED
    return low & still


def foot_sliding(joints, floor=0.0) -> Sliding:
    """Mean horizontal speed of the toes while on the floor (module doc)."""
    j = _check(joints)
    on = foot_contact(j, floor)
    toes = j[:, TOES][..., FLAT]                                            # (T, 2, 2)
    speed = np.linalg.norm(toes[1:] - toes[:-1], axis=-1) * FPS             # (T-1, 2)
    return Sliding(speed=float(speed[on].mean()) if on.any() else None,
                   contact_share=float(on.mean()))


def ground_penetration(joints, floor=0.0) -> tuple[float, float]:
    """(mean over frames, maximum) depth of the lowest joint below the floor (y = 0), metres."""
    j = _check(joints, 1)
    depth = np.maximum(0.0, floor_of(j, floor) - j[..., UP].min(axis=1))   # (T,)
    return float(depth.mean()), float(depth.max())


def jitter(joints) -> float:
    """Mean norm of the third difference of joint positions, m/s³ (module doc)."""
    j = _check(joints, 4)
    third = j[3:] - 3.0 * j[2:-1] + 3.0 * j[1:-2] - j[:-3]                  # (T-3, 24, 3)
    return float(np.linalg.norm(third, axis=-1).mean() * FPS ** 3)


def physical_scores(joints, floor=0.0) -> dict:
    """Every check of one sequence: pfc (whole sequence), pfc_5s (mean over its 5 s clips),
    bone_cv_median / bone_cv_worst (over the 23 bones), foot_slide (m/s, None when no toe
    touches the floor), contact_share, penetration_mean / penetration_max (m), jitter (m/s³);
    `floor` as for `floor_of`."""
    j = _check(joints, 5)
    height = floor_of(j, floor)
    cv = bone_length_cv(j)
    slide = foot_sliding(j, height)
    pen_mean, pen_max = ground_penetration(j, height)
    return {"pfc": pfc(j), "pfc_5s": float(np.mean(pfc_clips(j))),
            "bone_cv_median": float(np.median(cv)), "bone_cv_worst": float(cv.max()),
            "foot_slide": slide.speed, "contact_share": slide.contact_share,
            "penetration_mean": pen_mean, "penetration_max": pen_max, "jitter": jitter(j)}
