"""Humanoid avatars from glTF files (.vrm, .glb, .gltf): skeleton, skinned mesh, materials.

`load_avatar(path)` reads a file with pygltflib (a .vrm is a .glb with a VRM extension) and
returns an `Avatar`: its humanoid bind pose as a `midget.humanoid.AvatarRest`, its skinned
triangle meshes, its materials (base colour, the base colour texture decoded to RGBA) and what
the glTF export needs to animate its own nodes. Everything is turned into SMPL's frame (y up,
facing +z, its left side at +x) and metres, so an avatar stands where a dancer stands.

Bind pose: from the skin's inverse bind matrices (a joint's bind world transform is their
inverse), not from the nodes' stored transforms, which may hold another pose (Mannequiny's
do). The humanoid bone map: VRM 0.x (`extensions.VRM.humanoid.humanBones`) or VRM 1.0
(`extensions.VRMC_vrm.humanoid.humanBones`); for a plain glTF, a JSON file {"hips": "node
name", ...} (`bone_map`), else the first built-in naming (`NAMINGS`: Unreal-style, Mixamo,
Unity's own names) under which all the required bones are found.

Facing: VRM 0.x files face -z, VRM 1.0 and most glTF files +z; the avatar is turned about y
so that its left upper leg lies at +x (and its toes, where it has them, must then point to +z;
a file whose left and right are swapped is refused).

Skinning: every skin joint follows its nearest humanoid ancestor (a twist bone, a finger or a
hair joint moves rigidly with the humanoid bone it hangs from; one above the hips, such as an
armature root, follows the body's travel on the floor without turning), so a vertex's four
joint weights become weights of at most four "slots": slot 0 for the root, slot i + 1 for
humanoid bone i of the layout. A posed avatar's slot matrices are `skin_matrices`.

Errors are one line naming the file: not glTF, no skinned mesh, no humanoid map and no bone
map, the missing bones named.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from midget import humanoid as hu
from midget.errors import MidgetError

SUFFIXES = (".vrm", ".glb", ".gltf")
TRIANGLES = 4

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


def _names(side: str, sep: str) -> dict:
    """Unreal-style names of one side: thigh.l / thigh_l."""
    s = f"{sep}{side}"
    return {"Shoulder": f"clavicle{s}", "UpperArm": f"upperarm{s}", "LowerArm": f"lowerarm{s}",
            "Hand": f"hand{s}", "UpperLeg": f"thigh{s}", "LowerLeg": f"calf{s}", "Foot": f"foot{s}",
            "Toes": f"ball{s}", "MiddleProximal": f"middle_01{s}"}


def _unreal(sep: str) -> dict:
    out = {"hips": "pelvis", "spine": "spine_01", "chest": "spine_02", "upperChest": "spine_03",
           "neck": "neck_01", "head": "head"}
    for side, letter in (("left", "l"), ("right", "r")):
        out.update({f"{side}{k}": v for k, v in _names(letter, sep).items()})
    return out


def _mixamo() -> dict:
    out = {"hips": "mixamorig:Hips", "spine": "mixamorig:Spine", "chest": "mixamorig:Spine1",
           "upperChest": "mixamorig:Spine2", "neck": "mixamorig:Neck", "head": "mixamorig:Head"}
    for side, s in (("left", "Left"), ("right", "Right")):
        out.update({f"{side}Shoulder": f"mixamorig:{s}Shoulder", f"{side}UpperArm": f"mixamorig:{s}Arm",
                    f"{side}LowerArm": f"mixamorig:{s}ForeArm", f"{side}Hand": f"mixamorig:{s}Hand",
                    f"{side}UpperLeg": f"mixamorig:{s}UpLeg", f"{side}LowerLeg": f"mixamorig:{s}Leg",
                    f"{side}Foot": f"mixamorig:{s}Foot", f"{side}Toes": f"mixamorig:{s}ToeBase",
                    f"{side}MiddleProximal": f"mixamorig:{s}HandMiddle1"})
    return out


# Built-in humanoid maps for plain glTF files, tried in order (node names compared without case).
NAMINGS = {
    "unreal (thigh.l)": _unreal("."),
    "unreal (thigh_l)": _unreal("_"),
    "mixamo": _mixamo(),
    "unity": {b: hu.UNITY[b] for b in hu.BONES} | {"leftMiddleProximal": "LeftMiddleProximal",
                                                     "rightMiddleProximal": "RightMiddleProximal"},
}
FINGERS = {"leftHand": "leftMiddleProximal", "rightHand": "rightMiddleProximal"}


@dataclass
class Material:
    name: str
    base_color: tuple = (1.0, 1.0, 1.0, 1.0)     # linear factor, RGBA
    texture: np.ndarray | None = None            # (H, W, 4) uint8 RGBA, first row = v = 0
    nearest: bool = False                        # the texture's sampler magnifies without filtering
    uv_offset: tuple = (0.0, 0.0)                # KHR_texture_transform (rotation not supported)
    uv_scale: tuple = (1.0, 1.0)
    alpha_mode: str = "OPAQUE"                   # OPAQUE, MASK or BLEND
    alpha_cutoff: float = 0.5
    double_sided: bool = False
    unlit: bool = False                          # KHR_materials_unlit


@dataclass
class Primitive:
    """One skinned triangle mesh in SMPL's frame at bind."""

    positions: np.ndarray    # (V, 3) float32
    normals: np.ndarray      # (V, 3) float32
    uvs: np.ndarray          # (V, 2) float32
    colors: np.ndarray       # (V, 4) float32 (COLOR_0, white without)
    slots: np.ndarray        # (V, 4) uint8: 0 root, i + 1 humanoid bone i
    weights: np.ndarray      # (V, 4) float32, summing to 1
    indices: np.ndarray      # (I,) uint32, triangles
    material: int            # index into Avatar.materials


@dataclass
class Avatar:
    path: Path
    rest: hu.AvatarRest
    primitives: list
    materials: list
    facing: np.ndarray            # (3, 3): file coordinates -> SMPL's frame (a turn about y)
    joint_nodes: list             # the skins' joint node indices (every skin), in this order:
    joint_bind: np.ndarray        # (K, 4, 4) their bind world transforms in the file's frame
    joint_slot: np.ndarray        # (K,) slot of each (0 root, i + 1 humanoid bone i)
    bone_nodes: dict              # humanoid bone -> node index
    credit: str = ""
    naming: str = ""              # where the bone map came from
    meta: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def slots(self) -> int:
        return len(self.rest.layout.bones) + 1

    @property
    def triangles(self) -> int:
        return sum(len(p.indices) // 3 for p in self.primitives)

    @property
    def height(self) -> float:
        top = max(float(p.positions[:, 1].max()) for p in self.primitives)
        return top - self.rest.floor


# ----------------------------------------------------------------------------- reading glTF

def _glb_chunks(data: bytes, path: Path) -> tuple[dict, bytes | None]:
    """A binary glTF's JSON and BIN chunks."""
    if data[:4] != b"glTF":
        raise MidgetError(f"{path}: not a glTF file (a binary glTF starts with 'glTF', this one "
                          f"with {data[:4]!r})")
    if len(data) < 20 or struct.unpack_from("<I", data, 4)[0] != 2:
        raise MidgetError(f"{path}: not a glTF 2.0 file")
    doc, blob, pos = None, None, 12
    while pos + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8:pos + 8 + length]
        if kind == 0x4E4F534A:                      # "JSON"
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == 0x004E4942 and blob is None:   # "BIN"
            blob = bytes(chunk)
        pos += 8 + length + (-length % 4)
    if doc is None:
        raise MidgetError(f"{path}: not a glTF file (no JSON chunk)")
    return doc, blob


def _without_animations(doc: dict) -> dict:
    """The document without its animations and the accessors and buffer views only they use
    (an avatar's clips can be thousands of them; decoding them is most of a load's time)."""
    doc = dict(doc)
    if not doc.pop("animations", None):
        return doc
    used = set()
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            used |= set(prim.get("attributes", {}).values())
            used |= {prim["indices"]} if "indices" in prim else set()
            for t in prim.get("targets", []):
                used |= set(t.values())
    used |= {s["inverseBindMatrices"] for s in doc.get("skins", []) if "inverseBindMatrices" in s}
    keep = sorted(used)
    new = {old: i for i, old in enumerate(keep)}
    accessors = [dict(doc["accessors"][i]) for i in keep]
    views = sorted({a["bufferView"] for a in accessors if "bufferView" in a}
                   | {img["bufferView"] for img in doc.get("images", []) if "bufferView" in img}
                   | {s["bufferView"] for a in accessors for s in (a.get("sparse", {}).get("indices", {}),
                                                                   a.get("sparse", {}).get("values", {}))
                      if "bufferView" in s})
    vnew = {old: i for i, old in enumerate(views)}
    for a in accessors:
        if "bufferView" in a:
            a["bufferView"] = vnew[a["bufferView"]]
    doc["accessors"] = accessors
    doc["bufferViews"] = [doc["bufferViews"][i] for i in views]
    doc["images"] = [dict(img, **({"bufferView": vnew[img["bufferView"]]} if "bufferView" in img else {}))
                     for img in doc.get("images", [])]
    meshes = []
    for mesh in doc.get("meshes", []):
        prims = []
        for prim in mesh.get("primitives", []):
            prim = dict(prim, attributes={k: new[v] for k, v in prim.get("attributes", {}).items()})
            if "indices" in prim:
                prim["indices"] = new[prim["indices"]]
            if "targets" in prim:
                prim["targets"] = [{k: new[v] for k, v in t.items()} for t in prim["targets"]]
            prims.append(prim)
        meshes.append(dict(mesh, primitives=prims))
    doc["meshes"] = meshes
    doc["skins"] = [dict(s, **({"inverseBindMatrices": new[s["inverseBindMatrices"]]}
                               if "inverseBindMatrices" in s else {})) for s in doc.get("skins", [])]
    return doc


def load_document(path) -> tuple[object, bytes | None]:
    """(a pygltflib GLTF2 of the file without its animations, the binary chunk or None)."""
    import pygltflib  # here: only an avatar needs it

    path = Path(path)
    if not path.is_file():
        raise MidgetError(f"{path}: no such file")
    if path.suffix.lower() not in SUFFIXES:
        raise MidgetError(f"{path}: not an avatar file (expected {', '.join(SUFFIXES)})")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MidgetError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        if path.suffix.lower() == ".gltf":
            doc, blob = json.loads(data.decode("utf-8")), None
        else:
            doc, blob = _glb_chunks(data, path)
        gltf = pygltflib.GLTF2.from_json(json.dumps(_without_animations(doc)))
    except MidgetError:
        raise
    except Exception as exc:  # noqa: BLE001 - a broken file raises many kinds here
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise MidgetError(f"{path}: not a readable glTF file ({msg[:120]})") from None
    if gltf is None or not gltf.nodes:
        raise MidgetError(f"{path}: not a readable glTF file (no nodes)")
    if blob is not None:
        gltf.set_binary_blob(blob)
    return gltf, blob


class _Reader:
    """Accessor, image and node-transform reading for one loaded file."""

    def __init__(self, gltf, path: Path):
        self.g, self.path = gltf, path
        self._blob = None
        self.parent = {}
        for i, n in enumerate(gltf.nodes):
            for c in n.children or []:
                self.parent[c] = i

    def buffer(self, index: int) -> bytes:
        buf = self.g.buffers[index]
        if buf.uri is None:
            if self._blob is None:
                self._blob = self.g.binary_blob() or b""
            return self._blob
        if buf.uri.startswith("data:"):
            return base64.b64decode(buf.uri.split(",", 1)[1])
        try:
            return (self.path.parent / buf.uri).read_bytes()
        except OSError as exc:
            raise MidgetError(f"{self.path}: cannot read its buffer {buf.uri} ({exc.strerror})") from None

    def view(self, index: int) -> bytes:
        bv = self.g.bufferViews[index]
        data = self.buffer(bv.buffer)
        start = bv.byteOffset or 0
        return data[start:start + bv.byteLength]

    def accessor(self, index: int, normalized_float: bool = True) -> np.ndarray:
        """Accessor `index` as an (count, width) array (normalised integers as floats in 0..1)."""
        a = self.g.accessors[index]
        if a.sparse is not None:
            raise MidgetError(f"{self.path}: accessor {index} is sparse (not supported)")
        dtype, width = np.dtype(_COMPONENT[a.componentType]), _WIDTH[a.type]
        if a.bufferView is None:
            out = np.zeros((a.count, width), dtype)
        else:
            bv = self.g.bufferViews[a.bufferView]
            item = dtype.itemsize * width
            stride = bv.byteStride or item
            data = self.view(a.bufferView)
            start = a.byteOffset or 0
            if start + stride * (a.count - 1) + item > len(data):
                raise MidgetError(f"{self.path}: accessor {index} runs past its buffer")
            raw = np.frombuffer(data, np.uint8, count=stride * (a.count - 1) + item, offset=start) \
                if a.count else np.zeros(0, np.uint8)
            rows = np.lib.stride_tricks.as_strided(raw, (a.count, item), (stride, 1)) if a.count else raw
            out = np.ascontiguousarray(rows).view(dtype).reshape(a.count, width)
        if a.normalized and normalized_float and dtype.type in _NORM:
            return np.maximum(out.astype(np.float32) / _NORM[dtype.type], -1.0)
        return out

    def local(self, i: int) -> np.ndarray:
        n = self.g.nodes[i]
        if n.matrix:
            return np.array(n.matrix, dtype=np.float64).reshape(4, 4).T
        m = np.eye(4)
        x, y, z, w = n.rotation or (0.0, 0.0, 0.0, 1.0)
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        m[:3, :3] = r * np.asarray(n.scale or (1.0, 1.0, 1.0))
        m[:3, 3] = n.translation or (0.0, 0.0, 0.0)
        return m

    def world(self, i: int) -> np.ndarray:
        """World transform of node i from the stored (not necessarily bind) transforms."""
        m = self.local(i)
        while i in self.parent:
            i = self.parent[i]
            m = self.local(i) @ m
        return m

    def image(self, index: int) -> np.ndarray:
        from PIL import Image  # here: only textured avatars decode images

        img = self.g.images[index]
        if img.bufferView is not None:
            data = self.view(img.bufferView)
        elif img.uri and img.uri.startswith("data:"):
            data = base64.b64decode(img.uri.split(",", 1)[1])
        elif img.uri:
            try:
                data = (self.path.parent / img.uri).read_bytes()
            except OSError as exc:
                raise MidgetError(f"{self.path}: cannot read its image {img.uri} ({exc.strerror})") from None
        else:
            raise MidgetError(f"{self.path}: image {index} has no data")
        try:
            with Image.open(io.BytesIO(data)) as im:
                return np.asarray(im.convert("RGBA"), dtype=np.uint8).copy()
        except Exception as exc:  # noqa: BLE001 - any undecodable image means the same
            raise MidgetError(f"{self.path}: image {index} cannot be decoded ({type(exc).__name__})") from None


# ----------------------------------------------------------------------------- the humanoid map

def _bone_map(gltf, path: Path, bone_map) -> tuple[dict, str]:
    """{VRM bone name: node index} and where it came from."""
    names = {(n.name or "").lower(): i for i, n in enumerate(gltf.nodes)}
    if bone_map is not None:
        bm = Path(bone_map)
        try:
            table = json.loads(bm.read_text())
        except (OSError, ValueError) as exc:
            raise MidgetError(f"{bm}: not a readable JSON bone map ({exc})") from None
        if not isinstance(table, dict) or not all(isinstance(v, str) for v in table.values()):
            raise MidgetError(f'{bm}: a bone map is a JSON object {{"hips": "node name", ...}}')
        unknown = [n for n in table.values() if n.lower() not in names]
        if unknown:
            raise MidgetError(f"{bm}: no node named {unknown[0]!r} in {path.name}")
        return {b: names[n.lower()] for b, n in table.items()}, f"bone map {bm.name}"
    ext = gltf.extensions or {}
    if "VRM" in ext:
        bones = ext["VRM"].get("humanoid", {}).get("humanBones", [])
        return {b["bone"]: int(b["node"]) for b in bones if "bone" in b and "node" in b}, "VRM 0.x"
    if "VRMC_vrm" in ext:
        bones = ext["VRMC_vrm"].get("humanoid", {}).get("humanBones", {})
        return {b: int(v["node"]) for b, v in bones.items() if "node" in v}, "VRM 1.0"
    for naming, table in NAMINGS.items():
        found = {b: names[n.lower()] for b, n in table.items() if n.lower() in names}
        if all(b in found for b in hu.REQUIRED):
            return found, f"built-in {naming} names"
    raise MidgetError(f"{path}: no humanoid bone map (not a VRM, and its node names follow none of the "
                      f"built-in namings: {', '.join(NAMINGS)}); give one with --bone-map FILE.json "
                      '({"hips": "node name", ...})')


def _facing(left: np.ndarray, forward: np.ndarray | None, path: Path) -> np.ndarray:
    """The turn about y taking the avatar's left (a horizontal direction) onto +x."""
    lx, lz = left[0], left[2]
    n = np.hypot(lx, lz)
    if n < 1e-6:
        raise MidgetError(f"{path}: its left and right upper legs are at the same place")
    angle = np.arctan2(lz, lx)
    quarter = np.round(angle / (np.pi / 2)) * (np.pi / 2)
    if abs(angle - quarter) < 1e-3:       # a file's float32 rounding off a quarter turn: the turn itself
        angle = quarter
    c, s = np.round(np.cos(angle), 15), np.round(np.sin(angle), 15)
    # rotation about y by angle a: x' = c x + s z, z' = -s x + c z takes (c, 0, s) to (1, 0, 0)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    if forward is not None and (rot @ forward)[2] < 0:
        raise MidgetError(f"{path}: its left and right bones look swapped (the toes point backwards "
                          "once its left side is on its left)")
    return rot


# ----------------------------------------------------------------------------- materials

def _materials(r: _Reader) -> list:
    out = []
    for i, m in enumerate(r.g.materials or []):
        pbr = m.pbrMetallicRoughness
        mat = Material(name=m.name or f"material {i}",
                       base_color=tuple(pbr.baseColorFactor) if pbr and pbr.baseColorFactor else (1.0, 1.0, 1.0, 1.0),
                       alpha_mode=m.alphaMode or "OPAQUE",
                       alpha_cutoff=float(m.alphaCutoff if m.alphaCutoff is not None else 0.5),
                       double_sided=bool(m.doubleSided),
                       unlit="KHR_materials_unlit" in (m.extensions or {}))
        info = pbr.baseColorTexture if pbr else None
        if info is not None and info.index is not None and info.index < len(r.g.textures):
            tex = r.g.textures[info.index]
            if tex.source is not None:
                mat.texture = r.image(tex.source)
                if tex.sampler is not None and r.g.samplers[tex.sampler].magFilter == 9728:   # NEAREST
                    mat.nearest = True
            transform = (info.extensions or {}).get("KHR_texture_transform", {})
            mat.uv_offset = tuple(transform.get("offset", (0.0, 0.0)))
            mat.uv_scale = tuple(transform.get("scale", (1.0, 1.0)))
        out.append(mat)
    out.append(Material(name="default"))       # for primitives without a material
    return out


# ----------------------------------------------------------------------------- loading

def load_avatar(path, bone_map=None) -> Avatar:
    """Read a .vrm, .glb or .gltf avatar (module docstring); `bone_map`: a JSON file for a plain
    glTF whose node names follow no built-in naming."""
    path = Path(path)
    gltf, _ = load_document(path)
    r = _Reader(gltf, path)
    skins = gltf.skins or []
    skinned = [i for i, n in enumerate(gltf.nodes) if n.mesh is not None and n.skin is not None]
    if not skins or not skinned:
        raise MidgetError(f"{path}: no skinned mesh (an avatar needs a mesh bound to a skeleton)")
    bones, naming = _bone_map(gltf, path, bone_map)
    missing = [b for b in hu.REQUIRED if b not in bones]
    if missing:
        raise MidgetError(f"{path}: missing humanoid bones {', '.join(missing)} ({naming})")
    bad = [b for b, n in bones.items() if not 0 <= n < len(gltf.nodes)]
    if bad:
        raise MidgetError(f"{path}: humanoid bone {bad[0]} names node {bones[bad[0]]}, which does not exist")

    # bind world transforms (file frame): inverse bind matrices where a node is a joint
    bind: dict[int, np.ndarray] = {}
    for s in skins:
        if s.inverseBindMatrices is None:
            for j in s.joints:
                bind.setdefault(j, r.world(j))
            continue
        ibm = r.accessor(s.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
        if len(ibm) != len(s.joints):
            raise MidgetError(f"{path}: a skin has {len(s.joints)} joints but {len(ibm)} inverse bind matrices")
        for j, m in zip(s.joints, ibm):
            try:
                bind.setdefault(j, np.linalg.inv(m))
            except np.linalg.LinAlgError:
                raise MidgetError(f"{path}: joint {gltf.nodes[j].name!r} has a singular inverse bind matrix") from None

    def bind_of(node: int) -> np.ndarray:
        if node in bind:
            return bind[node]
        # a node that is not a joint: its stored offset from the nearest joint above it
        chain, i = [node], node
        while i in r.parent and i not in bind:
            i = r.parent[i]
            chain.append(i)
        m = bind[i] if i in bind else r.world(i)
        for k in reversed(chain[:-1]):
            m = m @ r.local(k)
        return m

    layout = hu.Layout(tuple(b for b in hu.BONES if b in bones))
    raw = {b: bind_of(bones[b])[:3, 3] for b in layout.bones}
    tips_raw = {h: bind_of(bones[f])[:3, 3] for h, f in FINGERS.items() if f in bones}
    forward = None
    if "leftToes" in raw and "rightToes" in raw:
        forward = (raw["leftToes"] + raw["rightToes"] - raw["leftFoot"] - raw["rightFoot"]) * [1.0, 0.0, 1.0]
    facing = _facing(raw["leftUpperLeg"] - raw["rightUpperLeg"], forward, path)

    # every joint of every skin follows its nearest humanoid ancestor
    node_bone = {n: b for b, n in bones.items() if b in layout.bones}

    def slot_of(node: int) -> int:
        i = node
        while True:
            if i in node_bone:
                return layout.index(node_bone[i]) + 1
            if i not in r.parent:
                return 0
            i = r.parent[i]

    joint_nodes = sorted(bind)
    joint_slot = np.array([slot_of(j) for j in joint_nodes], dtype=np.int64)
    joint_bind = np.stack([bind[j] for j in joint_nodes])

    materials = _materials(r)
    prims = []
    for node in skinned:
        s = skins[gltf.nodes[node].skin]
        slot_table = np.array([slot_of(j) for j in s.joints], dtype=np.int64)
        for p in gltf.meshes[gltf.nodes[node].mesh].primitives:
            if (p.mode if p.mode is not None else TRIANGLES) != TRIANGLES:
                continue
            prims.append(_primitive(r, p, slot_table, facing, len(materials) - 1, path))
    if not prims:
        raise MidgetError(f"{path}: its skinned meshes have no triangles")
    floor = min(float(p.positions[:, 1].min()) for p in prims)
    rest = hu.AvatarRest(layout, np.stack([facing @ raw[b] for b in layout.bones]), floor=floor,
                         hand_tips={h: facing @ v for h, v in tips_raw.items()}, name=path.name)
    if rest.leg_length <= 0.05:
        raise MidgetError(f"{path}: its hips are {rest.leg_length:.3f} m above its lowest point: not a "
                          "standing humanoid (or not in metres)")
    meta = _meta(gltf)
    avatar = Avatar(path=path, rest=rest, primitives=prims, materials=materials, facing=facing,
                    joint_nodes=joint_nodes, joint_bind=joint_bind, joint_slot=joint_slot,
                    bone_nodes={b: bones[b] for b in layout.bones}, credit=_credit(meta, path),
                    naming=naming, meta=meta)
    # its leg length as it stands in SMPL's rest pose, soles on the floor: what hips heights scale by
    smpl = hu.SMPL_REST - [0.0, hu.SMPL_REST[:, 1].min(), 0.0]
    a, x = hu.pose_avatar(smpl, np.broadcast_to(np.eye(3), (24, 3, 3)), rest)
    low = lowest_foot(avatar, a, x)
    if np.isfinite(low):
        avatar.rest = dataclasses.replace(rest, leg=float(x[layout.index("hips"), 1] - low))
    return avatar


def _primitive(r: _Reader, p, slot_table: np.ndarray, facing: np.ndarray, default_material: int,
               path: Path) -> Primitive:
    at = p.attributes
    if at.POSITION is None or at.JOINTS_0 is None or at.WEIGHTS_0 is None:
        raise MidgetError(f"{path}: a skinned primitive lacks POSITION, JOINTS_0 or WEIGHTS_0")
    pos = r.accessor(at.POSITION).astype(np.float64)
    v = len(pos)
    normals = (r.accessor(at.NORMAL).astype(np.float64) if at.NORMAL is not None
               else np.tile([0.0, 1.0, 0.0], (v, 1)))
    uvs = r.accessor(at.TEXCOORD_0).astype(np.float32) if at.TEXCOORD_0 is not None else np.zeros((v, 2), np.float32)
    colors = np.ones((v, 4), np.float32)
    if at.COLOR_0 is not None:
        c = r.accessor(at.COLOR_0).astype(np.float32)
        colors[:, :c.shape[1]] = c
    joints = r.accessor(at.JOINTS_0, normalized_float=False).astype(np.int64)
    weights = r.accessor(at.WEIGHTS_0).astype(np.float64)
    if joints.max(initial=0) >= len(slot_table):
        raise MidgetError(f"{path}: a vertex names skin joint {joints.max()} of {len(slot_table)}")
    slots, merged = _merge_slots(slot_table[joints], weights)
    if p.indices is not None:
        idx = r.accessor(p.indices, normalized_float=False).reshape(-1).astype(np.uint32)
    else:
        idx = np.arange(v, dtype=np.uint32)
    idx = idx[: len(idx) // 3 * 3]
    return Primitive(positions=(pos @ facing.T).astype(np.float32), normals=(normals @ facing.T).astype(np.float32),
                     uvs=uvs, colors=colors, slots=slots, weights=merged, indices=idx,
                     material=p.material if p.material is not None else default_material)


def _merge_slots(slots: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex, the weights (V, 4) of joints sharing a slot summed into one; renormalised."""
    v = len(slots)
    out_s = np.zeros((v, 4), np.int64)
    out_w = np.zeros((v, 4), np.float64)
    for k in range(4):
        s, w = slots[:, k], weights[:, k]
        match = (out_s == s[:, None]) & (out_w > 0)
        has = match.any(1)
        col = np.where(has, match.argmax(1), (out_w > 0).sum(1))
        rows = np.arange(v)
        ok = w > 0
        out_s[rows[ok], col[ok]] = s[ok]
        out_w[rows[ok], col[ok]] += w[ok]
    total = out_w.sum(1, keepdims=True)
    out_w = np.where(total > 0, out_w / np.where(total > 0, total, 1.0), [[1.0, 0.0, 0.0, 0.0]])
    return out_s.astype(np.uint8), out_w.astype(np.float32)


def _meta(gltf) -> dict:
    ext = gltf.extensions or {}
    if "VRM" in ext:
        m = ext["VRM"].get("meta", {})
        return {"title": m.get("title"), "author": m.get("author"), "licence": m.get("licenseName"),
                "reference": m.get("reference")}
    if "VRMC_vrm" in ext:
        m = ext["VRMC_vrm"].get("meta", {})
        return {"title": m.get("name"), "author": ", ".join(m.get("authors", [])),
                "licence": m.get("licenseUrl")}
    return {"copyright": gltf.asset.copyright if gltf.asset else None}


def _credit(meta: dict, path: Path) -> str:
    parts = [f'"{meta["title"]}"' if meta.get("title") else path.name]
    if meta.get("author"):
        parts.append(f"by {meta['author']}")
    if meta.get("licence"):
        parts.append(f"({meta['licence']})")
    if meta.get("copyright"):
        parts.append(f"({meta['copyright']})")
    return " ".join(parts)


# ----------------------------------------------------------------------------- posing

def skin_matrices(avatar: Avatar, world_bind: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """The slots' skinning matrices (..., S, 4, 4) of a posed avatar (`humanoid.pose_avatar`):
    slot i + 1 moves bone i's bind frame to its pose, v -> A (v - P) + X; slot 0 (the root)
    follows the hips' travel on the floor without turning."""
    rest = avatar.rest
    p = rest.positions                                                        # (B, 3)
    lead = world_bind.shape[:-3]
    out = np.zeros(lead + (avatar.slots, 4, 4))
    out[..., :, 3, 3] = 1.0
    out[..., 1:, :3, :3] = world_bind
    out[..., 1:, :3, 3] = positions - (world_bind @ p[..., None])[..., 0]
    hips = rest.layout.index("hips")
    out[..., 0, :3, :3] = np.eye(3)
    out[..., 0, :3, 3] = (positions[..., hips, :] - p[hips]) * [1.0, 0.0, 1.0]
    return out


def skin_vertices(prim: Primitive, matrices: np.ndarray) -> np.ndarray:
    """Linear-blend skinning on the CPU (what shaders/avatar.vert computes): the primitive's
    bind vertices (V, 3) under slot matrices (S, 4, 4) -> posed vertices (V, 3)."""
    m = matrices[prim.slots.astype(np.int64)]                                 # (V, 4, 4, 4)
    blended = (prim.weights[..., None, None].astype(np.float64) * m).sum(1)   # (V, 4, 4)
    v = prim.positions.astype(np.float64)
    return (blended[:, :3, :3] @ v[..., None])[..., 0] + blended[:, :3, 3]


def feet_mask(avatar: Avatar, prim: Primitive) -> np.ndarray:
    """(V,) the primitive's foot vertices: those moving mostly with a foot or toes bone."""
    lay = avatar.rest.layout
    feet = [lay.index(b) + 1 for b in lay.bones if b.endswith(("Foot", "Toes"))]
    return np.isin(prim.slots[:, 0], feet) & (prim.weights[:, 0] > 0.5)


def lowest_foot(avatar: Avatar, world_bind: np.ndarray, positions: np.ndarray) -> float:
    """The lowest point (y) of a posed avatar's feet (`feet_mask`), inf when it has none."""
    mats = skin_matrices(avatar, world_bind, positions)
    low = np.inf
    for prim in avatar.primitives:
        sel = feet_mask(avatar, prim)
        if sel.any():
            sub = Primitive(prim.positions[sel], prim.normals[sel], prim.uvs[sel], prim.colors[sel],
                            prim.slots[sel], prim.weights[sel], np.zeros(0, np.uint32), prim.material)
            low = min(low, float(skin_vertices(sub, mats)[:, 1].min()))
    return low


def bone_names_text(avatar: Avatar) -> str:
    """The humanoid bones the avatar has and which optional ones it lacks, for messages."""
    lacks = [b for b in hu.OPTIONAL if b not in avatar.rest.layout.bones]
    return (f"{len(avatar.rest.layout.bones)} humanoid bones ({avatar.naming})"
            + (f", no {', '.join(lacks)}" if lacks else ""))


