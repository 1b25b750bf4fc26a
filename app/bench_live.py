"""`midget bench live`: the live engine on a file source in real time, measured end to end.

Engine only (`bench_live`): a song (the synthetic house song, or `--input FILE`) is fed at
real-time pace (no sound card: the same feeder thread as `--input FILE --no-playback`) into
the engine's worker thread while this thread polls the timeline like a 60 Hz render loop.
Printed: audio-to-pose latency (a block's arrival in the ring -> its chunk in the
timeline) p50/p99/max, step time p50/p99, generation load, chunks dropped to catch up,
ring overflows, and how far the timeline trails the audio clock.

The show (`bench_show`, `--window`): the real `LiveApp` with its preview window (on a
private Xvfb server when there is no display) for a number of seconds, which adds what
the window costs the dance: frames drawn a second, frame time p50/p99 (from one shown
frame to the next), and the late frames, shown from a held pose because their chunk was
not there yet (count and longest hold).
"""

from __future__ import annotations

import contextlib
import os
import resource
import select
import shutil
import subprocess
import time

import numpy as np

from midget.errors import MidgetError
from midget.options import GenerationOptions


def random_bundle(preset_name: str):
    """A bundle of the preset with random weights: timing does not depend on the weights."""
    import dataclasses

    import torch

    from midget.audio.features import feature_dim
    from midget.bundle import Bundle, build_models
    from midget.config import preset

    cfg = preset(preset_name)
    d = feature_dim(cfg.features)
    cfg = dataclasses.replace(cfg, music=dataclasses.replace(cfg.music, in_dim=d),
                              gpt=dataclasses.replace(cfg.gpt, music_dim=cfg.music.width))
    torch.manual_seed(0)
    vq, music, gpt = build_models(cfg)
    with torch.no_grad():
        vq.train()(torch.randn(4, 64, 72))  # seed the codebooks
    stats = {"feat_mean": torch.zeros(d), "feat_std": torch.ones(d)}
    return Bundle(cfg, vq, music, gpt, stats).eval()


def song_source(seconds: float, path: str | None = None, blocksize: int = 256, sr: int = 48000):
    """A source fed at real-time pace without playback: the file at `path` (streamed from
    disk, as `midget live --input FILE --no-playback`), or `seconds` of the synthetic house
    song at `sr`."""
    from app.audio_input import ArraySource, FileSource
    from midget.audio.io import resample
    from midget.data.synthetic import render_song

    if path is not None:
        return FileSource(path, playback=False, blocksize=blocksize)
    audio, song_sr = render_song("house", seconds, seed=0)
    return ArraySource(resample(audio, song_sr, sr), sr, playback=False, blocksize=blocksize)


def bench_live(bundle, seconds: float = 60.0, blocksize: int = 256, sr: int = 48000,
               options: GenerationOptions | None = None, path: str | None = None) -> dict:
    from app.engine import Engine

    src = song_source(seconds, path, blocksize, sr)
    eng = Engine(bundle, src, options)
    trail = []
    eng.start()
    try:
        while not src.finished and eng.audio_time < seconds:
            time.sleep(1 / 60)
            if eng.timeline.end:
                trail.append(eng.audio_time * 60 - eng.timeline.end)
        time.sleep(0.3)
    finally:
        eng.stop()
    s = eng.stats
    lat_a = eng.recent_latencies_ms()  # the last 512 chunks: all of them for a minute of audio
    return {"seconds": eng.audio_time, "blocksize": blocksize, "sr": src.samplerate, "dancers": eng.session.n,
            "steps": s.steps,
            "latency_ms_p50": float(np.percentile(lat_a, 50)), "latency_ms_p99": float(np.percentile(lat_a, 99)),
            "latency_ms_max": float(lat_a.max()), "step_ms_p50": s.step_ms_p50, "step_ms_p99": s.step_ms_p99,
            "load": s.load, "dropped": s.dropped, "overflows": s.overflows, "ring_dropped": s.ring_dropped,
            "trail_frames_p99": float(np.percentile(trail, 99)) if trail else float("nan")}


def percentiles(values, qs=(50, 99)) -> list[float]:
    a = np.asarray(values, dtype=float)
    return [float(np.percentile(a, q)) if len(a) else float("nan") for q in qs]


@contextlib.contextmanager
def display(size: str = "1920x1080x24"):
    """The display to open windows on: $DISPLAY when set, else a private Xvfb server
    (Mesa's llvmpipe draws into it) for the duration of the block."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    exe = shutil.which("Xvfb")
    if exe is None:
        raise MidgetError("no display and no Xvfb to open the preview window on "
                          "(Debian: apt-get install xvfb, which `make setup` does)")
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(write_fd), "-screen", "0", size, "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    text = b""
    while not text.endswith(b"\n") and select.select([read_fd], [], [], 15)[0]:
        part = os.read(read_fd, 64)       # Xvfb writes "N\n" once it accepts connections
        if not part:
            break
        text += part
    os.close(read_fd)
    try:
        if not text.strip().isdigit():
            raise MidgetError("Xvfb did not start within 15 s")
        name = f":{text.decode().strip()}"
        os.environ["DISPLAY"] = name
        os.environ.pop("WAYLAND_DISPLAY", None)
        yield name
    finally:
        os.environ.pop("DISPLAY", None)
        proc.terminate()
        proc.wait(10)


def bench_show(opts, seconds: float = 60.0, source=None) -> dict:
    """Run `LiveApp(opts)` with its window for `seconds` of audio clock and measure it.

    `source`: an already opened source (default: `opts.input`). The CPU shares are of one
    core over the show: this process (engine, audio, the loop feeding the window) and
    the window process (drawing, Mesa's threads) when there is one.
    """
    from app.live import LiveApp

    app = LiveApp(opts, source=source)
    cpu0, kids0, t0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    app.run(until_s=seconds)
    wall = time.perf_counter() - t0
    cpu1, kids1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    eng, s = app.engine, app.engine.stats
    lat, frames = eng.recent_latencies_ms(), np.asarray(app.frame_times)
    gaps = np.diff(frames) * 1000.0
    span = frames[-1] - frames[0] if len(frames) > 1 else float("nan")
    busy = lambda a, b: (b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime)  # noqa: E731
    (lat50, lat99), (ft50, ft99) = percentiles(lat), percentiles(gaps)
    return {"seconds": eng.audio_time, "dancers": eng.session.n, "steps": s.steps,
            "latency_ms_p50": lat50, "latency_ms_p99": lat99,
            "latency_ms_max": float(lat.max()) if len(lat) else float("nan"),
            "step_ms_p50": s.step_ms_p50, "step_ms_p99": s.step_ms_p99, "load": s.load,
            "frames": len(frames), "fps": (len(frames) - 1) / span if len(frames) > 1 else 0.0,
            "frame_ms_p50": ft50, "frame_ms_p99": ft99, "frame_ms_max": float(gaps.max()) if len(gaps) else float("nan"),
            "late_frames": s.late_frames, "late_hold_ms": s.late_hold_ms, "dropped": s.dropped,
            "overflows": s.overflows, "ring_dropped": s.ring_dropped,
            "cpu_show": busy(cpu0, cpu1) / wall, "cpu_window": busy(kids0, kids1) / wall,
            "window_process": opts.window_process, "fps_cap": opts.fps, "gl_threads": opts.gl_threads,
            "window_nice": opts.window_nice, "yield_to_steps": opts.yield_to_steps}
