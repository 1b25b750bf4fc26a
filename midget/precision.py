"""Do lower-precision (or other-device) GPT steps choose the same codes? Measured on a song.

`code_agreement(ref, other, audio, sr)` runs two sessions of the same weights greedily
(temperature 0) over one song:

- per step: both GPTs are given the same history (the reference's codes) at every step,
  and we count the steps where `other`'s greedy upper and lower codes equal the
  reference's: the rate at which the precision changes a decision;
- free-running: each session follows its own codes, as in a show; once one code differs
  the two dances part, so this reports whether the whole dance is identical and the
  first chunk where it is not.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from midget.audio.io import resample
from midget.bundle import Bundle
from midget.generate import DanceSession, generate
from midget.options import GenerationOptions

GREEDY = GenerationOptions(temperature=0.0)    # greedy codes: what the precisions are compared by


def code_agreement(ref: Bundle, other: Bundle, audio: np.ndarray, sr: int) -> dict:
    """Agreement of `other`'s greedy codes with `ref`'s on one song (module docstring)."""
    rate = ref.cfg.features.sample_rate
    audio = resample(np.asarray(audio, np.float32), sr, rate)
    hop = ref.cfg.features.hop              # one frame a push: at most one chunk a push
    a = DanceSession(ref, GREEDY)
    b = DanceSession(other, GREEDY)
    same_up = same_down = steps = 0
    seconds = {"ref": 0.0, "other": 0.0}
    for i in range(0, len(audio) - hop + 1, hop):
        block = audio[i:i + hop]
        for name, s in (("ref", a), ("other", b)):
            t0 = time.perf_counter()
            s.push(block, rate)
            seconds[name] += time.perf_counter() - t0
        if b.next_chunk != a.next_chunk:
            raise RuntimeError("the two sessions lost step")  # same audio, same clock: a bug if ever
        if a.next_chunk >= 2 and a.next_chunk - 1 > steps:
            steps = a.next_chunk - 1
            same_up += int(torch.equal(a.prev_up.cpu(), b.prev_up.cpu()))
            same_down += int(a.prev_down is None or torch.equal(a.prev_down.cpu(), b.prev_down.cpu()))
            b.prev_up = a.prev_up.to(b.device)              # the same history for the next step
            b.prev_down = None if a.prev_down is None else a.prev_down.to(b.device)
    free_a = generate(ref, audio, rate, GREEDY)
    free_b = generate(other, audio, rate, GREEDY)
    up_a, up_b, down_a, down_b = (np.atleast_2d(m) for m in (
        free_a.codes_up, free_b.codes_up, free_a.codes_down, free_b.codes_down))   # (1, S)
    diff = np.flatnonzero((up_a != up_b).any(0) | (down_a != down_b).any(0))
    return {"steps": steps,
            "agree_up": same_up / max(steps, 1), "agree_down": same_down / max(steps, 1),
            "free_identical": diff.size == 0,
            "free_first_difference": None if diff.size == 0 else int(diff[0]),
            "chunks": int(up_a.shape[-1]),
            "session_s": seconds}
