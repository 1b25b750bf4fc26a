"""From dancer channels to SMPL local rotations: upper-body angles and leg IK.

Channels (all per frame):
- facing (T,) world yaw of the dancer; pelvis (T, 7) `PELVIS`; feet (T, 5) `FOOT` for each
  foot (ankle position on the floor, lift, yaw, toe-down pitch); upper (T, 22) `UPPER`.
- Arms are written for the left side (elevation from hanging down, plane angle from the
  side towards the front, twist about the upper arm, elbow flexion, wrist); the right arm
  uses the same numbers and is mirrored (R -> M R M with M = diag(-1, 1, 1)).

The legs are solved analytically: the knee is a pure flexion about its x axis
(0 <= angle, never backwards), the hip rotation aims the leg at the ankle target with the
knee pointing along the foot, and the ankle rotation sets the foot's world orientation,
so the toe (SMPL "foot" joint) lands exactly where the channels put it. The pelvis is
lowered smoothly wherever a leg could not reach, so planted feet never slide.
"""

from __future__ import annotations

import math

import numpy as np

from midget import skeleton

OFF = skeleton.OFFSETS
UPPER = ("spine_pitch", "spine_roll", "spine_yaw", "chest_pitch", "neck_pitch", "head_pitch",
         "head_yaw", "head_roll", "l_collar_up", "l_collar_fwd", "r_collar_up", "r_collar_fwd",
         "l_elev", "l_plane", "l_twist", "l_elbow", "l_wrist",
         "r_elev", "r_plane", "r_twist", "r_elbow", "r_wrist")
PELVIS = ("weight", "sway", "fwd", "bounce", "roll", "pitch", "twist")
FOOT = ("x", "z", "lift", "yaw", "pitch")
U = {n: i for i, n in enumerate(UPPER)}
P = {n: i for i, n in enumerate(PELVIS)}

NEUTRAL_UPPER = dict(spine_pitch=0.04, l_elev=0.3, l_plane=0.3, l_elbow=0.35,
                     r_elev=0.3, r_plane=0.3, r_elbow=0.35)
NEUTRAL_PELVIS = dict(weight=0.5, pitch=0.04)
KNEE_MIN = 0.06                      # rad: knees always slightly soft, never hyperextended
LEGS = {"L": (1, 4, 7, 10), "R": (2, 5, 8, 11)}   # hip, knee, ankle, toe
SOLVED = tuple(j for j in range(24) if j not in (10, 11, 22, 23))   # toes and hands stay at rest
_M = np.diag([-1.0, 1.0, 1.0])


def upper_vector(**values) -> np.ndarray:
    v = np.zeros(len(UPPER))
    for k, x in {**NEUTRAL_UPPER, **values}.items():
        v[U[k]] = x
    return v


def pelvis_vector(**values) -> np.ndarray:
    v = np.zeros(len(PELVIS))
    for k, x in {**NEUTRAL_PELVIS, **values}.items():
        v[P[k]] = x
    return v


def ankle_floor_height(side: str) -> float:
    """Ankle height with the foot flat and the toe joint on the floor (y = 0)."""
    return float(-OFF[LEGS[side][3], 1])


# ----------------------------------------------------------------------------- rotations

def rot_x(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(*np.shape(a), 3, 3)


def rot_y(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*np.shape(a), 3, 3)


def rot_z(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*np.shape(a), 3, 3)


def aa_to_matrix(w: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3) (Rodrigues)."""
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    k = w / np.maximum(th, 1e-12)
    x, y, z = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(x)
    kk = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*w.shape[:-1], 3, 3)
    s, c = np.sin(th)[..., None], np.cos(th)[..., None]
    return np.eye(3) + s * kk + (1 - c) * (kk @ kk)


def matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 3) axis-angle, equal bit for bit to scipy's
    `Rotation.from_matrix(m).as_rotvec()` on orthonormal input, at a third of its cost.

    Quaternion by the largest of (m00, m11, m22, trace) (Shepperd), normalised, made
    canonical (w >= 0), then angle 2 atan2(|xyz|, w). atan2 and sin are the C library's
    (as scipy's), not numpy's vectorised ones, whose last bit can differ.
    """
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    choice = np.argmax(np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], tr], -1), -1)
    cases = (
        (1 - tr + 2 * m[:, 0, 0], m[:, 1, 0] + m[:, 0, 1], m[:, 2, 0] + m[:, 0, 2], m[:, 2, 1] - m[:, 1, 2]),
        (m[:, 1, 0] + m[:, 0, 1], 1 - tr + 2 * m[:, 1, 1], m[:, 2, 1] + m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0]),
        (m[:, 2, 0] + m[:, 0, 2], m[:, 2, 1] + m[:, 1, 2], 1 - tr + 2 * m[:, 2, 2], m[:, 1, 0] - m[:, 0, 1]),
        (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1], 1 + tr),
    )
    q = np.empty((len(m), 4))
    for c, values in enumerate(cases):
        sel = choice == c
        q[sel] = np.stack([v[sel] for v in values], -1)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    flip = (q[:, 3] < 0) | ((q[:, 3] == 0) & (q[:, 0] < 0))
    q = np.where(flip[:, None], -q, q)
    angle = 2 * np.array(list(map(math.atan2, np.linalg.norm(q[:, :3], axis=-1).tolist(), q[:, 3].tolist())))
    small = angle <= 1e-3
    a2 = angle ** 2
    half_sin = np.array(list(map(math.sin, (angle / 2.0).tolist())))
    scale = np.where(small, 2 + a2 / 12 + 7 * a2 ** 2 / 2880, angle / (half_sin + small))
    return scale[:, None] * q[:, :3]


def _euler(yaw, pitch, roll):
    return rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)


def _mirror(r: np.ndarray) -> np.ndarray:
    return _M @ r @ _M


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frame (..., 3, 3) with columns a, b (made perpendicular to a), a x b."""
    e1 = _unit(a)
    e2 = _unit(b - (b * e1).sum(-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], -1)


def arm_rotations(elev, plane, twist, elbow, wrist):
    """Left-arm local rotations (shoulder, elbow, wrist), each (T, 3, 3)."""
    d = np.stack([np.sin(elev) * np.cos(plane), -np.cos(elev), np.sin(elev) * np.sin(plane)], -1)
    ang = np.arccos(np.clip(d[:, 0], -1, 1))
    axis = np.stack([np.zeros_like(ang), -d[:, 2], d[:, 1]], -1)          # x × d
    swing = aa_to_matrix(_unit(axis) * ang[:, None])
    shoulder = aa_to_matrix(d * twist[:, None]) @ swing
    return shoulder, rot_y(-elbow), rot_z(wrist)


def upper_rotations(up: np.ndarray) -> dict[int, np.ndarray]:
    """Local rotations of the spine, neck, head, collars and arms from (T, 22) channels."""
    g = lambda n: up[:, U[n]]  # noqa: E731
    yaw, pitch, roll, chest = g("spine_yaw"), g("spine_pitch"), g("spine_roll"), g("chest_pitch")
    rots = {
        3: _euler(0.3 * yaw, 0.35 * pitch - 0.35 * chest, 0.35 * roll),
        6: _euler(0.3 * yaw, 0.35 * pitch + 0.25 * chest, 0.35 * roll),
        9: _euler(0.4 * yaw, 0.3 * pitch + 0.6 * chest, 0.3 * roll),
        12: rot_x(g("neck_pitch")),
        15: _euler(g("head_yaw"), g("head_pitch"), g("head_roll")),
        13: rot_z(g("l_collar_up")) @ rot_y(-g("l_collar_fwd")),
        14: _mirror(rot_z(g("r_collar_up")) @ rot_y(-g("r_collar_fwd"))),
    }
    for side, (sh, el, wr) in (("l", (16, 18, 20)), ("r", (17, 19, 21))):
        rs = arm_rotations(g(f"{side}_elev"), g(f"{side}_plane"), g(f"{side}_twist"),
                           g(f"{side}_elbow"), g(f"{side}_wrist"))
        for j, r in zip((sh, el, wr), rs):
            rots[j] = r if side == "l" else _mirror(r)
    return rots


# ----------------------------------------------------------------------------- legs

def _knee_coefficients(side: str):
    hip, knee, ankle, _ = LEGS[side]
    a, b = OFF[knee], OFF[ankle]                      # thigh, shin (rest, local)
    p = a[1] * b[1] + a[2] * b[2]
    q = a[2] * b[1] - a[1] * b[2]
    const = a @ a + b @ b + 2 * a[0] * b[0]
    return a, b, np.hypot(p, q), np.arctan2(q, p), const


def leg_reach(side: str) -> float:
    """Hip-to-ankle distance at the straightest allowed knee (KNEE_MIN)."""
    a, b, *_ = _knee_coefficients(side)
    return float(np.linalg.norm(a + rot_x(np.array(KNEE_MIN)) @ b))


def foot_pose(feet: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Ankle target (T, 3) and foot world rotation (T, 3, 3) from foot channels (T, 5).

    The toe joint stays where the flat foot would put it when the heel rises (pitch),
    so a planted toe does not move while the foot rolls onto it.
    """
    x, z, lift, yaw, pitch = feet.T
    toe = OFF[LEGS[side][3]]
    rot = rot_y(yaw) @ rot_x(pitch)
    flat = rot_y(yaw) @ toe
    base = np.stack([x, np.full_like(x, ankle_floor_height(side)), z], -1)
    ankle = base + flat - rot @ toe
    ankle[:, 1] += lift
    return ankle, rot


def _smin(values: list[np.ndarray], k: float = 0.012) -> np.ndarray:
    v = np.stack(values)
    m = v.min(0)
    return m - k * np.log(np.exp(-(v - m) / k).sum(0))


def pelvis_height(pos_xz: np.ndarray, want_y: np.ndarray, r0: np.ndarray,
                  ankles: dict[str, np.ndarray]) -> np.ndarray:
    """Pelvis height: the wanted one, smoothly lowered so that both ankles stay reachable."""
    limits = [want_y]
    for side, ank in ankles.items():
        hip_off = r0 @ OFF[LEGS[side][0]]            # (T, 3)
        dx = pos_xz[:, 0] + hip_off[:, 0] - ank[:, 0]
        dz = pos_xz[:, 1] + hip_off[:, 2] - ank[:, 2]
        reach2 = (0.995 * leg_reach(side)) ** 2
        vert = np.sqrt(np.maximum(reach2 - dx * dx - dz * dz, 0.05 ** 2))
        limits.append(ank[:, 1] + vert - hip_off[:, 1])
    return _smin(limits)


def leg_rotations(side: str, pelvis_pos: np.ndarray, r0: np.ndarray, ankle: np.ndarray,
                  foot_rot: np.ndarray, knee_dir: np.ndarray) -> dict[int, np.ndarray]:
    """Hip, knee and ankle local rotations putting the ankle at `ankle` (all (T, ...))."""
    hip, knee, ank, _ = LEGS[side]
    a, b, r, phi, const = _knee_coefficients(side)
    hip_pos = pelvis_pos + r0 @ OFF[hip]
    w = np.einsum("tji,tj->ti", r0, ankle - hip_pos)            # target in the pelvis frame
    dmin, dmax = 0.2, leg_reach(side)
    d = np.clip(np.linalg.norm(w, axis=-1), dmin, dmax)
    theta = phi + np.arccos(np.clip((d * d - const) / (2 * r), -1.0, 1.0))
    theta = np.maximum(theta, KNEE_MIN)
    r_knee = rot_x(theta)
    v = a + r_knee @ b                                          # ankle from hip, hip frame
    kd = np.einsum("tji,tj->ti", r0, knee_dir)                  # knee direction, pelvis frame
    up = r0[:, 1, :]                                            # world up in the pelvis frame
    wu = _unit(w)
    kd = kd + 1.2 * np.maximum((wu * kd).sum(-1), 0.0)[:, None] * up
    z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), v.shape)
    r_hip = _frame(w, kd) @ np.swapaxes(_frame(v, z), -1, -2)
    r_ankle = np.swapaxes(r0 @ r_hip @ r_knee, -1, -2) @ foot_rot
    return {hip: r_hip, knee: r_knee, ank: r_ankle}


# ----------------------------------------------------------------------------- whole body

def solve_pose(facing: np.ndarray, pelvis: np.ndarray, feet: dict[str, np.ndarray],
               upper: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Channels -> (poses (T, 72) axis-angle, root translation (T, 3) metres)."""
    n = len(facing)
    g = lambda k: pelvis[:, P[k]]  # noqa: E731
    ankles, frots = {}, {}
    for side in ("L", "R"):
        ankles[side], frots[side] = foot_pose(feet[side], side)
    w = g("weight")[:, None]
    base = {s: feet[s][:, :2] for s in ("L", "R")}
    left = np.stack([np.cos(facing), -np.sin(facing)], -1)
    fwd = np.stack([np.sin(facing), np.cos(facing)], -1)
    xz = w * base["L"] + (1 - w) * base["R"] + g("sway")[:, None] * left + g("fwd")[:, None] * fwd
    r0 = rot_y(facing + g("twist")) @ rot_x(g("pitch")) @ rot_z(g("roll"))
    y = pelvis_height(xz, height + g("bounce"), r0, ankles)
    root = np.stack([xz[:, 0], y, xz[:, 1]], -1)

    rots = np.broadcast_to(np.eye(3), (n, 24, 3, 3)).copy()
    rots[:, 0] = r0
    for j, r in upper_rotations(upper).items():
        rots[:, j] = r
    for side in ("L", "R"):
        yaw = feet[side][:, 3]
        knee_dir = np.stack([np.sin(yaw), np.zeros(n), np.cos(yaw)], -1)
        for j, r in leg_rotations(side, root, r0, ankles[side], frots[side], knee_dir).items():
            rots[:, j] = r
    aa = np.zeros((n, 24, 3))
    aa[:, SOLVED] = matrix_to_rotvec(rots[:, SOLVED].reshape(-1, 3, 3)).reshape(n, len(SOLVED), 3)
    return aa.reshape(n, 72), root
