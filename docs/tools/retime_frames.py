"""Re-timed dances beside the source frames they play (docs/retime.md).

    .venv/bin/python docs/tools/retime_frames.py --corpus corpora/retime \
        --sources corpora/dwm corpora/cmu-salsa

For the first dance of each of four song styles, at four instants: the re-timed dancer (orange,
right) and the source dance's frame that the segment playing then is at (grey, left; the
segment's source frames mapped linearly onto its song beats), each centred over its own root and
turned to face the camera, drawn offscreen with the project's renderer (EGL). Writes
docs/img/retime_frames.png.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from app.renderer import Renderer  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402

GREY, ORANGE = (0.7, 0.7, 0.72), (0.95, 0.55, 0.2)


def facing(pose: np.ndarray) -> np.ndarray:
    """The pose centred over its root and turned so its hips' axis is +x (facing the camera)."""
    p = pose - np.array([pose[0, 0], 0.0, pose[0, 2]])
    across = p[1] - p[2]
    yaw = np.arctan2(across[2], across[0])
    c, s = np.cos(yaw), np.sin(yaw)
    return p @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def source_frame(segments: list[dict], k: int) -> tuple[str, int]:
    for s in segments:
        a, b = s["frames"]
        if a <= k < b:
            f0, f1 = s["source_frames"]
            return s["source"], int(round(f0 + (k - a) * (f1 - f0) / (b - a)))
    raise ValueError(f"frame {k}: no segment")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", required=True, help="the re-timed corpus")
    ap.add_argument("--sources", nargs="+", required=True, help="its source corpora")
    ap.add_argument("--styles", default="house,hiphop,latin,waltz")
    ap.add_argument("--times", default="6,12,18,24", help="seconds into each dance")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "retime_frames.png"))
    ap.add_argument("--cell", type=int, default=300, help="height of one picture, pixels")
    args = ap.parse_args(argv)

    ds = AISTDataset(Path(args.corpus))
    sources = [AISTDataset(Path(s)) for s in args.sources]
    where = {n: s for s in sources for n in s.names("all")}
    times = [float(t) for t in args.times.split(",")]
    h = args.cell
    w = h * 4 // 3
    rows = []
    with Renderer.headless(w, h, samples=4) as r:
        r.camera.frame_row(2, r.palette.spacing, w / h, margin=0.8)
        for style in args.styles.split(","):
            name = next(n for n in ds.names("all")
                        if json.loads((ds.root / "beats" / f"{n}.json").read_text())["style"] == style)
            meta = json.loads((ds.root / "beats" / f"{name}.json").read_text())
            made = ds.load(name).joints
            cells = []
            for t in times:
                k = min(int(t * 60), len(made) - 1)
                src_name, f = source_frame(meta["retime"]["segments"], k)
                src = where[src_name].load(src_name).joints
                r.draw([facing(src[min(f, len(src) - 1)]), facing(made[k])], colors=[GREY, ORANGE])
                im = Image.fromarray(r.read_rgb())
                ImageDraw.Draw(im).text((8, 6), f"{style} {meta['bpm']:.0f} BPM  {k / 60:.0f} s  <- "
                                        f"{src_name.split('_')[0][1:]} {src_name.split('_m')[1].split('_')[0]} "
                                        f"frame {f}", fill=(230, 230, 230))
                cells.append(np.asarray(im))
            rows.append(np.concatenate(cells, axis=1))
            print(f"{name}: {style}, {meta['bpm']:.1f} BPM")
    Image.fromarray(np.concatenate(rows, axis=0)).quantize(256).save(args.out, optimize=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
