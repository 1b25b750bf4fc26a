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
