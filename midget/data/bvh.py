"""BVH motion files: a general reader and writer, SMPL export, and retargeting to SMPL-24.

Reading accepts any hierarchy, any channel order (Euler channels apply in the
order listed: ``Zrotation Xrotation Yrotation`` means R = Rz @ Rx @ Ry), End Sites,
position channels on any joint, and centimetres or metres (``unit="auto"`` takes
a rest skeleton taller than 10 units as centimetres). Writing a `BVH` back prints
every channel value with full float64 precision, so read -> write -> read is exact.

`from_smpl` builds a BVH of the SMPL skeleton from local rotations (IK gives them
when only positions exist); `retarget_to_smpl` maps another skeleton (CMU/Daz names
built in, or a table given by the caller) onto SMPL-24 joint positions with SMPL
bone lengths.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from midget import humanoid as hu
from midget import skeleton as sk
from midget.errors import MidgetError
from midget.motion import resample

_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class BVH:
    names: list[str]
    parents: list[int]
    offsets: np.ndarray                  # (J, 3) rest offsets, metres after unit conversion
    channels: list[list[str]]            # per joint, e.g. ["Xposition", ..., "Zrotation", ...]
    frame_time: float
    motion: np.ndarray                   # (F, C) channel values as in the file (translations scaled)
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)  # joint -> End Site offset

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def frames(self) -> int:
        return len(self.motion)

    def _columns(self):
        """(joint, channel name, column) for every channel, in file order."""
        col = 0
        for j, chans in enumerate(self.channels):
            for c in chans:
                yield j, c, col
                col += 1

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) local rotation matrices from the Euler channels."""
        f, n = self.frames, len(self.names)
        rot = np.broadcast_to(np.eye(3), (f, n, 3, 3)).copy()
        for j, c, col in self._columns():
            if c.endswith("rotation"):
                rot[:, j] = rot[:, j] @ _axis_rotation(_AXES[c[0].upper()], np.radians(self.motion[:, col]))
        return rot

    def local_offsets(self) -> np.ndarray:
        """(F, J, 3) per-frame joint offsets: the rest offset, or position channels where present."""
        off = np.broadcast_to(self.offsets, (self.frames, *self.offsets.shape)).copy()
        for j, c, col in self._columns():
            if c.endswith("position"):
                if j == 0:
                    continue  # root translation is separate
                off[:, j, _AXES[c[0].upper()]] = self.motion[:, col]
        return off

    def root_translation(self) -> np.ndarray:
        """(F, 3) root position: the root's position channels (or its offset)."""
        t = np.broadcast_to(self.offsets[0], (self.frames, 3)).copy()
        for j, c, col in self._columns():
            if j == 0 and c.endswith("position"):
                t[:, _AXES[c[0].upper()]] = self.motion[:, col]
        return t

    def joints(self) -> np.ndarray:
        """(F, J, 3) world joint positions through FK."""
        rot = torch.as_tensor(self.local_rotations())
        off = torch.as_tensor(self.local_offsets())
        off[:, 0] = 0.0
        root = torch.as_tensor(self.root_translation())
        return sk.fk(rot, root, offsets=off, parents=tuple(self.parents)).numpy()

    def index(self, name: str) -> int:
        return self.names.index(name)


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations about a coordinate axis by angle (radians, (F,))."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((len(angle), 3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1
    r[:, i, i], r[:, i, k], r[:, k, i], r[:, k, k] = c, -s, s, c
    return r


# ----------------------------------------------------------------------------- reading

def read_bvh(path, unit: str = "auto") -> BVH:
    """Read a BVH file. unit: "auto", "m" or "cm"."""
    path = Path(path)
    if not path.is_file():
        raise MidgetError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise MidgetError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        bvh = _parse(text)
    except (ValueError, IndexError) as exc:
        raise MidgetError(f"{path}: not a valid BVH file ({exc})") from None
    if unit not in ("auto", "m", "cm"):
        raise MidgetError(f"unit must be auto, m or cm, got {unit!r}")
    if unit == "cm" or (unit == "auto" and _rest_height(bvh) > 10.0):
        _scale_translations(bvh, 0.01)
    return bvh


def _parse(text: str) -> BVH:
    tokens = text.split()
    if not tokens or tokens[0] != "HIERARCHY":
        raise ValueError("does not start with HIERARCHY")
    pos = 1
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack: list[int] = []
    pending_end = False
    while tokens[pos] != "MOTION":
        tok = tokens[pos]
        if tok in ("ROOT", "JOINT"):
            if tok == "ROOT" and names:
                raise ValueError("more than one ROOT")
            names.append(tokens[pos + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            pos += 2
        elif tok == "End":
            if tokens[pos + 1] != "Site":
                raise ValueError(f"expected 'End Site', got 'End {tokens[pos + 1]}'")
            pending_end = True
            pos += 2
        elif tok == "{":
            stack.append(-2 if pending_end else len(names) - 1)  # -2 marks an End Site block
            pos += 1
        elif tok == "}":
            stack.pop()
            pending_end = False
            pos += 1
        elif tok == "OFFSET":
            vec = np.array([float(v) for v in tokens[pos + 1:pos + 4]])
            if pending_end:
                end_sites[[s for s in stack if s >= 0][-1]] = vec
            else:
                offsets[-1] = vec
            pos += 4
        elif tok == "CHANNELS":
            n = int(tokens[pos + 1])
            chans = tokens[pos + 2:pos + 2 + n]
            for c in chans:
                if c[0].upper() not in _AXES or not c.endswith(("rotation", "position")):
                    raise ValueError(f"unknown channel {c!r}")
            channels[-1] = chans
            pos += 2 + n
        else:
            raise ValueError(f"unexpected token {tok!r}")
    if not names:
        raise ValueError("no joints")
    if stack:
        raise ValueError("unbalanced braces")
    if tokens[pos + 1] != "Frames:" or tokens[pos + 3:pos + 5] != ["Frame", "Time:"]:
        raise ValueError("MOTION header must be 'Frames: N' and 'Frame Time: T'")
    n_frames = int(tokens[pos + 2])
    frame_time = float(tokens[pos + 5])
    if frame_time <= 0:
        raise ValueError(f"frame time must be positive, got {frame_time}")
    values = np.array(tokens[pos + 6:], dtype=np.float64)
    n_chan = sum(len(c) for c in channels)
    if n_frames == 0 or len(values) != n_frames * n_chan:
        raise ValueError(f"expected {n_frames} frames of {n_chan} values, found {len(values)} values")
    return BVH(names=names, parents=parents, offsets=np.array(offsets), channels=channels,
               frame_time=frame_time, motion=values.reshape(n_frames, n_chan), end_sites=end_sites)


def _rest_height(bvh: BVH) -> float:
    rest = sk.fk(torch.eye(3, dtype=torch.float64).expand(1, len(bvh.names), 3, 3),
                 offsets=torch.as_tensor(bvh.offsets), parents=tuple(bvh.parents))[0].numpy()
    return float(np.ptp(rest, axis=0).max())


def _scale_translations(bvh: BVH, s: float) -> None:
    bvh.offsets = bvh.offsets * s
    bvh.end_sites = {k: v * s for k, v in bvh.end_sites.items()}
    for j, c, col in bvh._columns():
        if c.endswith("position"):
            bvh.motion[:, col] *= s


# ----------------------------------------------------------------------------- writing

def write_bvh(path, bvh: BVH) -> None:
    """Write a BVH (full float64 precision, so reading it back is exact)."""
    children = [[c for c, p in enumerate(bvh.parents) if p == j] for j in range(len(bvh.names))]
    lines = ["HIERARCHY"]
    order: list[int] = []  # joints in file (depth-first) order: motion columns follow it

    def vec(v) -> str:
        return " ".join(repr(float(x)) for x in v)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        order.append(j)
        lines.append(f"{ind}{'ROOT' if bvh.parents[j] < 0 else 'JOINT'} {bvh.names[j]}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {vec(bvh.offsets[j])}")
        if bvh.channels[j]:
            lines.append(f"{ind}\tCHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in bvh.end_sites:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {vec(bvh.end_sites[j])}", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit(0, 0)
    cols: dict[int, list[int]] = {}
    for j, _, col in bvh._columns():
        cols.setdefault(j, []).append(col)
    motion = bvh.motion[:, [c for j in order for c in cols.get(j, [])]]
    lines.extend(["MOTION", f"Frames: {bvh.frames}", f"Frame Time: {bvh.frame_time!r}"])
    lines.extend(" ".join(repr(float(x)) for x in row) for row in motion)
    path = Path(path)
    try:
        path.write_text("\n".join(lines) + "\n")
    except OSError as exc:
        raise MidgetError(f"{path}: cannot write ({exc.strerror})") from None


def matrix_to_euler(m: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """(..., 3, 3) -> (..., 3) degrees, with m = R_order[0] @ R_order[1] @ R_order[2]."""
    if order != "ZYX":
        raise ValueError("only ZYX is written")
    # m = Rz(a) Ry(b) Rx(c): m[2,0] = -sin b
    b = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    a = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    c = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    lock = np.abs(m[..., 2, 0]) > 1 - 1e-12  # gimbal lock: put all of the z/x freedom in a
    a = np.where(lock, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), a)
    c = np.where(lock, 0.0, c)
    return np.degrees(np.stack([a, b, c], -1))


SMPL_BVH_NAMES = sk.JOINT_NAMES
_LEAF_END = 0.05  # metres: End Site length after SMPL's leaf joints (feet, head, hands)


def from_smpl(rotations, root_translation, fps: float = 60.0, tpose: bool = False) -> BVH:
    """A BVH of the SMPL-24 skeleton. rotations (F, 24, 3, 3) local or (F, 24, 3) axis-angle.
    With `tpose` the skeleton's rest (its OFFSETs) is its exact humanoid T-pose (arms out
    along +-x, legs straight down; midget/humanoid.py) and the rotations are relative to it,
    for rigs whose rest is a T-pose; the joints are the same."""
    rot = np.asarray(rotations, dtype=np.float64)
    if rot.shape[-2:] != (3, 3):
        rot = sk.axis_angle_to_matrix(torch.as_tensor(rot)).numpy()
    offsets = sk.OFFSETS.copy()
    if tpose:
        rot, offsets = hu.to_tpose(rot), hu.tpose_offsets()
    root = np.asarray(root_translation, dtype=np.float64)
    euler = matrix_to_euler(rot)  # (F, 24, 3) as Z, Y, X
    motion = np.concatenate([root, euler.reshape(len(euler), -1)], axis=1)
    channels = [["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]]
    channels += [["Zrotation", "Yrotation", "Xrotation"] for _ in range(23)]
    ends = {j: offsets[j] / np.linalg.norm(offsets[j]) * _LEAF_END
            for j in range(24) if not sk.CHILDREN[j]}
    return BVH(names=list(SMPL_BVH_NAMES), parents=list(sk.PARENTS), offsets=offsets,
               channels=channels, frame_time=1.0 / fps, motion=motion, end_sites=ends)


def joints_to_bvh(joints, fps: float = 60.0, tpose: bool = False) -> BVH:
    """SMPL-24 joint positions (F, 24, 3) -> BVH through IK (minimal twist)."""
    rot, root = sk.ik_np(np.asarray(joints, dtype=np.float64))
    return from_smpl(rot, root, fps, tpose)


def smpl_joints(bvh: BVH) -> np.ndarray:
    """Joint positions (F, 24, 3) float32 in SMPL order of a BVH whose joints are the
    SMPL-24 joints by name (as `from_smpl` writes them; files list joints depth-first)."""
    if sorted(bvh.names) != sorted(sk.JOINT_NAMES):
        raise MidgetError("BVH joints are not the SMPL-24 names; use retarget_to_smpl")
    order = [bvh.index(n) for n in sk.JOINT_NAMES]
    if [order.index(p) if p >= 0 else -1 for p in (bvh.parents[i] for i in order)] != list(sk.PARENTS):
        raise MidgetError("BVH has the SMPL-24 joint names but not the SMPL hierarchy")
    return bvh.joints()[:, order].astype(np.float32)


def is_smpl(bvh: BVH) -> bool:
    return sorted(bvh.names) == sorted(sk.JOINT_NAMES)


# ----------------------------------------------------------------------------- retargeting

# SMPL joint -> source joint name (or a tuple: the mean of those joints, or "NAME:end" for
# a joint's End Site) for the CMU/Daz skeleton of the CMU BVH conversions.
CMU_DAZ = {
    "pelvis": "hip", "left_hip": "lThigh", "right_hip": "rThigh", "spine1": "abdomen",
    "left_knee": "lShin", "right_knee": "rShin", "spine2": ("abdomen", "chest"),
    "left_ankle": "lFoot", "right_ankle": "rFoot", "spine3": "chest",
    "left_foot": "lFoot:end", "right_foot": "rFoot:end", "neck": "neck",
    "left_collar": "lCollar", "right_collar": "rCollar", "head": "head",
    "left_shoulder": "lShldr", "right_shoulder": "rShldr", "left_elbow": "lForeArm",
    "right_elbow": "rForeArm", "left_wrist": "lHand", "right_wrist": "rHand",
    "left_hand": "lMid1", "right_hand": "rMid1",
}


def _source_positions(bvh: BVH, table: dict) -> np.ndarray:
    pos = bvh.joints()  # (F, J, 3)
    rot = None
    out = np.zeros((bvh.frames, 24, 3))
    for k, jname in enumerate(sk.JOINT_NAMES):
        src = table[jname]
        try:
            if isinstance(src, tuple):
                out[:, k] = np.mean([pos[:, bvh.index(s)] for s in src], axis=0)
            elif src.endswith(":end"):
                j = bvh.index(src[:-4])
                if j not in bvh.end_sites:
                    raise MidgetError(f"BVH joint {src[:-4]!r} has no End Site")
                if rot is None:
                    rot = _world_rotations(bvh)
                out[:, k] = pos[:, j] + rot[:, j] @ bvh.end_sites[j]
            else:
                out[:, k] = pos[:, bvh.index(src)]
        except ValueError:
            raise MidgetError(f"BVH has no joint {src!r} (needed for SMPL {jname})") from None
    return out


def _world_rotations(bvh: BVH) -> np.ndarray:
    local = bvh.local_rotations()
    world = np.empty_like(local)
    for j, p in enumerate(bvh.parents):
        world[:, j] = local[:, j] if p < 0 else world[:, p] @ local[:, j]
    return world


def retarget_to_smpl(bvh: BVH, table: dict | None = None, fps: float | None = 60.0,
                     floor: bool = True) -> np.ndarray:
    """Map a BVH skeleton onto SMPL-24 joints (F', 24, 3) float32 with SMPL bone lengths.

    Each SMPL joint takes the position of a named source joint (the table; CMU/Daz by
    default); IK turns those positions into SMPL local rotations (bone directions
    kept), and FK with SMPL's rest offsets gives joints with exact SMPL bone lengths.
    The root keeps the source pelvis trajectory; with `floor`, the clip is shifted so
    its lowest joint over all frames sits on y = 0. `fps` resamples (None keeps the
    source rate); source positions are resampled before IK.
    """
    src = _source_positions(bvh, table or CMU_DAZ)
    if fps is not None and fps != bvh.fps:
        src = resample(src, bvh.fps, fps)  # before IK, so FK restores exact bone lengths
    rot, root = sk.ik_np(src)
    joints = sk.fk_np(rot, root)
    if floor:
        joints[..., 1] -= joints[..., 1].min()
    return joints.astype(np.float32)
