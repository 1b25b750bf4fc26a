"""AIST++ dataset reader (real data, or the synthetic corpus in the same layout).

Layout of a dataset directory::

    motions/NAME.pkl        smpl_poses (N, 72), smpl_trans (N, 3), smpl_scaling (1,), smpl_loss
    wavs/MUSIC.wav          (or music/MUSIC.wav) the music of every NAME with that music id
    splits/crossmodal_{train,val,test}.txt, splits/ignore_list.txt   one name a line
    beats/NAME.json         optional ground-truth beats (the synthetic corpus writes them)

Names are ``g{genre}_s{BM|FM}_c{camera}_d{dancer}_m{music}_ch{choreo}``; the music id is
the token between ``_m`` and ``_ch`` (``gBR_sBM_cAll_d04_mBR0_ch01`` -> ``mBR0.wav``).
Motion is 60 fps; the root translation in metres is ``smpl_trans / smpl_scaling``.
Joints come from the project's FK (`midget.skeleton`), y-up metres.

Loading pickles from a dataset the user points at is expected (that is the format), but
the unpickler only builds numpy arrays and plain containers: anything else is refused
before it can run.
"""

from __future__ import annotations

import io
import pickle
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from midget import skeleton
from midget.errors import MidgetError

FPS = 60
SPLITS = ("train", "val", "test", "all")
_NAME = re.compile(r"^g(?P<genre>[A-Za-z0-9]+)_s(?P<situation>[A-Za-z]+)_c(?P<camera>[A-Za-z0-9]+)"
                   r"_d(?P<dancer>\d+)_m(?P<music>[A-Za-z0-9]+)_ch(?P<choreo>\d+)$")


@dataclass
class Sequence:
    name: str
    joints: np.ndarray          # (T, 24, 3) float32, y-up metres, 60 fps
    poses: np.ndarray           # (T, 72) float64 axis-angle, root first
    trans: np.ndarray           # (T, 3) float64 metres
    music_path: Path | None = None
    beats_path: Path | None = None
    fps: int = FPS
    meta: dict = field(default_factory=dict)


def parse_name(name: str) -> dict:
    """Fields of an AIST++ sequence name; MidgetError if it does not parse."""
    m = _NAME.match(name)
    if not m:
        raise MidgetError(f"{name}: not an AIST++ sequence name (g*_s*_c*_d*_m*_ch*)")
    return m.groupdict()


def music_id(name: str) -> str:
    return "m" + parse_name(name)["music"]


def tempo_from_music_id(mid: str) -> float | None:
    """BPM of a real AIST++ music id (facts.md §2): 80 + 10k, mHO: 110 + 5k; None otherwise."""
    m = re.fullmatch(r"m([A-Z]{2})(\d)", mid)
    if not m:
        return None
    k = int(m.group(2))
    return 110.0 + 5 * k if m.group(1) == "HO" else 80.0 + 10 * k


class _Refused(pickle.UnpicklingError):
    pass


class _ArrayUnpickler(pickle.Unpickler):
    """Builds numpy arrays and builtin containers only; any other global is refused."""

    _ALLOWED = {
        ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"), ("builtins", "dict"), ("builtins", "list"),
        ("builtins", "tuple"), ("collections", "OrderedDict"), ("_codecs", "encode"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise _Refused(f"refusing to load {module}.{name}")


def read_pickle_arrays(path: Path) -> dict:
    """Read a pickle that must be a dict of arrays; one-line MidgetError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise MidgetError(f"{path}: no such file")
    data = path.read_bytes()
    if not data:
        raise MidgetError(f"{path}: empty file")
    try:
        obj = _ArrayUnpickler(io.BytesIO(data), encoding="latin1").load()
    except _Refused as exc:
        raise MidgetError(f"{path}: not a pickle of arrays ({exc})") from None
    except Exception as exc:  # truncated or corrupt streams raise many types
        raise MidgetError(f"{path}: corrupt or truncated pickle ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise MidgetError(f"{path}: expected a dict of arrays, got {type(obj).__name__}")
    return obj


_warned_scaling = False


def load_motion_pkl(path, music_path: Path | None = None, beats_path: Path | None = None) -> Sequence:
    """One AIST++ motion pickle -> Sequence (joints through FK)."""
    global _warned_scaling
    path = Path(path)
    d = read_pickle_arrays(path)
    for key in ("smpl_poses", "smpl_trans"):
        if key not in d:
            raise MidgetError(f"{path}: missing {key!r} (keys: {', '.join(map(str, d)) or 'none'})")
    poses = np.asarray(d["smpl_poses"], dtype=np.float64)
    trans = np.asarray(d["smpl_trans"], dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 72:
        raise MidgetError(f"{path}: smpl_poses has shape {poses.shape}, expected (N, 72)")
    if trans.shape != (len(poses), 3):
        raise MidgetError(f"{path}: smpl_trans has shape {trans.shape}, expected ({len(poses)}, 3)")
    if len(poses) == 0:
        raise MidgetError(f"{path}: no frames")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()):
        raise MidgetError(f"{path}: NaN or Inf in smpl_poses/smpl_trans")
    if "smpl_scaling" in d:
        scale = float(np.asarray(d["smpl_scaling"], dtype=np.float64).reshape(-1)[0])
        if not np.isfinite(scale) or scale <= 0:
            raise MidgetError(f"{path}: smpl_scaling must be positive, got {scale}")
    else:
        if not _warned_scaling:
            warnings.warn(f"{path}: no smpl_scaling; using 1 (translation taken as metres)", stacklevel=2)
            _warned_scaling = True
        scale = 1.0
    trans = trans / scale
    joints = skeleton.smpl_to_joints(poses, trans)
    return Sequence(name=path.stem, joints=joints, poses=poses, trans=trans,
                    music_path=music_path, beats_path=beats_path)


def write_splits(root, splits: dict) -> None:
    """A corpus's split lists: splits/crossmodal_{SPLIT}.txt for each SPLIT of `splits` ({"train":
    names, "val": ..., "test": ...}, one name a line) and an empty splits/ignore_list.txt."""
    d = Path(root) / "splits"
    d.mkdir(parents=True, exist_ok=True)
    for split, names in splits.items():
        (d / f"crossmodal_{split}.txt").write_text("".join(n + "\n" for n in names))
    (d / "ignore_list.txt").write_text("")


class AISTDataset:
    """An AIST++-layout directory: names by split, sequences, music paths."""

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.is_dir():
            raise MidgetError(f"{self.root}: no such dataset directory")
        self.motions = self.root / "motions"
        if not self.motions.is_dir():
            raise MidgetError(f"{self.root}: not an AIST++ directory (no motions/ folder)")
        if not any(self.motions.glob("*.pkl")):
            raise MidgetError(f"{self.motions}: no motion files (*.pkl)")

    def _list(self, fname: str) -> list[str]:
        p = self.root / "splits" / fname
        if not p.is_file():
            raise MidgetError(f"{p}: split list not found")
        return [ln.strip() for ln in p.read_text().splitlines() if ln.strip()]

    def names(self, split: str = "all") -> list[str]:
        if split not in SPLITS:
            raise MidgetError(f"unknown split {split!r}; available: {', '.join(SPLITS)}")
        ignore_file = self.root / "splits" / "ignore_list.txt"
        ignore = set(self._list("ignore_list.txt")) if ignore_file.is_file() else set()
        if split == "all":
            names = sorted(p.stem for p in self.motions.glob("*.pkl"))
        else:
            names = self._list(f"crossmodal_{split}.txt")
        return [n for n in names if n not in ignore]

    def music_path(self, name: str) -> Path | None:
        mid = music_id(name)
        for folder in ("wavs", "music"):
            p = self.root / folder / f"{mid}.wav"
            if p.is_file():
                return p
        return None

    def load(self, name: str, require_music: bool = False) -> Sequence:
        path = self.motions / f"{name}.pkl"
        if not path.is_file():
            raise MidgetError(f"{path}: motion listed in splits but missing")
        music = self.music_path(name)
        if require_music and music is None:
            raise MidgetError(f"{self.root / 'wavs' / (music_id(name) + '.wav')}: music for {name} not found")
        beats = self.root / "beats" / f"{name}.json"
        return load_motion_pkl(path, music, beats if beats.is_file() else None)

    def split(self, split: str = "all", require_music: bool = False,
              skip_missing_music: bool = False) -> list[Sequence]:
        """Load every sequence of a split. With skip_missing_music, sequences whose music
        file is absent are skipped and counted in `self.skipped`."""
        out, self.skipped = [], 0
        for name in self.names(split):
            if skip_missing_music and self.music_path(name) is None:
                self.skipped += 1
                continue
            out.append(self.load(name, require_music=require_music))
        return out


def open_source(spec: str) -> AISTDataset:
    """`aistpp:PATH` or a plain directory path -> AISTDataset."""
    path = spec[len("aistpp:"):] if spec.startswith("aistpp:") else spec
    return AISTDataset(path)
