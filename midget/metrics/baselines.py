"""Baselines a generated dance is compared with in `midget eval --baselines`.

- Random codes: uniformly random upper/lower code sequences through the model's own
  VQ-VAE decoder, as long as the generated dance. It moves like the model's dances
  (the same decoder and codebooks) but ignores the music: the floor for the beat scores.
- Retrieval: for each evaluated song, the training dance of the most similar music
  (nearest neighbour over a summary of the frontend features: per-feature mean and
  standard deviation over the song, z-scored over the training songs), cut or looped to
  the song's length. Real motion, chosen by the music, but not aligned to its beats.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from midget.config import CODE_FRAMES, FeatureConfig
from midget.data.paired import music_features


def random_code_dances(bundle, lengths: dict, seed: int = 0) -> dict:
    """name -> joints (T, 24, 3) decoded from random codes, T = lengths[name] rounded up to
    whole 8-frame chunks and cut back."""
    g = torch.Generator().manual_seed(seed)
    vq = bundle.vqvae
    k_up, k_down = vq.cfg.n_codes, vq.cfg.n_codes
    out = {}
    with torch.no_grad():
        for name, frames in lengths.items():
            n = -(-int(frames) // CODE_FRAMES)
            up = torch.randint(k_up, (1, n), generator=g)                     # (1, n)
            down = torch.randint(k_down, (1, n), generator=g)                 # (1, n)
            joints = vq.decode_joints(up, down)[0]                            # (8n, 24, 3)
            out[name] = joints[: int(frames)].double().numpy()
    return out


def music_summary(features: np.ndarray) -> np.ndarray:
    """(T, D) frontend features -> (2D,) per-feature mean and standard deviation."""
    return np.concatenate([features.mean(0), features.std(0)])


def nearest_music(query: dict, pool: dict) -> dict:
    """query, pool: name -> summary vector. Returns query name -> nearest pool name
    (Euclidean, after z-scoring every dimension over the pool)."""
    names = list(pool)
    table = np.stack([pool[n] for n in names])                                # (P, 2D)
    mean, std = table.mean(0), table.std(0) + 1e-8
    z = (table - mean) / std
    out = {}
    for name, vec in query.items():
        d = (((vec - mean) / std - z) ** 2).sum(1)                            # (P,)
        out[name] = names[int(d.argmin())]
    return out


def fit_length(joints: np.ndarray, frames: int) -> np.ndarray:
    """Cut, or loop (continuing the root from where the dance ended), to `frames` frames."""
    if len(joints) >= frames:
        return joints[:frames]
    parts, offset = [], np.zeros(3)
    while sum(len(p) for p in parts) < frames:
        piece = joints.copy()
        piece[..., [0, 2]] += offset[[0, 2]] - (joints[0, 0, [0, 2]] if parts else 0)
        parts.append(piece)
        offset = piece[-1, 0]
    return np.concatenate(parts)[:frames]


def retrieval_dances(songs: dict, lengths: dict, train: dict, train_songs: dict,
                     cfg: FeatureConfig, cache_dir: Path) -> tuple[dict, dict]:
    """songs: evaluated name -> audio path; train: training name -> joints; train_songs:
    training name -> audio path. Returns (name -> retrieved joints, name -> training name)."""
    def summaries(paths: dict) -> dict:
        return {n: music_summary(music_features(Path(p), cfg, cache_dir)) for n, p in paths.items()}

    pool = summaries({n: p for n, p in train_songs.items() if p is not None and n in train})
    if not pool:
        return {}, {}
    chosen = nearest_music(summaries(songs), pool)
    dances = {n: fit_length(train[chosen[n]], int(lengths[n])) for n in chosen}
    return dances, chosen
