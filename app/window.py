"""The preview window: a glfw window around a `Renderer`, paced, in this process or its own.

`Window` opens a glfw window with an OpenGL 3.3 core context and draws into it with the
same `Renderer` (app/renderer.py) that video export draws offscreen with; it handles the
keys and the mouse (`KEY_ACTIONS`) and paces the frames (`FramePacer`: the monitor's
refresh rate or the `fps` cap, whichever is lower). `WindowProcess` is that window in a
fresh interpreter of its own (`_window_process_main` on one end of a socket pair), so
the show's generation never waits for the drawing.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Callable

import moderngl
import numpy as np

from app.hud import HudState
from app.renderer import Camera, Palette, Renderer
from midget.avatar import Avatar, load_avatar
from midget.errors import MidgetError

KEY_ACTIONS = {
    " ": "pause", "r": "record", "n": "new_seed", "+": "temp_up", "=": "temp_up",
    "-": "temp_down", "_": "temp_down", "c": "camera", "f": "fullscreen", "h": "help",
    "q": "quit", "]": "add_dancer", "[": "remove_dancer", "b": "next_bundle", "y": "next_style",
    # the beat clock (app/live.py, midget/audio/beatcontrol.py)
    "t": "tap", ",": "nudge_earlier", ".": "nudge_later", "j": "halve", "k": "double", "l": "lock",
    "0": "clock_reset",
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
    "remove_dancer", "next_bundle", "next_style", "tap", "nudge_earlier", "nudge_later", "halve",
    "double", "lock", "clock_reset", "camera", "fullscreen", "help", "quit". `samples` > 0 asks for multisample antialiasing:
    cheap on a GPU, several times slower on Mesa's CPU rasteriser.

    Pacing: `frame` returns at the next frame's deadline, 1 / rate apart, where the rate
    is the monitor's refresh rate or the `fps` cap, whichever is lower; it sleeps (waiting
    for input events) until then instead of drawing again at once. A swap that vsync
    holds to the display's refresh only moves the schedule along, and a frame that runs
    late starts a new schedule from then rather than hurrying to catch up.
    """

    def __init__(self, width: int = 1280, height: int = 720, title: str = "MIDGET live",
                 on_key: Callable[[str], None] | None = None, palette: Palette | None = None,
                 camera: Camera | None = None, vsync: bool = True, fullscreen: bool = False,
                 samples: int = 0, fps: float = DEFAULT_FPS, avatar=None, bone_map=None):
        import glfw  # imported here: only a window opens it (not a WindowProcess's caller, not headless use)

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
        if avatar is not None and not isinstance(avatar, Avatar):   # a file: the dancers drawn as it
            avatar = load_avatar(avatar, bone_map)
        self.renderer = Renderer(ctx, (fb_w, fb_h), palette, camera, framebuffer=ctx.screen, avatar=avatar)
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

    def frame(self, poses, colors=None, hud: HudState | None = None, offsets=None, rotations=None) -> bool:
        """Draw and show one frame, then handle input; False once the window should close.
        `rotations`: the poses' local rotations (N, 24, 3, 3) from a rigged model, or None."""
        r = self.renderer
        if len(poses) != self._dancers:  # reframe the row when dancers come or go
            self._dancers = len(poses)
            r.camera.frame_row(max(self._dancers, 1), r.palette.spacing, r.width / r.height)
        if hud is not None:
            hud = replace(hud, show_help=hud.show_help or self.show_help)
        start = time.perf_counter()
        r.draw(poses, colors, hud, offsets, rotations)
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
    LP_NUM_THREADS (llvmpipe's rasteriser threads; None keeps Mesa's default). `avatar`: a
    .vrm/.glb/.gltf file (and `bone_map`, midget.avatar.load_avatar's) the dancers are drawn
    as, read in the window process.
    """

    def __init__(self, width: int = 1280, height: int = 720, title: str = "MIDGET live",
                 on_key: Callable[[str], None] | None = None, palette: Palette | None = None,
                 fullscreen: bool = False, fps: float = DEFAULT_FPS, nice: int = 0,
                 gl_threads: int | None = None, timeout_s: float = 120.0, avatar=None, bone_map=None):
        _require_display()
        if not fps > 0:
            raise MidgetError(f"frame rate cap must be positive, got {fps}")
        self.on_key = on_key
        self.timeout_s = timeout_s
        self.renderer_name = ""
        self._conn, self._proc = _start_window_process(
            dict(width=width, height=height, title=title, palette=palette, fullscreen=fullscreen, fps=fps,
                 avatar=None if avatar is None else str(avatar), bone_map=None if bone_map is None else str(bone_map)),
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

    def frame(self, poses, colors=None, hud: HudState | None = None, offsets=None, rotations=None) -> bool:
        """Draw and show one frame in the window process; False once the window should close."""
        if not self._open:
            return False
        poses = [np.asarray(p, dtype=np.float32) for p in poses]
        if rotations is not None:
            rotations = np.asarray(rotations, dtype=np.float32)
        try:
            self._conn.send(("frame", poses, colors, hud, offsets, rotations))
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
          "first = c.recv(); sys.path[:0] = first[0]; from app.window import _window_process_main; "
          "_window_process_main(c, *first[1:])")


def _start_window_process(options: dict, env: dict, nice: int):
    """A fresh interpreter running `_window_process_main` on one end of a socket pair (not
    multiprocessing's spawn, which would import the caller's main script again)."""
    ours, theirs = socket.socketpair()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(theirs.fileno())], pass_fds=(theirs.fileno(),))
    theirs.close()
    conn = Connection(ours.detach())
    conn.send((list(sys.path), options, env, nice))
    return conn, proc


def _window_process_main(conn, options: dict, env: dict, nice: int) -> None:
    """The window process: a `Window` drawing the frames `WindowProcess.frame` sends."""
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
            _, poses, colors, hud, offsets, rotations = msg
            try:
                is_open = win.frame(poses, colors, hud, offsets, rotations)
            except MidgetError as exc:
                conn.send(("error", str(exc)))
                return
            conn.send(("shown", (is_open, actions[:], win.draw_s)))
            actions.clear()
