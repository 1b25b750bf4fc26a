"""Regenerate the README's pictures: a screenshot of the live window and frames of the demo.

    xvfb-run -s "-screen 0 1280x720x24" .venv/bin/python docs/make_images.py

needs a display (Xvfb is enough) and the shipped default model. Writes docs/img/live.png
(the live preview on the built-in house song after a few seconds of dancing) and
docs/img/demo_frames.png (four frames of `midget demo`'s video, side by side).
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


if __name__ == "__main__":
    IMG.mkdir(exist_ok=True)
    live_screenshot(IMG / "live.png")
    demo_frames(IMG / "demo_frames.png")
