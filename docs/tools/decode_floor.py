"""What a VQ-VAE's codes can carry: its encode-decode of a split's real test dances, scored as
the README scores generated dances (docs/variety.md, "Stage 1 training longer" and "The travel").

    .venv/bin/python docs/tools/decode_floor.py CORPUS VQVAE [VQVAE ...]

VQVAE: a bundle name or path, or a stage-1 run's folder (vqvae.json + vqvae.safetensors). For
every test dance of CORPUS (cut to whole codes), encoded and decoded from the real start: FID_k
against the kinetic features of every dance of CORPUS (normalised by the real set, as
midget.metrics.fid), Div_k, root-relative MPJPE, BA against the dance's music beats, and the
energy and jitter of midget.metrics.energy / physical. Prints one JSON line per VQ-VAE (a
number no GPT on those codes can better: a model predicting every real code would score it).
One torch thread.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs" / "tools"))

from midget.beats import beat_align_score, clip_to_motion, load_beats_json, motion_beats  # noqa: E402
from midget.config import CODE_FRAMES  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402
from midget.metrics.fid import diversity, fid, normalize  # noqa: E402
from midget.metrics.energy import energy_scores  # noqa: E402
from midget.metrics.evaluate import motion_features  # noqa: E402
from midget.metrics.physical import jitter  # noqa: E402
from travel import load_vqvae  # noqa: E402


def floor(vq, ds: AISTDataset, real_k: np.ndarray) -> dict:
    decoded, mpjpe, ba = [], [], []
    for name in ds.names("test"):
        seq = ds.load(name, require_music=True)
        j = seq.joints[: len(seq.joints) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)
        t = torch.as_tensor(j)[None]
        with torch.no_grad():
            d = vq.decode_joints(*vq.encode_joints(t))[0].numpy()
        decoded.append(d)
        rel = lambda x: x - x[:, :1]  # noqa: E731
        mpjpe.append(np.linalg.norm(rel(d) - rel(j), axis=-1).mean() * 1000)
        ba.append(beat_align_score(clip_to_motion(load_beats_json(seq.beats_path), len(j)), motion_beats(d)))
    gen_k = np.stack([motion_features(x.astype(np.float64))[0] for x in decoded])
    real_n, gen_n = normalize(real_k, gen_k)
    energy = [energy_scores(x) for x in decoded]
    mean = lambda k: float(np.mean([e[k] for e in energy]))  # noqa: E731
    return {"dances": len(decoded), "fid_k": fid(gen_n, real_n), "div_k": diversity(gen_n),
            "mpjpe_mm": float(np.mean(mpjpe)), "ba": float(np.mean(ba)), "joint_speed": mean("joint_speed"),
            "pose_change": mean("pose_change"), "pose_spread": mean("pose_spread"),
            "jitter": float(np.mean([jitter(x) for x in decoded]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus", type=Path)
    ap.add_argument("vqvae", nargs="+")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = AISTDataset(args.corpus)
    real_k = np.stack([motion_features(ds.load(n).joints.astype(np.float64))[0] for n in ds.names("all")])
    for spec in args.vqvae:
        row = floor(load_vqvae(spec), ds, real_k)
        print(spec, json.dumps({k: round(v, 4) for k, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
