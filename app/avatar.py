"""The dancers as a real avatar: `AvatarDrawer`, the other way of drawing a dancer beside
`app.renderer.SkeletonDrawer`.

The avatar (a .vrm, .glb or .gltf read by `midget.avatar.load_avatar`) is posed from each
dancer's joints and, from a rigged model, its local rotations, through the humanoid T-pose
retarget (`midget.humanoid.pose_avatar`: every bone along the dancer's, its bind pose
corrected, the root path and hips height scaled to its legs about the dancer's place on the
floor), exactly as VMC's avatar rest sends it. The GPU does the skinning (shaders/avatar.vert):
the mesh is uploaded once at bind; each frame only the slots' matrices travel, a row of a
float texture per dancer, and every primitive is one instanced draw for all dancers. Materials
give base colour factor, vertex colour and texture (shaders/avatar.frag); opaque and masked
primitives are drawn first, blended ones after them without writing depth.
"""

from __future__ import annotations

import moderngl
import numpy as np

from midget import humanoid as hu
from midget.avatar import Avatar, skin_matrices
from midget.skeleton import NUM_JOINTS

VERTEX_FMT = "3f 3f 2f 4f 4f 4f"
VERTEX_ATTRS = ("in_pos", "in_normal", "in_uv", "in_color", "in_slots", "in_weights")


def avatar_joints(world_bind: np.ndarray, positions: np.ndarray, rest: hu.AvatarRest) -> np.ndarray:
    """The posed avatar's joints in SMPL's 24-joint layout (24, 3), for what follows joints (the
    blob shadows): each humanoid bone's joint; SMPL's spine3, collars and toes from the bones
    around them where the avatar lacks them; its hand joints at the middle fingers' roots."""
    lay = rest.layout
    out = np.zeros((NUM_JOINTS, 3))
    have = np.zeros(NUM_JOINTS, bool)
    for i, b in enumerate(lay.bones):
        out[hu.JOINT[b]] = positions[i]
        have[hu.JOINT[b]] = True
    for hand, joint in (("leftHand", 22), ("rightHand", 23)):
        i = lay.index(hand)
        tip = rest.hand_tips.get(hand)
        out[joint] = positions[i] if tip is None else positions[i] + world_bind[i] @ (tip - rest.positions[i])
    if not have[9]:
        out[9] = (out[6] + out[12]) / 2.0
    for collar, arm in ((13, 16), (14, 17)):
        if not have[collar]:
            out[collar] = out[arm]
    for toe, ankle in ((10, 7), (11, 8)):
        if not have[toe]:
            out[toe] = out[ankle]
    return out


class AvatarDrawer:
    """The dancers as `avatar`, skinned on the GPU (module docstring). The drawer interface of
    `SkeletonDrawer`: `update(placed, colors, palette, rotations, origins)` returns the joints
    that cast the blob shadows, `draw(view, proj)` draws into the bound framebuffer."""

    def __init__(self, ctx: moderngl.Context, programs: dict, avatar: Avatar, light_dir: np.ndarray):
        self.ctx = ctx
        self.avatar = avatar
        self.light_dir = np.asarray(light_dir, dtype=np.float64)
        self.prog = programs["avatar"]
        self._textures = {}
        self._white = ctx.texture((1, 1), 4, bytes([255, 255, 255, 255]))
        self._parts = []          # (vao, buffers, material), opaque ones first
        for prim in sorted(avatar.primitives, key=lambda p: avatar.materials[p.material].alpha_mode == "BLEND"):
            data = np.hstack([prim.positions, prim.normals, prim.uvs, prim.colors,
                              prim.slots.astype("f4"), prim.weights]).astype("f4")        # (V, 20)
            vbo = ctx.buffer(data.tobytes())
            ibo = ctx.buffer(prim.indices.astype("u4").tobytes())
            vao = ctx.vertex_array(self.prog, [(vbo, VERTEX_FMT, *VERTEX_ATTRS)], index_buffer=ibo,
                                   index_element_size=4)
            self._parts.append((vao, (vbo, ibo), prim.material))
        self._capacity = self._n = 0
        self._skin = None
        self._reserve(4)

    def _texture(self, index: int):
        mat = self.avatar.materials[index]
        if mat.texture is None:
            return self._white
        if index not in self._textures:
            img = mat.texture
            tex = self.ctx.texture((img.shape[1], img.shape[0]), 4, np.ascontiguousarray(img).tobytes())
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.NEAREST if mat.nearest else moderngl.LINEAR)
            self._textures[index] = tex
        return self._textures[index]

    def _reserve(self, dancers: int) -> None:
        if dancers <= self._capacity:
            return
        if self._skin is not None:
            self._skin.release()
        self._capacity = cap = max(dancers, 2 * self._capacity)
        self._skin = self.ctx.texture((4 * self.avatar.slots, cap), 4, dtype="f4")
        self._skin.filter = (moderngl.NEAREST, moderngl.NEAREST)

    def pose(self, placed: np.ndarray, rotations: np.ndarray | None, origin) -> tuple[np.ndarray, np.ndarray]:
        """One dancer's avatar: (slot matrices (S, 4, 4), joints in SMPL's layout (24, 3))."""
        a, x = hu.pose_avatar(placed, rotations, self.avatar.rest, origin)
        return skin_matrices(self.avatar, a, x), avatar_joints(a, x, self.avatar.rest)

    def update(self, placed: list[np.ndarray], colors, palette, rotations=None, origins=None) -> list[np.ndarray]:
        """This frame's dancers: placed joints (24, 3) each, their local rotations (24, 3, 3)
        each or None (IK), the points on the floor they stand around (x, 0, z) each (their
        sizes scale about them). Returns the avatars' joints (for the shadows)."""
        n = len(placed)
        self._reserve(n)
        self._n = n
        if not n:
            return []
        rows, joints = [], []
        for i, pos in enumerate(placed):
            origin = (0.0, 0.0, 0.0) if origins is None else origins[i]
            m, j = self.pose(pos, None if rotations is None else rotations[i], origin)
            rows.append(np.swapaxes(m, -1, -2).reshape(-1, 4))                 # (4S, 4): columns as texels
            joints.append(j)
        data = np.stack(rows).astype("f4")                                        # (N, 4S, 4)
        self._skin.write(data.tobytes(), viewport=(0, 0, 4 * self.avatar.slots, n))
        return joints

    def draw(self, view: np.ndarray, proj: np.ndarray) -> None:
        if not self._n:
            return
        ctx, prog = self.ctx, self.prog
        prog["u_view"].write(np.ascontiguousarray(view.T, dtype="f4").tobytes())
        prog["u_proj"].write(np.ascontiguousarray(proj.T, dtype="f4").tobytes())
        prog["u_light_dir"].value = tuple(view[:3, :3] @ self.light_dir)
        prog["u_up"].value = tuple(view[:3, :3] @ np.array([0.0, 1.0, 0.0]))
        prog["u_skin"].value = 0
        prog["u_tex"].value = 1
        self._skin.use(0)
        ctx.enable(moderngl.DEPTH_TEST)
        blending = False
        for vao, _, index in self._parts:
            mat = self.avatar.materials[index]
            if mat.alpha_mode == "BLEND" and not blending:
                ctx.enable(moderngl.BLEND)
                ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ZERO, moderngl.ONE
                ctx.depth_mask = False
                blending = True
            if mat.double_sided:
                ctx.disable(moderngl.CULL_FACE)
            else:
                ctx.enable(moderngl.CULL_FACE)
            prog["u_base"].value = tuple(float(c) for c in mat.base_color)
            prog["u_cutoff"].value = float(mat.alpha_cutoff) if mat.alpha_mode == "MASK" else -1.0
            prog["u_unlit"].value = int(mat.unlit)
            prog["u_uv"].value = (*map(float, mat.uv_offset), *map(float, mat.uv_scale))
            self._texture(index).use(1)
            vao.render(moderngl.TRIANGLES, instances=self._n)
        if blending:
            ctx.depth_mask = True
            ctx.disable(moderngl.BLEND)
        ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)

    def release(self) -> None:
        for vao, buffers, _ in self._parts:
            vao.release()
            for b in buffers:
                b.release()
        for tex in (*self._textures.values(), self._white, self._skin):
            if tex is not None:
                tex.release()
        self._parts, self._textures = [], {}
