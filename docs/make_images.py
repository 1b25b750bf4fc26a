"""Regenerate the README's pictures: a screenshot of the live window and frames of the demo.

    xvfb-run -s "-screen 0 1280x720x24" .venv/bin/python docs/make_images.py
    .venv/bin/python docs/make_images.py avatars      # headless (EGL): the avatar pictures only

needs a display (Xvfb is enough) and the shipped default model. Writes docs/img/live.png
(the live preview on the built-in house song after a few seconds of dancing) and
docs/img/demo_frames.png (four frames of `midget demo`'s video, side by side). `avatars`
writes docs/img/avatars.png (one frame of the default model's dance drawn as the skeleton,
Godette and Mannequiny, through the preview's renderer) and docs/img/avatar_frames.png (four
frames of it on each avatar).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageGrab

IMG = Path(__file__).resolve().parent / "img"
MIDGET = [sys.executable, "-m", "midget"]


def live_screenshot(out: Path, seconds: float = 25.0) -> None:
    proc = subprocess.Popen(MIDGET + ["live", "--input", "synthetic:house", "--no-playback"])
    try:
        time.sleep(seconds)
        if proc.poll() is not None:
            raise SystemExit(f"midget live exited early with code {proc.returncode}")
        ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).convert("RGB").save(out, optimize=True)
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"wrote {out}")


def demo_frames(out: Path, times=(4.0, 8.0, 12.0, 16.0), width: int = 480) -> None:
    import imageio_ffmpeg

    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "demo.mp4"
        subprocess.run(MIDGET + ["demo", "--render", "-o", str(video)], check=True)
        frames = []
        for t in times:
            png = Path(tmp) / f"{t:g}.png"
            subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-ss", f"{t}", "-i",
                            str(video), "-frames:v", "1", str(png)], check=True)
            im = Image.open(png).convert("RGB")
            frames.append(np.asarray(im.resize((width, width * im.height // im.width))))
    Image.fromarray(np.concatenate(frames, axis=1)).save(out, optimize=True)
    print(f"wrote {out}")


AVATARS = Path(__file__).resolve().parents[1] / "tests" / "data" / "avatars"


def avatar_dance(seconds: float = 12.0):
    """The default model's dance to the built-in house song (seed 0): joints and rotations."""
    import torch

    from midget.bundle import load_bundle
    from midget.data.synthetic import render_song
    from midget.generate import generate

    torch.set_num_threads(1)
    audio, sr = render_song("house", seconds, seed=0)
    m = generate(load_bundle("default"), audio, sr)
    return m.joints, m.rotations


def _frame(avatar, joints, rotations, size, hud=None, yaw=0.0):
    from app.renderer import Camera, Palette, Renderer

    with Renderer.headless(*size, palette=Palette(), avatar=avatar) as r:
        r.camera = Camera(yaw=yaw, pitch=10.0)
        r.camera.frame_row(1, r.palette.spacing, size[0] / size[1], margin=0.2)
        scale = 1.0 if avatar is None else avatar.rest.scale
        r.camera.target = (float(joints[0, 0]) * scale, 0.8 * scale + 0.1, float(joints[0, 2]) * scale)
        r.draw([joints], hud=hud, rotations=[rotations])
        return r.read_rgb()


def avatar_pictures(out_row: Path, out_frames: Path, frame: int = 420, frames=(240, 330, 480, 600)) -> None:
    from midget.avatar import load_avatar

    joints, rotations = avatar_dance()
    avatars = [None, load_avatar(AVATARS / "godette.vrm"), load_avatar(AVATARS / "mannequiny.glb")]
    row = [_frame(a, joints[frame], rotations[frame], (480, 600)) for a in avatars]
    Image.fromarray(np.concatenate(row, axis=1)).save(out_row, optimize=True)
    print(f"wrote {out_row}")
    strips = [np.concatenate([_frame(a, joints[f], rotations[f], (320, 400)) for f in frames], axis=1)
              for a in avatars[1:]]
    Image.fromarray(np.concatenate(strips, axis=0)).save(out_frames, optimize=True)
    print(f"wrote {out_frames}")


if __name__ == "__main__":
    IMG.mkdir(exist_ok=True)
    if sys.argv[1:] == ["avatars"]:
        avatar_pictures(IMG / "avatars.png", IMG / "avatar_frames.png")
        raise SystemExit(0)
    live_screenshot(IMG / "live.png")
    demo_frames(IMG / "demo_frames.png")
