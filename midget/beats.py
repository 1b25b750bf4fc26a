"""Motion beats, music beat lists, Beat Align Score (BA) and Beat Consistency (BC) at 60 fps
(facts.md §4): the one definition of a beat that the corpus readers (midget/data/), training
and the metrics (midget/metrics/, which re-exports the scores) share.

Motion beats are the strict local minima (neighbour order 1, end points excluded) of the
mean joint speed ``s[t] = mean_j ‖p[t+1, j] − p[t, j]‖`` (T-1 values) after smoothing
with a Gaussian of σ = 5 frames (scipy.ndimage, reflect at the ends, truncated at 4σ).
Music beats are frame indices at 60 fps, from a beat list or from per-frame beat flags,
kept where they fall on the speed curve (0 <= frame < T-1), as the reference does.

BA = mean over music beats of exp(−d² / (2σ²)), d = frames to the nearest motion beat,
σ = 3; BC swaps the roles (mean over motion beats). With nothing to average over the
score is undefined (NaN); with nothing to match against each term is exp(−∞) = 0.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from midget.errors import MidgetError

FPS = 60
SPEED_SIGMA = 5.0      # frames, smoothing of the speed curve
BEAT_SIGMA = 3.0       # frames, tolerance of the alignment score


def mean_joint_speed(joints: np.ndarray) -> np.ndarray:
    """Mean over joints of the one-frame displacement norm: (T, J, 3) -> (T-1,)."""
    p = np.asarray(joints, dtype=np.float64)
    return np.linalg.norm(p[1:] - p[:-1], axis=-1).mean(axis=-1)


def smoothed_speed(joints: np.ndarray, sigma: float = SPEED_SIGMA) -> np.ndarray:
    """The speed curve the motion beats are read from (T-1,)."""
    return gaussian_filter1d(mean_joint_speed(joints), sigma)


def local_minima(curve: np.ndarray) -> np.ndarray:
    """Frames t with curve[t] strictly below both neighbours (scipy argrelextrema, np.less)."""
    c = np.asarray(curve)
    return np.flatnonzero((c[1:-1] < c[:-2]) & (c[1:-1] < c[2:])) + 1


def motion_beats(joints: np.ndarray, sigma: float = SPEED_SIGMA) -> np.ndarray:
    """Motion beat frames of joints (T, 24, 3) at 60 fps."""
    return local_minima(smoothed_speed(joints, sigma))


def _score(targets: np.ndarray, candidates: np.ndarray, sigma: float) -> float:
    targets = np.asarray(targets, dtype=np.float64).reshape(-1)
    candidates = np.asarray(candidates, dtype=np.float64).reshape(-1)
    if len(targets) == 0:
        return float("nan")
    if len(candidates) == 0:
        return 0.0
    d = np.min(np.abs(targets[:, None] - candidates[None, :]), axis=1)
    return float(np.mean(np.exp(-(d ** 2) / (2.0 * sigma ** 2))))


def beat_align_score(music_beats, motion_beat_frames, sigma: float = BEAT_SIGMA) -> float:
    """BA: for each music beat, how close the nearest motion beat is (frames)."""
    return _score(music_beats, motion_beat_frames, sigma)


def beat_consistency(music_beats, motion_beat_frames, sigma: float = BEAT_SIGMA) -> float:
    """BC: for each motion beat, how close the nearest music beat is (frames)."""
    return _score(motion_beat_frames, music_beats, sigma)


def beat_align_by_shift(music_beats, joints: np.ndarray, shifts, sigma: float = BEAT_SIGMA) -> np.ndarray:
    """BA of a dance moved by each of `shifts` frames against its music: (len(shifts),).

    Shift s compares music beat b with the motion beats m + s (the dance played s frames
    later). A dance that follows the beat scores highest at 0 and falls off within a few
    frames; one whose timing has nothing to do with the beat scores about the same at
    every shift, whatever its BA at 0.
    """
    motion = motion_beats(joints)
    music = clip_to_motion(music_beats, len(joints))
    return np.array([beat_align_score(music, motion + s, sigma) for s in shifts])


def beat_frames(beats, unit: str = "seconds", fps: float = FPS) -> np.ndarray:
    """Beat frame indices at `fps` from beat times in seconds or frame numbers."""
    b = np.asarray(beats, dtype=np.float64).reshape(-1)
    if unit == "seconds":
        b = b * fps
    elif unit != "frames":
        raise ValueError(f"unit must be 'seconds' or 'frames', got {unit!r}")
    return np.unique(np.round(b).astype(np.int64))


def beat_frames_from_flags(flags) -> np.ndarray:
    """Beat frame indices from per-frame beat flags (T,) (a one-hot beat column)."""
    return np.flatnonzero(np.asarray(flags).reshape(-1) > 0.5)


def clip_to_motion(music_beat_frames: np.ndarray, n_frames: int) -> np.ndarray:
    """Keep music beats on the speed curve of an n_frames motion (0 <= b < n_frames - 1)."""
    b = np.asarray(music_beat_frames).reshape(-1)
    return b[(b >= 0) & (b < n_frames - 1)]


def load_beats_json(path) -> np.ndarray:
    """Beat frames (60 fps) from a beats JSON file {"beats": [seconds, ...], ...}."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise MidgetError(f"{path}: no such beats file") from None
    except (OSError, ValueError) as exc:
        raise MidgetError(f"{path}: not a readable JSON file ({exc})") from None
    beats = data.get("beats") if isinstance(data, dict) else None
    if not isinstance(beats, list) or not all(isinstance(x, (int, float)) for x in beats):
        raise MidgetError(f"{path}: expected {{\"beats\": [seconds, ...]}}")
    return beat_frames(beats, "seconds")


def beats_from_audio(path) -> np.ndarray:
    """Music beat frames (60 fps) from the music frontend's beat flags over an audio file."""
    try:  # optional here: only a song without a beats file needs the frontend (aubio); the error says so
        from midget.audio.features import BEAT_FLAG, MusicFrontend
    except ImportError as exc:
        raise MidgetError(f"{path}: no beats file, and reading beats from audio needs "
                          f"midget.audio.features.MusicFrontend ({exc})") from None
    frontend = MusicFrontend()
    frames = frontend.extract(Path(path))                      # (T, D) at 60 fps
    return beat_frames_from_flags(frames[:, frontend.names.index(BEAT_FLAG)])
