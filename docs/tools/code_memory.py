"""A code memory from the training corpus mixed into the GPT's step distributions (kNN-LM,
Khandelwal et al. 2020), measured on a split's first test dances (docs/variety.md).

    .venv/bin/python docs/tools/code_memory.py CORPUS [--bundle default] [--train 200] [--n 20]
        [--lam 0.3,0.6] [--k 16] [--beat-weight 0] [--guide 0] [--out DIR]

Keys: the GPT's final hidden state (after its last LayerNorm) at the upper and at the lower
token of every step of the first TRAIN training dances, their history being the real codes
(midget.selfcheck's ForcedSession over the song, so the keys are what a live session computes);
values: the real next code of each stream. With `--beat-weight W` each key also carries the
chunk's beat inputs times W. At each generated step the K nearest keys of each stream (squared
L2) vote for their codes with softmax(-(d - d_min) / s) weights, s the median distance from a
key to its nearest other key, and the step draws from (1 - LAM) p_GPT + LAM p_memory. Writes
the dances to DIR/LABEL/*.npz and prints FID_k, Div_k, BA, the energy figures, jitter, style
agreement and distinct lower codes per dance for each LAM. One torch thread.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from midget.audio.io import load_audio
from midget.beats import beat_align_score, clip_to_motion, load_beats_json, motion_beats
from midget.bundle import load_bundle
from midget.config import CODE_FRAMES
from midget.data.aistpp import AISTDataset
from midget.data.genres import style_of
from midget.generate import DanceSession, chunks_to_motion
from midget.metrics import diversity, energy, fid, normalize
from midget.metrics.evaluate import motion_features
from midget.metrics.physical import jitter
from midget.options import GenerationOptions
from midget.selfcheck import ForcedSession


def hook_hidden(gpt) -> None:
    """Keep the GPT's normalised hidden states of its last call in `gpt.last_hidden` (B, T, 2, C)."""
    logits = gpt._logits

    def hooked(h):
        gpt.last_hidden = gpt.ln_f(h[:, :, 1:])
        return logits(h)
    gpt._logits = hooked


class KeySession(ForcedSession):
    """A session on the real codes that keeps each step's keys, beat inputs and next codes."""

    def __init__(self, bundle, up, down, beat_dim):
        pad = 64                                   # codes past the dance's end: the session may step beyond it
        super().__init__(bundle, np.concatenate([up, np.repeat(up[-1:], pad)]),
                         np.concatenate([down, np.repeat(down[-1:], pad)]))
        self.n_real, self.beat_dim = len(up), beat_dim
        self.keys, self.beats, self.values = [], [], []

    def _gpt_step(self, token):
        beat = token[0, token.shape[1] - self.beat_dim:].float().numpy().copy()      # (beat_dim,)
        chunk = super()._gpt_step(token)
        t = self.next_chunk
        if t < self.n_real:
            self.keys.append(self.bundle.gpt.last_hidden[0, -1].float().numpy().copy())  # (2, C)
            self.beats.append(beat)
            self.values.append((int(self.forced_up[t]), int(self.forced_down[t])))
        return chunk


def build_memory(bundle, ds, names) -> dict:
    keys, beats, values = [], [], []
    beat_dim = bundle.cfg.gpt.beat_dim
    for name in names:
        seq = ds.load(name, require_music=True)
        j = seq.joints[: len(seq.joints) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)   # (T, 24, 3)
        with torch.no_grad():
            up, down = bundle.vqvae.encode_joints(torch.as_tensor(j)[None])                # (1, T/8) each
        audio, sr = load_audio(seq.music_path)
        session = KeySession(bundle, up[0].numpy(), down[0].numpy(), beat_dim)
        session.push(audio, sr)
        session.flush()
        keys += session.keys
        beats += session.beats
        values += session.values
    return {"keys": np.stack(keys), "beats": np.stack(beats), "values": np.array(values)}


class Memory:
    def __init__(self, mem: dict, k: int, beat_weight: float):
        keys = torch.as_tensor(mem["keys"])                                        # (N, 2, C)
        if beat_weight:
            b = torch.as_tensor(mem["beats"]) * beat_weight                         # (N, beat_dim)
            keys = torch.cat([keys, b[:, None].expand(-1, 2, -1)], -1)              # (N, 2, C + beat_dim)
        self.keys, self.k, self.beat_weight = keys, k, beat_weight
        self.values = torch.as_tensor(mem["values"]).long()                         # (N, 2)
        self.norms = (keys ** 2).sum(-1)                                            # (N, 2)
        sample = torch.randperm(len(keys), generator=torch.Generator().manual_seed(0))[:1000]
        self.scale = []
        for s in range(2):
            d = self._dist(keys[sample, s], s)                                      # (1000, N)
            d[torch.arange(len(sample)), sample] = float("inf")
            self.scale.append(float(d.min(1).values.median()))

    def _dist(self, q, s):
        return self.norms[:, s][None] - 2 * q @ self.keys[:, s].T + (q ** 2).sum(-1, keepdim=True)  # (B, N)

    def mix(self, logits, hidden, beat, lam):
        """(1 - lam) softmax(logits) + lam p_memory, as log-probabilities, for both streams."""
        if self.beat_weight:
            b = beat.float().expand(hidden.shape[0], -1) * self.beat_weight          # (B, beat_dim)
            hidden = torch.cat([hidden, b[:, None].expand(-1, 2, -1)], -1)
        out = []
        for s, lg in enumerate(logits):
            d, i = torch.topk(-self._dist(hidden[:, s], s), self.k, dim=1)           # (B, k)
            w = torch.softmax((d - d[:, :1]) / self.scale[s], dim=1)                  # (B, k)
            p = torch.zeros_like(lg, dtype=torch.float32).scatter_add_(1, self.values[i, s], w)  # (B, K)
            mixed = (1 - lam) * torch.softmax(lg.float(), -1) + lam * p
            out.append(torch.log(mixed.clamp_min(1e-12)).to(lg.dtype))
        return out


class MemorySession(DanceSession):
    memory: Memory
    lam: float

    def _logits(self, token):
        logits = super()._logits(token)
        beat = token[:, token.shape[1] - self.bundle.cfg.gpt.beat_dim:]
        hidden = self.bundle.gpt.last_hidden[:, -1].float()                         # (B, 2, C)
        return tuple(self.memory.mix(logits, hidden, beat, self.lam))


def score(ds, names, dances, codes, real_k, all_names) -> dict:
    gen_k = np.stack([motion_features(j.astype(np.float64))[0] for j in dances])
    rn, gn = normalize(real_k, gen_k)
    ba = [beat_align_score(clip_to_motion(load_beats_json(ds.load(n).beats_path), len(j)), motion_beats(j))
          for n, j in zip(names, dances)]
    en = [energy.energy_scores(j) for j in dances]
    index = {n: i for i, n in enumerate(all_names)}
    sa = energy.style_agreement(gen_k, [style_of(n) for n in names], real_k, [style_of(n) for n in all_names],
                                exclude=[index[n] for n in names])
    return {"fid_k": fid(gn, rn), "div_k": diversity(gn), "ba": float(np.mean(ba)),
            **{key: float(np.mean([e[key] for e in en])) for key in en[0]},
            "between": energy.distance_between_dances(dances), "jitter": float(np.mean([jitter(j) for j in dances])),
            "style": sa["agreement"], "lower_codes": float(np.mean([len(set(d.tolist())) for _, d in codes]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus")
    ap.add_argument("--bundle", default="default")
    ap.add_argument("--train", type=int, default=200, help="training dances giving keys (default 200)")
    ap.add_argument("--n", type=int, default=20, help="the first N test dances (default 20)")
    ap.add_argument("--lam", default="0.3,0.6", help="memory shares to measure (default 0.3,0.6)")
    ap.add_argument("--k", type=int, default=16, help="nearest keys a step reads (default 16)")
    ap.add_argument("--beat-weight", type=float, default=0.0, help="beat inputs in the keys, times W (default 0)")
    ap.add_argument("--guide", type=int, default=0, help="beat guidance draws (default 0: plain)")
    ap.add_argument("--out", default="code_memory")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bundle = load_bundle(args.bundle)
    hook_hidden(bundle.gpt)
    ds = AISTDataset(args.corpus)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / f"memory_{args.train}.npz"
    if not cache.exists():
        np.savez(cache, **build_memory(bundle, ds, ds.names("train")[: args.train]))
    mem = dict(np.load(cache))
    print(f"memory: {len(mem['values'])} keys from {args.train} training dances", flush=True)
    MemorySession.memory = Memory(mem, args.k, args.beat_weight)
    all_names = ds.names("all")
    real_k = np.stack([motion_features(ds.load(n).joints.astype(np.float64))[0] for n in all_names])
    names = ds.names("test")[: args.n]
    for lam in (float(x) for x in args.lam.split(",")):
        MemorySession.lam = lam
        dances, codes = [], []
        for k, name in enumerate(names):
            audio, sr = load_audio(ds.load(name, require_music=True).music_path)
            session = MemorySession(bundle, GenerationOptions(beat_guide=args.guide, seed=k))
            m = chunks_to_motion(session.push(audio, sr) + session.flush(), frames=int(np.ceil(len(audio) / sr * 60)))
            dances.append(m.joints)
            codes.append((np.asarray(m.codes_up), np.asarray(m.codes_down)))
        label = f"lam{lam:g}_k{args.k}_beat{args.beat_weight:g}_guide{args.guide}"
        (out / label).mkdir(exist_ok=True)
        for name, j in zip(names, dances):
            np.savez(out / label / f"{name}.npz", joints=j, fps=60.0)
        row = score(ds, names, dances, codes, real_k, all_names)
        print(label, json.dumps({key: round(v, 4) for key, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
