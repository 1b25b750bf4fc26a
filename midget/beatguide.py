"""Beat guidance: choose, among a few sampled code pairs, the one whose motion marks the beat.

The GPT alone does not keep its dance on the beat (README, "The default model"): its
one-step codes decode to kinetic beats that are no closer to the music's beats than those
of random codes. The Beat Align Score (facts.md §4) counts a music beat as danced when the
body's speed has a local minimum near it. So at every step the session can draw K code
pairs per dancer from the GPT's own distribution (temperature, top-k), decode all of them
in one batched decoder call, and keep the pair whose 8 new frames slow down near the beats
and move between them:

    speed[f]  = mean_j |p[f, j] - p[f - 1, j]|         (metres per frame, f in the chunk)
    near[f]   = max_b exp(-(f - b)^2 / (2 sigma^2))     (b: the beats around the chunk)
    shake[f]  = mean_j |p[f, j] - 3 p[f - 1, j] + 3 p[f - 2, j] - p[f - 3, j]|
    score     = sum_f speed[f] (1 - (1 + NEAR_PENALTY) near[f]) - jerk shake[f]

so a frame far from every beat adds its speed and a frame on a beat subtracts
NEAR_PENALTY times its speed. Without beats nearby the score prefers the pair that moves
most, which keeps the contrast between beats and the moves between them. The jerk term
(the third difference, over the chunk and the three frames before it) keeps the choice
from buying that contrast with sudden starts and stops: without it the guided dance shook
almost twice as much as the plain one (README, "The default model"). The penalty is the
bundle's (its info's "guide_jerk": 1.5 for the shipped models); a bundle without one scores
without the term, since a model whose motion shakes a lot anyway is steered by it to its
stillest draws, which mark no beats (a tiny model trained for 700 steps: BA 0.535 without
it, 0.183 at 1.5). Ties keep the first draw.

The beats come from the causal frontend: its beat flags so far (`BeatClock.note`) and,
beyond the audio heard, the next beats one period apart from the last flag (the tempo
column's period), as long as the flags are current (the last one at most 1.5 periods
ago: after the music stops, nothing is predicted). With lookahead 0 a chunk plays while
its audio arrives, so its beats are predicted; with lookahead 1 they have been heard.
Everything is computed from past audio, so guided streaming equals guided offline.
"""

from __future__ import annotations

import bisect

import numpy as np
import torch

from midget.audio.features import BEAT_FLAG, FeatureConfig, bpm_of, column
from midget.config import CODE_FRAMES
from midget.options import GUIDE_JERK

SIGMA = 4.0            # frames: how far from a beat a frame counts as on it
NEAR_PENALTY = 3.0     # a frame on a beat costs this many times its speed
REACH = 12             # frames: beats this far outside a chunk still shape its score
CURRENT = 1.5          # periods: flags older than this stop the prediction
LONGEST_PERIOD = 120   # frames: a period longer than any the frontend reports (30 BPM)


class BeatClock:
    """The beats of a stream: the flags heard and, beyond, the next ones predicted.

    `around` answers as of a given frame (`heard`: the frames before it), not as of
    everything pushed so far, so a step sees the same beats however the audio was blocked.
    """

    def __init__(self, cfg: FeatureConfig):
        self.beat_col = column(cfg, BEAT_FLAG)
        self.tempo_col = column(cfg, "tempo")
        self.reset()

    def reset(self) -> None:
        self.frames = 0                 # feature frames noted
        self.beats: list[int] = []      # frames flagged as beats, ascending
        self.bpm = np.zeros(0)          # the tempo of frames [first, frames)
        self.first = 0

    def note(self, feats: np.ndarray) -> None:
        """Feature frames (n, D), the next n frames of the stream."""
        self.beats.extend(self.frames + int(i) for i in np.flatnonzero(feats[:, self.beat_col] > 0.5))
        self.bpm = np.concatenate([self.bpm, bpm_of(feats[:, self.tempo_col])])
        self.frames += len(feats)

    def forget(self, before: int) -> None:
        """Drop what no question about frames >= `before` needs (keeps memory bounded)."""
        keep = max(0, min(before - self.first, len(self.bpm) - 1))
        self.bpm, self.first = self.bpm[keep:], self.first + keep
        cut = bisect.bisect_left(self.beats, self.first - LONGEST_PERIOD * (1 + CURRENT) - REACH)
        del self.beats[:max(0, cut - 1)]

    def around(self, lo: int, hi: int, heard: int) -> np.ndarray:
        """Beat frames in [lo, hi) as known after frames [0, heard): the flags among them,
        then the beats predicted after the last frame heard."""
        if not self.first < heard <= self.frames:
            raise ValueError(f"frame {heard} is not in the clock's memory [{self.first + 1}, {self.frames}]")
        past = self.beats[:bisect.bisect_left(self.beats, heard)]
        flags = np.asarray([b for b in past[bisect.bisect_left(past, lo):] if b < hi], np.float64)
        bpm = float(self.bpm[heard - 1 - self.first])
        if not past or bpm <= 0:
            return flags
        period, last = 3600.0 / bpm, past[-1]
        if heard - 1 - last > CURRENT * period:
            return flags
        first = last + period * max(1.0, np.ceil((heard - last) / period))   # the first beat not heard
        ahead = np.arange(first, hi, period)
        return np.concatenate([flags, ahead[ahead >= lo]])


def near_beats(frames: np.ndarray, beats: np.ndarray, sigma: float = SIGMA) -> np.ndarray:
    """How close each frame is to its nearest beat: (F,) in [0, 1], 0 without beats."""
    if len(beats) == 0:
        return np.zeros(len(frames))
    d = np.asarray(frames, np.float64)[:, None] - np.asarray(beats, np.float64)[None]
    return np.exp(-d ** 2 / (2 * sigma ** 2)).max(1)


BEAT_INPUTS = CODE_FRAMES + 2   # a chunk's beat input: near (its 8 frames), then sin, cos of the beat phase


def chunk_beat_input(clock: BeatClock, index: int, lookahead: int) -> np.ndarray:
    """What the beat clock knows of chunk `index` when its code is chosen: (BEAT_INPUTS,) float32.

    Heard: the frames before chunk index + lookahead (what its music token covers). The
    first 8 values are `near_beats` of the chunk's frames; the last two the sine and cosine
    of the beat phase at its first frame, (f0 - previous beat) / (next beat - previous beat),
    both 0 while no beat is known on each side (silence, the first beats of a song). Chunk 0
    (the seed) gets zeros. `beat_inputs` (training) and `DanceSession` (generation) both call
    this, so training sees exactly what live sees."""
    out = np.zeros(BEAT_INPUTS, np.float32)
    if index < 1:
        return out
    f0, heard = index * CODE_FRAMES, (index + lookahead) * CODE_FRAMES
    beats = clock.around(f0 - LONGEST_PERIOD, f0 + CODE_FRAMES + LONGEST_PERIOD, heard)
    out[:CODE_FRAMES] = near_beats(f0 + np.arange(CODE_FRAMES), beats)
    before, after = beats[beats <= f0], beats[beats > f0]
    if len(before) and len(after):
        phase = 2 * np.pi * (f0 - before.max()) / (after.min() - before.max())
        out[CODE_FRAMES:] = np.sin(phase), np.cos(phase)
    return out


def beat_inputs(feats: np.ndarray, cfg: FeatureConfig, lookahead: int) -> np.ndarray:
    """The beat inputs of every whole chunk of a stream's features (F, D): (F // 8, BEAT_INPUTS),
    as `DanceSession` computes them step by step (one clock over the whole stream)."""
    clock = BeatClock(cfg)
    clock.note(feats)
    chunks = len(feats) // CODE_FRAMES
    rows = [chunk_beat_input(clock, i, lookahead) if (i + lookahead) * CODE_FRAMES <= len(feats)
            else np.zeros(BEAT_INPUTS, np.float32) for i in range(chunks)]
    return np.stack(rows) if rows else np.zeros((0, BEAT_INPUTS), np.float32)


def chunk_scores(recent: np.ndarray, chunks: np.ndarray, near: np.ndarray,
                 penalty: float = NEAR_PENALTY, jerk: float = GUIDE_JERK) -> np.ndarray:
    """Scores of candidate chunks: recent (N, H, 24, 3) the newest H >= 1 frames before them
    (oldest first; fewer than 3 are extended by holding the oldest), chunks (N, K, F, 24, 3),
    near (F,) -> (N, K)."""
    n, k = chunks.shape[:2]
    hist = recent[:, -3:]
    hist = np.concatenate([np.repeat(hist[:, :1], 3 - hist.shape[1], 1), hist], 1)         # (N, 3, 24, 3)
    x = np.concatenate([np.broadcast_to(hist[:, None], (n, k) + hist.shape[1:]), chunks], 2)  # (N, K, F+3, 24, 3)
    speed = np.linalg.norm(np.diff(x[:, :, 2:], axis=2), axis=-1).mean(-1)                 # (N, K, F)
    third = x[:, :, 3:] - 3.0 * x[:, :, 2:-1] + 3.0 * x[:, :, 1:-2] - x[:, :, :-3]          # (N, K, F, 24, 3)
    shake = np.linalg.norm(third, axis=-1).mean(-1)                                       # (N, K, F)
    return (speed * (1.0 - (1.0 + penalty) * near)).sum(-1) - jerk * shake.sum(-1)


def guided_decode(vqvae, state, up: torch.Tensor, down: torch.Tensor | None, recent: np.ndarray,
                  near: np.ndarray, jerk: float = GUIDE_JERK):
    """Decode K drawn code pairs per stream in one batch and keep each stream's best.

    up, down (N, K) codes (down None with one codebook), `state` the decoder state of the N
    streams, `recent` (N, H, 24, 3) their newest frames (H = 3 for the jerk term), `near` (8,)
    the chunk's closeness to the beats, `jerk` the score's jerk penalty. Returns (the chosen streams' decoder state, their
    joints (N, 8, 24, 3), best (N,))."""
    n, k = up.shape
    frames, cand = vqvae.decode_step(state.repeat(k), up.reshape(-1),
                                     None if down is None else down.reshape(-1))   # (N K, 8, 24, 3)
    frames = frames.float().cpu().numpy().reshape(n, k, *frames.shape[1:])        # (N, K, 8, 24, 3)
    best = chunk_scores(recent, frames, near, jerk=jerk).argmax(1)                              # (N,)
    rows = torch.as_tensor(np.arange(n) * k + best, device=up.device)
    return cand.select(rows), frames[np.arange(n), best], best
