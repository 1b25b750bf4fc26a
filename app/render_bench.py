"""The drawing's benchmark (`midget bench render`) and the demo dance it draws.

`bench_render` times headless frames of the `Renderer`; `demo_motion` is its
deterministic dance loop, which video export's benchmark (`app.video.bench_export`)
and the tests draw too. They live here, beside the renderer rather than in
app/bench_live.py, because they measure the drawing alone (no engine, no model, no
window) and app/video.py needs the demo dance without the live engine's benchmark.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from app.hud import HudState
from app.renderer import Renderer
from midget.skeleton import NUM_JOINTS, fk_np, ik_np


def demo_motion(frames: int = 120, fps: float = 60.0) -> np.ndarray:
    """A deterministic two-second dance loop (frames, 24, 3): arms swing, knees bob, hips sway."""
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
                 dancer_counts: Sequence[int] = (1, 4), samples: int = 0, avatar=None) -> dict[int, dict[str, float]]:
    """Print and return headless frames per second for each dancer count.

    "preview" draws a frame with the HUD and waits for the GPU (glFinish), as a
    window would before swapping; "readback" also copies the frame to host memory
    the way video export does (RGBA into a preallocated buffer, `read_rgba_into`).
    "cpu_ms" is the process CPU time (all threads, so Mesa's llvmpipe rasteriser
    too) per preview frame: on a shared machine it says what a frame costs when
    wall-clock fps are held down by other load. With `avatar` (a midget.avatar.Avatar) the
    dancers are that avatar, posed from the demo dance's rotations (as a rigged model gives
    them) on the CPU and skinned on the GPU.
    """
    motion = demo_motion()
    rotations = ik_np(motion.astype("f8"))[0] if avatar is not None else None       # (T, 24, 3, 3)
    renderer = Renderer.headless(width, height, samples=samples, avatar=avatar)
    renderer.camera.frame_row(max(dancer_counts), renderer.palette.spacing, width / height)
    drawn = "skeleton" if avatar is None else f"avatar {avatar.name} ({avatar.triangles} triangles)"
    print(f"render {width}x{height}, {renderer.ctx.info['GL_RENDERER']}, samples={samples}, {drawn}")
    results: dict[int, dict[str, float]] = {}
    try:
        for n in dancer_counts:
            preview, cpu_ms = _frames_per_second(renderer, motion, n, seconds / 2, False, rotations)
            readback, _ = _frames_per_second(renderer, motion, n, seconds / 2, True, rotations)
            results[n] = {"preview": preview, "readback": readback, "cpu_ms": cpu_ms}
            print(f"  {n} dancer{'s' if n > 1 else ' '}: {preview:7.1f} fps preview "
                  f"({cpu_ms:.1f} ms CPU/frame), {readback:7.1f} fps with read-back")
    finally:
        renderer.release()
    return results


def _frames_per_second(renderer: Renderer, motion: np.ndarray, n: int, seconds: float,
                       readback: bool, rotations=None) -> tuple[float, float]:
    """(frames per second, process CPU ms per frame) over about `seconds`."""
    hud = HudState(bpm=120.0, latency_ms=20.0, load=0.3, dancers=n, temperature=1.0)
    frame = bytearray(renderer.width * renderer.height * 4)
    def rot(frames):
        return None if rotations is None else [rotations[k] for k in frames]

    for i in range(3):  # warm up: Mesa compiles shader variants on first use
        renderer.draw([motion[i]] * n, hud=hud, rotations=rot([i] * n))
    renderer.ctx.finish()
    frames, start, cpu_start = 0, time.perf_counter(), time.process_time()
    while True:
        picked = [(frames + 17 * i) % len(motion) for i in range(n)]
        hud.beat_flash = (frames % 30) / 30.0
        renderer.draw([motion[k] for k in picked], hud=hud, rotations=rot(picked))
        if readback:
            renderer.read_rgba_into(frame)
        else:
            renderer.ctx.finish()
        frames += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and frames >= 5:
            return frames / elapsed, 1000.0 * (time.process_time() - cpu_start) / frames
