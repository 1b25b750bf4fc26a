"""How well and how cheaply the frontend tracks beats: the `midget bench frontend` target.

`beat_flag_stats` compares a beat-flag column with known beat times;
`frontend_benchmark` streams a synthetic click-and-tone signal through a
`MusicFrontend` in small blocks, as the live app's consumer thread does, and
measures the compute cost per second of audio and the beat-flag latency.
"""

from __future__ import annotations

import time

import numpy as np

from midget.audio.features import BEAT_FLAG, MusicFrontend, bpm_of, column
from midget.audio.signals import click_track, sine
from midget.config import FeatureConfig


def beat_flag_stats(flags, beat_times, fps: float = 60.0, tol: int = 2) -> dict:
    """Match beat flags (T,) against known beat times (s), after the tracker locks.

    The lock is the first flag. A beat at time t lies in frame floor(t * fps);
    it is hit when a flag lies within +-tol frames. Counted are the beats from
    the lock on whose whole tolerance window fits in the T frames. Returns
    recall (hit beats / beats), precision (flags within tol of a beat / flags
    in the same span), the mean and max |delay| of hits in ms (flag frame -
    beat frame; negative = early), and the lock time in s (None: no flag).
    """
    column_ = np.asarray(flags)
    T = len(column_)
    flags = np.flatnonzero(column_ > 0.5)
    beat_frames = np.floor(np.asarray(beat_times) * fps).astype(np.int64)
    if len(flags) == 0:
        return {"lock_s": None, "recall": 0.0, "precision": 0.0, "mean_delay_ms": float("nan"),
                "max_abs_delay_ms": float("nan"), "beats": 0, "flags": 0}
    lock = int(flags[0])
    beats = beat_frames[(beat_frames >= lock) & (beat_frames + tol < T)]
    delays = []
    for b in beats:
        near = flags[np.abs(flags - b) <= tol]
        if len(near):
            delays.append(int(near[np.argmin(np.abs(near - b))] - b))
    in_span = flags[flags <= (beats.max() + tol if len(beats) else lock)]
    matched = sum(bool(np.any(np.abs(beat_frames - f) <= tol)) for f in in_span)
    ms = 1000.0 / fps
    return {
        "lock_s": lock / fps,
        "recall": len(delays) / len(beats) if len(beats) else 0.0,
        "precision": matched / len(in_span) if len(in_span) else 0.0,
        "mean_delay_ms": float(np.mean(delays)) * ms if delays else float("nan"),
        "max_abs_delay_ms": float(np.max(np.abs(delays))) * ms if delays else float("nan"),
        "beats": int(len(beats)),
        "flags": int(len(in_span)),
    }


def benchmark_signal(seconds: float, sr: int, bpm: float = 120.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Clicks on the beat over a two-note drone and faint noise; (samples, beat_times)."""
    clicks, times = click_track(bpm, seconds, sr)
    rng = np.random.default_rng(seed)
    x = clicks + sine(220.0, seconds, sr, 0.1) + sine(330.0, seconds, sr, 0.05)
    x += 0.003 * rng.standard_normal(len(x)).astype(np.float32)
    return x.astype(np.float32), times


def frontend_benchmark(seconds: float = 60.0, sr: int = 44100, block_ms: float = 10.0,
                       bpm: float = 120.0, cfg: FeatureConfig | None = None) -> dict:
    """Stream `seconds` of audio at `sr` in `block_ms` blocks; cost and beat latency.

    Latency of a beat: the input time at which the push that returned its flag
    ended, minus the beat's true time (the live delay, resampler and hop
    buffering included; the audio device's own buffer comes on top).
    """
    cfg = cfg or FeatureConfig()
    x, times = benchmark_signal(seconds, sr, bpm)
    fe = MusicFrontend(cfg)
    block = max(1, int(round(sr * block_ms / 1000.0)))
    beat_col = column(cfg, BEAT_FLAG)
    push_ns, frames, ready_at = [], [], []
    cpu0 = time.process_time_ns()
    for i in range(0, len(x), block):
        t0 = time.perf_counter_ns()
        out = fe.push(x[i:i + block], sr)
        push_ns.append(time.perf_counter_ns() - t0)
        frames.append(out)
        ready_at.extend([fe.samples_in / sr] * len(out))
    frames.append(fe.flush())
    cpu = (time.process_time_ns() - cpu0) / 1e9
    feats = np.concatenate(frames)
    ready_at = np.asarray(ready_at + [len(x) / sr] * (len(feats) - len(ready_at)))
    stats = beat_flag_stats(feats[:, beat_col], times, cfg.fps)
    flag_frames = np.flatnonzero(feats[:, beat_col] > 0.5)
    live = [ready_at[f] - times[np.argmin(np.abs(times - f / cfg.fps))] for f in flag_frames
            if f / cfg.fps >= (stats["lock_s"] or 0.0)]
    push_ns = np.asarray(push_ns, np.float64)
    wall = push_ns.sum() / 1e9
    return {
        "seconds": seconds, "sr": sr, "block": block, "frames": len(feats), "dim": feats.shape[1],
        # CPU time of this process (what the frontend costs a core) and wall time inside push
        # (higher when other processes compete for the cores)
        "cpu_s_per_audio_s": cpu / seconds,
        "core_percent": 100.0 * cpu / seconds,
        "wall_core_percent": 100.0 * wall / seconds,
        "push_p50_us": float(np.percentile(push_ns, 50) / 1e3),
        "push_p99_us": float(np.percentile(push_ns, 99) / 1e3),
        "push_max_us": float(push_ns.max() / 1e3),
        "bpm_true": bpm,
        "bpm_end": float(bpm_of(feats[-1, column(cfg, "tempo")])),
        "beat": stats,
        "beat_live_latency_ms": float(np.mean(live) * 1000.0) if live else float("nan"),
        # a frame's last sample arrives at (t + 1) / fps; how much later the frame is returned
        "frame_latency_ms": float(np.mean(ready_at - np.arange(1, len(feats) + 1) / cfg.fps) * 1000.0),
    }
