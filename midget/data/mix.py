"""Mixed corpora: several AIST++-layout sources with a sampling weight each.

A data spec ``mix:SPEC1=W1,SPEC2=W2,...`` (e.g. ``mix:synthetic=0.7,/data/salsa=0.3``)
names sources (any other data spec: ``synthetic[:NxS]``, ``aistpp:PATH``, a directory)
and the share of training windows drawn from each. `build_mix` writes a directory the
ordinary readers load:

    MIX/motions/NAME.pkl, MIX/wavs/MUSIC.wav, MIX/beats/NAME.json   symlinks into the sources
    MIX/features/MUSIC.KEY.npy   symlinks to music features the sources have cached
    MIX/splits/crossmodal_{train,val,test}.txt   the sources' splits (less their ignore lists), merged
    MIX/mix.json                 the sources, their weights and which source each name is from

Names are kept unique and still parse as AIST++ names by putting a source tag (``M0``,
``M1``, ...) in front of the genre and the music id: ``gLT_sBM_cAll_d03_mLT0007_ch01``
of source 0 becomes ``gM0LT_sBM_cAll_d03_mM0LT0007_ch01`` with music ``mM0LT0007.wav``.

Sampling: the window samplers (`midget.data.windows`, `midget.data.paired`) ask
`window_probabilities` for per-window probabilities: a window of source s is drawn with
probability w_s / (windows of s in the split), so source s gives a share w_s of the
batches however many windows it has (weights are normalised over the sources present in
the split). Validation and evaluation still visit every window once.

The directory is ``CACHE/mix-HASH`` (the hash of the resolved sources and weights); it is
rebuilt when its sources' sequences change, and music features the mix computes are
cached in it (as the trainer caches them in any corpus).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from pathlib import Path

import torch

from midget.data.aistpp import AISTDataset, music_id, parse_name, write_splits
from midget.errors import MidgetError

MIX_FILE = "mix.json"
VERSION = 1
_SPLITS = ("train", "val", "test")


def parse_mix(spec: str) -> list[tuple[str, float]]:
    """``mix:SPEC1=W1,SPEC2=W2`` -> [(SPEC1, W1), ...]; weights positive and finite."""
    if not spec.startswith("mix:"):
        raise MidgetError(f"--data {spec}: a mix is written mix:SPEC1=W1,SPEC2=W2")
    body = spec[len("mix:"):]
    parts = [p.strip() for p in body.split(",") if p.strip()]
    if not parts:
        raise MidgetError(f"--data {spec}: no sources (expected mix:SPEC1=W1,SPEC2=W2)")
    out = []
    for part in parts:
        sub, eq, weight = part.rpartition("=")
        if not eq or not sub:
            raise MidgetError(f"--data {spec}: {part!r} is not SPEC=WEIGHT")
        if sub.startswith("mix:"):
            raise MidgetError(f"--data {spec}: a mix cannot contain another mix")
        try:
            w = float(weight)
        except ValueError:
            raise MidgetError(f"--data {spec}: weight {weight!r} of {sub} is not a number") from None
        if not (math.isfinite(w) and w > 0):
            raise MidgetError(f"--data {spec}: weight of {sub} must be positive, got {weight}")
        out.append((sub, w))
    return out


def tagged_name(name: str, tag: str) -> str:
    """A sequence name with the source tag in front of its genre and music id."""
    f = parse_name(name)
    return (f"g{tag}{f['genre']}_s{f['situation']}_c{f['camera']}_d{f['dancer']}"
            f"_m{tag}{f['music']}_ch{f['choreo']}")


def _source_table(root: Path, tag: str) -> dict:
    """What the mix takes from one source: tagged names by split, the files to link, and
    the music features the source has cached."""
    ds = AISTDataset(root)
    splits = {s: ds.names(s) if (root / "splits" / f"crossmodal_{s}.txt").is_file() else [] for s in _SPLITS}
    links: dict[str, str] = {}
    for n in sorted({n for ns in splits.values() for n in ns}):
        t = tagged_name(n, tag)
        links[f"motions/{t}.pkl"] = str((ds.motions / f"{n}.pkl").resolve())
        beats = root / "beats" / f"{n}.json"
        if beats.is_file():
            links[f"beats/{t}.json"] = str(beats.resolve())
        wav = ds.music_path(n)
        if wav is not None:
            links[f"wavs/m{tag}{music_id(n)[1:]}.wav"] = str(wav.resolve())
    features = {}
    if (root / "features").is_dir():
        for cached in sorted((root / "features").glob("m*.npy")):
            if ".tmp" not in cached.name:
                features[f"features/m{tag}{cached.name[1:]}"] = str(cached.resolve())
    return {"splits": {s: [tagged_name(n, tag) for n in ns] for s, ns in splits.items()},
            "links": links, "features": features}


def build_mix(sources: list[tuple[str, Path, float]], cache_dir: Path) -> Path:
    """Write (or reuse) the mixed directory of resolved sources [(spec, directory, weight)]."""
    total = sum(w for _, _, w in sources)
    desc = [{"spec": spec, "path": str(Path(p).resolve()), "weight": w / total, "tag": f"M{i}"}
            for i, (spec, p, w) in enumerate(sources)]
    tables = [_source_table(Path(d["path"]), d["tag"]) for d in desc]
    seq_source = {n: i for i, t in enumerate(tables) for ns in t["splits"].values() for n in ns}
    meta = {"version": VERSION, "sources": desc, "sequences": dict(sorted(seq_source.items()))}
    key = hashlib.sha256(json.dumps([(d["path"], d["weight"]) for d in desc]).encode()).hexdigest()[:12]
    root = Path(cache_dir) / f"mix-{key}"
    if not _current(root, meta, tables):
        tmp = Path(cache_dir) / f".mix-{key}.tmp{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        for sub in ("motions", "wavs", "beats", "features", "splits"):
            (tmp / sub).mkdir(parents=True)
        for t in tables:
            for rel, target in t["links"].items():
                (tmp / rel).symlink_to(target)
        # the sources' ignored names are left out: the mix's ignore list is empty
        write_splits(tmp, {s: [n for t in tables for n in t["splits"][s]] for s in _SPLITS})
        (tmp / MIX_FILE).write_text(json.dumps(meta, indent=1) + "\n")
        shutil.rmtree(root, ignore_errors=True)
        tmp.rename(root)
    for t in tables:  # music features cached by a source since (the mix's own cache stays)
        for rel, target in t["features"].items():
            if not (root / rel).exists():
                (root / rel).symlink_to(target)
    return root


def _current(root: Path, meta: dict, tables: list[dict]) -> bool:
    """True if `root` already is this mix: same description, every link in place."""
    try:
        if json.loads((root / MIX_FILE).read_text()) != meta:
            return False
    except (OSError, ValueError):
        return False
    return all((root / rel).is_symlink() and os.readlink(root / rel) == target
               for t in tables for rel, target in t["links"].items())


def resolve_mix(spec: str, resolve, cache_dir: Path, rt=None) -> Path:
    """A ``mix:`` spec -> its mixed directory. `resolve` turns each source spec into a
    directory (the trainer's resolve_data); under DDP rank 0 writes and the others wait."""
    parts = parse_mix(spec)
    sources = [(sub, Path(resolve(sub)), w) for sub, w in parts]
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    if rt is None or rt.is_main:
        root = build_mix(sources, cache_dir)
    if rt is not None:
        rt.barrier()
        if not rt.is_main:
            root = build_mix(sources, cache_dir)  # finds rank 0's directory intact
    return root


def window_probabilities(root, names: list[str], window_sequence: list[int]) -> torch.Tensor | None:
    """Per-window sampling probabilities (N,) float64 for a mixed directory, None for any
    other. names: the split's sequence names; window_sequence: the sequence index of each
    window."""
    path = Path(root) / MIX_FILE
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
        weights = [float(s["weight"]) for s in meta["sources"]]
        source_of = meta["sequences"]
    except (ValueError, KeyError, TypeError):
        raise MidgetError(f"{path}: not a readable mix description; delete the directory to rebuild it") from None
    missing = [n for n in names if n not in source_of]
    if missing:
        raise MidgetError(f"{path}: sequence {missing[0]} is in the splits but not in the mix")
    src = torch.tensor([source_of[names[i]] for i in window_sequence], dtype=torch.long)  # (N,)
    counts = torch.bincount(src, minlength=len(weights)).double()                         # (S,)
    w = torch.tensor(weights, dtype=torch.float64) * (counts > 0)
    per_window = (w / counts.clamp_min(1))[src]                                           # (N,)
    return per_window / per_window.sum()
