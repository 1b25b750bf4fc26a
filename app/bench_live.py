"""`midget bench live`: the live engine on a file source in real time, measured end to end.

A synthetic song is fed at real-time pace (no sound card: the same feeder thread as
`--input FILE --no-playback`) into the engine's worker thread while this thread polls the
timeline like a 60 Hz render loop. Printed: audio-to-pose latency (a block's arrival in
the ring -> its chunk in the timeline) p50/p99/max, step time p50/p99, generation load,
chunks dropped to catch up, ring overflows, and how far the timeline trails the audio clock.
"""

from __future__ import annotations

import time

import numpy as np

from midget.config import BEAT_GUIDE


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


def bench_live(bundle, seconds: float = 60.0, blocksize: int = 256, sr: int = 48000,
               beat_guide: int = BEAT_GUIDE) -> dict:
    from app.audio_input import ArraySource
    from app.engine import Engine
    from midget.audio.io import resample
    from midget.data.synthetic import render_song

    audio, song_sr = render_song("house", seconds, seed=0)
    audio = resample(audio, song_sr, sr)
    src = ArraySource(audio, sr, playback=False, blocksize=blocksize)
    eng = Engine(bundle, src, beat_guide=beat_guide)
    trail = []
    eng.start()
    try:
        while not src.finished:
            time.sleep(1 / 60)
            if eng.timeline.end:
                trail.append(eng.audio_time * 60 - eng.timeline.end)
        time.sleep(0.3)
    finally:
        eng.stop()
    s = eng.stats
    lat_a = eng.recent_latencies_ms()  # the last 512 chunks: all of them for a minute of audio
    return {"seconds": seconds, "blocksize": blocksize, "sr": sr, "steps": s.steps,
            "latency_ms_p50": float(np.percentile(lat_a, 50)), "latency_ms_p99": float(np.percentile(lat_a, 99)),
            "latency_ms_max": float(lat_a.max()), "step_ms_p50": s.step_ms_p50, "step_ms_p99": s.step_ms_p99,
            "load": s.load, "dropped": s.dropped, "overflows": s.overflows, "ring_dropped": s.ring_dropped,
            "trail_frames_p99": float(np.percentile(trail, 99)) if trail else float("nan")}
