"""A test dance beside its encoded-decoded copies, every 0.5 s, the travel over the floor kept.

    .venv/bin/python docs/tools/travel_frames.py CORPUS VQVAE [VQVAE] [--dance K] [--start 4]
        [--out docs/img/travel_frames.png]

VQVAE: a bundle name or path, or a stage-1 run's folder (as docs/tools/travel.py). The real dance
is grey, the decodes blue and orange in order; each is drawn where its root has travelled since
`--start` seconds (its x offset in the row aside), eight frames half a second apart. Prints how
far each root travelled over those 4 s.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs" / "tools"))

from app.renderer import Renderer  # noqa: E402
from midget.config import CODE_FRAMES, FPS  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402
from travel import load_vqvae  # noqa: E402

COLOURS = [(0.7, 0.7, 0.72), (0.35, 0.55, 0.95), (0.95, 0.55, 0.2)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus", type=Path)
    ap.add_argument("vqvae", nargs="+")
    ap.add_argument("--dance", type=int, default=3, help="the K-th test dance")
    ap.add_argument("--start", type=float, default=4.0, help="seconds")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "travel_frames.png"))
    args = ap.parse_args()
    if not 1 <= len(args.vqvae) <= 2:
        raise SystemExit("travel_frames: one or two VQ-VAEs")
    torch.set_num_threads(1)
    ds = AISTDataset(args.corpus)
    name = ds.names("test")[args.dance]
    j = ds.load(name).joints
    j = j[: len(j) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)
    t = torch.as_tensor(j)[None]
    seqs = [j]
    for spec in args.vqvae:
        vq = load_vqvae(spec)
        with torch.no_grad():
            seqs.append(vq.decode_joints(*vq.encode_joints(t), t[:, 0, 0, [0, 2]])[0].numpy())
    first, step = int(args.start * FPS), FPS // 2
    h, w, spacing = 300, 400, 1.4
    offsets = [spacing * (i - (len(seqs) - 1) / 2) for i in range(len(seqs))]
    cells = []
    with Renderer.headless(w, h, samples=4) as r:
        r.camera.frame_row(len(seqs), spacing, w / h, margin=1.2)
        for k in range(first, first + 8 * step, step):
            poses = [s[k] - s[first, :1] * np.array([1.0, 0.0, 1.0]) for s in seqs]   # travel since the start kept
            r.draw(poses, colors=COLOURS[:len(seqs)], offsets=offsets)
            im = Image.fromarray(r.read_rgb())
            ImageDraw.Draw(im).text((8, 6), f"{name.split('_')[0]}  {k / FPS:.1f} s", fill=(230, 230, 230))
            cells.append(np.asarray(im))
    rows = [np.concatenate(cells[:4], 1), np.concatenate(cells[4:], 1)]
    Image.fromarray(np.concatenate(rows, 0)).quantize(256).save(args.out, optimize=True)
    end = first + 8 * step
    travel = [float(np.linalg.norm(s[end, 0, [0, 2]] - s[first, 0, [0, 2]])) for s in seqs]
    print(f"{name}: root travel over {8 * step / FPS:.0f} s: real {travel[0]:.2f} m, decoded "
          + ", ".join(f"{x:.2f} m" for x in travel[1:]) + f"; wrote {args.out}")


if __name__ == "__main__":
    main()
