"""Train the learned beat activation that ships in midget/weights/beat/ (seeded, one torch thread).

    midget data synth --out corpora/synth600 --count 600 --seconds 32 --seed 0   # or an existing one
    python docs/tools/music_sets.py --out cache/music                           # Debian's game music
    .venv-tools/bin/python docs/tools/reference_beats.py --sets cache/music/sets.json \\
        --seconds 120 -o cache/refs/train.json train                            # librosa, tools venv only
    .venv/bin/python docs/tools/train_beat_activation.py --synth corpora/synth600 \\
        --reference cache/refs/train.json --out midget/weights/beat

The synthetic songs bring their exact beats (beats/*.json, one per dance; a song's are the
same in both of its dances); the real songs of the train split their offline reference beats
(the first 120 s of each). The frontend's log-mel bands of every song are computed once and
cached under --cache (keyed by the file and the excerpt). The decoder's settings written
beside the weights are `DecoderConfig`'s defaults, the ones docs/beat-clock.md chose on the
tune split. Takes about 10 minutes on one core of a 2-core machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from midget.audio.features import MusicFrontend  # noqa: E402
from midget.audio.io import load_audio  # noqa: E402
from midget.config import FeatureConfig  # noqa: E402

SYNTH_SECONDS = None          # the synthetic songs whole
REAL_SECONDS = 120.0          # the real ones' first two minutes (their references' excerpt)


def mel_of(path: str, seconds: float | None, cache: Path) -> np.ndarray:
    """(T, n_mels) log-mel bands of the file's first `seconds` (all: None), cached."""
    key = hashlib.sha1(f"{path}|{seconds}".encode()).hexdigest()[:16]
    dst = cache / f"{key}.npy"
    if dst.is_file():
        return np.load(dst, allow_pickle=False)[:, :FeatureConfig().n_mels]
    x, sr = load_audio(path)
    if seconds is not None:
        x = x[:int(seconds * sr)]
    cfg = FeatureConfig(beat_tracker="pll")
    feats = MusicFrontend(cfg).extract(x, sr)
    keep = np.concatenate([feats[:, :cfg.n_mels], feats[:, cfg.n_mels + 2 * cfg.n_mfcc + 12:][:, :8]], 1)
    cache.mkdir(parents=True, exist_ok=True)
    np.save(dst.with_suffix(".tmp.npy"), keep.astype(np.float32))
    dst.with_suffix(".tmp.npy").replace(dst)
    return keep[:, :cfg.n_mels]


def synthetic_songs(corpus: Path, cache: Path, progress) -> list:
    songs = {}
    for f in sorted((corpus / "beats").glob("*.json")):
        music = f.stem.split("_")[4]                           # g.._s.._c.._d.._mXX0000_ch..
        if music not in songs:
            songs[music] = json.loads(f.read_text())["beats"]
    return [(mel_of(str(corpus / "wavs" / f"{m}.wav"), SYNTH_SECONDS, cache), np.asarray(b))
            for m, b in progress(sorted(songs.items()), desc="synthetic songs")]


def real_songs(references: list[Path], cache: Path, progress) -> list:
    from midget.errors import MidgetError

    tracks = [t for r in references for t in json.loads(r.read_text())["tracks"]]
    out = []
    for t in progress(tracks, desc="real songs"):
        try:
            out.append((mel_of(t["path"], REAL_SECONDS, cache), np.asarray(t["beats"])))
        except MidgetError as exc:            # a file the project's reader refuses (truncated) is left out
            print(f"left out: {exc}")
    return out


def main(argv=None) -> int:
    import torch
    from tqdm import tqdm

    from midget.audio.beatlearn import ActivationConfig, DecoderConfig
    from midget.train.beatact import ActivationTraining, export_activation, train_activation

    ap = argparse.ArgumentParser(description="train the learned beat activation (midget/weights/beat)")
    ap.add_argument("--synth", required=True, help="a synthetic corpus (midget data synth)")
    ap.add_argument("--reference", nargs="*", default=[], help="reference beats of real songs (train split)")
    ap.add_argument("--out", default="midget/weights/beat", help="where the weights go")
    ap.add_argument("--cache", default="cache/beatfeat", help="the log-mel cache")
    ap.add_argument("--steps", type=int, default=ActivationTraining.steps)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--channels", type=int, default=ActivationConfig.channels)
    ap.add_argument("--dilations", default=",".join(map(str, ActivationConfig.dilations)))
    args = ap.parse_args(argv)
    cfg = ActivationConfig(channels=args.channels, dilations=tuple(int(d) for d in args.dilations.split(",")))
    torch.set_num_threads(1)
    cache = Path(args.cache)
    synth = synthetic_songs(Path(args.synth), cache, tqdm)
    real = real_songs([Path(r) for r in args.reference], cache, tqdm)
    training = ActivationTraining(steps=args.steps, seed=args.seed)
    net = train_activation(synth, real, cfg, training=training, progress=lambda r: tqdm(r, desc="training"))
    info = {"synthetic": f"{len(synth)} songs of {Path(args.synth).name}",
            "real": f"{len(real)} songs ({', '.join(Path(r).name for r in args.reference)}), first {REAL_SECONDS:g} s",
            "training": vars(training), "final_loss": float(np.mean(net.losses[-100:]))}
    out = export_activation(net, args.out, DecoderConfig(), info)
    print(f"wrote {out} (loss over the last 100 steps {info['final_loss']:.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
