"""Where a model's variety goes: energy and code statistics of a split's real dances, of the
same dances encoded and decoded by the model's VQ-VAE, and of the model's own dances.

    .venv/bin/python docs/tools/variety.py CORPUS [--bundle default] [--n 60] [--guides 0,4]
        [--out DIR]

CORPUS is an AIST++-layout directory with its music (the synthetic corpus, `midget data synth`).
For the first N test dances it prints one JSON row each for

- `real`: the dances as captured, and their codes (the VQ-VAE's encoding);
- `decoded`: the same dances encoded and decoded (what the codes can carry at best);
- `teacher_forced`: the GPT's mean predictive entropy (upper + lower, nats) and the negative
  log-likelihood of the real codes, its history being the real codes (midget.selfcheck's
  ForcedSession);
- `guide G`: the model's own dances (seed k for the k-th song, lookahead 0, beat guidance G),
  with the predictive entropy by quarter of the dance (how fast the distribution narrows).

Energy figures are midget.metrics.energy's (joint speed, pose change share, 4 s pose spread,
distance between dances) and midget.metrics.physical's jitter. Code figures per dance: distinct
upper / lower codes and pairs, the share of steps repeating the previous pair (or upper code);
over the split: the entropy of the pooled code histograms. Writes DIR/summary.json
(docs/variety.md). One torch thread.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from midget.audio.io import load_audio
from midget.bundle import load_bundle
from midget.config import CODE_FRAMES
from midget.data.aistpp import AISTDataset
from midget.generate import DanceSession, chunks_to_motion
from midget.metrics import energy
from midget.metrics.physical import jitter
from midget.options import GenerationOptions
from midget.selfcheck import ForcedSession


def entropy(counts: np.ndarray) -> float:
    """Entropy (nats) of a histogram or a probability vector."""
    p = counts / counts.sum()
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


def code_stats(up: np.ndarray, down: np.ndarray, k: int) -> dict:
    pairs = up.astype(np.int64) * k + down
    return {"distinct_up": len(set(up.tolist())), "distinct_down": len(set(down.tolist())),
            "distinct_pairs": len(set(pairs.tolist())), "repeat_pair": float(np.mean(pairs[1:] == pairs[:-1])),
            "repeat_up": float(np.mean(up[1:] == up[:-1])),
            "hist_up": np.bincount(up, minlength=k), "hist_down": np.bincount(down, minlength=k)}


def summarise(label: str, dances: list, codes: list | None, k: int, extra: dict | None = None) -> dict:
    scores = [energy.energy_scores(j) for j in dances]
    row = {key: float(np.nanmean([s[key] for s in scores])) for key in scores[0]}
    row["distance"] = energy.distance_between_dances(dances)
    row["jitter"] = float(np.mean([jitter(j) for j in dances]))
    if codes:
        stats = [code_stats(u, d, k) for u, d in codes]
        for key in ("distinct_up", "distinct_down", "distinct_pairs", "repeat_pair", "repeat_up"):
            row[key] = float(np.mean([s[key] for s in stats]))
        row["entropy_up_all"] = entropy(sum(s["hist_up"] for s in stats).astype(float))
        row["entropy_down_all"] = entropy(sum(s["hist_down"] for s in stats).astype(float))
        row["entropy_up_per_dance"] = float(np.mean([entropy(s["hist_up"].astype(float)) for s in stats]))
    row.update(extra or {})
    print(label, json.dumps({key: round(v, 4) for key, v in row.items()}), flush=True)
    return row


class RecordingSession(DanceSession):
    """A session that keeps each step's predictive distributions (upper, lower)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.probs: list[tuple[np.ndarray, np.ndarray]] = []

    def _logits(self, token):
        logits_up, logits_down = super()._logits(token)
        self.probs.append((logits_up[0].float().softmax(-1).cpu().numpy(),        # (K,)
                           logits_down[0].float().softmax(-1).cpu().numpy()))      # (K,)
        return logits_up, logits_down


def real_and_decoded(bundle, ds, names):
    real, decoded, codes = [], [], []
    for name in names:
        seq = ds.load(name, require_music=True)
        j = seq.joints[: len(seq.joints) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)   # (T, 24, 3)
        with torch.no_grad():
            up, down = bundle.vqvae.encode_joints(torch.as_tensor(j)[None])                # (1, T/8) each
            decoded.append(bundle.vqvae.decode_joints(up, down)[0].numpy())                # (T, 24, 3)
        real.append(j)
        codes.append((up[0].numpy(), down[0].numpy()))
    return real, decoded, codes


def teacher_forced(bundle, ds, names, codes) -> dict:
    ent, nll = [], []
    for name, (up, down) in zip(names, codes):
        audio, sr = load_audio(ds.load(name, require_music=True).music_path)
        pad = 64                       # codes past the dance's end: the session may step beyond it
        session = ForcedSession(bundle, np.concatenate([up, np.repeat(up[-1:], pad)]),
                                np.concatenate([down, np.repeat(down[-1:], pad)]))
        session.push(audio, sr)
        session.flush()
        for t, (lu, ld) in enumerate(session.logits, start=1):
            if t >= len(up):
                break
            pu, pd = lu.softmax(-1).numpy(), ld.softmax(-1).numpy()
            ent.append(entropy(pu) + entropy(pd))
            nll.append(-np.log(pu[up[t]] + 1e-12) - np.log(pd[down[t]] + 1e-12))
    return {"entropy": float(np.mean(ent)), "nll": float(np.mean(nll))}


def own_dances(bundle, ds, names, guide: int):
    dances, codes, ent = [], [], []
    options = GenerationOptions(beat_guide=guide)
    for k, name in enumerate(names):
        audio, sr = load_audio(ds.load(name, require_music=True).music_path)
        session = RecordingSession(bundle, options.replace(seed=k))
        chunks = session.push(audio, sr) + session.flush()
        m = chunks_to_motion(chunks, frames=int(np.ceil(len(audio) / sr * 60)))
        dances.append(m.joints)
        codes.append((np.asarray(m.codes_up), np.asarray(m.codes_down)))
        ent.append([entropy(pu) + entropy(pd) for pu, pd in session.probs])
    n = min(len(e) for e in ent)
    curve = np.array([e[:n] for e in ent]).mean(0)
    quarters = {f"entropy_q{i + 1}": float(curve[i * n // 4:(i + 1) * n // 4].mean()) for i in range(4)}
    return dances, codes, quarters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus")
    ap.add_argument("--bundle", default="default")
    ap.add_argument("--n", type=int, default=60, help="the first N test dances (default 60)")
    ap.add_argument("--guides", default="0,4", help="beat guidance settings of the own dances (default 0,4)")
    ap.add_argument("--out", default="variety", help="where summary.json goes (default ./variety)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bundle = load_bundle(args.bundle)
    k = bundle.vqvae.cfg.n_codes
    ds = AISTDataset(args.corpus)
    names = ds.names("test")[: args.n]
    real, decoded, codes = real_and_decoded(bundle, ds, names)
    results = {"real": summarise("real", real, codes, k), "decoded": summarise("decoded", decoded, None, k)}
    results["teacher_forced"] = teacher_forced(bundle, ds, names, codes)
    print("teacher_forced", json.dumps({key: round(v, 4) for key, v in results["teacher_forced"].items()}))
    for guide in (int(g) for g in args.guides.split(",")):
        dances, own_codes, quarters = own_dances(bundle, ds, names, guide)
        results[f"guide{guide}"] = summarise(f"guide {guide}", dances, own_codes, k, quarters)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
