"""The causal music frontend: audio in, one feature frame per motion frame out.

Audio of any rate and channel count is downmixed and resampled (soxr's
streaming resampler) to `FeatureConfig.sample_rate` = 30720 Hz and cut into
hops of 512 samples: one feature frame per hop, 60 frames a second, frame t
covering internal samples [512 t, 512 (t + 1)). Every feature of frame t is
computed from audio up to the end of frame t only, so the live app and
training see the same numbers: `extract` is the very same object fed a whole
file in blocks, and streaming any block sizes gives bit-identical output.

Features of one frame, in `feature_names(cfg)` order (D = `feature_dim(cfg)`,
116 with the default config). No per-feature normalisation is applied here;
the training stage computes statistics and stores them with the model.

- ``mel_00..``  log10 mel band energies (aubio.filterbank, n_mels triangular
  bands from mel_fmin to mel_fmax over the magnitude spectrum of a 2048-sample
  Hann window); floor 1e-5, so digital silence reads -5.
- ``mfcc_00..`` n_mfcc MFCCs (aubio.mfcc: 40 Slaney bands, log10, DCT). Both band sets are
  one matrix product with aubio's own coefficients (`band_weights`), equal to aubio's
  objects within float rounding and a quarter of their cost.
- ``dmfcc_00..`` causal MFCC deltas: the standard +-2-frame regression slope
  evaluated at t - 2, i.e. (2 (c[t] - c[t-4]) + (c[t-1] - c[t-3])) / 10; the
  history starts filled with the first frame.
- ``chroma_C..chroma_B`` 12 pitch-class energies: the power spectrum folded
  onto pitch classes with one-semitone triangular weights over 65-4200 Hz,
  divided by the frame's largest class (zeros when there is no energy). The
  15 Hz bin spacing blurs notes below about 250 Hz.
- ``rms_db``  RMS of the frame's 512 new samples in dBFS, floored at -100.
- ``onset_strength`` log(1 + aubio.onset descriptor) (onset_method, e.g.
  specflux), the onset envelope.
- ``onset``  1.0 on frames where aubio's peak picker reports an onset (it
  looks a few frames back, so the flag comes about 2 frames after the attack);
  suppressed when the last few frames were silent.
- ``beat``  1.0 on frames of the beat grid (midget/audio/beatphase.py).
  aubio.tempo supplies the period; until it has reported `beat_phase_window`
  + 1 beats (a couple of seconds) the flags are aubio's own, then the grid
  runs on its own and its phase is fitted, at every beat, to two onset
  envelopes aubio does not use: the rise of the frame's linear spectral
  power over the whole band and over 150-5000 Hz. Linear power is dominated
  by kicks, snares and claps, which sit on the beats, so the grid leaves
  aubio's off-beat locks (its log-compressed flux also counts loud open hats,
  offbeat bass and percussion) once another phase scores `beat_phase_margin`
  times better over the last `beat_phase_window` beats, on both envelopes
  (geometric mean); otherwise it snaps to the envelope peaks of the last two
  beats within +-3 frames, which keeps it on a slowly drifting beat. A
  tracker tempo below `beat_bpm_min` is doubled first (aubio's half-tempo
  locks). The grid predicts its beats, so a flag can come slightly before
  the attack. Flags stop `beat_hold_s` after the audio goes silent.
  `beat_phase_window` = 0 keeps aubio's grid and tempo as they are.
  That is `beat_tracker = "grid"`, the default. `beat_tracker = "pll"`
  flags the beats of a phase-locked loop instead (`BeatPLL`): aubio's tempo,
  folded into [beat_bpm_min, 2 beat_bpm_min), only starts it (and restarts
  it when it disagrees for long and fits the onsets better); the loop's own
  detection function sums the power rise of three bands below 5 kHz, each
  divided by its slow running mean. At every beat the error between the
  predicted beat and the detection peak nearby corrects the phase and the
  period (proportional + integral), so a drifting tempo is followed with no
  lag; without onset evidence (a breakdown) the loop keeps its period and
  phase, a flywheel, and re-locks on the first strong onset when the drums
  return; an off-beat lock is left when two halves of the last 8 beats
  agree on another phase. No flags before the loop locks (about 3 s).
  `beat_tracker = "learned"` flags the beats of the learned clock
  (midget/audio/beatlearn.py): a small causal net reads the frame's
  log-mel bands and says how likely a beat lies in it; an online hidden
  Markov model over beat period and position decodes that into flags, a
  phase and a tempo (56-212 BPM), without aubio. No flags before 2 s.
- ``beat_sin``, ``beat_cos``  the beat phase (from the last beat, phase 0, to
  the predicted next one, phase 1, at the end of the frame) as sin/cos of
  2 pi phase; both 0 before the first beat and while beat flags are held off
  by silence.
- ``tempo``  the beat grid's BPM (aubio's estimate, folded up to at least
  `beat_bpm_min`) / 120 (0 before an estimate): see `bpm_of`. With the
  "pll" tracker, the loop's period as BPM (0 until it locks); with
  "learned", the decoder's (0 until its first flag).
- ``tempo_conf`` aubio's tempo confidence.
- ``tempogram_<bpm>`` causal tempogram: the normalised autocorrelation
  (mean removed over the window, divided by the lag-0 energy, so in [-1, 1])
  of the onset envelope (smoothed by a causal [1/4, 1/2, 1/4]) over the last
  `tempogram_seconds`, at
  `tempogram_bins` log-spaced tempi from bpm_min to bpm_max (linear
  interpolation between integer frame lags).

Timing: soxr's streaming output is time-aligned with its input (its filter
delay only holds samples back until more input arrives), so internal sample
i is input time i / 30720 s whatever the input rate, and beat frames need no
correction; the delay shows up as latency, reported by `latency_samples`.
"""

from __future__ import annotations

import os

import aubio
import numpy as np
import soxr
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import lfilter

from midget.audio.beatlearn import LearnedBeat
from midget.audio.beatphase import BandFlux, BeatGrid, BeatPLL, PowerFlux
from midget.audio.io import RESAMPLE_QUALITY, load_audio
from midget.config import FeatureConfig
from midget.errors import MidgetError

CHROMA_NAMES = ("C", "Cs", "D", "Ds", "E", "F", "Fs", "G", "Gs", "A", "As", "B")
TEMPO_SCALE_BPM = 120.0     # the tempo feature is bpm / 120
MEL_FLOOR = 1e-5
RMS_FLOOR = 1e-5            # -100 dBFS
CHROMA_FMIN, CHROMA_FMAX = 65.0, 4200.0
DC_CUTOFF_HZ = 20.0
ENVELOPE_FLOOR = 1e-6       # mean square onset-envelope deviation below which the tempogram is 0
MFCC_FILTERS = 40
MFCC_LOG_FLOOR = 2e-42      # aubio's VERY_SMALL_NUMBER: log10 of the MFCC bands floors here
BEAT_FLAG = "beat"
ONSET_FLAG = "onset"
BEAT_TRACKERS = ("grid", "pll", "learned")   # FeatureConfig.beat_tracker


# ---------------------------------------------------------------- names and layout

def tempogram_bpms(cfg: FeatureConfig) -> np.ndarray:
    """The tempi (BPM) of the tempogram bins, log-spaced, ascending."""
    return np.geomspace(cfg.bpm_min, cfg.bpm_max, cfg.tempogram_bins)


def feature_names(cfg: FeatureConfig | None = None) -> tuple[str, ...]:
    """Column names of the feature frames, in order."""
    cfg = cfg or FeatureConfig()
    names = [f"mel_{i:02d}" for i in range(cfg.n_mels)]
    names += [f"mfcc_{i:02d}" for i in range(cfg.n_mfcc)]
    names += [f"dmfcc_{i:02d}" for i in range(cfg.n_mfcc)]
    names += [f"chroma_{c}" for c in CHROMA_NAMES]
    names += ["rms_db", "onset_strength", ONSET_FLAG, BEAT_FLAG, "beat_sin", "beat_cos",
              "tempo", "tempo_conf"]
    names += [f"tempogram_{b:.1f}" for b in tempogram_bpms(cfg)]
    return tuple(names)


def feature_dim(cfg: FeatureConfig | None = None) -> int:
    """D, the width of a feature frame."""
    return len(feature_names(cfg))


def column(cfg: FeatureConfig | None, name: str) -> int:
    """Index of the named feature column (e.g. `column(cfg, BEAT_FLAG)`)."""
    names = feature_names(cfg)
    try:
        return names.index(name)
    except ValueError:
        raise MidgetError(f"unknown feature {name!r}; known: {names[0]} ... {names[-1]}") from None


def fold_bpm(bpm: float, bpm_min: float, bpm_max: float = np.inf) -> float:
    """`bpm` doubled until it is at least `bpm_min`, then halved while it is at least
    `bpm_max` (give bpm_max > 2 bpm_min; 0 and non-finite stay as they are)."""
    if not (np.isfinite(bpm) and bpm > 0 and bpm_min > 0):
        return bpm
    while bpm < bpm_min:
        bpm *= 2.0
    while bpm >= bpm_max:
        bpm /= 2.0
    return bpm


def bpm_of(tempo_feature):
    """BPM from the `tempo` column."""
    return np.asarray(tempo_feature) * TEMPO_SCALE_BPM


FEATURE_NAMES = feature_names(FeatureConfig())


# ---------------------------------------------------------------- pure DSP helpers

def chroma_weights(sr: int, win: int, fmin: float = CHROMA_FMIN,
                   fmax: float = CHROMA_FMAX) -> np.ndarray:
    """(12, win//2 + 1) float32: FFT bin -> pitch class, triangular, 1 semitone wide."""
    freqs = np.arange(win // 2 + 1) * sr / win
    w = np.zeros((12, len(freqs)), np.float64)
    ok = (freqs >= fmin) & (freqs <= fmax)
    pitch = 69.0 + 12.0 * np.log2(freqs[ok] / 440.0)     # MIDI number; class 0 = C
    for c in range(12):
        d = (pitch - c + 6.0) % 12.0 - 6.0                 # signed distance to class c
        w[c, ok] = np.maximum(0.0, 1.0 - np.abs(d))
    return w.astype(np.float32)


def band_weights(cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """aubio's filterbanks as one (n_mels + 40, win//2 + 1) float32 matrix, and its MFCC DCT.

    Rows [0, n_mels): the log-mel bands (aubio.filterbank.set_mel_coeffs); the rest: the 40
    Slaney bands of aubio.mfcc. `dct` (n_mfcc, 40) holds aubio.dct's outputs for unit inputs,
    so `dct @ log10(max(bands, MFCC_LOG_FLOOR))` is aubio.mfcc (it has no power or scale step
    by default). One product gives every band a frame needs: about 20 us a frame here,
    where aubio's filterbank and mfcc objects took 85.
    """
    sr = float(cfg.sample_rate)
    mel = aubio.filterbank(cfg.n_mels, cfg.win)
    mel.set_mel_coeffs(sr, float(cfg.mel_fmin), float(min(cfg.mel_fmax, sr / 2)))
    slaney = aubio.filterbank(MFCC_FILTERS, cfg.win)
    slaney.set_mel_coeffs_slaney(sr)
    bands = np.concatenate([mel.get_coeffs(), slaney.get_coeffs()]).astype(np.float32)
    dct = aubio.dct(MFCC_FILTERS)
    unit = np.eye(MFCC_FILTERS, dtype=np.float32)
    basis = np.stack([np.array(dct(unit[i])) for i in range(MFCC_FILTERS)], 1)   # (40, 40)
    return np.ascontiguousarray(bands), np.ascontiguousarray(basis[:cfg.n_mfcc], np.float32)


def tempogram_lags(cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """Integer frame lags covering bpm_max..bpm_min and the (bins, lags) interpolation.

    Row b of the matrix linearly interpolates the autocorrelation at the
    fractional lag 60 fps / bpm_b from its two neighbouring integer lags.
    """
    frac = 60.0 * cfg.fps / tempogram_bpms(cfg)          # fractional lags, descending
    lags = np.arange(int(np.floor(frac.min())), int(np.ceil(frac.max())) + 1)
    interp = np.zeros((len(frac), len(lags)), np.float32)
    for b, lag in enumerate(frac):
        i = min(int(np.floor(lag)) - lags[0], len(lags) - 2)
        a = lag - lags[i]
        interp[b, i], interp[b, i + 1] = 1.0 - a, a
    return lags, interp


def dc_block(x: np.ndarray, state: np.ndarray, sr: int = 30720,
             cutoff: float = DC_CUTOFF_HZ) -> tuple[np.ndarray, np.ndarray]:
    """One-pole DC-blocking high-pass y[n] = x[n] - x[n-1] + r y[n-1], causal.

    Returns (float32 output, new state); chain calls by passing the state back.
    """
    r = 1.0 - 2.0 * np.pi * cutoff / sr
    y, state = lfilter([1.0, -1.0], [1.0, -r], x, zi=state)
    if abs(state[0]) < 1e-30:          # let a decayed state reach 0, not linger as a denormal
        state[0] = 0.0
    return y.astype(np.float32), state


def to_float_mono(samples) -> np.ndarray:
    """Any (n,) or (n, channels) int/float array -> contiguous float32 (n,).

    Integers are scaled to [-1, 1) (uint8 is offset binary); channels averaged.
    """
    x = np.asarray(samples)
    if x.dtype.kind in "iu":
        info = np.iinfo(x.dtype)
        scale = 2.0 ** (info.bits - 1)
        x = (x.astype(np.float64) - (scale if x.dtype.kind == "u" else 0.0)) / scale
    if x.ndim == 2:
        x = x.mean(axis=1, dtype=np.float64) if x.shape[1] > 1 else x[:, 0]
    elif x.ndim != 1:
        raise MidgetError(f"audio block must be (n,) or (n, channels), got shape {x.shape}")
    return np.ascontiguousarray(x, dtype=np.float32)


def _phase_sin_cos(phase: float) -> tuple[float, float]:
    if phase is None or not np.isfinite(phase):
        return 0.0, 0.0
    return float(np.sin(2.0 * np.pi * phase)), float(np.cos(2.0 * np.pi * phase))


# ---------------------------------------------------------------- the frontend

class MusicFrontend:
    """Causal hop-by-hop music features; see the module docstring for the columns.

    push(samples, sr) -> (k, D) float32 frames completed by this block;
    flush() -> the last, zero-padded frame (then reset() before reuse);
    extract(path_or_array, sr) -> (T, D) for a whole input, through push/flush.
    Memory is bounded (fixed ring buffers), so a stream can run for hours.
    """

    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg = cfg or FeatureConfig()
        if cfg.sample_rate % cfg.hop:
            raise MidgetError(f"feature config: hop {cfg.hop} must divide sample_rate {cfg.sample_rate}")
        if cfg.beat_tracker not in BEAT_TRACKERS:
            raise MidgetError(f"feature config: unknown beat_tracker {cfg.beat_tracker!r}; "
                              f"known: {', '.join(BEAT_TRACKERS)}")
        self.names = feature_names(cfg)
        self.dim = len(self.names)
        # VJ overrides of the beat clock (tap tempo, an external clock: BeatControl); None:
        # the tracker's flags as they are. Set it before pushing; reset() resets its state.
        self.control = None
        self.fps = cfg.fps
        self._chroma_w = chroma_weights(cfg.sample_rate, cfg.win)
        self._bands, self._dct = band_weights(cfg)
        self._lags, self._lag_interp = tempogram_lags(cfg)
        self._tg_win = int(round(cfg.tempogram_seconds * cfg.fps))
        self._max_lag = int(self._lags[-1])
        self._lag_interp_rev = np.ascontiguousarray(self._lag_interp[:, ::-1])
        self._slices()
        self.reset()

    def _slices(self):
        cfg = self.cfg
        col = {n: i for i, n in enumerate(self.names)}
        self._c_mel = slice(0, cfg.n_mels)
        self._c_mfcc = slice(cfg.n_mels, cfg.n_mels + cfg.n_mfcc)
        self._c_dmfcc = slice(cfg.n_mels + cfg.n_mfcc, cfg.n_mels + 2 * cfg.n_mfcc)
        self._c_chroma = slice(col["chroma_C"], col["chroma_B"] + 1)
        self._c_scalar = col["rms_db"]          # 8 scalar columns start here
        self._c_tg = slice(col["tempo_conf"] + 1, self.dim)

    def reset(self) -> None:
        """Forget all audio: a fresh stream starts at frame 0."""
        cfg, hop = self.cfg, self.cfg.hop
        sr = cfg.sample_rate
        self._pvoc = aubio.pvoc(cfg.win, hop)
        self._onset = aubio.onset(cfg.onset_method, 2 * hop, hop, sr)
        self._onset.set_silence(float("-inf"))       # silence gating is done here (see _gate)
        self._tempo = aubio.tempo(cfg.tempo_method, 2 * hop, hop, sr)
        self._onset_last = self._onset.get_last()
        self._beat_last = self._tempo.get_last()
        self._have_beat = False
        pll = cfg.beat_tracker == "pll"
        self._grid = BeatGrid(2, cfg.beat_phase_window, cfg.beat_phase_margin) \
            if cfg.beat_phase_window > 0 and cfg.beat_tracker == "grid" else None
        self._power_flux = PowerFlux(sr, cfg.win)
        self._pll = BeatPLL(cfg.fps) if pll else None
        self._band_flux = BandFlux(sr, cfg.win, cfg.fps) if pll else None
        self._learned = LearnedBeat(cfg.fps, cfg.n_mels) if cfg.beat_tracker == "learned" else None
        self._onset_hold = int(np.ceil(self._onset.get_delay() / hop)) + 1
        self._beat_hold = int(round(cfg.beat_hold_s * cfg.fps))
        self._since_sound = 1 << 30                  # frames since the last non-silent one
        self._buf = np.zeros(hop, np.float32)        # the hop being filled
        self._dc_state = np.zeros(1, np.float64)     # DC-blocking filter state
        self._fill = 0
        self._mfcc_hist = None                       # (5, n_mfcc) ring, filled on frame 0
        n_env = self._tg_win + self._max_lag
        self._env = np.zeros(2 * n_env, np.float32)  # doubled ring: a contiguous view always
        self._n_env = n_env
        self._seg_c = np.zeros(n_env, np.float32)
        self._env_hist = [0.0, 0.0]                  # the last two raw envelope values
        # row r: seg_c[r : r + W], the window lagged by max_lag - r (rows for lag_max .. lag_min)
        self._lag_windows = sliding_window_view(self._seg_c, self._tg_win)[:len(self._lags)]
        self.frames = 0                              # frames produced so far
        if self.control is not None:
            self.control.reset()
        self.samples_in = 0                          # input samples received (at the input rate)
        self.nonfinite = 0                           # non-finite input samples replaced by 0
        self._sr_in = None
        self._resampler = None
        self._flushed = False

    # ------------------------------------------------------------ streaming API

    def push(self, samples, sr: int) -> np.ndarray:
        """Feed a block (any length, (n,) or (n, channels), int or float) at rate `sr`.

        Returns the (k, D) float32 frames this block completed (k may be 0).
        """
        if self._flushed:
            raise MidgetError("music frontend: push after flush(); call reset() to start a new stream")
        x = to_float_mono(samples)
        self._set_rate(int(sr))
        self.samples_in += len(x)
        if not np.isfinite(x).all():
            bad = ~np.isfinite(x)
            self.nonfinite += int(bad.sum())
            x = np.where(bad, np.float32(0.0), x)
        if self._resampler is not None:
            x = self._resampler.resample_chunk(x)
        return self._consume(x)

    def flush(self) -> np.ndarray:
        """End of stream: drain the resampler and zero-pad the last partial frame."""
        if self._flushed:
            return np.zeros((0, self.dim), np.float32)
        tail = np.zeros(0, np.float32)
        if self._resampler is not None:
            tail = self._resampler.resample_chunk(tail, last=True)
        self._flushed = True
        pad = (-(self._fill + len(tail))) % self.cfg.hop
        if self._fill + len(tail) == 0:
            pad = 0
        return self._consume(np.concatenate([tail, np.zeros(pad, np.float32)]))

    def extract(self, audio, sr: int | None = None, block: int = 1 << 16) -> np.ndarray:
        """All frames of a file (path) or an array at rate `sr`, through push/flush.

        Resets first; the result equals streaming the same audio in any blocks.
        """
        if isinstance(audio, (str, os.PathLike)):
            audio, sr = load_audio(audio, sr=None, mono=True)
        elif sr is None:
            raise MidgetError("music frontend: extract(array) needs its sample rate")
        self.reset()
        audio = np.asarray(audio)
        parts = [self.push(audio[i:i + block], sr) for i in range(0, len(audio), block)]
        if not parts:
            self._set_rate(int(sr))
        parts.append(self.flush())
        return np.concatenate(parts, axis=0)

    @property
    def latency_samples(self) -> int:
        """Internal-rate samples the resampler still holds back (0 at 30720 Hz input).

        Add up to one hop of buffering for the frame being filled.
        """
        done = self.frames * self.cfg.hop + self._fill
        if self._sr_in is None:
            return 0
        expected = self.samples_in * self.cfg.sample_rate // self._sr_in
        return int(expected - done)

    # ------------------------------------------------------------ internals

    def _set_rate(self, sr: int) -> None:
        if sr <= 0:
            raise MidgetError(f"music frontend: sample rate must be positive, got {sr}")
        if self._sr_in is None:
            self._sr_in = sr
            if sr != self.cfg.sample_rate:
                self._resampler = soxr.ResampleStream(sr, self.cfg.sample_rate, 1,
                                                      dtype="float32", quality=RESAMPLE_QUALITY)
        elif sr != self._sr_in:
            raise MidgetError(f"music frontend: sample rate changed from {self._sr_in} to {sr} "
                              "mid-stream; call reset() first")

    def _consume(self, x: np.ndarray) -> np.ndarray:
        """Append internal-rate samples; compute each completed hop."""
        hop = self.cfg.hop
        k = (self._fill + len(x)) // hop
        out = np.empty((k, self.dim), np.float32)
        pos = 0
        for j in range(k):
            take = hop - self._fill
            self._buf[self._fill:] = x[pos:pos + take]
            pos += take
            self._fill = 0
            self._frame(self._buf, out[j])
        rest = len(x) - pos
        self._buf[self._fill:self._fill + rest] = x[pos:]
        self._fill += rest
        return out

    def _frame(self, x: np.ndarray, row: np.ndarray) -> None:
        """All features of one hop `x` (float32, (hop,)) into `row` (D,)."""
        x, self._dc_state = dc_block(x, self._dc_state)
        spec = self._pvoc(x)
        bands = self._bands @ spec.norm                                  # (n_mels + 40,)
        row[self._c_mel] = np.log10(np.maximum(bands[self._c_mel], MEL_FLOOR))
        mfcc = self._dct @ np.log10(np.maximum(bands[self._c_mel.stop:], np.float32(MFCC_LOG_FLOOR)))
        row[self._c_mfcc] = mfcc
        row[self._c_dmfcc] = self._delta(mfcc)
        row[self._c_chroma] = self._chroma(spec.norm)
        rms = float(np.sqrt(np.dot(x, x) / len(x)))
        rms_db = 20.0 * np.log10(max(rms, RMS_FLOOR))
        self._since_sound = 0 if rms_db > self.cfg.silence_db else self._since_sound + 1
        self._onset(x)
        strength = float(np.log1p(max(float(self._onset.get_descriptor()), 0.0)))
        onset = self._new_event(self._onset, "_onset_last") and self._since_sound <= self._onset_hold
        self._tempo(x)
        sounding = self._since_sound <= self._beat_hold
        beat, phase = self._new_event(self._tempo, "_beat_last"), None
        bpm = float(self._tempo.get_bpm())
        if self._grid is not None:
            bpm = fold_bpm(bpm, self.cfg.beat_bpm_min)
            period = 60.0 * self.fps / bpm if bpm > 0 else 0.0
            beat, phase = self._grid.update(self._power_flux(spec.norm), beat, period)
        elif self._pll is not None:
            beat, phase, bpm = self._pll_beat(spec.norm, bpm)
        elif self._learned is not None:
            beat, phase, bpm = self._learned.update(row[self._c_mel])
        overridden = False
        if self.control is not None:              # the VJ's overrides (midget/audio/beatcontrol.py)
            beat, phase, bpm = self.control.frame(self.frames, self._grid or self._pll or self._learned,
                                                  beat, phase, bpm)
            overridden = self.control.active
        beat = beat and sounding
        self._have_beat |= beat
        if overridden:
            b_sin, b_cos = _phase_sin_cos(phase) if sounding and self._have_beat else (0.0, 0.0)
        else:
            b_sin, b_cos = self._beat_phase(phase) if sounding else (0.0, 0.0)
        conf = float(self._tempo.get_confidence())
        c = self._c_scalar
        row[c:c + 8] = (rms_db, strength, float(onset), float(beat), b_sin, b_cos,
                        bpm / TEMPO_SCALE_BPM if np.isfinite(bpm) else 0.0,
                        conf if np.isfinite(conf) else 0.0)
        row[self._c_tg] = self._tempogram(strength)
        self.frames += 1

    def _pll_beat(self, mag: np.ndarray, tracker_bpm: float) -> tuple[bool, float, float]:
        """The phase-locked loop's (beat, phase, bpm) for this frame; aubio's tempo,
        folded into one octave from beat_bpm_min, is its period reference."""
        lo = self.cfg.beat_bpm_min
        bpm = fold_bpm(tracker_bpm, lo, 2.0 * lo)
        period = 60.0 * self.fps / bpm if bpm > 0 else 0.0
        beat, phase = self._pll.update(self._band_flux(mag), period)
        return beat, phase, 60.0 * self.fps / self._pll.period if self._pll.locked else 0.0

    def _new_event(self, obj, attr: str) -> bool:
        """Whether aubio's last onset/beat time moved (its return value is the
        beat's fractional position in the hop, 0.0 for a beat on the hop start)."""
        last = obj.get_last()
        if last == getattr(self, attr):
            return False
        setattr(self, attr, last)
        return True

    def _delta(self, mfcc: np.ndarray) -> np.ndarray:
        """Causal regression delta over the last 5 frames (see module docstring)."""
        if self._mfcc_hist is None:
            self._mfcc_hist = np.repeat(mfcc[None, :], 5, axis=0)
        h, i = self._mfcc_hist, self.frames % 5
        h[i] = mfcc
        c0, c1, c3, c4 = h[i], h[(i - 1) % 5], h[(i - 3) % 5], h[(i - 4) % 5]
        return (2.0 * (c0 - c4) + (c1 - c3)) / 10.0

    def _chroma(self, mag: np.ndarray) -> np.ndarray:
        chroma = self._chroma_w @ (mag * mag)
        peak = float(chroma.max())
        return chroma / peak if peak > 1e-20 else np.zeros(12, np.float32)

    def _beat_phase(self, grid_phase: float | None) -> tuple[float, float]:
        period = float(self._tempo.get_period())
        if not self._have_beat or not period > 0:
            return 0.0, 0.0
        if grid_phase is None:                                  # aubio's own grid
            now = ((self.frames + 1) * self.cfg.hop) & 0xFFFFFFFF   # aubio counts in uint32
            since = (now - int(self._beat_last)) & 0xFFFFFFFF
            grid_phase = (since / period) % 1.0
        if not np.isfinite(grid_phase):
            return 0.0, 0.0
        phase = 2.0 * np.pi * grid_phase
        return float(np.sin(phase)), float(np.cos(phase))

    def _tempogram(self, strength: float) -> np.ndarray:
        """Normalised autocorrelation of the onset envelope over the last window."""
        n, i = self._n_env, self.frames % self._n_env
        # a causal [1/4, 1/2, 1/4] smoothing widens one-frame onset spikes, so the
        # fractional-lag interpolation between integer lags does not halve their peaks
        h = self._env_hist
        smooth = 0.25 * strength + 0.5 * h[0] + 0.25 * h[1]
        h[1], h[0] = h[0], strength
        self._env[i] = self._env[i + n] = smooth
        seg = self._env[i + 1:i + 1 + n]                 # (W + max_lag,) oldest .. newest
        seg_c = self._seg_c                              # fixed buffer behind self._lag_windows
        np.subtract(seg, seg[self._max_lag:].mean(), out=seg_c)
        cur = seg_c[self._max_lag:]                      # (W,) the window, mean removed
        # The whole segment's energy bounds every lag's product (Cauchy-Schwarz),
        # so the result stays in [-1, 1]; a flat envelope gives zeros.
        energy = float(np.dot(seg_c, seg_c))
        if energy <= ENVELOPE_FLOOR * n:
            return np.zeros(len(self._lag_interp), np.float32)
        ac = (self._lag_windows @ cur) / np.float32(energy)   # (lags,), longest lag first
        return self._lag_interp_rev @ ac
