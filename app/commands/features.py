"""`midget features SONG -o FEATS.npy`: the frontend's features of an audio file."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

import numpy as np

from midget.audio.features import BEAT_FLAG, MusicFrontend, bpm_of, column, feature_names
from midget.config import FeatureConfig
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser(
        "features", help="write the causal music features of an audio file (.npy)",
        description="Run the causal music frontend over an audio file (wav, flac, ogg, mp3; "
        "any rate and channel count) and write a (frames, D) float32 array at 60 fps. "
        "Streaming the same audio live gives exactly these numbers.")
    p.add_argument("song", nargs="?", help="audio file to read")
    p.add_argument("-o", "--output", help="where to write the features (.npy)")
    p.add_argument("--names", action="store_true", help="print the feature column names and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    cfg = FeatureConfig()
    if args.names:
        for i, name in enumerate(feature_names(cfg)):
            print(f"{i:4d}  {name}")
        return 0
    if not args.song or not args.output:
        raise MidgetError("features: give SONG -o FEATS.npy (or --names to list the columns)")
    if not args.output.endswith(".npy"):
        raise MidgetError(f"{args.output}: the output must be a .npy file")
    feats = MusicFrontend(cfg).extract(args.song)
    out = Path(args.output)
    part = out.with_name(f".{out.name}.part")   # renamed when whole: a full disk leaves nothing
    try:
        with open(part, "wb") as f:
            np.save(f, feats)
        os.replace(part, out)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise MidgetError(f"{args.output}: cannot write ({_why(exc, out.parent, feats.nbytes)})") from None
    beats = int(feats[:, column(cfg, BEAT_FLAG)].sum())
    bpm = float(bpm_of(feats[-1, column(cfg, "tempo")])) if len(feats) else 0.0
    print(f"wrote {args.output}: {feats.shape[0]} frames x {feats.shape[1]} features "
          f"({feats.shape[0] / cfg.fps:.2f} s at {cfg.fps:g} fps), {beats} beats, "
          f"tempo at the end {bpm:.1f} BPM")
    return 0


def _why(exc: OSError, directory: Path, needed: int) -> str:
    """The reason a write failed; numpy's short-write error carries no errno, so a full
    disk is recognised by its free space."""
    if exc.errno:
        return exc.strerror or os.strerror(exc.errno)
    try:
        if shutil.disk_usage(directory).free < needed:
            return os.strerror(errno.ENOSPC)
    except OSError:
        pass
    return str(exc)
