"""OpenGL skeleton renderer: dancers on a floor, windowed (glfw) or headless (EGL).

One `Renderer` draws one frame from joint positions: bones as instanced
cylinders, joints as instanced spheres, a floor grid with the dancers' soft
shadows, and an optional HUD. The same class draws into a glfw window (`Window`)
or into an offscreen framebuffer made through EGL (`Renderer.headless`), so the
preview and video export share every line of drawing code.

Coordinates: poses are (24, 3) SMPL joints in metres, y-up. The renderer places
dancer i at an x offset (side by side, `Style.spacing` apart unless the caller
gives offsets) and moves the floor to y = 0: either the fixed `Style.floor_y` or,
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
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from importlib import resources
from typing import Callable, Sequence

import moderngl
import numpy as np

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
    1.0,        # head (its sphere is `Style.head_radius`)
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

DEFAULT_PALETTE = (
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
class Style:
    """Look of the scene; colours are RGB in 0..1 (background and dancers can be keyed)."""

    background: tuple[float, float, float] = (0.05, 0.05, 0.07)
    floor: tuple[float, float, float] = (0.19, 0.2, 0.23)
    grid: tuple[float, float, float] = (0.32, 0.33, 0.38)
    palette: tuple[tuple[float, float, float], ...] = DEFAULT_PALETTE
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


# ----------------------------------------------------------------------------- renderer

BONE_FMT = "3f 3f 1f 3f/i"   # a, b, radius, colour
JOINT_FMT = "3f 1f 3f/i"     # centre, radius, colour
SHADOW_FMT = "3f 3f 1f/i"    # a, b, radius


class Renderer:
    """Draws dancers, floor, shadows and HUD into a framebuffer of a moderngl context."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], style: Style | None = None,
                 camera: Camera | None = None, framebuffer: moderngl.Framebuffer | None = None):
        self.ctx = ctx
        self.style = style or Style()
        self.camera = camera or Camera()
        self.framebuffer = framebuffer if framebuffer is not None else ctx.screen
        self.width, self.height = int(size[0]), int(size[1])
        self.programs = {name: load_program(ctx, name) for name in PROGRAMS}
        self.hud = HudRenderer(ctx, self.programs["hud"])
        self.floor = FloorTracker()
        self._capacity = 0
        self._n = self._shadow_count = 0
        self._owns_context = False  # set by `headless`, which also owns offscreen buffers
        self._samples = 0
        self._offscreen: list = []
        self._resolve: moderngl.Framebuffer | None = None
        self._shadow_rect: tuple[float, float, float, float] | None = None
        self._build_static()
        self._make_light_target()
        self._reserve(4)

    # -------------------------------------------------------------- setup

    def _build_static(self) -> None:
        ctx = self.ctx
        cyl_v, cyl_i = cylinder_mesh()
        sph_v, sph_i = sphere_mesh()
        self._cyl = (ctx.buffer(cyl_v.tobytes()), ctx.buffer(cyl_i.tobytes()))
        self._sph = (ctx.buffer(sph_v.tobytes()), ctx.buffer(sph_i.tobytes()))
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

    def _reserve(self, dancers: int) -> None:
        """Make the per-instance buffers hold at least `dancers` dancers."""
        if dancers <= self._capacity:
            return
        if self._capacity:
            for obj in (self._bone_vao, self._joint_vao, self._shadow_vao,
                        self._bone_buf, self._joint_buf, self._shadow_buf):
                obj.release()
        self._capacity = cap = max(dancers, 2 * self._capacity)
        nb, nj = len(BONES), NUM_JOINTS
        self._bone_buf = self.ctx.buffer(reserve=cap * nb * 10 * 4)
        self._joint_buf = self.ctx.buffer(reserve=cap * nj * 7 * 4)
        self._shadow_buf = self.ctx.buffer(reserve=cap * (nb + 2) * 7 * 4)
        p = self.programs
        self._bone_vao = self.ctx.vertex_array(
            p["bone"], [(self._cyl[0], "3f", "in_pos"),
                        (self._bone_buf, BONE_FMT, "in_a", "in_b", "in_radius", "in_color")],
            index_buffer=self._cyl[1])
        self._joint_vao = self.ctx.vertex_array(
            p["joint"], [(self._sph[0], "3f", "in_pos"),
                         (self._joint_buf, JOINT_FMT, "in_center", "in_radius", "in_color")],
            index_buffer=self._sph[1])
        self._shadow_vao = self.ctx.vertex_array(
            p["shadow"], [(self._corners, "2f", "in_corner"),
                          (self._shadow_buf, SHADOW_FMT, "in_a", "in_b", "in_radius")])

    @classmethod
    def headless(cls, width: int, height: int, style: Style | None = None,
                 camera: Camera | None = None, samples: int = 0) -> "Renderer":
        """A renderer on an offscreen EGL context (no display needed); read frames with `read_rgb`."""
        try:
            ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as exc:  # noqa: BLE001 - any EGL failure means the same to the user
            msg = " ".join(str(exc).split()) or type(exc).__name__
            raise MidgetError(f"OpenGL through EGL is not available ({msg}); "
                              "install Mesa's EGL (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri)") from None
        renderer = cls(ctx, (width, height), style, camera, framebuffer=None)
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
        or None for `dancer_offsets(len(poses), style.spacing)`. Updates the floor
        tracker when `style.floor_y` is None.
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
            offsets = dancer_offsets(len(arrs), self.style.spacing)
        elif len(offsets) != len(arrs):
            raise MidgetError(f"{len(offsets)} offsets given for {len(arrs)} dancers")
        floor = self._floor(arrs)
        return [a + np.array([off, -floor, 0.0]) for a, off in zip(arrs, offsets)]

    def _floor(self, poses: list[np.ndarray]) -> float:
        if self.style.floor_y is not None:
            return float(self.style.floor_y)
        if not poses:
            return self.floor.height or 0.0
        return self.floor.update(min(float(p[:, 1].min()) for p in poses))

    def dancer_colors(self, n: int, colors=None) -> list[tuple[float, float, float]]:
        """Colour of each of n dancers: the given ones, else the palette in turn."""
        if colors is None:
            pal = self.style.palette
            return [tuple(pal[i % len(pal)]) for i in range(n)]
        if len(colors) != n:
            raise MidgetError(f"{len(colors)} colours given for {n} dancers")
        return [tuple(float(c) for c in col) for col in colors]

    def _fill_instances(self, placed: list[np.ndarray], colors) -> None:
        st = self.style
        n = len(placed)
        self._reserve(n)
        parent = np.array([p for p, _ in BONES])
        child = np.array([c for _, c in BONES])
        radii = (_SCALE * st.joint_radius).astype("f4")
        radii[HEAD] = st.head_radius
        bones, joints, shadows = [], [], []
        for pos, col in zip(placed, colors):
            pos = pos.astype("f4")
            col = np.broadcast_to(np.asarray(col, dtype="f4"), (NUM_JOINTS, 3))
            r_bone = (_SCALE[child] * st.bone_radius)[:, None]
            bones.append(np.hstack([pos[parent], pos[child], r_bone, col[: len(BONES)]]))
            joints.append(np.hstack([pos, radii[:, None], col]))
            r_cast = np.maximum(radii[parent], radii[child])[:, None]
            shadows.append(np.hstack([pos[parent], pos[child], r_cast]))
            shadows.append(np.hstack([pos[HEAD], pos[HEAD], radii[HEAD:HEAD + 1]])[None])
            # A wide contact shadow between the ankles grounds the feet.
            shadows.append(np.hstack([pos[7], pos[8], [FEET_SHADOW]])[None])
        self._n = n
        self._shadow_count = 0
        self._shadow_rect = None
        if n:
            self._bone_buf.write(np.concatenate(bones).astype("f4").tobytes())
            self._joint_buf.write(np.concatenate(joints).astype("f4").tobytes())
            casters = np.concatenate(shadows)
            # A segment whose lower end is above the reach casts nothing: skip its quad.
            low = np.minimum(casters[:, 1], casters[:, 4])
            casters = casters[low < st.shadow_reach]
            self._shadow_count = len(casters)
            self._shadow_buf.write(casters.astype("f4").tobytes())
            self._shadow_rect = shadow_rect(casters, st.shadow_blur)

    # -------------------------------------------------------------- drawing

    def draw(self, poses: Sequence[np.ndarray], colors=None, hud: HudState | None = None,
             offsets: Sequence[float] | None = None) -> list[np.ndarray]:
        """Draw one frame of `poses` into this renderer's framebuffer; returns `place(poses)`.

        Passes: the shadows' light into the half-resolution light target, then into
        the frame the floor, its grid lines, the shadows multiplied over both, the
        dancers and the HUD.
        """
        placed = self.place(poses, offsets)
        self._fill_instances(placed, self.dancer_colors(len(placed), colors))
        cam = self.camera
        view, proj = cam.view(), cam.projection(self.width / self.height)
        view_proj = _mat(proj @ view)
        ctx = self.ctx
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.DEPTH_TEST)
        shadows = self._draw_shadow_light(view_proj)
        self.framebuffer.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.clear(*self.style.background, 1.0, depth=1.0)
        self._draw_floor(view_proj)
        if shadows:
            self._shade_floor(view_proj)
        self._draw_dancers(view, proj)
        if hud is not None:
            self.hud.draw(hud, self.width, self.height)
        return placed

    def _floor_uniforms(self, prog: moderngl.Program, view_proj: bytes) -> None:
        st, cam = self.style, self.camera
        prog["u_view_proj"].write(view_proj)
        prog["u_center"].value = (float(cam.target[0]), float(cam.target[2]))
        prog["u_half"].value = st.floor_half

    def _draw_shadow_light(self, view_proj: bytes) -> bool:
        """The light left by the dancers' blob shadows, into the light target (MIN-blended);
        False when nothing casts a shadow."""
        ctx, st = self.ctx, self.style
        if not self._shadow_count or st.shadow <= 0:
            return False
        prog = self.programs["shadow"]
        self._floor_uniforms(prog, view_proj)
        prog["u_blur"].value = st.shadow_blur
        prog["u_soft"].value = SHADOW_SOFT
        prog["u_strength"].value = st.shadow
        prog["u_reach"].value = st.shadow_reach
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
        ctx, st = self.ctx, self.style
        prog = self.programs["floor"]
        self._floor_uniforms(prog, view_proj)
        prog["u_floor"].value = tuple(st.floor)
        prog["u_background"].value = tuple(st.background)
        ctx.enable(moderngl.DEPTH_TEST)
        self._floor_vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST)
        if st.grid_cell <= 0:
            return
        lines = int(math.ceil(2.0 * st.floor_half / st.grid_cell)) + 1
        prog = self.programs["grid"]
        self._floor_uniforms(prog, view_proj)
        prog["u_cell"].value = st.grid_cell
        prog["u_lines"].value = lines
        prog["u_pieces"].value = GRID_PIECES
        prog["u_screen"].value = (float(self.width), float(self.height))
        prog["u_grid"].value = tuple(st.grid)
        prog["u_background"].value = tuple(st.background)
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

    def _draw_dancers(self, view, proj) -> None:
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


# ----------------------------------------------------------------------------- window

KEY_ACTIONS = {
    " ": "pause", "r": "record", "n": "new_seed", "+": "temp_up", "=": "temp_up",
    "-": "temp_down", "_": "temp_down", "c": "camera", "f": "fullscreen", "h": "help",
    "q": "quit", "]": "add_dancer", "[": "remove_dancer", "b": "next_bundle", "y": "next_style",
}


DEFAULT_FPS = 60.0  # the preview's frame rate cap (`midget live --fps`)


class FramePacer:
    """Deadlines `1 / rate` apart for a render loop that must not spin.

    `wait()` returns at the current frame's deadline, sleeping (or waiting for window
    events: `sleep(seconds)`, which may return early and is then called again) until it
    comes; the next deadline is one period later. A frame that ends less than a period
    late starts at once (the schedule holds); one that ends a whole period late starts a
    new schedule from now instead of a burst of frames catching up.
    """

    def __init__(self, rate: float, clock: Callable[[], float] = time.perf_counter):
        self.rate = float(rate)
        self.period = 1.0 / self.rate
        self.clock = clock
        self.deadline: float | None = None

    def wait(self, sleep: Callable[[float], None] = time.sleep) -> float:
        """Wait for the current frame's deadline; returns the seconds slept."""
        now = self.clock()
        target = now if self.deadline is None else self.deadline
        if now > target + self.period:        # a whole period late: a new schedule from now
            target = now
        start = now
        while now < target:
            sleep(target - now)
            now = self.clock()
        self.deadline = target + self.period
        return now - start


def _refresh_rate(glfw) -> float | None:
    """The primary monitor's refresh rate in Hz (None when it reports none)."""
    monitor = glfw.get_primary_monitor()
    mode = glfw.get_video_mode(monitor) if monitor else None
    rate = getattr(mode, "refresh_rate", 0) if mode else 0
    return float(rate) if rate and rate > 0 else None


def _require_display() -> None:
    """Fail with one line when there is no display server to open a window on."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise MidgetError("no display to open the preview window on (DISPLAY and WAYLAND_DISPLAY "
                          "are not set); use `midget render` for headless output")


class Window:
    """A glfw preview window around a `Renderer`: vsync, resizable, fullscreen, keys, mouse.

    The window handles what only concerns the view (camera key, fullscreen, help,
    orbit drag, zoom wheel, quit) and passes every key action to `on_key(action)`
    too, so the application can pause, record, reseed or change the temperature.
    Actions: "pause", "record", "new_seed", "temp_up", "temp_down", "add_dancer",
    "remove_dancer", "next_bundle", "next_style", "camera", "fullscreen", "help", "quit". `samples` > 0 asks for multisample antialiasing:
    cheap on a GPU, several times slower on Mesa's CPU rasteriser.

    Pacing: `frame` returns at the next frame's deadline, 1 / rate apart, where the rate
    is the monitor's refresh rate or the `fps` cap, whichever is lower; it sleeps (waiting
    for input events) until then instead of drawing again at once. A swap that vsync
    holds to the display's refresh only moves the schedule along, and a frame that runs
    late starts a new schedule from then rather than hurrying to catch up.
    """

    def __init__(self, width: int = 1280, height: int = 720, title: str = "MIDGET live",
                 on_key: Callable[[str], None] | None = None, style: Style | None = None,
                 camera: Camera | None = None, vsync: bool = True, fullscreen: bool = False,
                 samples: int = 0, fps: float = DEFAULT_FPS):
        import glfw  # imported here: headless use must not need a windowing library

        self._glfw = glfw
        _require_display()
        glfw.ERROR_REPORTING = "ignore"
        if not glfw.init():
            raise MidgetError(f"cannot open the preview window: {self._glfw_error('glfw init failed')}")
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.RESIZABLE, True)
        glfw.window_hint(glfw.SAMPLES, samples)
        self.handle = glfw.create_window(width, height, title, None, None)
        if not self.handle:
            msg = self._glfw_error("window creation failed")
            glfw.terminate()
            raise MidgetError(f"cannot open the preview window: {msg}")
        glfw.make_context_current(self.handle)
        glfw.swap_interval(1 if vsync else 0)
        if not fps > 0:
            raise MidgetError(f"frame rate cap must be positive, got {fps}")
        self.pacer = FramePacer(min(float(fps), _refresh_rate(glfw) or float(fps)))
        self.draw_s = 0.0                  # how long the last frame took to draw and swap
        ctx = moderngl.create_context(require=330)
        fb_w, fb_h = glfw.get_framebuffer_size(self.handle)
        self.renderer = Renderer(ctx, (fb_w, fb_h), style, camera, framebuffer=ctx.screen)
        self.on_key = on_key
        self.show_help = False
        self._windowed = (0, 0, width, height)
        self._drag: tuple[float, float] | None = None
        self._dancers = 0
        glfw.set_framebuffer_size_callback(self.handle, lambda _w, w, h: self.renderer.resize(w, h))
        glfw.set_char_callback(self.handle, self._on_char)
        glfw.set_key_callback(self.handle, self._on_key)
        glfw.set_mouse_button_callback(self.handle, self._on_mouse_button)
        glfw.set_cursor_pos_callback(self.handle, self._on_cursor)
        glfw.set_scroll_callback(self.handle, self._on_scroll)
        if fullscreen:
            self.toggle_fullscreen()

    def _glfw_error(self, fallback: str) -> str:
        code, desc = self._glfw.get_error()
        text = desc.decode(errors="replace") if isinstance(desc, bytes) else desc
        return " ".join((text or fallback).split())

    # -------------------------------------------------------------- input

    def action(self, name: str) -> None:
        """Carry out a key action: the view's own part here, then `on_key`."""
        cam = self.renderer.camera
        if name == "camera":
            cam.next_preset()
        elif name == "fullscreen":
            self.toggle_fullscreen()
        elif name == "help":
            self.show_help = not self.show_help
        elif name == "quit":
            self._glfw.set_window_should_close(self.handle, True)
        if self.on_key is not None:
            self.on_key(name)

    def _on_char(self, _win, codepoint: int) -> None:
        name = KEY_ACTIONS.get(chr(codepoint).lower())
        if name:
            self.action(name)

    def _on_key(self, _win, key: int, _scancode: int, act: int, _mods: int) -> None:
        glfw = self._glfw
        if act != glfw.PRESS:
            return
        if key == glfw.KEY_ESCAPE:
            self.action("quit")
        elif key == glfw.KEY_KP_ADD:
            self.action("temp_up")
        elif key == glfw.KEY_KP_SUBTRACT:
            self.action("temp_down")

    def _on_mouse_button(self, _win, button: int, act: int, _mods: int) -> None:
        glfw = self._glfw
        if button == glfw.MOUSE_BUTTON_LEFT:
            self._drag = glfw.get_cursor_pos(self.handle) if act == glfw.PRESS else None

    def _on_cursor(self, _win, x: float, y: float) -> None:
        if self._drag is not None:
            px, py = self._drag
            self.renderer.camera.orbit(-0.3 * (x - px), 0.3 * (y - py))
            self._drag = (x, y)

    def _on_scroll(self, _win, _dx: float, dy: float) -> None:
        self.renderer.camera.zoom(0.9 ** dy)

    # -------------------------------------------------------------- frames

    def toggle_fullscreen(self) -> None:
        glfw = self._glfw
        if glfw.get_window_monitor(self.handle):
            x, y, w, h = self._windowed
            glfw.set_window_monitor(self.handle, None, x, y, w, h, 0)
            return
        monitor = glfw.get_primary_monitor()
        if not monitor:
            return
        x, y = glfw.get_window_pos(self.handle)
        w, h = glfw.get_window_size(self.handle)
        self._windowed = (x, y, w, h)
        mode = glfw.get_video_mode(monitor)
        glfw.set_window_monitor(self.handle, monitor, 0, 0, mode.size.width, mode.size.height,
                                mode.refresh_rate)

    @property
    def fullscreen(self) -> bool:
        return bool(self._glfw.get_window_monitor(self.handle))

    def should_close(self) -> bool:
        return bool(self._glfw.window_should_close(self.handle))

    def frame(self, poses, colors=None, hud: HudState | None = None, offsets=None) -> bool:
        """Draw and show one frame, then handle input; False once the window should close."""
        r = self.renderer
        if len(poses) != self._dancers:  # reframe the row when dancers come or go
            self._dancers = len(poses)
            r.camera.frame_row(max(self._dancers, 1), r.style.spacing, r.width / r.height)
        if hud is not None:
            hud = replace(hud, show_help=hud.show_help or self.show_help)
        start = time.perf_counter()
        r.draw(poses, colors, hud, offsets)
        self._glfw.swap_buffers(self.handle)
        self.draw_s = time.perf_counter() - start
        self._glfw.poll_events()
        self.pacer.wait(self._wait_events)
        return not self.should_close()

    def _wait_events(self, seconds: float) -> None:
        self._glfw.wait_events_timeout(seconds)

    def read_rgb(self) -> np.ndarray:
        """The back buffer as (H, W, 3) uint8, top row first (for checks; call before `frame` swaps)."""
        return self.renderer.read_rgb()

    def close(self) -> None:
        if self.handle:
            self.renderer.release()
            self.renderer.ctx.release()
            self._glfw.destroy_window(self.handle)
            self.handle = None
            self._glfw.terminate()

    def __enter__(self) -> "Window":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class WindowProcess:
    """The same preview `Window` in a process of its own, for a show whose generation must
    not wait for the drawing: that process holds its own Python lock and Mesa's
    rasteriser threads, at a lower CPU priority (`nice`) when the cores are contended.

    `frame()` has the window's signature: it sends the poses and the HUD across a pipe,
    the window process draws them, swaps, waits for its next frame's deadline (the same
    `FramePacer`) and answers with its input, whose key actions reach `on_key` here
    before `frame` returns. So the caller picks each pose just before it is drawn, and
    waits without holding its lock between frames. `gl_threads` sets Mesa's
    LP_NUM_THREADS (llvmpipe's rasteriser threads; None keeps Mesa's default).
    """

    def __init__(self, width: int = 1280, height: int = 720, title: str = "MIDGET live",
                 on_key: Callable[[str], None] | None = None, style: Style | None = None,
                 fullscreen: bool = False, fps: float = DEFAULT_FPS, nice: int = 0,
                 gl_threads: int | None = None, timeout_s: float = 120.0):
        _require_display()
        if not fps > 0:
            raise MidgetError(f"frame rate cap must be positive, got {fps}")
        self.on_key = on_key
        self.timeout_s = timeout_s
        self.renderer_name = ""
        self._conn, self._proc = _start_window_process(
            dict(width=width, height=height, title=title, style=style, fullscreen=fullscreen, fps=fps),
            {} if gl_threads is None else {"LP_NUM_THREADS": str(int(gl_threads))}, nice)
        kind, info = self._receive()
        if kind == "error":
            self._proc.wait(5.0)
            raise MidgetError(info)
        self.renderer_name = info
        self._open = True
        self.draw_s = 0.0                  # how long the last frame took to draw and swap there

    def _receive(self):
        if not self._conn.poll(self.timeout_s):
            self._proc.kill()
            raise MidgetError(f"the preview window process did not answer within {self.timeout_s:g} s")
        try:
            return self._conn.recv()
        except EOFError:
            try:
                code = self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                code = None
            raise MidgetError(f"the preview window process ended (exit code {code})") from None

    def frame(self, poses, colors=None, hud: HudState | None = None, offsets=None) -> bool:
        """Draw and show one frame in the window process; False once the window should close."""
        if not self._open:
            return False
        poses = [np.asarray(p, dtype=np.float32) for p in poses]
        try:
            self._conn.send(("frame", poses, colors, hud, offsets))
        except (BrokenPipeError, ConnectionResetError, EOFError):
            self._open = False
            return False
        kind, info = self._receive()
        if kind == "error":
            self._open = False
            raise MidgetError(info)
        is_open, actions, self.draw_s = info
        for name in actions:
            if self.on_key is not None:
                self.on_key(name)
        self._open = is_open
        return is_open

    def close(self) -> None:
        if self._proc is None:
            return
        self._open = False
        try:
            self._conn.send(("close",))
        except (BrokenPipeError, ConnectionResetError, EOFError, OSError):
            pass
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(1.0)
        self._conn.close()
        self._proc = None

    def __enter__(self) -> "WindowProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# The window process's program: its first message is (sys.path, options, env, nice).
_CHILD = ("import sys; from multiprocessing.connection import Connection; c = Connection(int(sys.argv[1])); "
          "first = c.recv(); sys.path[:0] = first[0]; from app.renderer import _window_process_main; "
          "_window_process_main(c, *first[1:])")


def _start_window_process(options: dict, env: dict, nice: int):
    """A fresh interpreter running `_window_process_main` on one end of a socket pair (not
    multiprocessing's spawn, which would import the caller's main script again)."""
    from multiprocessing.connection import Connection

    ours, theirs = socket.socketpair()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(theirs.fileno())], pass_fds=(theirs.fileno(),))
    theirs.close()
    conn = Connection(ours.detach())
    conn.send((list(sys.path), options, env, nice))
    return conn, proc


def _window_process_main(conn, options: dict, env: dict, nice: int) -> None:
    """The window process: a `Window` drawing the frames `WindowProcess.frame` sends."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the show's; it closes this window
    os.environ.update(env)            # read by Mesa when the GL context is made
    if nice:
        os.nice(nice)                 # inherited by the rasteriser threads made later
    actions: list[str] = []
    try:
        win = Window(on_key=actions.append, **options)
    except MidgetError as exc:
        conn.send(("error", str(exc)))
        return
    conn.send(("ready", win.renderer.ctx.info["GL_RENDERER"]))
    with win:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return                # the show is gone
            if msg[0] == "close":
                return
            _, poses, colors, hud, offsets = msg
            try:
                is_open = win.frame(poses, colors, hud, offsets)
            except MidgetError as exc:
                conn.send(("error", str(exc)))
                return
            conn.send(("shown", (is_open, actions[:], win.draw_s)))
            actions.clear()


# ----------------------------------------------------------------------------- benchmark

def demo_motion(frames: int = 120, fps: float = 60.0) -> np.ndarray:
    """A deterministic two-second dance loop (frames, 24, 3): arms swing, knees bob, hips sway."""
    from midget.skeleton import fk_np

    t = np.arange(frames) / fps
    beat = 2.0 * np.pi * 2.0 * t  # 120 BPM
    aa = np.zeros((frames, NUM_JOINTS, 3))
    aa[:, 16, 2] = -0.9 + 0.6 * np.sin(beat)        # left shoulder: arm up and down
    aa[:, 17, 2] = 0.9 - 0.6 * np.sin(beat + np.pi)  # right shoulder
    aa[:, 18, 1] = -0.8 * (1 + np.sin(beat)) / 2     # elbows bend
    aa[:, 19, 1] = 0.8 * (1 + np.sin(beat + np.pi)) / 2
    aa[:, 1, 0] = aa[:, 2, 0] = -0.35 * (1 + np.cos(2 * beat)) / 2  # hips flex
    aa[:, 4, 0] = aa[:, 5, 0] = 0.7 * (1 + np.cos(2 * beat)) / 2    # knees bend
    aa[:, 0, 1] = 0.4 * np.sin(beat / 2)             # turn
    root = np.stack([0.15 * np.sin(beat / 2), np.zeros(frames), np.zeros(frames)], -1)
    joints = fk_np(aa, root)
    joints[..., 1] -= joints[..., 1].min(axis=1, keepdims=True)  # feet on y = 0
    return joints.astype(np.float32)


def bench_render(seconds: float = 2.0, width: int = 1280, height: int = 720,
                 dancer_counts: Sequence[int] = (1, 4), samples: int = 0) -> dict[int, dict[str, float]]:
    """Print and return headless frames per second for each dancer count.

    "preview" draws a frame with the HUD and waits for the GPU (glFinish), as a
    window would before swapping; "readback" also copies the frame to host memory
    the way video export does (RGBA into a preallocated buffer, `read_rgba_into`).
    "cpu_ms" is the process CPU time (all threads, so Mesa's llvmpipe rasteriser
    too) per preview frame: on a shared machine it says what a frame costs when
    wall-clock fps are held down by other load.
    """
    motion = demo_motion()
    renderer = Renderer.headless(width, height, samples=samples)
    renderer.camera.frame_row(max(dancer_counts), renderer.style.spacing, width / height)
    print(f"render {width}x{height}, {renderer.ctx.info['GL_RENDERER']}, samples={samples}")
    results: dict[int, dict[str, float]] = {}
    try:
        for n in dancer_counts:
            preview, cpu_ms = _frames_per_second(renderer, motion, n, seconds / 2, False)
            readback, _ = _frames_per_second(renderer, motion, n, seconds / 2, True)
            results[n] = {"preview": preview, "readback": readback, "cpu_ms": cpu_ms}
            print(f"  {n} dancer{'s' if n > 1 else ' '}: {preview:7.1f} fps preview "
                  f"({cpu_ms:.1f} ms CPU/frame), {readback:7.1f} fps with read-back")
    finally:
        renderer.release()
    return results


def _frames_per_second(renderer: Renderer, motion: np.ndarray, n: int, seconds: float,
                       readback: bool) -> tuple[float, float]:
    """(frames per second, process CPU ms per frame) over about `seconds`."""
    hud = HudState(bpm=120.0, latency_ms=20.0, load=0.3, dancers=n, temperature=1.0)
    frame = bytearray(renderer.width * renderer.height * 4)
    for i in range(3):  # warm up: Mesa compiles shader variants on first use
        renderer.draw([motion[i]] * n, hud=hud)
    renderer.ctx.finish()
    frames, start, cpu_start = 0, time.perf_counter(), time.process_time()
    while True:
        poses = [motion[(frames + 17 * i) % len(motion)] for i in range(n)]
        hud.beat_flash = (frames % 30) / 30.0
        renderer.draw(poses, hud=hud)
        if readback:
            renderer.read_rgba_into(frame)
        else:
            renderer.ctx.finish()
        frames += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and frames >= 5:
            return frames / elapsed, 1000.0 * (time.process_time() - cpu_start) / frames
