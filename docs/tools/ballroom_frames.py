"""Real against generated frames on the Dance with Melody test songs (docs/ballroom.md).

    .venv/bin/python docs/tools/ballroom_frames.py --corpus corpora/dwm [--bundle ballroom]

For one test dance of each style, the real dancer (grey, left) and the bundle's dance to the
same song (orange, right; the live defaults: the model's own beat guidance, smoothing, foot
lock, style auto) at the same instants, each centred over its own root (ballroom travels
across the floor), drawn offscreen with the project's renderer (EGL). Writes
docs/img/ballroom_frames.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from app.renderer import Renderer  # noqa: E402
from midget.audio.io import load_audio  # noqa: E402
from midget.bundle import load_bundle  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402
from midget.generate import DanceSession, chunks_to_motion  # noqa: E402
from midget.options import GenerationOptions  # noqa: E402
from midget.data.genres import style_of  # noqa: E402

GREY, ORANGE = (0.7, 0.7, 0.72), (0.95, 0.55, 0.2)


def centred(pose: np.ndarray) -> np.ndarray:
    """The pose moved so its root is over the origin (height kept)."""
    return pose - np.array([pose[0, 0], 0.0, pose[0, 2]])


def dance(bundle, audio: np.ndarray, sr: int, beat_guide: int | None = None):
    """The live defaults over the whole song: joints (T, 24, 3) and the style of each frame."""
    session = DanceSession(bundle, GenerationOptions(beat_guide=beat_guide))
    chunks = session.push(audio, sr) + session.flush()
    frames = int(np.ceil(len(audio) / sr * 60))
    styles = [c.style for c in chunks for _ in range(8)]
    return chunks_to_motion(chunks, frames=frames).joints, styles


def one_per_style(ds: AISTDataset) -> list[str]:
    seen, names = set(), []
    for n in ds.names("test"):
        if style_of(n) not in seen:
            seen.add(style_of(n))
            names.append(n)
    return sorted(names, key=style_of)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", required=True, help="the imported Dance with Melody corpus")
    ap.add_argument("--bundle", default="ballroom")
    ap.add_argument("--times", default="8,16,24,32", help="seconds into each dance")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "ballroom_frames.png"))
    ap.add_argument("--cell", type=int, default=360, help="height of one picture, pixels")
    ap.add_argument("--beat-guide", type=int, default=None, metavar="K",
                    help="draws a step (default: the model's own, as live; 0: plain sampling)")
    args = ap.parse_args(argv)

    ds = AISTDataset(Path(args.corpus))
    bundle = load_bundle(args.bundle)
    times = [float(t) for t in args.times.split(",")]
    h = args.cell
    w = h * 4 // 3
    rows = []
    with Renderer.headless(w, h, samples=4) as r:
        r.camera.frame_row(2, r.palette.spacing, w / h, margin=0.8)
        for name in one_per_style(ds):
            seq = ds.load(name, require_music=True)
            audio, sr = load_audio(seq.music_path)
            made, styles = dance(bundle, audio, sr, args.beat_guide)
            cells = []
            for t in times:
                k = min(int(t * 60), len(seq.joints) - 1, len(made) - 1)
                r.draw([centred(seq.joints[k]), centred(made[k])], colors=[GREY, ORANGE])
                im = Image.fromarray(r.read_rgb())
                ImageDraw.Draw(im).text((8, 6), f"{style_of(name)}  {name.split('_m')[1].split('_')[0]}  "
                                        f"{k / 60:.0f} s  (style: {styles[k] or 'none'})", fill=(230, 230, 230))
                cells.append(np.asarray(im))
            rows.append(np.concatenate(cells, axis=1))
            print(f"{name}: {style_of(name)}, generated in style {styles[-1]} at the end")
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out, optimize=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
