"""Where `midget eval` gets its dances and music beats from.

- A directory of motion files: .npz (``joints`` (T, 24, 3) y-up and ``fps``), AIST++ .pkl
  (60 fps, y-up by construction), .bvh (through `midget.export.load_motion`) and .csv
  (72 values a row: 24 joints × xyz, as the AIST++ joint slices are stored; a CSV states
  neither frame rate nor up axis, so both must be given).
- ``aistpp:PATH``: an AIST++-layout dataset (`midget.data.aistpp`).
- Music beats of a sequence: ``beats/NAME.json`` when present (seconds), otherwise the
  beat flags of the music frontend run over the song's audio file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from midget import beats as bt
from midget.data.aistpp import AISTDataset
from midget.errors import MidgetError
from midget.export import load_motion
from midget.metrics.evaluate import evaluate
from midget.metrics.prepare import prepare_joints

MOTION_EXTS = (".npz", ".pkl", ".bvh", ".csv")
_AIST_NAME = re.compile(r"g[A-Za-z0-9]+_s[A-Za-z]+_c[A-Za-z0-9]+_d\d+_m([A-Za-z0-9]+)_ch\d+")


def load_motion_file(path, up: str = "y", fps: float | None = None) -> np.ndarray:
    """One motion file -> joints (T, 24, 3) float64, y-up, 60 fps.

    `up` applies to .npz and .csv files (.pkl and .bvh are y-up by format); `fps` is
    required for .csv and ignored elsewhere (the files carry their rate).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".csv":
        if fps is None:
            raise MidgetError(f"{path}: a CSV does not state its frame rate; pass --fps")
        try:
            rows = np.loadtxt(path, delimiter=",", ndmin=2)
        except (OSError, ValueError) as exc:
            raise MidgetError(f"{path}: not a numeric CSV ({exc})") from None
        return prepare_joints(rows, fps, up, str(path))
    motion = load_motion(path)
    if motion.joints.ndim != 3:
        raise MidgetError(f"{path}: one dancer per file for evaluation (joints {motion.joints.shape})")
    return prepare_joints(motion.joints, motion.fps, up if ext == ".npz" else "y", str(path))


def load_motion_dir(directory, up: str = "y", fps: float | None = None) -> dict:
    """Every motion file of a directory, name (file stem) -> joints; sorted by name."""
    directory = Path(directory)
    if not directory.is_dir():
        raise MidgetError(f"{directory}: no such directory")
    files = sorted(p for p in directory.iterdir() if p.suffix.lower() in MOTION_EXTS and p.is_file())
    if not files:
        raise MidgetError(f"{directory}: no motion files ({', '.join(MOTION_EXTS)})")
    out = {}
    for p in files:
        if p.stem in out:
            raise MidgetError(f"{p}: two motion files named {p.stem!r} in {directory}")
        out[p.stem] = load_motion_file(p, up, fps)
    return out


def match_name(name: str, real_names) -> str | None:
    """The real sequence a generated file name refers to: the same name, else the longest
    real name the file name starts with, else an AIST++ name found inside it."""
    names = set(real_names)
    if name in names:
        return name
    prefixes = [r for r in names if name.startswith(r)]
    if prefixes:
        return max(prefixes, key=len)
    m = _AIST_NAME.search(name)
    return m.group(0) if m and m.group(0) in names else None


def music_id_of(name: str) -> str | None:
    """The AIST++ music id (``mBR0``) inside a sequence or file name, if any."""
    m = _AIST_NAME.search(name)
    return "m" + m.group(1) if m else None


@dataclass
class RealSource:
    """Real dances: the reference set (normalisation + FID), the evaluated split (the
    Ground Truth row) and the way to find each sequence's music beats."""
    label: str
    reference: dict                        # name -> joints, every usable real sequence
    split_names: list                      # names of the evaluated split (subset of reference)
    root: Path
    music: dict = field(default_factory=dict)      # name -> audio path (or None)
    _audio_beats: dict = field(default_factory=dict)

    def beats_file(self, name: str) -> Path | None:
        p = self.root / "beats" / f"{name}.json"
        return p if p.is_file() else None

    def music_file(self, name: str) -> Path | None:
        if self.music.get(name):
            return self.music[name]
        mid = music_id_of(name)
        for folder in ("wavs", "music"):
            p = self.root / folder / f"{mid}.wav"
            if mid and p.is_file():
                return p
        return None

    def music_beats(self, name: str) -> np.ndarray | None:
        """Beat frames for the song of `name` (a real name); None when it has no music."""
        f = self.beats_file(name)
        if f is not None:
            return bt.load_beats_json(f)
        audio = self.music_file(name)
        if audio is None:
            return None
        if audio not in self._audio_beats:
            self._audio_beats[audio] = bt.beats_from_audio(audio)
        return self._audio_beats[audio]


SPLIT_CHOICES = ("test", "val", "train", "testval", "all")


def open_real(spec: str, split: str = "test", up: str = "y", fps: float | None = None,
              progress=None) -> RealSource:
    """``aistpp:PATH`` (reference = every usable sequence; the split's sequences form the
    Ground Truth row) or a directory of motion files (reference = evaluated = all)."""
    if split not in SPLIT_CHOICES:
        raise MidgetError(f"unknown split {split!r}; available: {', '.join(SPLIT_CHOICES)}")
    if not spec.startswith("aistpp:"):
        ref = load_motion_dir(spec, up, fps)
        return RealSource(label=spec, reference=ref, split_names=list(ref), root=Path(spec))
    ds = AISTDataset(spec[len("aistpp:"):])
    names = ds.names("all")
    if split == "testval":
        split_names = ds.names("test") + ds.names("val")
    else:
        split_names = ds.names(split)
    missing = [n for n in split_names if n not in set(names)]
    if missing:
        raise MidgetError(f"{ds.motions / (missing[0] + '.pkl')}: listed in split {split} but missing")
    ref = {}
    for name in (progress(names) if progress else names):
        ref[name] = prepare_joints(ds.load(name).joints, 60, "y", name)
    music = {n: ds.music_path(n) for n in names}
    return RealSource(label=spec, reference=ref, split_names=split_names, root=ds.root, music=music)


def generated_beats(names, real: RealSource) -> tuple[dict, list]:
    """Music beats per generated name (through the real sequence it matches, else its
    music id); returns (beats by name, names left without music)."""
    out, missing = {}, []
    for name in names:
        match = match_name(name, real.reference)
        beats = real.music_beats(match) if match else real.music_beats(name) if music_id_of(name) else None
        if beats is None:
            missing.append(name)
        else:
            out[name] = beats
    return out, missing


def evaluate_against(generated: dict, real: RealSource, energy: str = "faithful",
                     with_beats: bool = True, label: str = "Generated"):
    """`evaluate` a dict of generated dances (name -> joints, 60 fps y-up) against a real
    source: reference set, Ground Truth row of its split, music beats by name."""
    gt = {n: real.reference[n] for n in real.split_names}
    gen_beats, gt_beats, missing = {}, {}, []
    if with_beats:
        gen_beats, missing = generated_beats(generated, real)
        gt_beats = {n: b for n in gt if (b := real.music_beats(n)) is not None}
    report = evaluate(generated, real.reference, music_beats=gen_beats, ground_truth=gt,
                      ground_truth_beats=gt_beats, energy=energy, label=label)
    report.settings.update(real=real.label, split_size=len(gt), with_beats=with_beats,
                           without_music=missing)
    return report
