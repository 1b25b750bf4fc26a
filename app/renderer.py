"""OpenGL skeleton renderer: dancers on a floor, into a window's framebuffer or headless (EGL).

One `Renderer` draws one frame from joint positions: a floor grid with the
dancers' soft shadows, the dancers, and an optional HUD. The same class draws into
the preview window (app/window.py, `Window`) or into an offscreen framebuffer made
through EGL (`Renderer.headless`), so the preview and video export share every
line of drawing code.

The dancers themselves are drawn by a `SkeletonDrawer` (bones as instanced
cylinders, joints as instanced spheres) or, given an avatar, an `app.avatar.AvatarDrawer`
(the avatar's skinned mesh posed from the dancer's pose), that `Renderer.draw` calls
between the floor and the HUD; the composition around it (camera, floor, grid, shadows,
HUD) does not depend on how a dancer looks, and the blob shadows follow the joints the
drawer returns (`shadow_casters`).

Coordinates: poses are (24, 3) SMPL joints in metres, y-up. The renderer places
dancer i at an x offset (side by side, `Palette.spacing` apart unless the caller
gives offsets) and moves the floor to y = 0: either the fixed `Palette.floor_y` or,
when that is None, a floor that follows the lowest joint (drops at once, rises
slowly, so jumps leave the ground). `Renderer.place` returns exactly the
positions drawn, which `Camera.project` maps to pixels.

Drawing is shaped for Mesa's CPU rasteriser (llvmpipe), where every fragment
instruction counts: the floor is a disc whose fade into the background is
computed per vertex, grid lines are two-pixel screen-space quads instead of
per-pixel maths over the whole floor, the soft shadows are drawn at half
resolution and multiplied into the floor only inside the rectangle they can
reach, and video export reads frames back as RGBA into a reused buffer (a plain
copy, no conversion).

GLSL sources live in the `shaders` package (shaders/*.vert, *.frag) and are read
through importlib.resources, so an installed wheel finds them too.
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
from dataclasses import dataclass
from importlib import resources
from typing import Sequence

import moderngl
import numpy as np

from app.avatar import AvatarDrawer
from app.hud import HudRenderer, HudState
from midget.errors import MidgetError
from midget.skeleton import NUM_JOINTS, PARENTS

# Mesa's CPU rasteriser (llvmpipe) and triton (a dependency of torch's CUDA builds, loaded
# when torch first imports its compiler stack, e.g. on creating an optimiser) each carry
# their own LLVM. Loading triton after Mesa has loaded its LLVM crashes the process, so
# triton is loaded before any GL context exists.
if importlib.util.find_spec("triton") is not None:
    import triton  # noqa: F401

# Shader programs: name -> (vertex shader, fragment shader), files in the shaders package.
PROGRAMS = {
    "bone": ("bone.vert", "lit.frag"),
    "joint": ("joint.vert", "lit.frag"),
    "floor": ("floor.vert", "floor.frag"),
    "grid": ("grid.vert", "grid.frag"),
    "shadow": ("shadow.vert", "shadow.frag"),
    "shade": ("shade.vert", "shade.frag"),
    "hud": ("hud.vert", "hud.frag"),
    "avatar": ("avatar.vert", "avatar.frag"),
}
SHADER_FILES = tuple(sorted({f for pair in PROGRAMS.values() for f in pair}))

# Bones: one per non-root joint, from its parent to it.
BONES = tuple((p, j) for j, p in enumerate(PARENTS) if p >= 0)

# Thickness of each joint's sphere and of the bone ending at it, relative to the base radius.
_SCALE = np.array([
    1.5,        # pelvis
    1.3, 1.3,   # hips
    1.45,       # spine1
    1.15, 1.15,  # knees
    1.45,       # spine2
    1.0, 1.0,   # ankles
    1.45,       # spine3
    0.85, 0.85,  # feet
    1.1,        # neck
    1.1, 1.1,   # collars
    1.0,        # head (its sphere is `Palette.head_radius`)
    1.05, 1.05,  # shoulders
    1.0, 1.0,   # elbows
    0.9, 0.9,   # wrists
    0.8, 0.8,   # hands
], dtype=np.float32)
HEAD = 15
LIGHT_DIR = np.array([-0.35, 0.8, 0.5]) / np.linalg.norm([-0.35, 0.8, 0.5])  # world, towards the light
FEET_SHADOW = 0.12  # radius (m) of the contact shadow drawn between the ankles
SHADOW_SOFT = 0.06  # blur radius (m) of a shadow lying on the floor, beyond the caster's radius
SHADOW_SCALE = 2    # the shadows' light is drawn at 1/SHADOW_SCALE of the frame's resolution
GRID_PIECES = 12    # pieces per grid line (the fade towards the floor's rim follows them)

DEFAULT_DANCER_COLORS = (
    (1.0, 0.55, 0.15),   # orange
    (0.2, 0.7, 1.0),     # sky blue
    (0.95, 0.3, 0.7),    # magenta
    (0.5, 0.9, 0.3),     # lime
    (0.95, 0.9, 0.3),    # yellow
    (0.6, 0.45, 1.0),    # violet
)


def parse_color(text: str) -> tuple[float, float, float]:
    """'#RRGGBB', 'RRGGBB' or 'r,g,b' (0..1 floats) -> an RGB tuple in 0..1."""
    s = text.strip()
    try:
        if "," in s:
            rgb = tuple(float(v) for v in s.split(","))
            if len(rgb) == 3 and all(0.0 <= v <= 1.0 for v in rgb):
                return rgb
        else:
            h = s.removeprefix("#")
            if len(h) == 6:
                return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
    except ValueError:
        pass
    raise MidgetError(f"colour {text!r}: expected #RRGGBB or r,g,b with values in 0..1")


@dataclass
class Palette:
    """Look of the scene; colours are RGB in 0..1 (background and dancers can be keyed)."""

    background: tuple[float, float, float] = (0.05, 0.05, 0.07)
    floor: tuple[float, float, float] = (0.19, 0.2, 0.23)
    grid: tuple[float, float, float] = (0.32, 0.33, 0.38)
    dancers: tuple[tuple[float, float, float], ...] = DEFAULT_DANCER_COLORS   # cycled over the dancers
    spacing: float = 1.3          # metres between neighbouring dancers
    bone_radius: float = 0.032    # metres, scaled per bone
    joint_radius: float = 0.04
    head_radius: float = 0.1
    shadow: float = 0.6           # darkness of the shadow right under a joint on the floor
    shadow_reach: float = 2.0     # height (m) at which a joint casts no shadow any more
    shadow_blur: float = 0.22     # blur radius growth per metre of height
    grid_cell: float = 0.5        # metres
    floor_half: float = 6.0       # half extent of the floor square, metres
    floor_y: float | None = None  # fixed floor height in pose coordinates; None follows the feet


class FloorTracker:
    """Floor height that follows the dancers' lowest joint: it drops at once to a lower
    joint and rises towards a higher one by `rise` of the gap per frame, so a jump
    leaves the ground instead of taking the floor with it."""

    def __init__(self, rise: float = 0.005):
        self.rise = rise
        self.height: float | None = None

    def update(self, lowest: float) -> float:
        if self.height is None or lowest < self.height:
            self.height = lowest
        else:
            self.height += self.rise * (lowest - self.height)
        return self.height


def dancer_offsets(n: int, spacing: float) -> np.ndarray:
    """x offsets (n,) that put n dancers side by side, `spacing` apart, centred on 0."""
    return (np.arange(n, dtype=np.float64) - (n - 1) / 2.0) * spacing


# ----------------------------------------------------------------------------- camera

def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """4x4 view matrix (column vectors) for a camera at `eye` looking at `target`."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:  # looking straight down or up
        s = np.cross(f, (0.0, 0.0, -1.0))
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """4x4 OpenGL projection matrix (clip z in -w..w)."""
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2], m[2, 3] = (far + near) / (near - far), 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


# (yaw, pitch) in degrees that the camera key cycles through.
CAMERA_PRESETS = ((0.0, 12.0), (35.0, 18.0), (90.0, 8.0), (200.0, 15.0), (20.0, 50.0), (-25.0, 3.0))


@dataclass
class Camera:
    """Orbit camera around `target`: yaw 0 looks at the dancers' front (from +z)."""

    yaw: float = 0.0        # degrees about the vertical axis
    pitch: float = 12.0     # degrees above the horizon
    distance: float = 4.5   # metres from the target
    target: tuple[float, float, float] = (0.0, 0.9, 0.0)
    fov: float = 40.0       # vertical field of view, degrees
    near: float = 0.05
    far: float = 100.0
    preset: int = 0

    def eye(self) -> np.ndarray:
        yaw, pitch = math.radians(self.yaw), math.radians(self.pitch)
        direction = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch),
                              math.cos(yaw) * math.cos(pitch)])
        return np.asarray(self.target, dtype=np.float64) + self.distance * direction

    def view(self) -> np.ndarray:
        return look_at(self.eye(), self.target)

    def projection(self, aspect: float) -> np.ndarray:
        return perspective(self.fov, aspect, self.near, self.far)

    def project(self, points, width: int, height: int) -> np.ndarray:
        """World points (..., 3) -> pixel coordinates (..., 2): x right, y down from the top-left.

        Pixel (i, j) of a `read_rgb()` image is the sample at (i + 0.5, j + 0.5) here;
        points behind the camera give NaN.
        """
        p = np.asarray(points, dtype=np.float64)
        clip = np.concatenate([p, np.ones_like(p[..., :1])], -1) @ (
            self.projection(width / height) @ self.view()).T
        w = clip[..., 3:4]
        ndc = np.where(w > 1e-9, clip[..., :2] / np.where(w > 1e-9, w, 1.0), np.nan)
        return np.stack([(ndc[..., 0] + 1.0) * 0.5 * width, (1.0 - ndc[..., 1]) * 0.5 * height], -1)

    def orbit(self, d_yaw: float, d_pitch: float) -> None:
        self.yaw = (self.yaw + d_yaw) % 360.0
        self.pitch = min(max(self.pitch + d_pitch, -10.0), 89.0)

    def zoom(self, factor: float) -> None:
        self.distance = min(max(self.distance * factor, 0.5, self.near * 4), 60.0)

    def next_preset(self) -> None:
        """Move to the next of `CAMERA_PRESETS` (the camera key)."""
        self.preset = (self.preset + 1) % len(CAMERA_PRESETS)
        self.yaw, self.pitch = CAMERA_PRESETS[self.preset]

    def frame_row(self, n: int, spacing: float, aspect: float, margin: float = 1.0) -> None:
        """Set the distance so a row of n dancers (`spacing` apart) fits the view."""
        half_w = (n - 1) * spacing / 2.0 + margin
        half_h = 1.15
        t_y = math.tan(math.radians(self.fov) / 2.0)
        self.distance = max(half_h / t_y, half_w / (t_y * aspect)) + 0.6


# ----------------------------------------------------------------------------- geometry

def cylinder_mesh(segments: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Open unit cylinder: vertices (2S, 3) as (cos, t, sin) with t in {0, 1}; triangles (2S, 3),
    counter-clockwise seen from outside. Its open ends are hidden inside the joint spheres."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], -1)
    top = ring + [0.0, 1.0, 0.0]
    verts = np.concatenate([ring, top]).astype("f4")
    i = np.arange(segments)
    k = (i + 1) % segments
    tris = np.concatenate([np.stack([i, k + segments, k], -1),
                           np.stack([i, i + segments, k + segments], -1)])
    return verts, tris.astype("i4")


def sphere_mesh(rings: int = 6, segments: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Unit UV sphere: vertices (V, 3) (also the normals) and triangles (T, 3), counter-clockwise
    seen from outside (so back faces can be culled); no degenerate triangles at the poles."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    verts = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1], idx[:-1, 1:]
    c, d = idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1)[1:].reshape(-1, 3),     # not at the north pole
                           np.stack([b, d, c], -1)[:-1].reshape(-1, 3)])  # not at the south pole
    return verts.reshape(-1, 3).astype("f4"), tris.astype("i4")


def disc_mesh(segments: int = 64, fade_from: float = 0.55, rings: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Unit disc in the xz plane as 2-D points (V, 2) and triangles (T, 3): a fan out to
    radius `fade_from`, then `rings` rings out to 1, where the floor's colour fades."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    radii = np.linspace(fade_from, 1.0, rings + 1)
    ring_pts = radii[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)  # (R+1, S, 2)
    verts = np.concatenate([np.zeros((1, 2)), ring_pts.reshape(-1, 2)]).astype("f4")
    i = np.arange(segments)
    k = (i + 1) % segments
    fan = np.stack([np.zeros_like(i), 1 + k, 1 + i], -1)
    base = 1 + segments * np.arange(rings)[:, None]            # first vertex of each inner ring
    q0, q1 = base + i, base + k                                 # (R, S): this ring
    q2, q3 = q1 + segments, q0 + segments                       # next ring out
    quads = np.concatenate([np.stack([q0, q1, q2], -1), np.stack([q0, q2, q3], -1)], 1)
    return verts, np.concatenate([fan, quads.reshape(-1, 3)]).astype("i4")


def shadow_rect(casters: np.ndarray, blur: float) -> tuple[float, float, float, float]:
    """Floor rectangle (x min, z min, x max, z max) that the shadows of `casters`
    ((K, 7): a, b, radius) can darken: each footprint grown by its blur radius, as
    shaders/shadow.vert draws it."""
    height = np.maximum(np.minimum(casters[:, 1], casters[:, 4]), 0.0)
    outer = casters[:, 6] + SHADOW_SOFT + blur * height + 0.01  # a centimetre to spare
    xs = np.concatenate([casters[:, 0] - outer, casters[:, 3] - outer, casters[:, 0] + outer,
                         casters[:, 3] + outer])
    zs = np.concatenate([casters[:, 2] - outer, casters[:, 5] - outer, casters[:, 2] + outer,
                         casters[:, 5] + outer])
    return float(xs.min()), float(zs.min()), float(xs.max()), float(zs.max())


# ----------------------------------------------------------------------------- shaders

def shader_path(name: str):
    """The installed shader file `name` (a Traversable inside the shaders package)."""
    return resources.files("shaders").joinpath(name)


def shader_source(name: str) -> str:
    path = shader_path(name)
    if not path.is_file():
        raise MidgetError(f"shaders/{name}: not found in the installed package (reinstall midget-live)")
    return path.read_text(encoding="utf-8")


def load_program(ctx: moderngl.Context, name: str) -> moderngl.Program:
    """Compile program `name` of `PROGRAMS` from its shader files."""
    vert, frag = PROGRAMS[name]
    try:
        return ctx.program(vertex_shader=shader_source(vert), fragment_shader=shader_source(frag))
    except moderngl.Error as exc:
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), "unknown error")
        raise MidgetError(f"shaders/{vert} + shaders/{frag}: GLSL build failed: {first}") from None


def _mat(m: np.ndarray) -> bytes:
    """A numpy 4x4 (column-vector convention) as the column-major bytes GLSL expects."""
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


# ----------------------------------------------------------------------------- dancers

BONE_FMT = "3f 3f 1f 3f/i"   # a, b, radius, colour
JOINT_FMT = "3f 1f 3f/i"     # centre, radius, colour
SHADOW_FMT = "3f 3f 1f/i"    # a, b, radius
_BONE_PARENT = np.array([p for p, _ in BONES])
_BONE_CHILD = np.array([c for _, c in BONES])


def joint_radii(palette: Palette) -> np.ndarray:
    """Radius (24,) float32 of each joint's sphere: `_SCALE` of the joint radius, the head its own."""
    radii = (_SCALE * palette.joint_radius).astype("f4")
    radii[HEAD] = palette.head_radius
    return radii


def shadow_casters(placed: list[np.ndarray], palette: Palette) -> np.ndarray:
    """What casts the blob shadows of placed dancers (at least one), (K, 7): a, b, radius:
    each bone (as thick as its thicker joint), the head, and a wide contact shadow between
    the ankles. They follow the joints, whatever draws the dancers' bodies."""
    radii = joint_radii(palette)
    shadows = []
    for pos in placed:
        pos = pos.astype("f4")
        r_cast = np.maximum(radii[_BONE_PARENT], radii[_BONE_CHILD])[:, None]
        shadows.append(np.hstack([pos[_BONE_PARENT], pos[_BONE_CHILD], r_cast]))
        shadows.append(np.hstack([pos[HEAD], pos[HEAD], radii[HEAD:HEAD + 1]])[None])
        # A wide contact shadow between the ankles grounds the feet.
        shadows.append(np.hstack([pos[7], pos[8], [FEET_SHADOW]])[None])
    return np.concatenate(shadows)


class SkeletonDrawer:
    """The dancers as their skeletons: a lit cylinder per bone and a lit sphere per joint in
    the dancer's colour, two instanced draws for all dancers together.

    This is the part of a frame that depends on how a dancer looks; `Renderer.draw` composes
    the rest around it. What it asks of a way of drawing dancers: `update(placed, colors,
    palette, rotations, origins)` with the frame's joints as `Renderer.place` returns them,
    one RGB per dancer, their local rotations (None: joints only) and the points on the floor
    they are placed around, returning the joints the shadows follow; then `draw(view, proj)`
    into the bound framebuffer, after the floor and its shadows and before the HUD, setting
    (and resetting) its own depth test and culling. `app.avatar.AvatarDrawer` is the other.
    """

    def __init__(self, ctx: moderngl.Context, programs: dict[str, moderngl.Program]):
        self.ctx = ctx
        self.programs = programs
        cyl_v, cyl_i = cylinder_mesh()
        sph_v, sph_i = sphere_mesh()
        self._cyl = (ctx.buffer(cyl_v.tobytes()), ctx.buffer(cyl_i.tobytes()))
        self._sph = (ctx.buffer(sph_v.tobytes()), ctx.buffer(sph_i.tobytes()))
        self._capacity = self._n = 0
        self._reserve(4)

    def _reserve(self, dancers: int) -> None:
        """Make the per-instance buffers hold at least `dancers` dancers."""
        if dancers <= self._capacity:
            return
        if self._capacity:
            for obj in (self._bone_vao, self._joint_vao, self._bone_buf, self._joint_buf):
                obj.release()
        self._capacity = cap = max(dancers, 2 * self._capacity)
        self._bone_buf = self.ctx.buffer(reserve=cap * len(BONES) * 10 * 4)
        self._joint_buf = self.ctx.buffer(reserve=cap * NUM_JOINTS * 7 * 4)
        p = self.programs
        self._bone_vao = self.ctx.vertex_array(
            p["bone"], [(self._cyl[0], "3f", "in_pos"),
                        (self._bone_buf, BONE_FMT, "in_a", "in_b", "in_radius", "in_color")],
            index_buffer=self._cyl[1])
        self._joint_vao = self.ctx.vertex_array(
            p["joint"], [(self._sph[0], "3f", "in_pos"),
                         (self._joint_buf, JOINT_FMT, "in_center", "in_radius", "in_color")],
            index_buffer=self._sph[1])

    def update(self, placed: list[np.ndarray], colors, palette: Palette, rotations=None,
               origins=None) -> list[np.ndarray]:
        """This frame's dancers: placed joints (24, 3) each and one RGB each (rotations and
        origins do not change a skeleton); returns `placed`."""
        n = len(placed)
        self._reserve(n)
        radii = joint_radii(palette)
        r_bone = (_SCALE[_BONE_CHILD] * palette.bone_radius)[:, None]
        bones, joints = [], []
        for pos, col in zip(placed, colors):
            pos = pos.astype("f4")
            col = np.broadcast_to(np.asarray(col, dtype="f4"), (NUM_JOINTS, 3))
            bones.append(np.hstack([pos[_BONE_PARENT], pos[_BONE_CHILD], r_bone, col[: len(BONES)]]))
            joints.append(np.hstack([pos, radii[:, None], col]))
        self._n = n
        if n:
            self._bone_buf.write(np.concatenate(bones).astype("f4").tobytes())
            self._joint_buf.write(np.concatenate(joints).astype("f4").tobytes())
        return placed

    def release(self) -> None:
        for obj in (self._bone_vao, self._joint_vao, self._bone_buf, self._joint_buf, *self._cyl, *self._sph):
            obj.release()

    def draw(self, view: np.ndarray, proj: np.ndarray) -> None:
        """The bones and joints, lit from `LIGHT_DIR`, depth-tested, back faces culled."""
        if not self._n:
            return
        light = view[:3, :3] @ LIGHT_DIR
        up = view[:3, :3] @ np.array([0.0, 1.0, 0.0])
        view_b, proj_b = _mat(view), _mat(proj)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        for name, vao, count in (("bone", self._bone_vao, len(BONES)),
                                 ("joint", self._joint_vao, NUM_JOINTS)):
            prog = self.programs[name]
            prog["u_view"].write(view_b)
            prog["u_proj"].write(proj_b)
            prog["u_light_dir"].value = tuple(light)
            prog["u_up"].value = tuple(up)
            vao.render(moderngl.TRIANGLES, instances=self._n * count)
        self.ctx.disable(moderngl.CULL_FACE | moderngl.DEPTH_TEST)


# ----------------------------------------------------------------------------- renderer

class Renderer:
    """Composes a frame into a framebuffer of a moderngl context: the camera, the floor and
    its grid, the dancers' shadows, the dancers (`dancer_drawer`: a `SkeletonDrawer`, or with
    `avatar` (a `midget.avatar.Avatar`) an `AvatarDrawer`) and the HUD."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], palette: Palette | None = None,
                 camera: Camera | None = None, framebuffer: moderngl.Framebuffer | None = None,
                 avatar=None):
        self.ctx = ctx
        self.palette = palette or Palette()
        self.camera = camera or Camera()
        self.framebuffer = framebuffer if framebuffer is not None else ctx.screen
        self.width, self.height = int(size[0]), int(size[1])
        self.programs = {name: load_program(ctx, name) for name in PROGRAMS}
        self.hud = HudRenderer(ctx, self.programs["hud"])
        self.floor = FloorTracker()
        self._shadow_capacity = self._shadow_count = 0
        self._owns_context = False  # set by `headless`, which also owns offscreen buffers
        self._samples = 0
        self._offscreen: list = []
        self._resolve: moderngl.Framebuffer | None = None
        self._shadow_rect: tuple[float, float, float, float] | None = None
        self._build_static()
        self._make_light_target()
        self._reserve_shadows(4 * (len(BONES) + 2))
        self.dancer_drawer = (SkeletonDrawer(ctx, self.programs) if avatar is None
                              else AvatarDrawer(ctx, self.programs, avatar, LIGHT_DIR))

    # -------------------------------------------------------------- setup

    def _build_static(self) -> None:
        ctx = self.ctx
        disc_v, disc_i = disc_mesh()
        self._disc = (ctx.buffer(disc_v.tobytes()), ctx.buffer(disc_i.tobytes()))
        corners = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4")
        self._corners = ctx.buffer(corners.tobytes())
        p = self.programs
        self._floor_vao = ctx.vertex_array(p["floor"], [(self._disc[0], "2f", "in_pos")],
                                           index_buffer=self._disc[1])
        self._grid_vao = ctx.vertex_array(p["grid"], [(self._corners, "2f", "in_corner")])
        self._shade_vao = ctx.vertex_array(p["shade"], [(self._corners, "2f", "in_corner")])
        p["shade"]["u_light"].value = 0

    def _make_light_target(self) -> None:
        """The shadows' light: one channel at 1/SHADOW_SCALE of the frame's resolution,
        blurred shapes only, so the many overlapping shadow quads cost a quarter."""
        size = (max(-(-self.width // SHADOW_SCALE), 1), max(-(-self.height // SHADOW_SCALE), 1))
        self._light = self.ctx.texture(size, 1)
        self._light.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._light.repeat_x = self._light.repeat_y = False
        self._light_fbo = self.ctx.framebuffer([self._light])

    def _reserve_shadows(self, casters: int) -> None:
        """Make the shadow casters' per-instance buffer hold at least `casters`."""
        if casters <= self._shadow_capacity:
            return
        if self._shadow_capacity:
            self._shadow_vao.release()
            self._shadow_buf.release()
        self._shadow_capacity = cap = max(casters, 2 * self._shadow_capacity)
        self._shadow_buf = self.ctx.buffer(reserve=cap * 7 * 4)
        self._shadow_vao = self.ctx.vertex_array(
            self.programs["shadow"], [(self._corners, "2f", "in_corner"),
                                      (self._shadow_buf, SHADOW_FMT, "in_a", "in_b", "in_radius")])

    @classmethod
    def headless(cls, width: int, height: int, palette: Palette | None = None,
                 camera: Camera | None = None, samples: int = 0, avatar=None) -> "Renderer":
        """A renderer on an offscreen EGL context (no display needed); read frames with `read_rgb`."""
        try:
            ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as exc:  # noqa: BLE001 - any EGL failure means the same to the user
            msg = " ".join(str(exc).split()) or type(exc).__name__
            raise MidgetError(f"OpenGL through EGL is not available ({msg}); "
                              "install Mesa's EGL (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri)") from None
        renderer = cls(ctx, (width, height), palette, camera, framebuffer=None, avatar=avatar)
        renderer._owns_context = True
        renderer._samples = samples
        renderer._make_offscreen(width, height)
        return renderer

    def _make_offscreen(self, width: int, height: int) -> None:
        ctx, samples = self.ctx, self._samples
        self._offscreen = [
            ctx.renderbuffer((width, height), 4, samples=samples),
            ctx.depth_renderbuffer((width, height), samples=samples),
        ]
        self.framebuffer = ctx.framebuffer(self._offscreen[:1], self._offscreen[1])
        self._resolve = None
        if samples:
            rb = ctx.renderbuffer((width, height), 4)
            self._offscreen.append(rb)
            self._resolve = ctx.framebuffer([rb])

    def resize(self, width: int, height: int) -> None:
        """New framebuffer size (a resized window, or a new offscreen size)."""
        width, height = max(int(width), 1), max(int(height), 1)
        if (width, height) == (self.width, self.height):
            return
        self.width, self.height = width, height
        if self._offscreen:
            for obj in (self.framebuffer, self._resolve, *self._offscreen):
                if obj is not None:
                    obj.release()
            self._make_offscreen(width, height)
        self._light_fbo.release()
        self._light.release()
        self._make_light_target()

    # -------------------------------------------------------------- scene

    def place(self, poses: Sequence[np.ndarray], offsets: Sequence[float] | None = None) -> list[np.ndarray]:
        """Joint positions as drawn: pose i moved by x offset i, floor moved to y = 0.

        poses: list of (24, 3) arrays (metres, y-up). offsets: x offset per dancer,
        or None for `dancer_offsets(len(poses), palette.spacing)`. Updates the floor
        tracker when `palette.floor_y` is None.
        """
        arrs = []
        for i, pose in enumerate(poses):
            a = np.asarray(pose, dtype=np.float64)
            if a.shape != (NUM_JOINTS, 3):
                raise MidgetError(f"dancer {i}: pose has shape {a.shape}, expected ({NUM_JOINTS}, 3)")
            if not np.isfinite(a).all():
                raise MidgetError(f"dancer {i}: pose has NaN or infinite coordinates")
            arrs.append(a)
        if offsets is None:
            offsets = dancer_offsets(len(arrs), self.palette.spacing)
        elif len(offsets) != len(arrs):
            raise MidgetError(f"{len(offsets)} offsets given for {len(arrs)} dancers")
        floor = self._floor(arrs)
        return [a + np.array([off, -floor, 0.0]) for a, off in zip(arrs, offsets)]

    def _floor(self, poses: list[np.ndarray]) -> float:
        if self.palette.floor_y is not None:
            return float(self.palette.floor_y)
        if not poses:
            return self.floor.height or 0.0
        return self.floor.update(min(float(p[:, 1].min()) for p in poses))

    def dancer_colors(self, n: int, colors=None) -> list[tuple[float, float, float]]:
        """Colour of each of n dancers: the given ones, else the palette in turn."""
        if colors is None:
            cycle = self.palette.dancers
            return [tuple(cycle[i % len(cycle)]) for i in range(n)]
        if len(colors) != n:
            raise MidgetError(f"{len(colors)} colours given for {n} dancers")
        return [tuple(float(c) for c in col) for col in colors]

    def _cast_shadows(self, placed: list[np.ndarray]) -> None:
        """The placed dancers' shadow casters into their buffer, and the floor rectangle
        they can darken."""
        self._shadow_count = 0
        self._shadow_rect = None
        if not placed:
            return
        pal = self.palette
        casters = shadow_casters(placed, pal)
        # A segment whose lower end is above the reach casts nothing: skip its quad.
        low = np.minimum(casters[:, 1], casters[:, 4])
        casters = casters[low < pal.shadow_reach]
        if not len(casters):          # every dancer above the reach: no shadow pass
            return
        self._reserve_shadows(len(casters))
        self._shadow_count = len(casters)
        self._shadow_buf.write(casters.astype("f4").tobytes())
        self._shadow_rect = shadow_rect(casters, pal.shadow_blur)

    # -------------------------------------------------------------- drawing

    def draw(self, poses: Sequence[np.ndarray], colors=None, hud: HudState | None = None,
             offsets: Sequence[float] | None = None, rotations=None) -> list[np.ndarray]:
        """Draw one frame of `poses` into this renderer's framebuffer; returns `place(poses)`.
        `rotations`: the poses' local rotations (N, 24, 3, 3) from a rigged model, or None
        (an avatar is then posed through IK of the joints; a skeleton needs none).

        Passes: the shadows' light into the half-resolution light target, then into
        the frame the floor, its grid lines, the shadows multiplied over both, the
        dancers (`dancer_drawer`) and the HUD.
        """
        if offsets is None:
            offsets = dancer_offsets(len(poses), self.palette.spacing)
        placed = self.place(poses, offsets)
        if rotations is not None and len(rotations) != len(placed):
            raise MidgetError(f"{len(rotations)} rotation sets given for {len(placed)} dancers")
        origins = [(float(off), 0.0, 0.0) for off in offsets]
        casters = self.dancer_drawer.update(placed, self.dancer_colors(len(placed), colors), self.palette,
                                            rotations=rotations, origins=origins)
        self._cast_shadows(casters)
        cam = self.camera
        view, proj = cam.view(), cam.projection(self.width / self.height)
        view_proj = _mat(proj @ view)
        ctx = self.ctx
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        shadows = self._draw_shadow_light(view_proj)
        self.framebuffer.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.clear(*self.palette.background, 1.0, depth=1.0)
        self._draw_floor(view_proj)
        if shadows:
            self._shade_floor(view_proj)
        self.dancer_drawer.draw(view, proj)
        if hud is not None:
            self.hud.draw(hud, self.width, self.height)
        return placed

    def _floor_uniforms(self, prog: moderngl.Program, view_proj: bytes) -> None:
        cam = self.camera
        prog["u_view_proj"].write(view_proj)
        prog["u_center"].value = (float(cam.target[0]), float(cam.target[2]))
        prog["u_half"].value = self.palette.floor_half

    def _draw_shadow_light(self, view_proj: bytes) -> bool:
        """The light left by the dancers' blob shadows, into the light target (MIN-blended);
        False when nothing casts a shadow."""
        ctx, pal = self.ctx, self.palette
        if not self._shadow_count or pal.shadow <= 0:
            return False
        prog = self.programs["shadow"]
        self._floor_uniforms(prog, view_proj)
        prog["u_blur"].value = pal.shadow_blur
        prog["u_soft"].value = SHADOW_SOFT
        prog["u_strength"].value = pal.shadow
        prog["u_reach"].value = pal.shadow_reach
        self._light_fbo.use()
        ctx.viewport = (0, 0, *self._light.size)
        self._light_fbo.clear(1.0, 1.0, 1.0, 1.0)
        ctx.enable(moderngl.BLEND)
        ctx.blend_equation = moderngl.MIN
        self._shadow_vao.render(moderngl.TRIANGLE_STRIP, instances=self._shadow_count)
        ctx.blend_equation = moderngl.FUNC_ADD
        ctx.disable(moderngl.BLEND)
        return True

    def _draw_floor(self, view_proj: bytes) -> None:
        """The floor disc (writing depth), then its grid lines blended over it."""
        ctx, pal = self.ctx, self.palette
        prog = self.programs["floor"]
        self._floor_uniforms(prog, view_proj)
        prog["u_floor"].value = tuple(pal.floor)
        prog["u_background"].value = tuple(pal.background)
        ctx.enable(moderngl.DEPTH_TEST)
        self._floor_vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST)
        if pal.grid_cell <= 0:
            return
        lines = int(math.ceil(2.0 * pal.floor_half / pal.grid_cell)) + 1
        prog = self.programs["grid"]
        self._floor_uniforms(prog, view_proj)
        prog["u_cell"].value = pal.grid_cell
        prog["u_lines"].value = lines
        prog["u_pieces"].value = GRID_PIECES
        prog["u_screen"].value = (float(self.width), float(self.height))
        prog["u_grid"].value = tuple(pal.grid)
        prog["u_background"].value = tuple(pal.background)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ZERO, moderngl.ONE
        self._grid_vao.render(moderngl.TRIANGLE_STRIP, instances=2 * lines * GRID_PIECES)
        ctx.disable(moderngl.BLEND)

    def _shade_floor(self, view_proj: bytes) -> None:
        """Multiply the floor inside the shadows' reach by the light target."""
        ctx = self.ctx
        prog = self.programs["shade"]
        prog["u_view_proj"].write(view_proj)
        prog["u_rect"].value = self._shadow_rect
        prog["u_screen"].value = (float(self.width), float(self.height))
        self._light.use(0)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ZERO, moderngl.SRC_COLOR, moderngl.ZERO, moderngl.ONE
        self._shade_vao.render(moderngl.TRIANGLE_STRIP)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        ctx.disable(moderngl.BLEND)

    # -------------------------------------------------------------- output

    def _source(self) -> moderngl.Framebuffer:
        """The framebuffer holding the last frame (resolved when multisampled)."""
        if self._resolve is None:
            return self.framebuffer
        self.ctx.copy_framebuffer(self._resolve, self.framebuffer)
        return self._resolve

    def read_rgb(self) -> np.ndarray:
        """The last frame as (H, W, 3) uint8, first row = top of the image."""
        data = self._source().read(viewport=(0, 0, self.width, self.height), components=3, alignment=1)
        return np.frombuffer(data, dtype=np.uint8).reshape(self.height, self.width, 3)[::-1].copy()

    def read_rgba_into(self, buffer) -> None:
        """Copy the last frame into `buffer` (writable, width * height * 4 bytes) as RGBA,
        first row = BOTTOM of the image: the framebuffer's own layout, so the copy is a
        plain memcpy (a video encoder flips it for free)."""
        self._source().read_into(buffer, viewport=(0, 0, self.width, self.height), components=4)

    def release(self) -> None:
        """Free the GL objects (and the context when this renderer created it)."""
        self.hud.release()
        self.dancer_drawer.release()
        if self._owns_context:
            self.ctx.release()
            _release_egl_thread()

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _release_egl_thread() -> None:
    """Leave this thread with no current EGL context once ours is gone, so a later GLX
    context (a glfw window on X11) can be made current on it."""
    try:
        ctypes.CDLL("libEGL.so.1").eglReleaseThread()
    except (OSError, AttributeError):
        pass
