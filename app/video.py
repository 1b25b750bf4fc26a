"""Headless video export: every frame drawn offscreen and piped into ffmpeg as H.264.

`render_video` draws joints (T, 24, 3) or (N, T, 24, 3), one motion frame per
video frame, with the same `Renderer` as the preview, reads each frame back as
raw RGBA and writes it to the ffmpeg binary shipped in the imageio-ffmpeg wheel,
which encodes H.264 (yuv420p, so every player accepts it) and muxes the song in as
AAC. A writer thread hands frame k to ffmpeg while frame k + 1 is drawn. The video
is written to OUT.partial.EXT and renamed to OUT at the end, so a failed or
interrupted export never leaves a file that looks complete.

The camera follows the dancers' mean root on the floor, smoothed forwards and
backwards in time (the whole motion is known), so a travelling dancer stays in
frame without the camera lagging behind.

`probe_video` reads back what a file holds (duration, frames, fps, size, streams)
with the same ffmpeg binary.
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from app.hud import HudState
from app.render_bench import demo_motion
from app.renderer import Palette, Renderer, dancer_offsets
from midget.errors import MidgetError
from midget.skeleton import NUM_JOINTS

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv")
MIN_SIDE, MAX_SIDE = 16, 8192
CAMERA_HEIGHT = 0.9    # metres above the floor that the camera looks at
FOLLOW_SIGMA_S = 0.6   # seconds: width of the camera path's smoothing
FRAME_QUEUE = 2        # frames drawn ahead of the encoder
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                "slower", "veryslow")

HudSource = HudState | Callable[[int], HudState | None] | None


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary from the imageio-ffmpeg wheel."""
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as exc:
        raise MidgetError(f"ffmpeg: not available from imageio-ffmpeg ({exc}); "
                          "reinstall midget-live") from None


# ----------------------------------------------------------------------------- inputs

def as_dancers(joints, name: str = "joints") -> np.ndarray:
    """(T, 24, 3) or (N, T, 24, 3) -> float64 (N, T, 24, 3), finite, at least one frame."""
    a = np.asarray(joints, dtype=np.float64)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[2:] != (NUM_JOINTS, 3) or a.shape[0] < 1:
        raise MidgetError(f"{name}: shape {np.shape(joints)}, expected (T, {NUM_JOINTS}, 3) "
                          f"or (N, T, {NUM_JOINTS}, 3)")
    if a.shape[1] < 1:
        raise MidgetError(f"{name}: no frames to render")
    if not np.isfinite(a).all():
        raise MidgetError(f"{name}: NaN or infinite coordinates")
    return a


def check_size(size: Sequence[int], out: Path) -> tuple[int, int]:
    """(width, height) as ints; odd sizes are refused (yuv420p halves both axes for colour)."""
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise MidgetError(f"{out}: video size {size!r} is not (width, height)") from None
    if not (MIN_SIDE <= w <= MAX_SIDE and MIN_SIDE <= h <= MAX_SIDE):
        raise MidgetError(f"{out}: video size {w}x{h} out of range "
                          f"({MIN_SIDE}..{MAX_SIDE} pixels a side)")
    if w % 2 or h % 2:
        raise MidgetError(f"{out}: video size {w}x{h} is odd; H.264 (yuv420p) needs an even width "
                          f"and height, e.g. {w + w % 2}x{h + h % 2}")
    return w, h


def partial_path(out: Path) -> Path:
    """Where the video is written until it is complete: OUT.partial.EXT."""
    return out.with_name(f"{out.stem}.partial{out.suffix}")


def _check_output(out: Path) -> Path:
    """Fail now, with one line, if the video cannot be written at `out`."""
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise MidgetError(f"{out}: expected a video file name ending in {', '.join(VIDEO_SUFFIXES)}")
    if out.is_dir():
        raise MidgetError(f"{out}: is a directory")
    part = partial_path(out)
    try:
        with open(part, "wb"):
            pass
    except OSError as exc:
        raise MidgetError(f"{out}: cannot write the video ({exc.strerror or exc})") from None
    return part


def _check_audio(audio: Path) -> None:
    if not audio.is_file():
        raise MidgetError(f"{audio}: audio file not found")
    if not _probe_text(audio)["has_audio"]:
        raise MidgetError(f"{audio}: no audio stream that ffmpeg can read")


# ----------------------------------------------------------------------------- camera

def follow_path(roots_xz: np.ndarray, fps: float, sigma_s: float = FOLLOW_SIGMA_S) -> np.ndarray:
    """Smoothed camera target path (T, 2) from the dancers' mean root xz (T, 2).

    A Gaussian of `sigma_s` seconds, applied forwards and backwards in time, so the
    camera has no lag; the ends are held (the path neither starts nor ends drifting).
    """
    from scipy.ndimage import gaussian_filter1d

    path = np.asarray(roots_xz, dtype=np.float64)
    sigma = sigma_s * fps
    if len(path) < 2 or sigma <= 0:
        return path.copy()
    return gaussian_filter1d(path, sigma, axis=0, mode="nearest")


def camera_targets(dancers: np.ndarray, fps: float, spacing: float, scale: float = 1.0) -> np.ndarray:
    """(T, 2) camera target xz for dancers (N, T, 24, 3) laid out side by side; `scale`: the
    avatar's size against the dancer's (its path is scaled about its place in the row)."""
    offsets = dancer_offsets(dancers.shape[0], spacing)
    roots = scale * dancers[:, :, 0, [0, 2]] + np.stack([offsets, np.zeros_like(offsets)], -1)[:, None]
    return follow_path(roots.mean(0), fps)


# ----------------------------------------------------------------------------- ffmpeg

def _encode_command(part: Path, size: tuple[int, int], fps: float, audio: Path | None,
                    duration: float, preset: str, crf: int) -> list[str]:
    w, h = size
    cmd = [ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y",
           "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{w}x{h}", "-framerate", f"{fps:g}",
           "-i", "pipe:0"]
    if audio is not None:
        cmd += ["-t", f"{duration:.6f}", "-i", str(audio)]  # the song trimmed to the video
    cmd += ["-map", "0:v:0", "-vf", "vflip",  # frames arrive bottom row first
            "-c:v", "libx264", "-preset", preset, "-crf", str(crf), "-pix_fmt", "yuv420p"]
    if audio is not None:
        cmd += ["-map", "1:a:0", "-c:a", "aac", "-b:a", "192k"]
    if part.suffix.lower() in (".mp4", ".mov"):
        cmd += ["-movflags", "+faststart"]
    return cmd + [str(part)]


class FramePipe:
    """Raw frames into ffmpeg's stdin from a writer thread.

    `buffer()` gives a free frame buffer (blocking while the encoder is behind),
    `submit(buf)` queues it for writing. A dead encoder surfaces as a MidgetError
    at the next `buffer()` or at `finish()`.
    """

    def __init__(self, cmd: list[str], frame_bytes: int, out: Path, depth: int = FRAME_QUEUE):
        self.out = out
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                     stderr=self._log)
        self._free: queue.Queue = queue.Queue()
        self._full: queue.Queue = queue.Queue()
        for _ in range(depth):
            self._free.put(bytearray(frame_bytes))
        self._broken = False
        self._thread = threading.Thread(target=self._write, name="ffmpeg-writer", daemon=True)
        self._thread.start()

    def _write(self) -> None:
        while (buf := self._full.get()) is not None:
            if not self._broken:
                try:
                    self.proc.stdin.write(buf)
                except (BrokenPipeError, OSError):
                    self._broken = True
            self._free.put(buf)

    def buffer(self) -> bytearray:
        buf = self._free.get()
        if self._broken:
            self._free.put(buf)
            raise MidgetError(f"{self.out}: the video encoder stopped: {self._error_line()}")
        return buf

    def submit(self, buf: bytearray) -> None:
        self._full.put(buf)

    def finish(self) -> None:
        """Write what is queued, close the pipe and wait for ffmpeg to finish the file."""
        self._full.put(None)
        self._thread.join()
        try:
            self.proc.stdin.close()
        except OSError:
            self._broken = True
        code = self.proc.wait()
        if code != 0 or self._broken:
            raise MidgetError(f"{self.out}: the video encoder failed: {self._error_line()}")

    def abort(self) -> None:
        """Stop ffmpeg at once (rendering failed)."""
        self.proc.kill()
        self._full.put(None)
        self._thread.join()
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.proc.wait()

    def _error_line(self) -> str:
        """ffmpeg's first error message (the cause; later lines are consequences)."""
        self.proc.poll()
        self._log.seek(0)
        lines = [re.sub(r"^\[[^\]]* @ 0x[0-9a-f]+\] ", "", ln.strip())
                 for ln in self._log.read().decode(errors="replace").splitlines() if ln.strip()]
        return lines[0] if lines else f"ffmpeg exited with code {self.proc.returncode}"

    def close(self) -> None:
        self._log.close()


# ----------------------------------------------------------------------------- export

def _hud_at(hud: HudSource, frame: int) -> HudState | None:
    state = hud(frame) if callable(hud) else hud
    return None if state is None else replace(state, show_help=False, hint=False)


def render_video(joints, out_path, audio_path=None, size: Sequence[int] = (1280, 720),
                 fps: float = 60.0, colors=None, palette: Palette | None = None, progress: bool = True,
                 hud: HudSource = None, preset: str = "ultrafast", crf: int = 20, rotations=None,
                 avatar=None) -> dict:
    """Render joints to an H.264 video at `out_path`, with the song when `audio_path` is given.

    joints: (T, 24, 3) or (N, T, 24, 3) metres, y-up, one frame per video frame at
    `fps`. size: (width, height), both even. colors: one RGB per dancer, or None for
    the palette. hud: None, a `HudState`, or a function frame index -> HudState (the
    key hint and help panel are never shown in a video). The audio is trimmed to the
    video's length; a shorter song just ends early. preset / crf: x264's speed preset
    and quality (lower is better); "ultrafast" is the cheapest (about 10 ms of CPU
    per 1280x720 frame on a 2-core machine), "veryfast" makes files about 4x smaller
    for about twice the encoding time. avatar: a `midget.avatar.Avatar` the dancers are drawn
    as (posed from `rotations`, (T, 24, 3, 3) or (N, T, 24, 3, 3), a rigged model's, else
    through IK of the joints). Returns {"path", "frames", "duration", "wall_s"}.
    """
    out = Path(out_path)
    dancers = as_dancers(joints)
    rot = None
    if rotations is not None:
        rot = np.asarray(rotations, dtype=np.float32)
        rot = rot[None] if rot.ndim == 4 else rot
        if rot.shape != dancers.shape[:3] + (3, 3):
            raise MidgetError(f"{out}: rotations have shape {np.shape(rotations)}, expected "
                              f"{dancers.shape[1:3] + (3, 3)} or {dancers.shape[:3] + (3, 3)}")
    w, h = check_size(size, out)
    if not (np.isfinite(fps) and 0 < fps <= 1000):
        raise MidgetError(f"{out}: fps must be in (0, 1000], got {fps}")
    if preset not in X264_PRESETS:
        raise MidgetError(f"{out}: x264 preset {preset!r} unknown; one of {', '.join(X264_PRESETS)}")
    if not 0 <= int(crf) <= 51:
        raise MidgetError(f"{out}: crf {crf} out of range (0..51, lower is better)")
    n, frames = dancers.shape[:2]
    palette = palette or Palette()
    audio = None if audio_path is None else Path(audio_path)
    if audio is not None:
        _check_audio(audio)
    part = _check_output(out)
    duration = frames / fps
    start = time.perf_counter()
    pipe = None
    try:
        with Renderer.headless(w, h, palette=palette, avatar=avatar) as renderer:
            colors = renderer.dancer_colors(n, colors)
            renderer.camera.frame_row(n, palette.spacing, w / h)
            targets = camera_targets(dancers, fps, palette.spacing, 1.0 if avatar is None else avatar.rest.scale)
            pipe = FramePipe(_encode_command(part, (w, h), fps, audio, duration, preset, crf),
                             w * h * 4, out)
            _render_frames(renderer, pipe, dancers, targets, colors, hud, progress, out.name, rot)
        pipe.finish()
        os.replace(part, out)
    except BaseException:
        if pipe is not None and pipe.proc.poll() is None:
            pipe.abort()
        part.unlink(missing_ok=True)
        raise
    finally:
        if pipe is not None:
            pipe.close()
    return {"path": str(out), "frames": frames, "duration": duration,
            "wall_s": time.perf_counter() - start}


def _render_frames(renderer: Renderer, pipe: FramePipe, dancers: np.ndarray, targets: np.ndarray,
                   colors, hud: HudSource, progress: bool, name: str, rotations=None) -> None:
    from tqdm import tqdm

    n, frames = dancers.shape[:2]
    cam = renderer.camera
    with tqdm(total=frames, unit="frame", desc=name, disable=not progress, leave=False) as bar:
        for t in range(frames):
            cam.target = (float(targets[t, 0]), CAMERA_HEIGHT, float(targets[t, 1]))
            renderer.draw([dancers[i, t] for i in range(n)], colors, _hud_at(hud, t),
                          rotations=None if rotations is None else rotations[:, t])
            buf = pipe.buffer()
            renderer.read_rgba_into(buf)
            pipe.submit(buf)
            bar.update()


# ----------------------------------------------------------------------------- probing

_DURATION = re.compile(r"Duration: (\d+):(\d+):(\d+(?:\.\d+)?)")
_VIDEO = re.compile(r"Stream #\S+.*?: Video: (\w+)(.*)")
_SIZE = re.compile(r"[ ,](\d{2,5})x(\d{2,5})[ ,\]]")
_FPS = re.compile(r"([\d.]+) fps")
_PIX = re.compile(r", (yuv\w+|yuvj\w+|rgb\w+|bgr\w+|gray\w*|nv12)\b")
_AUDIO = re.compile(r"Stream #\S+.*?: Audio: (\w+)")


def _probe_text(path: Path) -> dict:
    """What `ffmpeg -i path` prints about the file, parsed (no frame count)."""
    res = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", str(path)],
                         capture_output=True, text=True, errors="replace")
    text = res.stderr
    info = {"duration": None, "fps": None, "width": None, "height": None, "video_codec": None,
            "pix_fmt": None, "has_audio": False, "audio_codec": None}
    if (m := _DURATION.search(text)) is not None:
        hh, mm, ss = m.groups()
        info["duration"] = int(hh) * 3600 + int(mm) * 60 + float(ss)
    if (m := _VIDEO.search(text)) is not None:
        info["video_codec"], rest = m.group(1), m.group(2)
        if (s := _SIZE.search(rest)) is not None:
            info["width"], info["height"] = int(s.group(1)), int(s.group(2))
        if (f := _FPS.search(rest)) is not None:
            info["fps"] = float(f.group(1))
        if (p := _PIX.search(rest)) is not None:
            info["pix_fmt"] = p.group(1)
    if (m := _AUDIO.search(text)) is not None:
        info["has_audio"], info["audio_codec"] = True, m.group(1)
    if info["duration"] is None and info["video_codec"] is None and not info["has_audio"]:
        last = next((ln.strip() for ln in reversed(text.splitlines()) if ln.strip()), "unreadable")
        raise MidgetError(f"{path}: ffmpeg cannot read it ({last})")
    return info


def _count_frames(path: Path) -> int:
    """Video frames in the file, counted by remuxing the stream to nowhere (no decoding)."""
    res = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error",
                          "-i", str(path), "-map", "0:v:0", "-c", "copy", "-f", "null", "-",
                          "-progress", "pipe:1"], capture_output=True, text=True, errors="replace")
    counts = re.findall(r"^frame=(\d+)", res.stdout, flags=re.M)
    return int(counts[-1]) if counts else 0


def probe_video(path) -> dict:
    """What a video file holds: duration (s, the container's), frames, fps, width, height,
    has_audio, and video_codec, pix_fmt, audio_codec (None where absent)."""
    p = Path(path)
    if not p.is_file():
        raise MidgetError(f"{p}: video file not found")
    info = _probe_text(p)
    info["frames"] = _count_frames(p) if info["video_codec"] else 0
    return info


# ----------------------------------------------------------------------------- benchmark

def bench_export(seconds: float = 5.0, size: Sequence[int] = (1280, 720), fps: float = 60.0,
                 dancers: int = 1, preset: str = "ultrafast", out_dir=None) -> dict:
    """Print and return the cost of a headless export of the demo dance (with HUD).

    "s_per_s" is seconds of wall clock per second of video (below 1 = faster than
    real time); "render_cpu_ms" is this process's CPU time per frame (drawing and
    read-back, Mesa's rasteriser threads included) and "encode_cpu_ms" ffmpeg's.
    """
    frames = max(int(round(seconds * fps)), 1)
    base = demo_motion()
    loop = np.concatenate([base] * (frames // len(base) + 1))[:frames]
    joints = np.stack([np.roll(loop, 17 * i, axis=0) for i in range(dancers)])
    joints[..., 0] += np.linspace(0.0, 0.5 * seconds, frames)[None, :, None]  # travel 0.5 m/s
    hud = lambda t: HudState(bpm=120.0, beat_flash=(t % 30) / 30.0, dancers=dancers)  # noqa: E731
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cpu0, child0 = time.process_time(), os.times()
        res = render_video(joints, Path(tmp) / "bench.mp4", size=size, fps=fps, progress=False,
                           hud=hud, preset=preset)
        child1 = os.times()
        render_cpu = time.process_time() - cpu0
    encode_cpu = (child1.children_user + child1.children_system
                  - child0.children_user - child0.children_system)
    out = {"frames": frames, "s_per_s": res["wall_s"] / res["duration"],
           "render_cpu_ms": 1000.0 * render_cpu / frames, "encode_cpu_ms": 1000.0 * encode_cpu / frames}
    w, h = size
    print(f"video export {w}x{h} at {fps:g} fps, {dancers} dancer{'s' if dancers > 1 else ''}, "
          f"x264 {preset}: {out['s_per_s']:.2f} s per second of video "
          f"({'faster' if out['s_per_s'] < 1 else 'slower'} than real time); per frame "
          f"{out['render_cpu_ms']:.1f} ms CPU drawing, {out['encode_cpu_ms']:.1f} ms CPU encoding")
    return out
