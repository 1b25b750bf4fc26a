"""SMPL-24 skeleton: constants, rotation conversions, forward and inverse kinematics.

Conventions
- Joints are (..., 24, 3) float, metres, y-up, right-handed, in SMPL order.
- Rotations are 3x3 matrices acting on column vectors; axis-angle is a 3-vector
  (axis times angle in radians); quaternions are (w, x, y, z), unit norm, w >= 0
  after `matrix_to_quat`; 6D is the first two columns of the matrix (Zhou et al.),
  flattened column-major as (c0x, c0y, c0z, c1x, c1y, c1z).
- "Local" rotation of joint j is relative to its parent's frame; the root's local
  rotation is the global orientation.

Every function is written once in torch. The numpy entry points (`fk_np`,
`ik_np`, ...) convert to float64 tensors and back, so both share one code path.
"""

from __future__ import annotations

import numpy as np
import torch

NUM_JOINTS = 24

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)

PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

# Rest offsets of each joint from its parent (metres, y-up, mean body shape).
OFFSETS = np.array([
    [0.0, 0.0, 0.0],
    [0.05858135, -0.08228004, -0.01766408],
    [-0.06030973, -0.09051332, -0.01354254],
    [0.00443945, 0.12440352, -0.03838522],
    [0.04345142, -0.38646945, 0.008037],
    [-0.04325663, -0.38368791, -0.00484304],
    [0.00448844, 0.1379564, 0.02682033],
    [-0.01479032, -0.42687458, -0.037428],
    [0.01905555, -0.4200455, -0.03456167],
    [-0.00226458, 0.05603239, 0.00285505],
    [0.04105436, -0.06028581, 0.12204243],
    [-0.03483987, -0.06210566, 0.13032329],
    [-0.0133902, 0.21163553, -0.03346758],
    [0.07170245, 0.11399969, -0.01889817],
    [-0.08295366, 0.11247234, -0.02370739],
    [0.01011321, 0.08893734, 0.05040987],
    [0.12292141, 0.04520509, -0.019046],
    [-0.11322832, 0.04685326, -0.00847207],
    [0.2553319, -0.01564902, -0.02294649],
    [-0.26012748, -0.01436928, -0.03126873],
    [0.26570925, 0.01269811, -0.00737473],
    [-0.26910836, 0.00679372, -0.00602676],
    [0.08669055, -0.01063603, -0.01559429],
    [-0.0887537, -0.00865157, -0.01010708],
], dtype=np.float64)

BONE_LENGTHS = np.linalg.norm(OFFSETS, axis=1)

# Body split used by Bailando and MIDGET (two codebooks).
LOWER = (0, 1, 2, 4, 5, 7, 8, 10, 11)
UPPER = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23)

# Left/right mirror: joint i of the mirrored pose is joint MIRROR[i] of the original.
MIRROR = tuple(
    JOINT_NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
    for n in JOINT_NAMES
)

CHILDREN = tuple(tuple(c for c, p in enumerate(PARENTS) if p == j) for j in range(NUM_JOINTS))


IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)   # `matrix_to_6d` of the identity


def rest_pose() -> np.ndarray:
    """Joint positions (24, 3) of the rest (T-) pose with the pelvis at the origin."""
    return fk_np(np.zeros((1, NUM_JOINTS, 3)))[0]


# ----------------------------------------------------------------------------- conversions

def _t(x, dtype=torch.float64) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=dtype)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3), Rodrigues with a Taylor series near 0."""
    theta2 = (aa * aa).sum(-1, keepdim=True)  # (..., 1)
    theta = theta2.clamp_min(1e-24).sqrt()
    small = theta2 < 1e-12
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)  # sin(t)/t
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*aa.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 4) unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidate solutions; pick the numerically best (largest denominator).
    cands = torch.stack([
        torch.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2],
                     m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                     m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                     1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                     m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], -2)  # (..., 4, 4): row i is 4*q_i*q
    diag = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                        1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)  # (..., 4) = 4*q_i^2
    best = diag.argmax(-1, keepdim=True)  # (..., 1)
    q = torch.gather(cands, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), any norm > 0 -> (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(*q.shape[:-1], 3, 3)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) (w, x, y, z) -> (..., 3), angle in [0, pi]."""
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    s = q[..., 1:].norm(dim=-1, keepdim=True)  # sin(angle/2)
    angle = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s < 1e-12, 2 / q[..., :1].clamp_min(1e-12), angle / s.clamp_min(1e-24))
    return q[..., 1:] * scale


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    return quat_to_axis_angle(matrix_to_quat(m))


def axis_angle_to_quat(aa: torch.Tensor) -> torch.Tensor:
    return matrix_to_quat(axis_angle_to_matrix(aa))


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], -1)


def sixd_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns."""
    a, b = d6[..., :3], d6[..., 3:]
    c0 = a / a.norm(dim=-1, keepdim=True)
    c1 = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = c1 / c1.norm(dim=-1, keepdim=True)
    c2 = torch.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], -1)


def mirror_rotations(rot: torch.Tensor) -> torch.Tensor:
    """Left/right mirror of local rotations (..., 24, 3, 3), the rotations of `mirror_joints`'s
    pose: joint j takes its partner's rotation conjugated by the x reflection M, M R M."""
    m = torch.tensor([-1.0, 1.0, 1.0], dtype=rot.dtype, device=rot.device)
    return rot[..., list(MIRROR), :, :] * m[:, None] * m[None, :]


def yaw_matrix(angle: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) about +y by angle (...,) radians (right-handed)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).unflatten(-1, (3, 3))


# ----------------------------------------------------------------------------- rotation helpers (numpy)
# Plain numpy on (..., 3) vectors and (..., 3, 3) matrices in float64, for the clean-up of what
# leaves a session (the foot lock's two-bone IK, the smoother's shortest arcs), frame by frame.

_EYE = np.eye(3)
_I1, _I2 = [1, 2, 0], [2, 0, 1]


def cross_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]


def dot_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1)


def unit_np(a: np.ndarray) -> np.ndarray:
    return a / np.maximum(np.sqrt(dot_np(a, a)), 1e-12)[..., None]


def skew_np(k: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3), [k]x v = k x v."""
    out = np.zeros(k.shape + (3,))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    return out


def rodrigues_np(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: unit axes (..., 3) and angles (...,) -> (..., 3, 3)."""
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return c * _EYE + s * skew_np(axis) + (1.0 - c) * (axis[..., :, None] * axis[..., None, :])


def axis_angle_to_matrix_np(aa: np.ndarray) -> np.ndarray:
    """numpy Rodrigues: axis-angle vectors (..., 3) -> (..., 3, 3)."""
    angle = np.sqrt(dot_np(aa, aa))
    return rodrigues_np(aa / np.maximum(angle, 1e-12)[..., None], angle)


def swing_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotation (..., 3, 3) taking direction a onto direction b (not opposite)."""
    a, b = unit_np(a), unit_np(b)
    k = skew_np(cross_np(a, b))
    return _EYE + k + (k @ k) / (1.0 + np.maximum(dot_np(a, b), -1.0 + 1e-9))[..., None, None]


def apply_np(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Matrices (..., 3, 3) times vectors (..., 3)."""
    return (m @ v[..., None])[..., 0]


def quat_to_matrix_np(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (..., 3, 3) rotations (float64)."""
    return quat_to_matrix(_t(q)).numpy()


def matrix_to_quat_np(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) quaternions (w, x, y, z) (float64)."""
    return matrix_to_quat(_t(m)).numpy()


def quat_mul_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def slerp_quat_np(a: np.ndarray, b: np.ndarray, t) -> np.ndarray:
    """Spherical interpolation from a to b (..., 4) by t (broadcast to (...,)), along the
    shortest arc (b's sign flipped where a . b < 0)."""
    t = np.asarray(t, dtype=np.float64)
    d = (a * b).sum(-1)
    b = np.where((d < 0)[..., None], -b, b)
    d = np.abs(d).clip(max=1.0)
    theta = np.arccos(d)
    s = np.sin(theta)
    small = s < 1e-6
    safe = np.where(small, 1.0, s)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    q = wa[..., None] * a + wb[..., None] * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def yaw_quat_np(angle) -> np.ndarray:
    """Rotations about +y by angle (...,) as quaternions (..., 4) (w, x, y, z)."""
    a = np.asarray(angle, dtype=np.float64) / 2
    z = np.zeros_like(a)
    return np.stack([np.cos(a), z, np.sin(a), z], -1)


# ----------------------------------------------------------------------------- kinematics

def fk(rotations: torch.Tensor, root_translation: torch.Tensor | None = None,
       offsets=None, parents=PARENTS) -> torch.Tensor:
    """Forward kinematics.

    rotations: (..., J, 3, 3) local rotation matrices (use `axis_angle_to_matrix`
    for axis-angle). root_translation: (..., 3) world position of the root, or
    None for the origin. offsets: (J, 3) rest offsets (default SMPL), or (..., J, 3)
    per frame (BVH joints with position channels).
    Returns joints (..., J, 3).
    """
    dtype, device = rotations.dtype, rotations.device
    off = _t(OFFSETS if offsets is None else offsets).to(dtype=dtype, device=device)  # (J, 3)
    world_r: list[torch.Tensor] = []
    world_p: list[torch.Tensor] = []
    for j, p in enumerate(parents):
        if p < 0:
            world_r.append(rotations[..., j, :, :])
            pos = off[..., j, :].expand(*rotations.shape[:-3], 3)
            if root_translation is not None:
                pos = pos + root_translation
            world_p.append(pos)
        else:
            world_r.append(world_r[p] @ rotations[..., j, :, :])
            world_p.append(world_p[p] + (world_r[p] @ off[..., j, :, None])[..., 0])
    return torch.stack(world_p, -2)


def _depth_levels(parents) -> tuple[tuple[int, ...], ...]:
    depth = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    return tuple(tuple(j for j, d in enumerate(depth) if d == level) for level in range(max(depth) + 1))


_LEVELS = _depth_levels(PARENTS)                         # SMPL: 9 levels, pelvis alone first
def _ancestry(parents) -> np.ndarray:
    """(J, J): entry (j, k) is 1 when k is j or one of its ancestors, the root excluded."""
    a = np.zeros((len(parents), len(parents)))
    for j in range(len(parents)):
        k = j
        while k >= 0 and parents[k] >= 0:
            a[j, k] = 1.0
            k = parents[k]
    return a


_ANCESTRY = _ancestry(PARENTS)


def fk_levels(rotations: torch.Tensor) -> torch.Tensor:
    """`fk` on SMPL's skeleton, root at the origin, computed a tree level at a time:
    local rotations (..., 24, 3, 3) -> joints (..., 24, 3), the same as ``fk(rotations)``
    within float rounding in far fewer tensor operations (the live decode step).

    World rotations go down the 9 levels of the tree; then every bone's world vector
    d_k = G_parent(k) o_k in one product, and each joint is the sum of the bone vectors on its
    path from the root (one product with the constant ancestry matrix)."""
    dtype, device = rotations.dtype, rotations.device
    world = rotations.clone()                                                     # (..., 24, 3, 3)
    for level in _LEVELS[1:]:
        parents = [PARENTS[j] for j in level]
        world[..., list(level), :, :] = world[..., parents, :, :] @ rotations[..., list(level), :, :]
    off = torch.as_tensor(OFFSETS[1:], dtype=dtype, device=device)                 # (23, 3)
    bones = (world[..., list(PARENTS[1:]), :, :] @ off[:, :, None])[..., 0]        # (..., 23, 3)
    path = torch.as_tensor(_ANCESTRY[:, 1:], dtype=dtype, device=device)           # (24, 23)
    return path @ bones                                                           # (..., 24, 3)


def _kabsch(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Best rotation R (..., 3, 3) with R @ src_k ~ dst_k; src, dst (..., K, 3)."""
    h = src.transpose(-1, -2) @ dst  # (..., 3, 3) = sum_k src_k dst_k^T
    u, _, vt = torch.linalg.svd(h)
    d = torch.det(vt.transpose(-1, -2) @ u.transpose(-1, -2))  # (...,)
    fix = torch.ones(*d.shape, 3, dtype=h.dtype, device=h.device)
    fix[..., 2] = torch.sign(d) + (d == 0).to(h.dtype)
    return vt.transpose(-1, -2) @ (fix[..., None] * u.transpose(-1, -2))


def _swing(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Minimal rotation (..., 3, 3) taking unit direction a to unit direction b (..., 3).

    The rotation axis is a x b, so there is no twist about either direction. For
    a ~ -b (half turn) the axis is chosen perpendicular to a, deterministically.
    """
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1, keepdim=True).clamp(-1.0, 1.0)  # cos
    s = v.norm(dim=-1, keepdim=True)  # sin
    angle = torch.atan2(s, c)
    axis = v / s.clamp_min(1e-12)
    # Half-turn fallback: any axis perpendicular to a.
    helper = torch.where(a[..., :1].abs() < 0.9,
                         torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype, device=a.device),
                         torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype, device=a.device))
    perp = torch.cross(a, helper, dim=-1)
    perp = perp / perp.norm(dim=-1, keepdim=True)
    axis = torch.where((s < 1e-9) & (c < 0), perp, axis)
    return axis_angle_to_matrix(axis * angle)


def ik(joints: torch.Tensor, offsets=None, parents=PARENTS) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse kinematics: joints (..., J, 3) -> (local rotations (..., J, 3, 3), root (..., 3)).

    Solved top-down. A joint with several children (pelvis, spine3) gets the
    rotation that best maps all its child rest offsets onto the observed child
    directions (Kabsch/SVD); with the skeleton's own bone lengths this is exact.
    A joint with one child gets the minimal (swing-only) rotation from the rest
    bone direction to the observed one, expressed in the parent's frame: twist
    about a bone is not observable from positions, so it is always zero relative
    to the parent. Leaf joints (feet, head, hands) get the identity.
    FK(IK(x)) == x when x has the skeleton's bone lengths; otherwise bone
    directions are kept and lengths come from `offsets`.
    """
    dtype, device = joints.dtype, joints.device
    off = _t(OFFSETS if offsets is None else offsets).to(dtype=dtype, device=device)
    n = len(parents)
    children = [[c for c in range(n) if parents[c] == j] for j in range(n)]
    eye = torch.eye(3, dtype=dtype, device=device).expand(*joints.shape[:-2], 3, 3)
    local: list[torch.Tensor] = [eye] * n
    world: list[torch.Tensor] = [eye] * n
    for j in range(n):  # parents come before children in SMPL/BVH order
        p = parents[j]
        parent_w = eye if p < 0 else world[p]
        kids = children[j]
        if not kids:
            local[j] = eye
        else:
            obs = torch.stack([joints[..., c, :] - joints[..., j, :] for c in kids], -2)  # (..., K, 3)
            obs = obs @ parent_w  # into the parent's frame: R_p^T x, as rows
            rest = off[kids].expand(*joints.shape[:-2], len(kids), 3)
            if len(kids) == 1:
                a = rest[..., 0, :] / rest[..., 0, :].norm(dim=-1, keepdim=True).clamp_min(1e-12)
                b = obs[..., 0, :] / obs[..., 0, :].norm(dim=-1, keepdim=True).clamp_min(1e-12)
                local[j] = _swing(a, b)
            else:
                local[j] = _kabsch(rest, obs)
        world[j] = parent_w @ local[j]
    rot = torch.stack(local, -3)
    root = joints[..., 0, :] - off[0]
    return rot, root


# ----------------------------------------------------------------------------- numpy API

def fk_np(rotations, root_translation=None, offsets=None, parents=PARENTS) -> np.ndarray:
    """numpy FK: rotations (..., J, 3) axis-angle or (..., J, 3, 3) matrices."""
    r = _t(rotations)
    m = r if r.shape[-2:] == (3, 3) else axis_angle_to_matrix(r)
    t = None if root_translation is None else _t(root_translation)
    return fk(m, t, offsets, parents).numpy()


def ik_np(joints, offsets=None, parents=PARENTS) -> tuple[np.ndarray, np.ndarray]:
    """numpy IK: joints (..., J, 3) -> (local rotation matrices (..., J, 3, 3), root (..., 3))."""
    rot, root = ik(_t(joints), offsets, parents)
    return rot.numpy(), root.numpy()


def smpl_to_joints(poses, trans) -> np.ndarray:
    """AIST++/SMPL parameters -> joints. poses (T, 72) axis-angle, trans (T, 3) metres."""
    poses = np.asarray(poses, dtype=np.float64).reshape(len(poses), NUM_JOINTS, 3)
    return fk_np(poses, np.asarray(trans, dtype=np.float64)).astype(np.float32)


def joints_to_smpl(joints) -> tuple[np.ndarray, np.ndarray]:
    """Joints (T, 24, 3) -> (poses (T, 72) axis-angle, trans (T, 3)) through IK."""
    rot, root = ik(_t(joints))
    aa = matrix_to_axis_angle(rot)
    return aa.reshape(len(aa), -1).numpy(), root.numpy()


def zup_to_yup(x) -> np.ndarray:
    """Rotate z-up coordinates (x, y, z) to y-up (x, z, -y): -90 degrees about x."""
    x = np.asarray(x)
    return np.stack([x[..., 0], x[..., 2], -x[..., 1]], -1)


def mirror_joints(joints) -> np.ndarray:
    """Left/right mirror: swap left and right joints and negate x."""
    out = np.asarray(joints)[..., list(MIRROR), :].copy()
    out[..., 0] *= -1
    return out
