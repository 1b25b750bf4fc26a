"""Synthetic test signals with known properties (pure numpy).

Used by the tests and the frontend benchmark: a click track has known beat
times and tempo, a sine has a known pitch class.
"""

from __future__ import annotations

import numpy as np


def click_times(bpm: float, seconds: float, offset: float = 0.5) -> np.ndarray:
    """Beat times (s) of a steady click track: offset, offset + 60/bpm, ..."""
    period = 60.0 / bpm
    n = int(np.floor((seconds - offset) / period)) + 1 if seconds > offset else 0
    return offset + period * np.arange(max(n, 0))


def click_track(bpm: float, seconds: float, sr: int, offset: float = 0.5,
                freq: float = 1000.0, decay: float = 0.004, amplitude: float = 0.8,
                channels: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A click (decaying sine burst) on every beat; returns (samples, beat_times).

    samples: float32 (n,) or (n, channels) with the same click on every channel.
    Each click starts at its beat time rounded to the nearest sample.
    """
    n = int(round(seconds * sr))
    out = np.zeros(n, np.float32)
    t = np.arange(int(round(10 * decay * sr))) / sr
    burst = (amplitude * np.sin(2 * np.pi * freq * t) * np.exp(-t / decay)).astype(np.float32)
    times = click_times(bpm, seconds, offset)
    times = times[np.round(times * sr) < n]
    for start in np.round(times * sr).astype(np.int64):
        seg = out[start:start + len(burst)]
        seg += burst[:len(seg)]
    if channels > 1:
        out = np.repeat(out[:, None], channels, axis=1)
    return out, times


def sine(freq: float, seconds: float, sr: int, amplitude: float = 0.5) -> np.ndarray:
    """A float32 sine of `freq` Hz."""
    t = np.arange(int(round(seconds * sr))) / sr
    return (amplitude * np.sin(2 * np.pi * freq * t)).astype(np.float32)
