"""A corpus of a model's own beat-guided dances, to fine-tune its GPT on (`midget data distill`).

Beat guidance (midget/beatguide.py) draws several code pairs a step and keeps the one whose
decoded chunk stops on the beat; the GPT alone does not. Training the GPT on the dances its
guided sampling chose teaches it those choices, so it dances on the beat without the search
(rejection-sampling fine-tuning). For every dance of the source corpus's train split the
bundle dances to the same song, beat-guided, with seed `seed + k` for the k-th, and the
decoder's own motion is written (no foot lock, no smoothing: their codes are the ones the
guidance chose; a bundle that decodes joints rather than a posed skeleton is written through
the IK, as export writes it). Layout (AIST++, midget/data/aistpp.py)::

    OUT/motions/NAME.pkl      the guided dance of the train dance it replaces, NAME with its
                              dancer number prefixed by 9 (d01 -> d901); with keep_real, the
                              source's own motions too (links)
    OUT/wavs/, OUT/beats/     links to the source's files
    OUT/splits/               train: the guided dances (and, with keep_real, the source's
                              train dances); val and test: the source's, unchanged
    OUT/manifest.json         the bundle (path, SHA-256), the draws, the seed, the names

The val and test splits stay the source's real dances, so a run's validation and
`midget eval` measure the same thing as before. Rerunning continues: dances already
written are kept.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from midget.bundle import WEIGHTS_FILE, sha256
from midget.data.aistpp import AISTDataset, parse_name, write_splits
from midget.errors import MidgetError
from midget.export import save_motion
from midget.generate import generate
from midget.options import GenerationOptions

GUIDED_DANCER_PREFIX = "9"


def guided_name(name: str) -> str:
    """The corpus name of the guided dance that replaces `name` (its dancer prefixed by 9)."""
    f = parse_name(name)
    return (f"g{f['genre']}_s{f['situation']}_c{f['camera']}_d{GUIDED_DANCER_PREFIX}{f['dancer']}"
            f"_m{f['music']}_ch{f['choreo']}")


def _link(src: Path, dst: Path) -> None:
    """dst -> src (a symbolic link; a copy where the file system has none)."""
    if dst.exists() or dst.is_symlink():
        return
    try:
        os.symlink(src.resolve(), dst)
    except OSError:
        shutil.copy2(src, dst)


def distill_corpus(bundle, source, out, draws: int, keep_real: bool = True, seed: int = 0,
                   progress: bool = True) -> dict:
    """Write OUT (module docstring) from `source` (an AIST++-layout directory) with `bundle`
    (a loaded Bundle) guided by `draws` draws a step. Returns the manifest."""
    from tqdm import tqdm  # slow to import; only the progress bar needs it

    if draws < 2:
        raise MidgetError(f"--draws {draws}: beat guidance chooses among at least 2 draws a step")
    src = AISTDataset(source)
    out = Path(out)
    if out.resolve() == src.root.resolve():
        raise MidgetError(f"{out}: the output must not be the source corpus")
    train = src.names("train")
    if not train:
        raise MidgetError(f"{src.root / 'splits' / 'crossmodal_train.txt'}: no train dances to replace")
    for d in ("motions", "wavs", "beats", "splits"):
        (out / d).mkdir(parents=True, exist_ok=True)
    train_set = set(train)
    for name in src.names("all"):
        music = src.music_path(name)
        if music is not None:
            _link(music, out / "wavs" / music.name)
        beats = src.root / "beats" / f"{name}.json"
        if beats.is_file():
            _link(beats, out / "beats" / beats.name)
            if name in train_set:
                _link(beats, out / "beats" / f"{guided_name(name)}.json")
    real = set(src.names("val")) | set(src.names("test")) | (train_set if keep_real else set())
    for name in sorted(real):
        _link(src.motions / f"{name}.pkl", out / "motions" / f"{name}.pkl")

    guided = [guided_name(n) for n in train]
    todo = [(k, n, g) for k, (n, g) in enumerate(zip(train, guided)) if not (out / "motions" / f"{g}.pkl").is_file()]
    for k, name, gname in tqdm(todo, desc="guided dances", unit="dance", disable=not progress):
        song = src.music_path(name)
        if song is None:
            raise MidgetError(f"{src.root / 'wavs'}: no music for {name}")
        motion = generate(bundle, song, options=GenerationOptions(seed=seed + k, beat_guide=draws, foot_lock=False,
                                                                  smooth=0.0))
        save_motion(out / "motions" / f"{gname}.pkl", motion)   # written whole or not at all

    write_splits(out, {"train": guided + (train if keep_real else []), "val": src.names("val"),
                       "test": src.names("test")})
    # the generator's name as corpora have always recorded it (the module was midget/data/distill.py)
    manifest = {"generator": "midget.data.distill", "source": str(src.root.resolve()),
                "bundle": str(bundle.path) if bundle.path else bundle.name,
                "bundle_sha256": sha256(bundle.path / WEIGHTS_FILE) if bundle.path else None,
                "draws": int(draws), "seed": int(seed), "keep_real": bool(keep_real),
                "guided": guided, "complete": True}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest
