"""Non-stationary cases built from real tracks, for `midget beats --transitions` (docs/beat-clock.md).

A live show changes under the beat clock. Each case here is made from tracks with offline
reference beats and keeps reference beats of its own (the tracks' beats moved with the audio),
and the time `t0` of its transition:

- `crossfade`: track A, then an equal-power crossfade of `fade_s` into track B (20-30 % apart
  in tempo, chosen by `pick_cases`); the reference is A's beats before the crossfade's middle
  (t0) and B's after it.
- `tempo_ramp`: track A played faster and faster, by resampling (a turntable's pitch fader:
  the pitch rises with it), from 1 at `at_s` to `rate` over `ramp_s`, then held; the reference
  beats move with the audio; t0 is the ramp's end (the new tempo reached), the ramp runs before it.
- `breakdown`: 16 bars (64 beats) of track A with its percussion removed (median-filtering
  harmonic / percussive separation of the spectrogram, the harmonic part kept), from the
  reference beat at `start_s`; t0 is where the drums come back. The beat goes on under the
  breakdown, so the reference keeps its beats there.
- `silence_then_music`: `silence_s` of digital silence, then track A from its start (t0).

All are pure functions of the audio arrays (mono float32 at rate sr) and beat lists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import istft, stft

KINDS = ("crossfade", "tempo_ramp", "breakdown", "silence_then_music")


@dataclass
class Case:
    kind: str
    name: str
    audio: np.ndarray          # (n,) float32 mono
    sr: int
    beats: np.ndarray          # reference beat times (s)
    t0: float                  # the transition (s): re-lock is timed from here
    before_s: float            # how long the transition runs before t0 (its beats count as lost too)
    note: str = ""


def _cut(x: np.ndarray, sr: int, a: float, b: float) -> np.ndarray:
    return x[int(round(a * sr)):int(round(b * sr))]


def crossfade(a, beats_a, b, beats_b, sr: int, name: str = "", at_s: float = 30.0, fade_s: float = 8.0,
              b_from_s: float = 20.0, after_s: float = 40.0) -> Case:
    """A until the crossfade's middle `at_s`, B (from its `b_from_s`) after it, faded over fade_s."""
    lo, hi = at_s - fade_s / 2, at_s + fade_s / 2
    head = _cut(a, sr, 0.0, hi)
    tail = _cut(b, sr, b_from_s, b_from_s + after_s + fade_s)
    n_f = int(round(fade_s * sr))
    w = np.linspace(0.0, np.pi / 2, n_f, dtype=np.float64)
    start = int(round(lo * sr))
    out = np.concatenate([head[:start], np.zeros(len(tail), np.float32)])
    fade = head[start:start + n_f] * np.cos(w) + tail[:n_f] * np.sin(w)                 # equal power
    out[start:start + n_f] = fade
    out[start + n_f:start + len(tail)] = tail[n_f:]
    ra = np.asarray(beats_a, np.float64)
    rb = np.asarray(beats_b, np.float64) - b_from_s + lo
    beats = np.concatenate([ra[ra < at_s], rb[(rb >= at_s) & (rb < len(out) / sr)]])
    return Case("crossfade", name, out.astype(np.float32), sr, beats, at_s, fade_s / 2)


def tempo_ramp(a, beats_a, sr: int, name: str = "", at_s: float = 20.0, ramp_s: float = 16.0,
               rate: float = 1.25, after_s: float = 30.0) -> Case:
    """A at rate 1 until at_s, then faster by linear steps to `rate` over ramp_s, then at `rate`."""
    total = at_s + ramp_s + after_s
    t = np.arange(int(round(total * sr))) / sr                                           # output times
    r = np.interp(t, [at_s, at_s + ramp_s], [1.0, rate])                                 # rate at each
    u = np.concatenate([[0.0], np.cumsum(r[:-1]) / sr])                                  # input position (s)
    keep = u < len(a) / sr - 1.0 / sr
    t, u = t[keep], u[keep]
    out = np.interp(u * sr, np.arange(len(a)), a).astype(np.float32)
    ref = np.asarray(beats_a, np.float64)
    ref = ref[ref <= u[-1]]
    return Case("tempo_ramp", name, out, sr, np.interp(ref, u, t), at_s + ramp_s, ramp_s,
                f"x{rate:g} over {ramp_s:g} s")


def harmonic_part(x: np.ndarray, sr: int, kernel: int = 17) -> np.ndarray:
    """x without its percussion: the STFT (2048-sample window) masked by the soft harmonic
    mask H^2 / (H^2 + P^2) of median filters across time (H) and across frequency (P)."""
    nper = 2048
    _, _, z = stft(x, sr, nperseg=nper, noverlap=nper * 3 // 4)
    mag = np.abs(z)
    h = median_filter(mag, size=(1, kernel))
    p = median_filter(mag, size=(kernel, 1))
    mask = h ** 2 / (h ** 2 + p ** 2 + 1e-12)
    _, y = istft(z * mask, sr, nperseg=nper, noverlap=nper * 3 // 4)
    y = y[:len(x)]
    return np.pad(y, (0, len(x) - len(y))).astype(np.float32)


def breakdown(a, beats_a, sr: int, name: str = "", start_s: float = 24.0, beats: int = 64,
              after_s: float = 24.0) -> Case:
    """16 bars (`beats` reference beats) of A without percussion from the reference beat
    nearest start_s, the 0.1 s around each end crossfaded; t0 = where the drums return."""
    ref = np.asarray(beats_a, np.float64)
    i = int(np.argmin(np.abs(ref - start_s)))
    lo, hi = ref[i], ref[min(i + beats, len(ref) - 1)]
    x = _cut(a, sr, 0.0, hi + after_s).astype(np.float32)
    seg = slice(int(round(lo * sr)), int(round(hi * sr)))
    h = harmonic_part(x[seg], sr)
    w = np.ones(len(h), np.float32)
    ramp = min(int(0.1 * sr), len(h) // 4)
    w[:ramp], w[len(h) - ramp:] = np.linspace(0, 1, ramp), np.linspace(1, 0, ramp)
    x[seg] = w * h + (1 - w) * x[seg]
    return Case("breakdown", name, x, sr, ref[ref < len(x) / sr], float(hi), float(hi - lo),
                f"{beats} beats from {lo:.1f} s")


def silence_then_music(a, beats_a, sr: int, name: str = "", silence_s: float = 10.0,
                       music_s: float = 40.0) -> Case:
    x = np.concatenate([np.zeros(int(round(silence_s * sr)), np.float32), _cut(a, sr, 0.0, music_s)])
    ref = np.asarray(beats_a, np.float64)
    return Case("silence_then_music", name, x.astype(np.float32), sr, ref[ref < music_s] + silence_s,
                silence_s, 0.0)


def steady(beats, min_s: float = 80.0, cv: float = 0.05) -> bool:
    """Whether a reference has a steady beat worth building a case on: at least min_s of beats,
    the inter-beat intervals within `cv` (coefficient of variation) after the first 8 s."""
    b = np.asarray(beats, np.float64)
    b = b[b >= 8.0]
    if len(b) < 16 or b[-1] < min_s:
        return False
    ibi = np.diff(b)
    return float(np.std(ibi) / np.mean(ibi)) <= cv


def reference_bpm(beats) -> float:
    b = np.asarray(beats, np.float64)
    b = b[b >= 8.0]
    return 60.0 / float(np.median(np.diff(b))) if len(b) > 2 else 0.0


def pick_cases(tracks: list[dict], per_kind: int = 4, ratio=(1.2, 1.3)) -> list[tuple[str, tuple]]:
    """Deterministic choice of the tracks each case is built on, from reference tracks
    ({"name", "beats", ...}, in their order): the steady ones; crossfade pairs the first ones
    `ratio` apart in tempo (either way). Returns [(kind, (track, ...)), ...]."""
    ok = [t for t in tracks if steady(t["beats"])]
    out = []
    pairs = []
    for i, a in enumerate(ok):
        for b in ok[i + 1:]:
            r = reference_bpm(b["beats"]) / reference_bpm(a["beats"])
            if ratio[0] <= r <= ratio[1] or ratio[0] <= 1 / r <= ratio[1]:
                if a["name"] not in {p[0]["name"] for p in pairs} and b["name"] not in {p[1]["name"] for p in pairs}:
                    pairs.append((a, b))
    out += [("crossfade", p) for p in pairs[:per_kind]]
    for k, kind in enumerate(("tempo_ramp", "breakdown", "silence_then_music")):
        sel = ok[k::3][:per_kind] if len(ok) >= 3 * per_kind else ok[:per_kind]
        out += [(kind, (t,)) for t in sel]
    return out


def build(kind: str, tracks: tuple, audio: dict, sr: int) -> Case:
    """The case `kind` of `tracks` (reference entries); audio: name -> mono array at sr."""
    a = tracks[0]
    name = " -> ".join(t["name"] for t in tracks)
    if kind == "crossfade":
        b = tracks[1]
        return crossfade(audio[a["name"]], a["beats"], audio[b["name"]], b["beats"], sr, name)
    if kind == "tempo_ramp":
        return tempo_ramp(audio[a["name"]], a["beats"], sr, name)
    if kind == "breakdown":
        return breakdown(audio[a["name"]], a["beats"], sr, name)
    return silence_then_music(audio[a["name"]], a["beats"], sr, name)
