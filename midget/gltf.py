"""Dances as glTF animations (.glb): on SMPL's skeleton, or on a real avatar's own skeleton.

`save_glb(path, motion)` writes one dancer as a binary glTF 2.0 file that any glTF loader
(Blender, three.js, Godot, Unity's glTFast, Windows' 3D viewer) opens and plays:

- SMPL's skeleton (no avatar): 24 joint nodes named as SMPL's joints, at rest in the exact
  T-pose (`midget.humanoid.tpose_offsets`: the same bone lengths, arms out along +-x, legs
  down), a skinned stick figure around them (a six-sided prism a bone, rigid on the bone's
  parent joint) so there is something to see, and one animation: every joint's rotation
  relative to that T-pose and the pelvis's translation, a key a frame at the motion's rate
  (60 fps from `midget generate`), as long as the motion (the song). The joints it poses
  are the motion's joints exactly (float32).
- An avatar's skeleton (`avatar`, a `midget.avatar.Avatar`): the avatar's own file (meshes,
  materials, textures, its VRM extension; its own animations left out), its skeleton's
  nodes set to its bind pose, and one animation of its nodes: the humanoid bones' rotations
  (and the translations that change, the hips') that pose it as the preview and VMC do
  (`midget.humanoid.pose_avatar`: every bone along the dancer's, its size's root path).

Rotations are a rigged model's own (`Motion.rotations`: twist and the head's turn), else IK
of the joints. glTF is y-up and right-handed like the project: SMPL's frame goes out as it
is; an avatar's nodes keep its file's frame (a VRM 0.x faces -z there, as it did).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import torch

from midget import humanoid as hu
from midget import skeleton as sk
from midget.errors import MidgetError
from midget.motion import Motion

FLOAT, UINT16, UINT32 = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
STICK_RADIUS = 0.025            # metres: the stick figure's bones
STICK_COLOR = (1.0, 0.55, 0.15, 1.0)   # the preview's first dancer colour


class _Blob:
    """The binary chunk being built: arrays appended as buffer views with their accessors."""

    def __init__(self):
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, raw: bytes, target: int | None = None) -> int:
        self.data += b"\0" * (-len(self.data) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.data += raw
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        a = np.ascontiguousarray(array)
        component = {np.dtype("float32"): FLOAT, np.dtype("uint16"): UINT16, np.dtype("uint32"): UINT32}[a.dtype]
        acc = {"bufferView": self.view(a.tobytes(), target), "componentType": component,
               "count": int(a.shape[0]), "type": kind}
        if bounds:
            flat = a.reshape(a.shape[0], -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _quat_xyzw(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> glTF quaternions (..., 4) (x, y, z, w), each key on the
    same side as the one before it (so linear interpolation takes the short way)."""
    q = sk.matrix_to_quat(torch.as_tensor(np.asarray(m, dtype=np.float64))).numpy()      # (..., 4) wxyz
    q = np.concatenate([q[..., 1:], q[..., :1]], -1)
    for t in range(1, q.shape[0]):
        flip = (q[t] * q[t - 1]).sum(-1) < 0
        q[t][flip] *= -1
    return q


def _animation(blob: _Blob, fps: float, frames: int, channels: list) -> dict:
    """One animation: `channels` [(node, "rotation"|"translation", values (T, 4|3))]."""
    times = blob.accessor((np.arange(frames) / fps).astype(np.float32)[:, None], "SCALAR", bounds=True)
    samplers, chans = [], []
    for node, path, values in channels:
        out = blob.accessor(np.asarray(values, dtype=np.float32), "VEC4" if path == "rotation" else "VEC3")
        samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
        chans.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})
    return {"name": "dance", "samplers": samplers, "channels": chans}


def _one_dancer(motion: Motion, path: Path) -> tuple[np.ndarray, np.ndarray]:
    joints = np.asarray(motion.joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (sk.NUM_JOINTS, 3):
        raise MidgetError(f"{path}: one dancer per .glb file (joints {joints.shape})")
    if len(joints) < 1:
        raise MidgetError(f"{path}: no frames to write")
    return joints, hu.smpl_rotations(joints, motion.rotations)


def _write(path: Path, doc: dict, blob: bytes) -> None:
    """A GLB: header, JSON chunk, BIN chunk (each padded to 4 bytes)."""
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    blob = bytes(blob) + b"\0" * (-len(blob) % 4)
    out = (struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + 8 + len(blob))
           + struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob)
    try:
        path.write_bytes(out)
    except OSError as exc:
        raise MidgetError(f"{path}: cannot write ({exc.strerror})") from None


# ----------------------------------------------------------------------------- SMPL's skeleton

def stick_figure(offsets: np.ndarray, radius: float = STICK_RADIUS) -> tuple[np.ndarray, ...]:
    """A prism of six sides around each bone of a skeleton at rest (world joint positions from
    `offsets` (24, 3) with identity rotations): positions (V, 3), normals (V, 3), joint index
    (V,) (the bone's parent: rigid on it), triangles (F, 3), counter-clockwise from outside."""
    rest = sk.fk_np(np.tile(np.eye(3), (1, sk.NUM_JOINTS, 1, 1)), offsets=offsets)[0]
    pos, nrm, jnt, tri = [], [], [], []
    a = np.linspace(0.0, 2 * np.pi, 6, endpoint=False)
    for j, p in enumerate(sk.PARENTS):
        if p < 0:
            continue
        d = rest[j] - rest[p]
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            continue
        axis = d / length
        helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u)
        w = np.cross(axis, u)                                   # (u, w, axis) right-handed
        r = radius * (0.8 if j in (20, 21, 22, 23, 10, 11) else 1.0)
        ring = np.cos(a)[:, None] * u + np.sin(a)[:, None] * w  # (6, 3) outward normals
        base = len(pos) and sum(len(x) for x in pos)
        pos += [rest[p] + r * ring, rest[j] + r * ring]
        nrm += [ring, ring]
        jnt += [np.full(12, p)]
        k = np.arange(6)
        k1 = (k + 1) % 6
        tri.append(base + np.concatenate([np.stack([k, k1, k1 + 6], -1), np.stack([k, k1 + 6, k + 6], -1)]))
    return (np.concatenate(pos).astype(np.float32), np.concatenate(nrm).astype(np.float32),
            np.concatenate(jnt), np.concatenate(tri))


def _smpl_document(joints: np.ndarray, rotations: np.ndarray, fps: float) -> tuple[dict, bytes]:
    blob = _Blob()
    offsets = hu.tpose_offsets()
    local = hu.to_tpose(rotations)                                             # (T, 24, 3, 3)
    children = [[c for c, p in enumerate(sk.PARENTS) if p == j] for j in range(sk.NUM_JOINTS)]
    stand = float(-sk.fk_np(np.tile(np.eye(3), (1, sk.NUM_JOINTS, 1, 1)), offsets=offsets)[0, :, 1].min())
    nodes = []
    for j in range(sk.NUM_JOINTS):
        node = {"name": sk.JOINT_NAMES[j], "translation": (offsets[j] if j else np.array([0.0, stand, 0.0])).tolist()}
        if children[j]:
            node["children"] = [c + 2 for c in children[j]]
        nodes.append(node)
    # node 0: the figure (the scene's root: the mesh and the skeleton), node 1: the mesh, 2..25 the joints
    pos, nrm, jnt, tri = stick_figure(offsets)
    rest = sk.fk_np(np.tile(np.eye(3), (1, sk.NUM_JOINTS, 1, 1)), offsets=offsets)[0] + [0.0, stand, 0.0]
    ibm = np.broadcast_to(np.eye(4), (sk.NUM_JOINTS, 4, 4)).copy()
    ibm[:, :3, 3] = -rest                                                      # bind: the T-pose, no turn
    pos = pos + np.array([0.0, stand, 0.0], dtype=np.float32)
    weights = np.zeros((len(pos), 4), np.float32)
    weights[:, 0] = 1.0
    joints16 = np.zeros((len(pos), 4), np.uint16)
    joints16[:, 0] = jnt
    prim = {"attributes": {"POSITION": blob.accessor(pos, "VEC3", ARRAY_BUFFER, bounds=True),
                           "NORMAL": blob.accessor(nrm, "VEC3", ARRAY_BUFFER),
                           "JOINTS_0": blob.accessor(joints16, "VEC4", ARRAY_BUFFER),
                           "WEIGHTS_0": blob.accessor(weights, "VEC4", ARRAY_BUFFER)},
            "indices": blob.accessor(tri.reshape(-1).astype(np.uint32)[:, None], "SCALAR", ELEMENT_ARRAY_BUFFER),
            "material": 0}
    skin = {"joints": list(range(2, 2 + sk.NUM_JOINTS)), "skeleton": 2,
            "inverseBindMatrices": blob.accessor(np.ascontiguousarray(ibm.transpose(0, 2, 1)).reshape(-1, 16)
                                                 .astype(np.float32), "MAT4")}
    channels = [(2 + j, "rotation", _quat_xyzw(local[:, j])) for j in range(sk.NUM_JOINTS)]
    channels.append((2, "translation", joints[:, 0]))
    doc = {
        "asset": {"version": "2.0", "generator": "midget-live"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "midget_dancer", "children": [1, 2]},
                  {"name": "stick_figure", "mesh": 0, "skin": 0}] + nodes,
        "meshes": [{"name": "stick_figure", "primitives": [prim]}],
        "materials": [{"name": "dancer", "pbrMetallicRoughness": {"baseColorFactor": list(STICK_COLOR),
                                                                  "metallicFactor": 0.0, "roughnessFactor": 0.7}}],
        "skins": [skin],
        "animations": [_animation(blob, fps, len(joints), channels)],
    }
    doc["accessors"], doc["bufferViews"] = blob.accessors, blob.views
    doc["buffers"] = [{"byteLength": len(blob.data)}]
    return doc, bytes(blob.data)


# ----------------------------------------------------------------------------- an avatar's skeleton

def _decompose(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Affine (..., 4, 4) -> (translation (..., 3), rotation (..., 3, 3), scale (..., 3))."""
    lin = m[..., :3, :3]
    scale = np.linalg.norm(lin, axis=-2)                                         # column norms
    rot = lin / np.maximum(scale[..., None, :], 1e-12)
    u, _, vt = np.linalg.svd(rot)
    return m[..., :3, 3], u @ vt, scale


def avatar_node_transforms(avatar, world_bind: np.ndarray, positions: np.ndarray) -> dict:
    """Every skin joint node's local transform (..., 4, 4) in the file's frame for a posed
    avatar (`humanoid.pose_avatar`: rotations (..., B, 3, 3), positions (..., B, 3) in SMPL's
    frame), from its skinning: a joint's posed world transform is its slot's motion applied to
    its bind world transform."""
    from midget.avatar import skin_matrices  # here: the reader's module (and pygltflib) only for avatars

    f = np.eye(4)
    f[:3, :3] = avatar.facing                                                    # file -> SMPL's frame
    motion = np.linalg.inv(f) @ skin_matrices(avatar, world_bind, positions) @ f   # (..., S, 4, 4), file frame
    world = {}
    for k, node in enumerate(avatar.joint_nodes):
        world[node] = motion[..., avatar.joint_slot[k], :, :] @ avatar.joint_bind[k]
    return world


def _avatar_document(avatar, joints: np.ndarray, rotations: np.ndarray, fps: float) -> tuple[dict, bytes]:
    from midget.avatar import _Reader, load_document  # here: pygltflib only for avatars

    gltf, _ = load_document(avatar.path)
    reader = _Reader(gltf, avatar.path)
    doc = json.loads(gltf.to_json())
    blob = _Blob()
    for i, view in enumerate(doc.get("bufferViews", [])):    # the file's own data, its views repacked in order
        blob.view(reader.view(i))
        blob.views[-1].update({k: v for k, v in view.items() if k not in ("buffer", "byteOffset", "byteLength")})
    a, x = hu.pose_avatar(joints, rotations, avatar.rest)                       # (T, B, 3, 3), (T, B, 3)
    world = avatar_node_transforms(avatar, a, x)                                # node -> (T, 4, 4)
    bind = dict(zip(avatar.joint_nodes, avatar.joint_bind))                     # node -> (4, 4)
    parent = reader.parent
    nodes = doc["nodes"]
    channels = []
    for node in avatar.joint_nodes:
        p = parent.get(node)
        if p in world:
            local_t = np.linalg.inv(world[p]) @ world[node]
            local_b = np.linalg.inv(bind[p]) @ bind[node]
        else:
            up = np.linalg.inv(reader.world(p)) if p is not None else np.eye(4)
            local_t = up @ world[node]
            local_b = up @ bind[node]
        t_b, r_b, s_b = _decompose(local_b)
        n = nodes[node]
        for key in ("matrix", "translation", "rotation", "scale"):
            n.pop(key, None)
        n["translation"] = t_b.tolist()
        n["rotation"] = _quat_xyzw(r_b[None])[0].tolist()
        if np.abs(s_b - 1.0).max() > 1e-6:
            n["scale"] = s_b.tolist()
        t, r, _ = _decompose(local_t)
        if np.abs(r - r_b).max() > 1e-6:
            channels.append((node, "rotation", _quat_xyzw(r)))
        if np.abs(t - t_b).max() > 1e-6:
            channels.append((node, "translation", t))
    doc.pop("animations", None)
    doc["accessors"] = doc.get("accessors", [])
    base = len(doc["accessors"])
    blob.accessors = []                                       # the new accessors come after the file's
    anim = _animation(blob, fps, len(joints), channels)
    for s in anim["samplers"]:
        s["input"] += base
        s["output"] += base
    doc["accessors"] += blob.accessors
    doc["bufferViews"] = blob.views
    doc["buffers"] = [{"byteLength": len(blob.data)}]
    doc["animations"] = [anim]
    doc.setdefault("asset", {})["generator"] = f"midget-live (dance on {avatar.name})"
    return doc, bytes(blob.data)


def save_glb(path, motion: Motion, avatar=None) -> Path:
    """Write one dancer's motion as a .glb animation (module docstring); returns the path."""
    path = Path(path)
    joints, rotations = _one_dancer(motion, path)
    if avatar is None:
        doc, blob = _smpl_document(joints, rotations, motion.fps)
    else:
        doc, blob = _avatar_document(avatar, joints, rotations, motion.fps)
    _write(path, doc, blob)
    return path


def read_glb(path) -> tuple[dict, bytes]:
    """A .glb's JSON and BIN chunks."""
    from midget.avatar import _glb_chunks  # here: the reader's module only for reading

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MidgetError(f"{path}: cannot read ({exc.strerror})") from None
    doc, blob = _glb_chunks(data, path)
    return doc, blob or b""


_NP = {FLOAT: np.float32, UINT16: np.uint16, UINT32: np.uint32, 5121: np.uint8}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """Accessor `index` of a GLB's own binary chunk as (count, width) (strides honoured)."""
    a = doc["accessors"][index]
    v = doc["bufferViews"][a["bufferView"]]
    dtype, width = np.dtype(_NP[a["componentType"]]), _WIDTH[a["type"]]
    item = dtype.itemsize * width
    stride = v.get("byteStride") or item
    start = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    rows = [blob[start + i * stride:start + i * stride + item] for i in range(a["count"])] if stride != item \
        else [blob[start:start + item * a["count"]]]
    return np.frombuffer(b"".join(rows), dtype).reshape(a["count"], width)


def node_worlds(doc: dict, blob: bytes, key: int) -> np.ndarray:
    """Every node's world transform (N, 4, 4) at key `key` of the first animation, as a glTF
    player computes it: animated TRS where a channel targets the node, its own TRS elsewhere."""
    n = len(doc["nodes"])
    trs = []
    for node in doc["nodes"]:
        if "matrix" in node:
            m = np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
            t, r, sc = _decompose(m)
            trs.append([t, _quat_xyzw(r[None])[0], sc])
        else:
            trs.append([np.array(node.get("translation", [0.0, 0.0, 0.0])),
                        np.array(node.get("rotation", [0.0, 0.0, 0.0, 1.0])),
                        np.array(node.get("scale", [1.0, 1.0, 1.0]))])
    anim = doc["animations"][0]
    for ch in anim["channels"]:
        values = accessor(doc, blob, anim["samplers"][ch["sampler"]]["output"])
        slot = {"translation": 0, "rotation": 1, "scale": 2}[ch["target"]["path"]]
        trs[ch["target"]["node"]][slot] = values[key].astype(np.float64)
    local = np.zeros((n, 4, 4))
    for i, (t, q, sc) in enumerate(trs):
        x, y, z, w = q / np.linalg.norm(q)
        local[i, :3, :3] = sk.quat_to_matrix(torch.tensor([w, x, y, z], dtype=torch.float64)).numpy() * sc
        local[i, :3, 3] = t
        local[i, 3, 3] = 1.0
    parent = {c: i for i, node in enumerate(doc["nodes"]) for c in node.get("children", [])}
    world = np.zeros_like(local)
    done = np.zeros(n, bool)

    def solve(i):
        if not done[i]:
            world[i] = local[i] if i not in parent else solve(parent[i]) @ local[i]
            done[i] = True
        return world[i]

    for i in range(n):
        solve(i)
    return world


def load_glb(path) -> Motion:
    """A dance on SMPL's skeleton written by `save_glb`, read back: its joints at every key and
    their local rotations (relative to SMPL's rest again)."""
    path = Path(path)
    doc, blob = read_glb(path)
    names = [nd.get("name") for nd in doc.get("nodes", [])]
    if not doc.get("animations") or not all(n in names for n in sk.JOINT_NAMES):
        raise MidgetError(f"{path}: not a dance on SMPL's skeleton (a glTF animation whose nodes are "
                          "SMPL's 24 joints); an avatar's dance plays in a glTF viewer")
    idx = [names.index(n) for n in sk.JOINT_NAMES]
    times = accessor(doc, blob, doc["animations"][0]["samplers"][0]["input"])[:, 0].astype(np.float64)
    fps = float(1.0 / np.median(np.diff(times))) if len(times) > 1 else 60.0
    fps = float(round(fps)) if abs(fps - round(fps)) < 1e-3 else fps          # float32 key times
    worlds = np.stack([node_worlds(doc, blob, k)[idx] for k in range(len(times))])   # (T, 24, 4, 4)
    joints = worlds[:, :, :3, 3]
    g = worlds[:, :, :3, :3]
    local = g.copy()
    for j, p in enumerate(sk.PARENTS):
        if p >= 0:
            local[:, j] = np.swapaxes(g[:, p], -1, -2) @ g[:, j]
    c = hu.smpl_corrections()
    cp = c[[max(p, 0) for p in sk.PARENTS]]
    cp[0] = np.eye(3)
    rotations = cp @ local @ np.swapaxes(c, -1, -2)                  # T-pose relative -> SMPL rest relative
    return Motion(joints=joints.astype(np.float32), fps=fps, rotations=rotations.astype(np.float32))
