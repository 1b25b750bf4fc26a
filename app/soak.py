"""Soak test: the live engine for hours on a synthetic source, watched for slow decay.

A live show runs for hours, so the engine must not grow, slow down or slide off the
music over time. `run_soak` feeds a looped 30 s synthetic song (resampled to 48 kHz, as a
sound card delivers it) through the real engine, either in virtual time (as fast as
the CPU allows: `accelerated`) or at real-time pace on the engine's worker thread,
and reports per interval of simulated time:

- step time p50 / p99 / max (ms per generated chunk, features + GPT + decode);
- resident memory (RSS from /proc/self/statm, else the peak from getrusage);
- drift: how far the timeline's newest frame has moved against the audio clock
  (samples received x 60 / rate) since the first checkpoint, in frames. The lag
  between the two is constant in a healthy engine (the pipeline latency), so it is
  measured at checkpoints that fall on the same phase of the chunk grid, where the
  lag repeats exactly; any nonzero drift is frames gained or lost;
- chunks dropped to catch up, samples the ring dropped, gaps, generation faults.

Memory growth is measured from the end of a warm-up (the first interval, or a
minute, whichever is shorter), after allocators and caches have settled.
"""

from __future__ import annotations

import gc
import math
import os
import resource
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from midget.config import CODE_FRAMES, FPS
from midget.options import GenerationOptions

SOAK_SR = 48000
WARMUP_S = 60.0


@dataclass
class Interval:
    """One report line: figures over (t0_s, t1_s] of simulated time."""

    t0_s: float
    t1_s: float
    steps: int
    step_ms_p50: float
    step_ms_p99: float
    step_ms_max: float
    rss_mb: float
    drift_frames: float
    dropped: int
    wall_s: float


@dataclass
class SoakReport:
    model: str
    accelerated: bool
    simulated_s: float = 0.0
    wall_s: float = 0.0
    steps: int = 0
    rss_start_mb: float = 0.0        # before the first block
    rss_warm_mb: float = 0.0         # after the warm-up
    rss_end_mb: float = 0.0
    rss_max_mb: float = 0.0
    drift_frames: float = 0.0        # at the end, against the first checkpoint
    drift_max_frames: float = 0.0    # largest |drift| at any checkpoint
    dropped: int = 0                 # chunks skipped to catch up
    ring_dropped: int = 0            # samples the ring dropped
    gaps: int = 0
    errors: int = 0
    bad_chunks: int = 0
    step_ms_p50: float = 0.0
    step_ms_p99: float = 0.0
    step_ms_max: float = 0.0
    intervals: list = field(default_factory=list)

    @property
    def growth_mb(self) -> float:
        """Resident memory growth after the warm-up."""
        return self.rss_end_mb - self.rss_warm_mb

    def to_dict(self) -> dict:
        d = asdict(self)
        d["growth_mb"] = self.growth_mb
        return d


def rss_mb() -> float:
    """Resident set size of this process in MB (current, not peak, where /proc exists)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def soak_bundle(spec: str | None, preset: str = "small", device="cpu"):
    """(bundle, description): `spec` (a name or path), else the shipped default, else the
    preset with random weights (timing and memory do not depend on the weights)."""
    from midget.bundle import available, load_bundle

    if spec:
        return load_bundle(spec, device=device), spec
    if "default" in available():
        return load_bundle("default", device=device), "default"
    from app.bench_live import random_bundle
    return random_bundle(preset).to(device), f"{preset} preset, random weights (no default model shipped)"


def synthetic_source(seed: int = 0, block: int = 512, style: str = "house", seconds: float = 30.0):
    """A looped synthetic song at 48 kHz (30 s: the engine's state cannot tell a loop
    from a long song, and rendering a long one costs more than a short soak)."""
    from app.audio_input import ArraySource
    from midget.audio.io import resample
    from midget.data.synthetic import render_song

    audio, sr = render_song(style, seconds, seed=seed)
    audio = resample(audio, sr, SOAK_SR)
    whole = len(audio) // block * block          # every read a whole block, across the loop too
    return ArraySource(audio[:whole], SOAK_SR, blocksize=block, loop=True)


def _checkpoints(total_s: float, every_s: float, sr: int, block: int) -> list[int]:
    """Sample counts where reports fall: multiples of both the block and one chunk of
    audio (the same phase of the chunk grid, so the timeline's lag repeats exactly)."""
    grid = math.lcm(block, int(round(sr * CODE_FRAMES / FPS)))
    n = max(1, int(math.ceil(total_s / every_s - 1e-9)))
    return sorted({int(math.ceil(min(k * every_s, total_s) * sr / grid)) * grid for k in range(1, n + 1)})


def run_soak(hours: float, accelerated: bool = True, bundle=None, preset: str = "small",
             device="cpu", seed: int = 0, report_every_s: float = 600.0, block: int = 512, say=print) -> SoakReport:
    """Run the engine for `hours` of simulated audio; `say` gets one line per interval.

    `bundle`: a Bundle, a name/path, or None (see `soak_bundle`).
    """
    from app.engine import Engine
    from midget.bundle import Bundle

    if isinstance(bundle, Bundle):
        model, what = bundle, bundle.name
    else:
        model, what = soak_bundle(bundle, preset, device)
    total_s = hours * 3600.0
    src = synthetic_source(seed, block)
    eng = Engine(model, src, GenerationOptions(seed=seed))
    report = SoakReport(model=what, accelerated=accelerated)
    gc.collect()
    report.rss_start_mb = report.rss_max_mb = rss_mb()
    points = _checkpoints(total_s, min(report_every_s, total_s), SOAK_SR, block)
    warm_s = min(WARMUP_S, points[0] / SOAK_SR)
    lag0 = None
    seen_steps, last_t = 0, 0.0
    all_ms: list[np.ndarray] = []
    t_start = time.perf_counter()
    if not accelerated:
        eng.start()
    try:
        for point in points:
            t_wall = time.perf_counter()
            ms = _advance(eng, point, accelerated, block, warm_s, report)
            steps = eng.stats.steps - seen_steps
            seen_steps = eng.stats.steps
            ms = ms[-steps:] if steps else ms[:0]
            all_ms.append(ms)
            clock = src.clock_samples
            lag = clock * FPS / SOAK_SR - (eng.timeline.end - eng.frame_offset)
            lag0 = lag if lag0 is None else lag0
            drift = lag0 - lag                     # > 0: the dance runs ahead of the audio
            rss = rss_mb()
            report.rss_max_mb = max(report.rss_max_mb, rss)
            report.drift_max_frames = max(report.drift_max_frames, abs(drift))
            iv = Interval(last_t, point / SOAK_SR, steps, *_pcts(ms), rss, drift, eng.stats.dropped,
                          time.perf_counter() - t_wall)
            report.intervals.append(iv)
            last_t = iv.t1_s
            say(_line(iv))
    finally:
        if not accelerated:
            eng.stop()
    s = eng.stats
    ms = np.concatenate(all_ms) if all_ms else np.zeros(0)
    report.simulated_s = src.clock_samples / SOAK_SR
    report.wall_s = time.perf_counter() - t_start
    report.steps = s.steps
    report.rss_end_mb = rss_mb()
    report.drift_frames = report.intervals[-1].drift_frames if report.intervals else 0.0
    report.dropped, report.ring_dropped, report.gaps = s.dropped, s.ring_dropped, s.gaps
    report.errors, report.bad_chunks = s.errors, s.bad_chunks
    report.step_ms_p50, report.step_ms_p99, report.step_ms_max = _pcts(ms)
    return report


def _advance(eng, point: int, accelerated: bool, block: int, warm_s: float, report: SoakReport) -> np.ndarray:
    """Run the engine up to `point` samples of audio; the per-step times on the way."""
    got = []
    slice_s = 30.0                               # < 512 steps: the engine's window holds them all
    while True:
        now = eng.source.clock_samples
        if now >= point:
            break
        target = min(point, now + int(slice_s * SOAK_SR) // block * block)
        before = eng.stats.steps
        if accelerated:
            eng.run_virtual(block, until_s=target / SOAK_SR)
        else:
            time.sleep(max(0.0, (target - now) / SOAK_SR))
        n = eng.stats.steps - before
        got.append(eng.recent_step_ms()[-n:] if n else np.zeros(0))
        if not report.rss_warm_mb and eng.source.clock_samples >= warm_s * SOAK_SR:
            gc.collect()
            report.rss_warm_mb = rss_mb()
    return np.concatenate(got) if got else np.zeros(0)


def _pcts(ms: np.ndarray) -> tuple[float, float, float]:
    if not len(ms):
        return float("nan"), float("nan"), float("nan")
    p50, p99 = np.percentile(ms, [50, 99])
    return float(p50), float(p99), float(ms.max())


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _line(iv: Interval) -> str:
    return (f"  {_hms(iv.t1_s)}  steps {iv.steps:6d}  step ms p50 {iv.step_ms_p50:6.2f}  "
            f"p99 {iv.step_ms_p99:6.2f}  max {iv.step_ms_max:7.2f}  RSS {iv.rss_mb:7.1f} MB  "
            f"drift {iv.drift_frames:+.0f} frames  dropped {iv.dropped}  ({iv.wall_s:.1f} s wall)")


def summary(r: SoakReport) -> str:
    """The closing lines of `midget soak`."""
    mode = "accelerated (virtual time)" if r.accelerated else "real time"
    rate = r.simulated_s / r.wall_s if r.wall_s else float("nan")
    return "\n".join([
        f"simulated {_hms(r.simulated_s)} ({r.simulated_s:.0f} s) in {r.wall_s:.0f} s wall, {mode}: "
        f"{rate:.1f}x real time; model {r.model}",
        f"steps {r.steps}; step time ms p50 {r.step_ms_p50:.2f}, p99 {r.step_ms_p99:.2f}, "
        f"max {r.step_ms_max:.2f}",
        f"resident memory: start {r.rss_start_mb:.1f} MB, after warm-up {r.rss_warm_mb:.1f} MB, "
        f"end {r.rss_end_mb:.1f} MB (growth after warm-up {r.growth_mb:+.1f} MB, max {r.rss_max_mb:.1f} MB)",
        f"timeline drift against the audio clock: {r.drift_frames:+.0f} frames at the end, "
        f"{r.drift_max_frames:.0f} at most",
        f"dropped chunks {r.dropped}; ring-dropped samples {r.ring_dropped}; gaps {r.gaps}; "
        f"generation faults {r.errors + r.bad_chunks}",
    ])
