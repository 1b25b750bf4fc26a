"""A causal beat grid: a tempo tracker's period, its phase fitted to onset envelopes.

A tempo tracker that has the right period can still lock onto the off-beat:
in styles with loud open hats, claps, bass notes or percussion between the
beats, its log-compressed onset function peaks there as strongly as on the
beats. `BeatGrid` takes only the period from the tracker (and its first beats,
to start from) and places the beats itself:

- its envelopes (`PowerFlux`) are the half-wave-rectified frame-to-frame rise
  of the linear spectral power over the whole band and over 150-5000 Hz.
  Linear power is dominated by the loudest attacks (kick, snare, clap), which
  sit on the beats; the two bands must agree (geometric mean of the scores);
- at every beat the grid's last `window` beats are scored at every phase
  offset within one period (the mean envelope peak within +-`tol` frames of
  each shifted beat, `lag` frames after it, where the power rise of an attack
  peaks). It jumps to another phase only when that scores `margin` times
  better than the best offset within +-`tol` (hysteresis: a jump needs clear
  evidence over several beats); otherwise it moves to the offset in +-(tol+1)
  frames where the envelopes peak over the last `fine_beats` beats, which
  keeps it on a beat that drifts against the tracker's period;
- the next beat is predicted one period after the last, so flags need no
  look-ahead. Everything is computed from past frames: the output is causal
  and identical however the audio is blocked.
"""

from __future__ import annotations

import numpy as np


MID_BAND_HZ = (150.0, 5000.0)


def band_bins(sr: int, win: int, lo_hz: float, hi_hz: float) -> slice:
    """The FFT bins of a `win`-sample frame at `sr` between lo_hz and hi_hz."""
    return slice(int(np.ceil(lo_hz * win / sr)), int(np.floor(hi_hz * win / sr)) + 1)


class PowerFlux:
    """Onset envelopes of one frame: the half-wave-rectified rise, over the previous
    frame, of the linear spectral power of the whole spectrum and of the mid band."""

    def __init__(self, sr: int, win: int):
        self._mid = band_bins(sr, win, *MID_BAND_HZ)
        self.reset()

    def reset(self) -> None:
        self._prev = np.zeros(2)

    def __call__(self, mag: np.ndarray) -> np.ndarray:
        """(2,) float64: rise of the full-band and the mid-band power."""
        mid = mag[self._mid]
        power = np.array([np.dot(mag, mag), np.dot(mid, mid)], np.float64)
        rise = np.maximum(power - self._prev, 0.0)
        self._prev = power
        return rise


class BeatGrid:
    """A causal beat grid: the tracker's period, the phase fitted to onset envelopes.

    update(envs, tracker_beat, period_frames) is called once per frame, in
    order, with the frame's onset envelopes ((E,) values), whether the tempo
    tracker reported a beat, and its period in frames; it returns (beat,
    phase): whether this frame carries a beat and the beat phase in [0, 1)
    at the end of the frame (NaN before the first beat).
    """

    def __init__(self, n_env: int = 2, window: int = 8, margin: float = 1.5, tol: int = 2,
                 lag: int = 1, gain: float = 1.0, fine_beats: int = 2, max_period: int = 120):
        self.n_env, self.window, self.margin = int(n_env), int(window), float(margin)
        self.tol, self.lag, self.gain, self.fine_beats = int(tol), int(lag), float(gain), int(fine_beats)
        self._ring_len = (self.window + 2) * int(max_period) + 2 * self.tol + 4
        self.reset()

    def reset(self) -> None:
        self._env = np.zeros((self._ring_len, self.n_env))  # envelope ring, row = frame % len
        self._beats: list[float] = []                       # the last window + 1 beats, on the current grid
        self._next = np.nan                                 # predicted frame of the next beat
        self._last = 0                                      # frame of the last beat
        self.frame = -1

    @property
    def locked(self) -> bool:
        return len(self._beats) > self.window

    def update(self, envs, tracker_beat: bool, period_frames: float) -> tuple[bool, float]:
        self.frame += 1
        t = self.frame
        self._env[t % self._ring_len] = envs
        period = float(period_frames)
        if not period > 1.0:
            return False, np.nan
        if not self.locked:                      # follow the tracker until there is history
            beat = bool(tracker_beat)
            if beat:
                self._next = t + period
        else:
            beat = t + 0.5 >= self._next
            if beat:
                self._next += period
        if beat:
            self._last = t
            self._beats.append(t)
            del self._beats[:-(self.window + 1)]
            if self.locked:
                self._refit(t, period)
        if np.isnan(self._next):
            return beat, np.nan
        # from the last beat (phase 0) to the predicted next one (phase 1)
        return beat, float(((t + 1 - self._last) / max(self._next - self._last, 1.0)) % 1.0)

    def _scores(self, centres: np.ndarray, offsets: np.ndarray, now: int, tol: int) -> np.ndarray:
        """(offsets,) geometric mean over envelopes of the mean envelope peak
        (within +-tol frames) at centres + offset, each envelope normalised."""
        base = centres[:, None] + offsets[None, :] + self.lag                     # (K, O)
        win = base[..., None] + np.arange(-tol, tol + 1)                         # (K, O, 2 tol + 1)
        ok = (win.max(axis=-1) <= now) & (win.min(axis=-1) > now - self._ring_len)   # (K, O)
        peaks = self._env[win % self._ring_len].max(axis=2)                      # (K, O, E)
        peaks = np.where(ok[..., None], peaks, 0.0)
        per = peaks.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)[:, None]         # (O, E)
        per = per / np.maximum(per.mean(axis=0, keepdims=True), 1e-30)
        return np.exp(np.log(np.maximum(per, 1e-12)).mean(axis=1))               # (O,)

    def _refit(self, now: int, period: float) -> None:
        """Nudge the grid towards the nearby envelope peaks; jump to another phase
        only when it scores `margin` times better than the best nearby one."""
        centres = np.round(self._beats[:-1]).astype(np.int64)   # complete windows only
        half = int(period // 2)
        offsets = np.arange(-half, int(np.ceil(period)) - half)
        score = self._scores(centres, offsets, now, self.tol)
        near = np.abs(offsets) <= self.tol
        i_best = int(np.argmax(score))
        if score[i_best] > self.margin * score[near].max() and not near[i_best]:
            shift = float(offsets[i_best])
        else:
            fine = np.arange(-self.tol - 1, self.tol + 2)
            recent = centres[-self.fine_beats:]
            sc = self._scores(recent, fine, now, 0)
            best = fine[sc == sc.max()]
            shift = self.gain * float(best[np.argmin(np.abs(best))])   # ties (no evidence): stay
        self._next += shift
        self._beats = [b + shift for b in self._beats]     # the history on the moved grid


# ---------------------------------------------------------------- the phase-locked loop

PLL_BANDS_HZ = ((0.0, 150.0), (150.0, 1000.0), (1000.0, 5000.0))


class BandFlux:
    """The onset detection function of `BeatPLL`, one value per frame.

    The half-wave-rectified frame-to-frame rise of the linear spectral power
    in three bands below 5 kHz (kick, snare body and bass, snare and clap
    noise), each divided by its own slow running mean (time constant `tau_s`)
    and summed, so every band counts alike whatever the mix. Hats and cymbals
    above 5 kHz mark the subdivisions rather than the beat and are left out.
    """

    def __init__(self, sr: int, win: int, fps: float, bands=PLL_BANDS_HZ, tau_s: float = 12.0):
        self._bins = [slice(int(np.ceil(lo * win / sr)), int(np.ceil(hi * win / sr))) for lo, hi in bands]
        self._alpha = 1.0 / (tau_s * fps)
        self.reset()

    def reset(self) -> None:
        self._prev = None
        self._level = [0.0] * len(self._bins)   # running mean of each band's rise
        self._bias = 1.0                        # (1 - alpha)^n: the running mean's start-up correction

    def __call__(self, mag: np.ndarray) -> float:
        power = [float(np.dot(mag[b], mag[b])) for b in self._bins]
        prev = self._prev if self._prev is not None else power
        self._prev = power
        self._bias *= 1.0 - self._alpha
        d = 0.0
        for k, (p, q) in enumerate(zip(power, prev)):
            rise = max(p - q, 0.0)
            self._level[k] += self._alpha * (rise - self._level[k])
            d += rise / (self._level[k] / (1.0 - self._bias) + 1e-12)
        return d


class BeatPLL:
    """A causal beat tracker: a phase-locked loop on an onset detection function.

    update(d, tracker_period) is called once per frame, in order, with the
    frame's detection value and the period (frames) of an outside tempo
    tracker folded to the beat octave (0: none yet); it returns (beat, phase):
    whether this frame carries a beat and the beat phase in [0, 1) at the end
    of the frame (NaN until locked). Beat times are kept in continuous frames.

    - Lock: from `acquire_s` after the start (once there is any onset), the
      period is the tracker's and the phase the offset whose comb (the
      detection peak within +-1 frame of every beat over the last
      `history_s`) scores best.
    - Track: a beat is flagged in the frame its predicted time falls in
      (no look-ahead). `window` frames after it, the detection peak within
      +-`window` frames of the beat (+ `lag`, where an attack's power rise
      peaks; parabolic interpolation, a mild preference for the centre) gives
      the error e = peak - prediction. It counts as evidence when the peak is
      `contrast` times the mean over the beat before it and at least `level`
      times the running level of past evidence; then the next beat moves by
      kp e and the period by ki e (proportional + integral: the loop follows a
      drifting tempo with no lag at steady state).
    - Flywheel: without evidence the grid keeps its period and phase (a
      breakdown, a quiet bar). After `coast_beats` beats without evidence the
      window widens to a quarter beat and the first evidence sets the phase
      outright (kp = 1): the re-lock when the drums come back.
    - Jump: at every beat, the last `jump_beats` beats are split in two
      halves; when both put the comb's best offset at least `jump_min` of a
      period away, `jump_margin` times above the best near offset and at
      least `jump_level` times the evidence level, the grid moves there
      (an off-beat lock left on its own).
    - Tempo: when the tracker's period stays `switch_tol` away from the
      loop's for `switch_beats` periods and its comb scores `switch_margin`
      times better, the loop locks afresh on it (a new song, a wrong start).
    """

    def __init__(self, fps: float = 60.0, lag: float = 1.5, window: int = 3, kp: float = 0.6,
                 ki: float = 0.15, contrast: float = 2.5, level: float = 0.3, level_decay: float = 0.97,
                 coast_beats: int = 2, jump_beats: int = 8, jump_margin: float = 1.3,
                 jump_min: float = 0.25, jump_level: float = 0.5, acquire_s: float = 2.5,
                 history_s: float = 6.0, switch_tol: float = 0.06, switch_beats: int = 4,
                 switch_margin: float = 1.2, max_period_change: float = 0.15, ring: int = 1024):
        self.lag, self.window, self.kp, self.ki = float(lag), int(window), float(kp), float(ki)
        self.contrast, self.level_frac, self.level_decay = float(contrast), float(level), float(level_decay)
        self.coast_beats, self.jump_beats = int(coast_beats), int(jump_beats)
        self.jump_margin, self.jump_min, self.jump_level = float(jump_margin), float(jump_min), float(jump_level)
        self.acquire_frames = int(round(acquire_s * fps))
        self.history = int(round(history_s * fps))
        self.switch_tol, self.switch_beats, self.switch_margin = float(switch_tol), int(switch_beats), float(switch_margin)
        self.max_change = float(max_period_change)
        self._ring_len = int(ring)
        self.reset()

    def reset(self) -> None:
        self._d = np.zeros(self._ring_len)   # detection ring, row = frame % len
        self.frame = -1
        self.period = 0.0                    # frames per beat; 0 until locked
        self._locked_period = 0.0            # the period at the last lock (bounds the loop's)
        self._next = np.nan                  # predicted time of the next beat (frames)
        self._last = np.nan                  # time of the last flagged beat
        self._beats: list[float] = []        # the last jump_beats + 1 beats, on the current grid
        self._pending: list[tuple[int, float, int]] = []   # (frame due, beat time, window)
        self._level = 0.0                    # running peak level of accepted evidence
        self._miss = 0                       # beats since the last evidence
        self._disagree = 0                   # frames the tracker's period has disagreed
        self._hold = None                    # (lo, hi) frames the period is held in (VJ controls)

    @property
    def locked(self) -> bool:
        return self.period > 0.0

    # ------------------------------------------------------------ VJ controls (beatcontrol.py)

    def reseed(self, period: float, next_beat: float) -> None:
        """Lock afresh on a known clock: `period` frames, the next beat at frame `next_beat`."""
        self.period = self._locked_period = float(period)
        self._next, self._last = float(next_beat), float(next_beat) - float(period)
        self._beats, self._pending = [], []
        self._level, self._miss, self._disagree = 0.0, 0, 0

    def hold(self, lo: float, hi: float) -> None:
        """Keep the period within [lo, hi] frames; the tracker's tempo no longer relocks it."""
        self._hold = (float(lo), float(hi))
        self.period = min(max(self.period, lo), hi)

    def release(self) -> None:
        self._hold = None

    def update(self, d: float, tracker_period: float) -> tuple[bool, float]:
        self.frame += 1
        t = self.frame
        self._d[t % self._ring_len] = d
        tracker = float(tracker_period)
        if not self.locked:
            if t >= self.acquire_frames and tracker > 1.0 and (t - self.acquire_frames) % 8 == 0:
                self._lock(tracker)
            if not self.locked:
                return False, np.nan
        beat = t + 1 > self._next
        if beat:
            b = self._next
            self._last = b
            self._beats.append(b)
            del self._beats[:-(self.jump_beats + 1)]
            self._next += self.period
            w = self._width()
            self._pending.append((_round(b + self.lag) + w, b, w))
        while self._pending and self._pending[0][0] <= t:
            _, b, w = self._pending.pop(0)
            self._correct(b, w)
            self._jump()
        self._check_tempo(tracker)
        return beat, float(((t + 1 - self._last) / max(self._next - self._last, 1.0)) % 1.0)

    # ------------------------------------------------------------ internals

    def _width(self) -> int:
        """Half-width of the measuring window: wider while coasting, for the re-lock."""
        if self._miss < self.coast_beats:
            return self.window
        return max(self.window, int(self.period // 4))

    def _ring(self, frames) -> np.ndarray:
        return self._d[np.asarray(frames) % self._ring_len]

    def _comb(self, centres: np.ndarray, offsets: np.ndarray, tol: int = 1) -> np.ndarray:
        """(offsets,) mean over centres of the detection peak within +-tol frames of
        centre + offset + lag (frames not yet seen or already overwritten are skipped)."""
        t = self.frame
        base = np.floor(centres[:, None] + offsets[None, :] + self.lag + 0.5).astype(np.int64)  # (K, O)
        ok = (base + tol <= t) & (base - tol > t - self._ring_len) & (base - tol >= 0)      # (K, O)
        peaks = self._ring(base[..., None] + np.arange(-tol, tol + 1)).max(axis=-1)          # (K, O)
        peaks = np.where(ok, peaks, 0.0)
        return peaks.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)

    def _history_comb(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        """Comb scores of every phase of `period` over the last history_s: (scores, last beats)."""
        n = int(min(self.frame - 10, self.history) // period)
        centres = self.frame - self.lag - 3.0 - period * np.arange(1, max(n, 2))
        offsets = -np.arange(int(np.ceil(period)), dtype=np.float64)
        return self._comb(centres, offsets), centres[0] + offsets

    def _lock(self, period: float) -> None:
        """Start a grid at `period` on the best phase of the recent past."""
        scores, lasts = self._history_comb(period)
        if not scores.max() > 0.0:               # nothing heard yet
            return
        nxt = float(lasts[int(np.argmax(scores))]) + period
        while nxt < self.frame + 1:
            nxt += period
        self.period = self._locked_period = period
        self._next, self._last = nxt, nxt - period
        self._beats, self._pending = [], []
        self._level, self._miss, self._disagree = 0.0, 0, 0

    def _correct(self, b: float, w: int) -> None:
        """Measure the error at beat b and correct the phase and the period."""
        c = _round(b + self.lag)
        frames = np.arange(c - w, c + w + 1)
        v = self._ring(frames)
        prior = 1.0 - 0.5 * ((frames - (b + self.lag)) / (w + 1)) ** 2
        i = int(np.argmax(v * prior))
        peak = float(v[i])
        pos = float(frames[i])
        if 0 < i < len(v) - 1:
            den = v[i - 1] - 2.0 * v[i] + v[i + 1]
            if den < 0:
                pos += 0.5 * (v[i - 1] - v[i + 1]) / den
        base = float(self._ring(np.arange(c - int(self.period), c - w)).mean()) + 1e-9
        evidence = peak >= self.contrast * base and peak >= self.level_frac * self._level
        if not evidence:
            self._level *= self.level_decay
            self._miss += 1
            return
        self._level = peak if self._level == 0.0 else 0.8 * self._level + 0.2 * peak
        e = pos - self.lag - b
        if self._miss >= self.coast_beats:       # re-lock after a flywheel stretch
            shift = e
        else:
            shift = self.kp * e
            lo, hi = self._locked_period / (1 + self.max_change), self._locked_period * (1 + self.max_change)
            if self._hold is not None:
                lo, hi = self._hold
            self.period = min(max(self.period + self.ki * e, lo), hi)
        self._miss = 0
        self._move(shift)

    def _move(self, shift: float) -> None:
        self._next += shift
        self._beats = [x + shift for x in self._beats]

    def _jump(self) -> None:
        """Move to another phase when both halves of the recent beats clearly favour it."""
        if len(self._beats) <= self.jump_beats:
            return
        centres = np.array(self._beats[-self.jump_beats - 1:-1])
        half = int(self.period // 2)
        offsets = np.arange(-half, int(np.ceil(self.period)) - half, dtype=np.float64)
        near = np.abs(offsets) < self.jump_min * self.period
        picks = []
        for part in (centres[:len(centres) // 2], centres[len(centres) // 2:]):
            s = self._comb(part, offsets)
            i = int(np.argmax(s))
            if near[i] or s[i] <= self.jump_margin * s[near].max() or s[i] <= self.jump_level * self._level:
                return
            picks.append(i)
        if abs(picks[0] - picks[1]) <= 1:
            self._move(float(offsets[picks[1]]))

    def _check_tempo(self, tracker: float) -> None:
        """Lock afresh on the tracker's period when it disagrees for long and fits better."""
        if self._hold is not None:
            return
        if not (tracker > 1.0 and abs(self.period / tracker - 1.0) > self.switch_tol):
            self._disagree = 0
            return
        self._disagree += 1
        if self._disagree >= self.switch_beats * self.period:
            self._disagree = 0
            if self._history_comb(tracker)[0].max() > self.switch_margin * self._history_comb(self.period)[0].max():
                self._lock(tracker)


def _round(x: float) -> int:
    """Nearest integer, halves up (the same on every platform)."""
    return int(np.floor(x + 0.5))
