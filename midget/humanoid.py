"""Retargeting to the humanoid T-pose: the dancer's pose as rotations of a normalised humanoid.

A normalised humanoid (VRM, Unity's HumanBodyBones) takes as identity the exact T-pose: arms
straight out along +-x, legs straight down, spine and neck up, feet flat and forward. SMPL's
rest pose is a T-pose but not that one (upper arms 6-8 degrees low, clavicles 22-23 degrees
up, thighs 6.5 and shins 5.4 degrees off vertical, the neck-to-head bone 30 degrees forward,
the feet 15-19 degrees turned out), so a rotation relative to SMPL's rest, applied to a
humanoid, points its bones elsewhere than the dancer's. This module expresses a pose relative
to the exact T-pose instead, and poses a real avatar (its bind pose, `AvatarRest`) so that
each of its bones points along the dancer's.

Frame: SMPL's, right-handed, y up, the body facing +z with its left side at +x (the
avatar readers turn an avatar into it; app/vmc.py converts to Unity's frame on the way out).

Bones: the 22 humanoid bones with an SMPL joint (`BONES`, VRM names; SMPL's hand joints 22/23
have none). A `Layout` is the set a skeleton has: every required VRM bone, and any of the
optional upperChest, shoulders and toes. A bone whose layout parent is missing hangs from its
nearest present ancestor.

Aim: what "the bone points along the dancer's" means, per bone (`aims`):
- a limb or torso bone points from its joint to the next present joint of its chain
  (spine -> chest -> upperChest -> neck -> head, shoulder -> upper arm -> lower arm -> hand
  -> SMPL's hand joint, upper leg -> lower leg -> foot); with no upperChest the chest points
  to the neck, so a two-segment avatar chest follows SMPL's two upper segments;
- the hips point along the hip line (right hip to left hip: +x at the T-pose); their twist
  (the body's facing) is the pelvis's;
- a foot points along its sole: the ankle-to-toe line seen from above (+z at the T-pose). A
  foot lying flat is flat on every skeleton: SMPL's toe joint lies 31 degrees below its
  ankle line, Godette's 30 and Mannequiny's 45, so matching the ankle-to-toe bone itself
  would tilt the soles by the difference (and on a receiver that applies rotations to its
  own bind pose, put every avatar's toes into the floor);
- head and toes are leaves: their orientation is the dancer's joint's.

The T-pose world rotation of bone b is H_b = S_b G_j C_b: G_j the dancer's world rotation of
its joint, C_b the constant rest correction (exact T-pose -> SMPL's rest, the minimal rotation
taking the T-pose aim onto SMPL's rest aim: no twist), S_b the minimal rotation that takes the
result onto the aim measured from the joint positions (the identity when the joints are the
forward kinematics of the rotations and the chain is SMPL's; it makes an IK fit or a merged
chest exact). Twist about each bone is the dancer's. Local rotations are H_parent^T H_b.

A real avatar's bind pose is not the exact T-pose either (Godette's arms are 4 degrees low and
its legs splay 10 degrees). `AvatarRest` holds its bind joint positions; `bind_corrections`
gives the minimal rotations T_b taking each bind aim onto the T-pose aim, and the avatar is
posed with world rotations A_b = H_b T_b from its bind pose, so its bones point along the
dancer's whatever its bind pose and proportions; only its bone lengths are its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from midget import skeleton as sk
from midget.errors import MidgetError

# Humanoid bones with an SMPL joint, parents first (VRM names; Unity's are capitalised).
BONES = (
    "hips", "spine", "chest", "upperChest", "neck", "head",
    "leftShoulder", "leftUpperArm", "leftLowerArm", "leftHand",
    "rightShoulder", "rightUpperArm", "rightLowerArm", "rightHand",
    "leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes",
    "rightUpperLeg", "rightLowerLeg", "rightFoot", "rightToes",
)
PARENT = {
    "hips": None, "spine": "hips", "chest": "spine", "upperChest": "chest", "neck": "upperChest",
    "head": "neck", "leftShoulder": "upperChest", "leftUpperArm": "leftShoulder",
    "leftLowerArm": "leftUpperArm", "leftHand": "leftLowerArm", "rightShoulder": "upperChest",
    "rightUpperArm": "rightShoulder", "rightLowerArm": "rightUpperArm", "rightHand": "rightLowerArm",
    "leftUpperLeg": "hips", "leftLowerLeg": "leftUpperLeg", "leftFoot": "leftLowerLeg", "leftToes": "leftFoot",
    "rightUpperLeg": "hips", "rightLowerLeg": "rightUpperLeg", "rightFoot": "rightLowerLeg",
    "rightToes": "rightFoot",
}
JOINT = {  # humanoid bone -> SMPL joint index
    "hips": 0, "spine": 3, "chest": 6, "upperChest": 9, "neck": 12, "head": 15,
    "leftShoulder": 13, "leftUpperArm": 16, "leftLowerArm": 18, "leftHand": 20,
    "rightShoulder": 14, "rightUpperArm": 17, "rightLowerArm": 19, "rightHand": 21,
    "leftUpperLeg": 1, "leftLowerLeg": 4, "leftFoot": 7, "leftToes": 10,
    "rightUpperLeg": 2, "rightLowerLeg": 5, "rightFoot": 8, "rightToes": 11,
}
UNITY = {b: b[0].upper() + b[1:] for b in BONES}   # HumanBodyBones names: Hips, LeftUpperArm, ...
REQUIRED = ("hips", "spine", "chest", "neck", "head", "leftUpperArm", "leftLowerArm", "leftHand",
            "rightUpperArm", "rightLowerArm", "rightHand", "leftUpperLeg", "leftLowerLeg", "leftFoot",
            "rightUpperLeg", "rightLowerLeg", "rightFoot")
OPTIONAL = tuple(b for b in BONES if b not in REQUIRED)   # upperChest, shoulders, toes

# The chain each bone continues to (its aim's far end is the next present one), and the SMPL
# joint a chain ends at when none is present (SMPL's hand joints for the hands).
_NEXT = {"spine": ("chest", "upperChest", "neck", "head"), "chest": ("upperChest", "neck", "head"),
         "upperChest": ("neck", "head"), "neck": ("head",)}
for _side in ("left", "right"):
    _NEXT[f"{_side}Shoulder"] = (f"{_side}UpperArm",)
    _NEXT[f"{_side}UpperArm"] = (f"{_side}LowerArm",)
    _NEXT[f"{_side}LowerArm"] = (f"{_side}Hand",)
    _NEXT[f"{_side}UpperLeg"] = (f"{_side}LowerLeg",)
    _NEXT[f"{_side}LowerLeg"] = (f"{_side}Foot",)
_END = {"leftHand": 22, "rightHand": 23}

X, Y, Z = np.eye(3)
# The aim of each bone at the exact T-pose (SMPL's frame: facing +z, left at +x).
TPOSE_AIM = {"hips": X, "spine": Y, "chest": Y, "upperChest": Y, "neck": Y,
             "leftShoulder": X, "leftUpperArm": X, "leftLowerArm": X, "leftHand": X,
             "rightShoulder": -X, "rightUpperArm": -X, "rightLowerArm": -X, "rightHand": -X,
             "leftUpperLeg": -Y, "leftLowerLeg": -Y, "rightUpperLeg": -Y, "rightLowerLeg": -Y,
             "leftFoot": Z, "rightFoot": Z}
FEET = ("leftFoot", "rightFoot")
LEAVES = ("head", "leftToes", "rightToes")

SMPL_REST = sk.rest_pose()                                   # (24, 3), pelvis at the origin
SMPL_LEG = float(SMPL_REST[0, 1] - SMPL_REST[[10, 11], 1].min())   # pelvis above the toe joints: 0.956 m


# ----------------------------------------------------------------------------- layouts

@dataclass(frozen=True)
class Layout:
    """The humanoid bones a skeleton has (`BONES` order); the required ones always."""

    bones: tuple[str, ...] = BONES

    def __post_init__(self):
        unknown = [b for b in self.bones if b not in BONES]
        if unknown:
            raise MidgetError(f"humanoid bones: unknown name {unknown[0]!r} (known: {', '.join(BONES)})")
        missing = [b for b in REQUIRED if b not in self.bones]
        if missing:
            raise MidgetError(f"humanoid bones: missing required {', '.join(missing)}")
        object.__setattr__(self, "bones", tuple(b for b in BONES if b in self.bones))

    def index(self, bone: str) -> int:
        return self.bones.index(bone)

    @cached_property
    def parents(self) -> tuple[int, ...]:
        """Index of each bone's nearest present ancestor (-1 for the hips)."""
        out = []
        for b in self.bones:
            p = PARENT[b]
            while p is not None and p not in self.bones:
                p = PARENT[p]
            out.append(-1 if p is None else self.bones.index(p))
        return tuple(out)

    @cached_property
    def joints(self) -> tuple[int, ...]:
        """The SMPL joint of each bone."""
        return tuple(JOINT[b] for b in self.bones)

    @cached_property
    def line_aims(self) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """(bone indices, from joints, to joints) of the bones whose aim is a line between two
        joints (all but the feet and the leaves)."""
        rows = [(i, *self.aim_joints(b)) for i, b in enumerate(self.bones) if self.aim_joints(b) is not None]
        return tuple(tuple(r[k] for r in rows) for k in range(3))

    def tip(self, bone: str) -> str | None:
        """The next present bone of `bone`'s chain (None at a chain's end)."""
        return next((n for n in _NEXT.get(bone, ()) if n in self.bones), None)

    def aim_joints(self, bone: str) -> tuple[int, int] | None:
        """(from, to) SMPL joints of a bone whose aim is a line between two joints; None for
        a foot (its sole) and the leaves."""
        if bone == "hips":
            return JOINT["rightUpperLeg"], JOINT["leftUpperLeg"]
        if bone in FEET or bone in LEAVES:
            return None
        tip = self.tip(bone)
        return JOINT[bone], (JOINT[tip] if tip is not None else _END[bone])


FULL = Layout(BONES)
# What VMC sends when the receiver's avatar is unknown: no upperChest (most avatars have none,
# Godette and Mannequiny included, and a receiver drops a bone its avatar lacks: an upper chest's
# turn would be lost for everything above it, so the chest carries it). Shoulders and toes are
# sent (most avatars have them, VRoid's too): a receiver without shoulders turns its upper arms
# from its chest, off by the clavicles' turn; giving its avatar (--avatar) takes its own bones.
VMC_DEFAULT = Layout(tuple(b for b in BONES if b != "upperChest"))


# ----------------------------------------------------------------------------- rotation helpers

def _flat(v: np.ndarray) -> np.ndarray:
    """Unit horizontal part (..., 3) of directions v (y dropped)."""
    return sk.unit_np(v * np.array([1.0, 0.0, 1.0]))


def world_rotations(rotations: np.ndarray, parents=sk.PARENTS) -> np.ndarray:
    """Local rotations (..., J, 3, 3) -> world rotations (..., J, 3, 3) down the tree."""
    rot = np.asarray(rotations, dtype=np.float64)
    out = np.empty_like(rot)
    for j, p in enumerate(parents):
        out[..., j, :, :] = rot[..., j, :, :] if p < 0 else out[..., p, :, :] @ rot[..., j, :, :]
    return out


def smpl_rotations(joints: np.ndarray, rotations: np.ndarray | None = None) -> np.ndarray:
    """The local rotations (..., 24, 3, 3) of a pose: a rigged model's own, else IK of the joints
    (midget.skeleton.ik: no twist, a leaf takes its parent's orientation)."""
    if rotations is not None:
        rot = np.asarray(rotations, dtype=np.float64)
        if rot.shape[-3:] != (sk.NUM_JOINTS, 3, 3) or rot.shape[:-3] != np.shape(joints)[:-2]:
            raise MidgetError(f"pose rotations have shape {rot.shape}, expected "
                              f"{np.shape(joints)[:-2] + (sk.NUM_JOINTS, 3, 3)}")
        return rot
    return sk.ik_np(np.asarray(joints, dtype=np.float64))[0]


# ----------------------------------------------------------------------------- rest corrections

@lru_cache(maxsize=32)
def rest_corrections(layout: Layout = FULL) -> np.ndarray:
    """C (B, 3, 3): the minimal rotation taking each bone's T-pose aim onto its aim in SMPL's
    rest pose (a foot: its sole line, a turn about y; a leaf: the identity). Read-only."""
    out = np.broadcast_to(np.eye(3), (len(layout.bones), 3, 3)).copy()
    for i, b in enumerate(layout.bones):
        if b in FEET:
            toe = JOINT[b.replace("Foot", "Toes")]
            out[i] = sk.swing_np(TPOSE_AIM[b], _flat(SMPL_REST[toe] - SMPL_REST[JOINT[b]]))
        elif (aim := layout.aim_joints(b)) is not None:
            out[i] = sk.swing_np(TPOSE_AIM[b], SMPL_REST[aim[1]] - SMPL_REST[aim[0]])
    out.flags.writeable = False
    return out


def smpl_corrections() -> np.ndarray:
    """C (24, 3, 3) for every SMPL joint: the full layout's, the identity for the hand joints."""
    out = np.broadcast_to(np.eye(3), (sk.NUM_JOINTS, 3, 3)).copy()
    out[list(FULL.joints)] = rest_corrections(FULL)
    return out


def tpose_offsets() -> np.ndarray:
    """The SMPL skeleton's rest offsets (24, 3) in its exact T-pose: C_parent^T o_j (a chain
    bone's child lies along its T-pose aim, at SMPL's bone length)."""
    c = smpl_corrections()
    out = sk.OFFSETS.copy()
    for j, p in enumerate(sk.PARENTS):
        if p >= 0:
            out[j] = c[p].T @ sk.OFFSETS[j]
    return out


def to_tpose(rotations: np.ndarray) -> np.ndarray:
    """SMPL local rotations (..., 24, 3, 3) relative to SMPL's rest -> the same pose's local
    rotations relative to its exact T-pose, C_parent^T R_j C_j (the root R_0 C_0): with
    `tpose_offsets` their forward kinematics are the same joints."""
    rot = np.asarray(rotations, dtype=np.float64)
    c = smpl_corrections()
    cp = c[[max(p, 0) for p in sk.PARENTS]]
    cp[0] = np.eye(3)
    return np.swapaxes(cp, -1, -2) @ rot @ c


def layout_offsets(layout: Layout = FULL) -> np.ndarray:
    """(B, 3) each bone's offset from its layout parent in the exact T-pose with SMPL's bone
    lengths (the hips: their rest position, the origin)."""
    c = rest_corrections(layout)
    out = np.zeros((len(layout.bones), 3))
    for i, (j, p) in enumerate(zip(layout.joints, layout.parents)):
        if p >= 0:
            out[i] = c[p].T @ (SMPL_REST[j] - SMPL_REST[layout.joints[p]])
    return out


# ----------------------------------------------------------------------------- the pose

def humanoid_world(joints: np.ndarray, rotations: np.ndarray | None = None,
                   layout: Layout = FULL) -> np.ndarray:
    """H (..., B, 3, 3): each bone's world rotation relative to the exact T-pose, for joints
    (..., 24, 3) and, from a rigged model, their local rotations (..., 24, 3, 3) (else IK)."""
    joints = np.asarray(joints, dtype=np.float64)
    g = world_rotations(smpl_rotations(joints, rotations))                     # (..., 24, 3, 3)
    h = g[..., list(layout.joints), :, :] @ rest_corrections(layout)           # (..., B, 3, 3)
    idx, a, b = (list(v) for v in layout.line_aims)
    want = joints[..., b, :] - joints[..., a, :]                               # (..., K, 3)
    aim = np.stack([TPOSE_AIM[layout.bones[i]] for i in idx])                  # (K, 3)
    have = sk.apply_np(h[..., idx, :, :], np.broadcast_to(aim, want.shape))     # (..., K, 3)
    h[..., idx, :, :] = sk.swing_np(have, want) @ h[..., idx, :, :]
    return h


def local_rotations(world: np.ndarray, layout: Layout = FULL) -> np.ndarray:
    """World rotations (..., B, 3, 3) -> local (..., B, 3, 3), each relative to its layout
    parent (the hips': their world rotation)."""
    out = np.array(world, dtype=np.float64)
    for i, p in enumerate(layout.parents):
        if p >= 0:
            out[..., i, :, :] = np.swapaxes(world[..., p, :, :], -1, -2) @ world[..., i, :, :]
    return out


def tpose_rotations(joints: np.ndarray, rotations: np.ndarray | None = None,
                    layout: Layout = FULL) -> np.ndarray:
    """The local rotations (..., B, 3, 3) a normalised humanoid with `layout`'s bones takes to
    point each bone along the dancer's (what VMC sends)."""
    return local_rotations(humanoid_world(joints, rotations, layout), layout)


def aims(joints: np.ndarray, world: np.ndarray, layout: Layout = FULL) -> np.ndarray:
    """The dancer's aim of each bone (..., B, 3), unit (zero for the leaves): the line between
    two joints, or for a foot its sole line (its T-pose aim turned by its world rotation)."""
    joints = np.asarray(joints, dtype=np.float64)
    out = np.zeros(joints.shape[:-2] + (len(layout.bones), 3))
    for i, b in enumerate(layout.bones):
        if b in FEET:
            out[..., i, :] = sk.apply_np(world[..., i, :, :], np.broadcast_to(TPOSE_AIM[b], out[..., i, :].shape))
        elif (aim := layout.aim_joints(b)) is not None:
            out[..., i, :] = sk.unit_np(joints[..., aim[1], :] - joints[..., aim[0], :])
    return out


# ----------------------------------------------------------------------------- a real avatar's bind pose

@dataclass(frozen=True)
class AvatarRest:
    """A real avatar's humanoid skeleton in its bind pose, in SMPL's frame (facing +z, left at
    +x), metres: the layout of its bones, their bind positions (B, 3), the floor it stands on
    (the lowest point of its mesh at bind), where its file maps them the middle fingers' first
    joints (the hands' aims), and its leg length as posed in SMPL's rest (`leg`)."""

    layout: Layout
    positions: np.ndarray                       # (B, 3) bind joint positions
    floor: float = 0.0                          # y of the soles at bind
    hand_tips: dict = field(default_factory=dict)   # "leftHand"/"rightHand" -> (3,) finger root
    name: str = "avatar"
    leg: float | None = None                    # the hips above the soles when it stands in SMPL's rest

    def __post_init__(self):
        p = np.asarray(self.positions, dtype=np.float64)
        if p.shape != (len(self.layout.bones), 3) or not np.isfinite(p).all():
            raise MidgetError(f"{self.name}: bind positions have shape {p.shape}, expected "
                              f"({len(self.layout.bones)}, 3), finite")
        object.__setattr__(self, "positions", p)

    def position(self, bone: str) -> np.ndarray:
        return self.positions[self.layout.index(bone)]

    @property
    def leg_length(self) -> float:
        """The hips' height above the soles when the avatar stands as SMPL's rest pose (`leg`,
        measured on its mesh by the reader), else at bind: what its hips positions scale by."""
        return float(self.leg) if self.leg is not None else float(self.position("hips")[1] - self.floor)

    @property
    def scale(self) -> float:
        """The avatar's leg length over SMPL's (its hips above its soles, SMPL's pelvis above
        its toe joints): a dancer's root path and hips height are scaled by it, so a planted
        foot stays planted and on the floor on an avatar of any size."""
        return self.leg_length / SMPL_LEG

    def offsets(self) -> np.ndarray:
        """(B, 3) each bone's bind offset from its layout parent (the hips': their position
        above the floor point under them)."""
        return self._offsets.copy()

    @cached_property
    def _offsets(self) -> np.ndarray:
        out = np.zeros_like(self.positions)
        for i, p in enumerate(self.layout.parents):
            out[i] = (self.positions[i] - self.positions[p] if p >= 0
                      else self.positions[i] - [self.positions[i, 0], self.floor, self.positions[i, 2]])
        return out

    def bind_aim(self, bone: str) -> np.ndarray | None:
        """The bind pose's aim of `bone` (unit), as `Layout.aim_joints` defines it on the
        avatar's own joints; None where it has none (a leaf, a foot without toes, a zero
        length segment, a hand without a mapped middle finger)."""
        lay = self.layout
        if bone == "hips":
            v = self.position("leftUpperLeg") - self.position("rightUpperLeg")
        elif bone in FEET:
            toes = bone.replace("Foot", "Toes")
            if toes not in lay.bones:
                return None
            v = _flat(self.position(toes) - self.position(bone))
        elif bone in LEAVES:
            return None
        elif bone in _END:
            if bone not in self.hand_tips:
                return None
            v = np.asarray(self.hand_tips[bone], dtype=np.float64) - self.position(bone)
        else:
            v = self.position(lay.tip(bone)) - self.position(bone)
        n = float(np.linalg.norm(v))
        return v / n if n > 1e-6 else None


def bind_corrections(rest: AvatarRest) -> np.ndarray:
    """T (B, 3, 3): the minimal rotation taking each of the avatar's bind aims onto the T-pose
    aim (the identity for a bone without a bind aim; a hand without fingers takes its lower
    arm's: a hand in line with its forearm). Read-only, computed once per rest."""
    if "_bind" not in rest.__dict__:
        t = _bind_corrections(rest)
        t.flags.writeable = False
        rest.__dict__["_bind"] = t
    return rest.__dict__["_bind"]


def _bind_corrections(rest: AvatarRest) -> np.ndarray:
    lay = rest.layout
    out = np.broadcast_to(np.eye(3), (len(lay.bones), 3, 3)).copy()
    for i, b in enumerate(lay.bones):
        aim = rest.bind_aim(b)
        if aim is not None:
            out[i] = sk.swing_np(aim, TPOSE_AIM[b])
        elif b in _END:
            out[i] = out[lay.index(b.replace("Hand", "LowerArm"))]
    return out


def avatar_world(world: np.ndarray, rest: AvatarRest) -> np.ndarray:
    """The avatar's world rotations A = H T (..., B, 3, 3), relative to its bind pose, from the
    dancer's T-pose world rotations H (`humanoid_world` with the avatar's layout)."""
    return world @ bind_corrections(rest)


def avatar_positions(world_bind: np.ndarray, rest: AvatarRest, hips: np.ndarray) -> np.ndarray:
    """The avatar's joint positions (..., B, 3): the hips at `hips` (..., 3), every other bone
    its bind offset from its parent turned by the parent's rotation `world_bind` (A)."""
    off = rest._offsets
    out = np.zeros(world_bind.shape[:-2] + (3,))
    for i, p in enumerate(rest.layout.parents):
        out[..., i, :] = hips if p < 0 else out[..., p, :] + sk.apply_np(world_bind[..., p, :, :], off[i])
    return out


def avatar_hips(pelvis: np.ndarray, rest: AvatarRest, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Where the avatar's hips go (..., 3) for the dancer's pelvis positions (..., 3) standing on
    y = 0: scaled by `rest.scale` about `origin` (a point on the floor), so the avatar's soles
    stand on y = 0 where the dancer's toes do."""
    origin = np.asarray(origin, dtype=np.float64)
    return origin + rest.scale * (np.asarray(pelvis, dtype=np.float64) - origin)


def pose_avatar(joints: np.ndarray, rotations: np.ndarray | None, rest: AvatarRest,
                origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The avatar posed as the dancer: (world rotations relative to its bind pose (..., B, 3, 3),
    joint positions (..., B, 3)), for joints (..., 24, 3) standing on y = 0 and, from a
    rigged model, their local rotations."""
    a = avatar_world(humanoid_world(joints, rotations, rest.layout), rest)
    return a, avatar_positions(a, rest, avatar_hips(np.asarray(joints)[..., 0, :], rest, origin))


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (...,) in degrees between directions a and b (..., 3)."""
    cos = sk.dot_np(sk.unit_np(a), sk.unit_np(b))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
