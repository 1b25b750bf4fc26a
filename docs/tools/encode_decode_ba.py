"""The timing a VQ-VAE's codes keep: BA of a split's real dances encoded and decoded.

    .venv/bin/python docs/tools/encode_decode_ba.py CORPUS VQVAE_RUN_OR_BUNDLE ... [--split test]

CORPUS is an AIST++-layout directory with ground-truth beats (beats/NAME.json: the synthetic
corpus, `midget data synth`); each model is a stage-1 run directory (vqvae.json) or a bundle
name or directory. Each dance is cut to whole chunks, encoded (`encode_joints`) and decoded
(`decode_joints`), and the Beat Align Score (facts.md §4) of the real and of the decoded
motion against the song's beats is averaged over the split (docs/beat-model.md).
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from midget.config import CODE_FRAMES
from midget.data.aistpp import AISTDataset
from midget.beats import beat_align_score, clip_to_motion, load_beats_json, motion_beats


def load_vq(spec: str):
    if (Path(spec) / "vqvae.json").is_file():
        from midget.train.vqvae import load_vqvae
        return load_vqvae(spec)
    from midget.bundle import load_bundle
    return load_bundle(spec).vqvae


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--split", default="test")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = AISTDataset(args.corpus)
    names = ds.names(args.split)
    for spec in args.models:
        vq = load_vq(spec).eval()
        real, decoded = [], []
        for name in names:
            seq = ds.load(name, require_music=True)
            j = seq.joints[: len(seq.joints) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)
            with torch.no_grad():
                out = vq.decode_joints(*vq.encode_joints(torch.as_tensor(j)[None]))[0].numpy()
            beats = clip_to_motion(load_beats_json(seq.beats_path), len(j))
            real.append(beat_align_score(beats, motion_beats(j)))
            decoded.append(beat_align_score(beats, motion_beats(out)))
        print(f"{spec}: real BA {np.mean(real):.3f}, encoded-decoded BA {np.mean(decoded):.3f} "
              f"({len(names)} {args.split} dances)")


if __name__ == "__main__":
    main()
