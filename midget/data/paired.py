"""Paired motion + music windows for the GPT stage.

For every sequence of a split: the motion (raw features, `midget.data.windows`), the
music frontend's features of its music file (60 fps, the same frames as the motion,
both starting at t = 0) and a music-beat target per frame for the beat-align loss.

Music features are what the live frontend computes (`MusicFrontend.extract`), cached
as ``.npy`` per music file and feature config (the cache key hashes the config), so a
corpus is analysed once. The beat target is the distance-to-nearest-beat Gaussian
``exp(-d^2 / (2 sigma^2))`` (sigma = 2 frames), from the ground-truth beats of
``beats/NAME.json`` when the dataset has them (the synthetic corpus), else from the
frontend's beat flags (what a live session would hear).

With `styles` (a style-conditioned GPT, midget/style.py) every sequence also carries the
index of its style (`style_of(name)`, midget/data/genres.py) in that tuple; `sample` and `batches` append the
windows' style indices (B,) when asked (`with_style`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from midget.audio.features import BEAT_FLAG, MusicFrontend, column
from midget.beatguide import BEAT_INPUTS, beat_inputs
from midget.beats import beat_frames_from_flags, load_beats_json
from midget.config import CODE_FRAMES, FeatureConfig
from midget.data import windows as W
from midget.data.aistpp import AISTDataset
from midget.data.genres import style_of
from midget.data.mix import window_probabilities
from midget.data.parallel import run_each
from midget.errors import MidgetError

BEAT_TARGET_SIGMA = 2.0  # frames


# Fields added to FeatureConfig after caches were first written, with the value that
# reproduces the features from before they existed: left out of the key at that value,
# so existing caches stay valid.
_KEY_DEFAULTS = {"beat_tracker": "grid"}


def config_key(cfg: FeatureConfig) -> str:
    fields = {k: v for k, v in cfg.__dict__.items() if _KEY_DEFAULTS.get(k, object()) != v}
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:12]


def cache_path(wav: Path, cfg: FeatureConfig, cache_dir: Path) -> Path:
    return Path(cache_dir) / f"{Path(wav).stem}.{config_key(cfg)}.npy"


def music_features(wav: Path, cfg: FeatureConfig, cache_dir: Path) -> np.ndarray:
    """(T, D) frontend features of a music file, cached under cache_dir."""
    cache = cache_path(wav, cfg, cache_dir)
    if cache.is_file():
        return np.load(cache, allow_pickle=False)
    feats = MusicFrontend(cfg).extract(wav)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp.npy")
    np.save(tmp, feats)
    tmp.replace(cache)
    return feats


def _analyse_one(job: tuple) -> None:
    wav, cfg, cache = job
    music_features(wav, cfg, cache)


def analyse_music(root, splits, cfg: FeatureConfig, cache_dir: Path | None = None, workers: int = 1,
                  progress: bool = False) -> int:
    """Write the missing feature caches of the music of `splits` (as `load_paired` would,
    one file at a time) in `workers` processes; returns how many were missing. Each file's
    features depend on that file alone, so the caches are the same bytes in any order."""
    from tqdm import tqdm  # slow to import; only the progress bar needs it

    ds = AISTDataset(root)
    cache = Path(cache_dir) if cache_dir else Path(root) / "features"
    wavs = {ds.music_path(name) for split in splits for name in ds.names(split)} - {None}
    todo = sorted(w for w in wavs if not cache_path(w, cfg, cache).is_file())
    jobs = [(w, cfg, cache) for w in todo]
    with tqdm(total=len(jobs), disable=not progress or not jobs, desc="music features", unit="song") as bar:
        run_each(_analyse_one, jobs, workers, bar)
    return len(jobs)


def beat_target(beat_frames: np.ndarray, n: int, sigma: float = BEAT_TARGET_SIGMA) -> np.ndarray:
    """(n,) in [0, 1]: exp(-d^2 / (2 sigma^2)), d = frames to the nearest beat (0 with no beats)."""
    if len(beat_frames) == 0:
        return np.zeros(n, np.float32)
    t = np.arange(n)[:, None]
    d = np.abs(t - np.asarray(beat_frames, np.float64)[None]).min(1)
    return np.exp(-d ** 2 / (2 * sigma ** 2)).astype(np.float32)


def frame_beat_inputs(feats: np.ndarray, cfg: FeatureConfig, lookahead: int) -> np.ndarray:
    """(F, BEAT_INPUTS): every frame of a song carries its chunk's beat inputs (zeros past
    the last whole chunk)."""
    rows = np.repeat(beat_inputs(feats, cfg, lookahead), CODE_FRAMES, axis=0)    # (8 (F // 8), E)
    return np.concatenate([rows, np.zeros((len(feats) - len(rows), BEAT_INPUTS), np.float32)])


class PairedWindows:
    """Windows of (motion raw features, music features, beat target, beat inputs) over one split.

    The beat inputs are the GPT's beat-clock values (`beatguide.beat_inputs`) per frame: each
    frame carries its chunk's row, so a window starting on a chunk boundary reads chunk k's
    at frame 8k. Sequences loaded without them have (n, 0)."""

    def __init__(self, raws, feats, beats, names, window: int, stride: int, where: str, beat_in=None,
                 style_ids=None):
        self.motion = W.MotionWindows(raws, names, window, stride, where)
        self.style_ids = (torch.zeros(len(raws), dtype=torch.int64) if style_ids is None
                          else torch.as_tensor(style_ids, dtype=torch.int64))    # (sequences,)
        self.feats = [torch.as_tensor(f, dtype=torch.float32) for f in feats]
        self.beats = [torch.as_tensor(b, dtype=torch.float32) for b in beats]
        self.beat_in = ([torch.zeros(len(f), 0) for f in self.feats] if beat_in is None
                        else [torch.as_tensor(b, dtype=torch.float32) for b in beat_in])
        self.window = window

    def __len__(self) -> int:
        return len(self.motion)

    def feature_stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-dimension mean/std of the music features over every frame of the split."""
        allf = torch.cat(self.feats).double()
        return allf.mean(0).float(), allf.std(0, unbiased=False).clamp_min(W.STD_FLOOR).float()

    def to(self, device) -> "PairedWindows":
        """Keep motion, features and beat targets on `device` (see MotionWindows.to)."""
        self.motion.to(device)
        self.feats = [f.to(device) for f in self.feats]
        self.beats = [b.to(device) for b in self.beats]
        self.beat_in = [b.to(device) for b in self.beat_in]
        self.style_ids = self.style_ids.to(device)
        return self

    def styles_of(self, ks) -> torch.Tensor:
        """(B,) the style index of each window's sequence."""
        return self.style_ids[torch.as_tensor([self.motion.index[int(k)][0] for k in ks], dtype=torch.int64,
                                              device=self.style_ids.device)]

    def _get(self, ks) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        raws, feats, beats, beat_in = [], [], [], []
        for k in ks:
            i, s = self.motion.index[int(k)]
            raws.append(self.motion.raws[i][s:s + self.window])
            feats.append(self.feats[i][s:s + self.window])
            beats.append(self.beats[i][s:s + self.window])
            beat_in.append(self.beat_in[i][s:s + self.window])
        return torch.stack(raws), torch.stack(feats), torch.stack(beats), torch.stack(beat_in)

    def sample(self, batch: int, generator: torch.Generator, augmentation: bool = True, with_style: bool = False):
        """Random (raw (B, W, 24, 3), feats (B, W, D), beats (B, W), beat inputs (B, W, E)
        [, style indices (B,)]); the motion augmented by mirror/rotation (the music stays: a
        mirrored dance fits the same song)."""
        ks = self.motion.draw(batch, generator)
        raw, feats, beats, beat_in = self._get(ks)
        if augmentation:
            raw = W.augment(raw, generator)
        return (raw, feats, beats, beat_in, self.styles_of(ks)) if with_style else (raw, feats, beats, beat_in)

    def batches(self, batch: int, with_style: bool = False):
        for i in range(0, len(self), batch):
            ks = range(i, min(i + batch, len(self)))
            yield (*self._get(ks), self.styles_of(ks)) if with_style else self._get(ks)


def load_paired(root, split: str, window: int, stride: int, cfg: FeatureConfig,
                cache_dir: Path | None = None, beat_lookahead: int | None = None,
                styles: tuple[str, ...] | None = None) -> PairedWindows:
    """Paired windows of a split; music features cached in cache_dir (default root/features).
    With `beat_lookahead` (the GPT's lookahead) each frame also gets its chunk's beat inputs;
    with `styles` each sequence its style's index in them."""
    ds = AISTDataset(root)
    names = ds.names(split)
    if not names:
        raise MidgetError(f"{Path(root) / 'splits' / f'crossmodal_{split}.txt'}: the {split} split is empty")
    style_ids = None
    if styles is not None:
        style_ids = []
        for name in names:
            st = style_of(name)
            if st not in styles:
                raise MidgetError(f"{name}: style {st!r} is not one of the model's ({', '.join(styles)})")
            style_ids.append(styles.index(st))
    cache = Path(cache_dir) if cache_dir else Path(root) / "features"
    beat_col = column(cfg, BEAT_FLAG)
    raws, feats, beats, beat_in = [], [], [], []
    for name in names:
        seq = ds.load(name, require_music=True)
        f = music_features(seq.music_path, cfg, cache)
        n = min(len(f), len(seq.joints))
        if seq.beats_path is not None:
            frames = load_beats_json(seq.beats_path)
        else:
            frames = beat_frames_from_flags(f[:, beat_col])
        raws.append(W.joints_to_raw(torch.as_tensor(seq.joints[:n], dtype=torch.float64)).float())
        feats.append(f[:n])
        beats.append(beat_target(frames, n))
        if beat_lookahead is not None:
            beat_in.append(frame_beat_inputs(f, cfg, beat_lookahead)[:n])
    paired = PairedWindows(raws, feats, beats, names, window, stride, f"{root} ({split} split)",
                           beat_in if beat_lookahead is not None else None, style_ids)
    paired.motion.weights = window_probabilities(root, names, [i for i, _ in paired.motion.index])
    return paired
