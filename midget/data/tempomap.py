"""A dance's own tempo map, and music rendered on it.

Real motion capture comes without music. To pair it, the motion's kinematic beats are
detected, a smooth tempo curve is fitted through them, and the synthetic music engine
plays a track on that beat grid, so the music follows the dance instead of the reverse.

1. Kinematic beats (`kinematic_beats`): the local minima of the smoothed mean joint
   speed, exactly as the Beat Align Score defines motion beats (`midget.beats`),
   each with a strength (the minimum's prominence on the speed curve: the pause before
   a step is deep, the noise of a dancer standing still is shallow).
2. Global beat period (`estimate_period`): the peak of the autocorrelation of the
   strength-weighted beat pulse train inside a tempo range of one octave (70-140 BPM by
   default), so the octave is never ambiguous; refined to a fraction of a frame.
3. Tempo curve (`fit_tempo_map`): beat k of a grid sits at frame t_k. Each detected beat
   is assigned to its nearest grid beat; beats further than `tolerance` of a period
   from every grid beat (off-beat pauses, noise) get no weight. The t_k then minimise

       sum_i w_i (t_{k_i} - b_i)^2 + smooth * sum_k (t_{k+1} - 2 t_k + t_{k-1})^2

   (a discrete smoothing spline over beat index: the second difference is the change
   of the beat period from one beat to the next), and the assignment is repeated on the
   new grid a few times. Missing beats cost nothing (the grid runs on at the local
   period), extra beats are outliers, and stretches without beats (standing still)
   continue the tempo linearly. The first assignment comes from two starts, a constant
   grid at the best phase and beats counted outwards from the strongest one at a running
   period (which keeps the count through tempo changes and gaps); the fit with the lower
   cost (outliers capped at the tolerance) is kept. The default `smooth` = 3 lets the
   period change by about 2 % from beat to beat (a band following dancers); 1 follows
   the beats more closely (about 3 %, tempo swings of ±10 % within a song), 10 keeps
   the tempo within a few per cent.
4. Accompaniment (`accompaniment`): a track of a synthetic style (latin by default)
   planned on the grid's beat times (`midget.data.synth.music.plan_track(beats=...)`)
   and rendered; its metadata in the layout of the synthetic corpus's beats files.

Frames are at `fps` (60 for the corpus); beat positions are kept to a fraction of a frame
until they are written as seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks
from scipy.sparse.linalg import spsolve

from midget.beats import SPEED_SIGMA, motion_beats, smoothed_speed
from midget.data.synth import music
from midget.errors import MidgetError

BPM_RANGE = (70.0, 140.0)   # one octave: the kinematic beat rate of most dance
SMOOTH = 3.0                # weight of the period-change penalty (frames^2)
TOLERANCE = 0.25            # a detected beat further than this (in periods) from the grid is an outlier
PULSE_SIGMA = 1.5           # frames, width of a beat in the pulse train for the autocorrelation
MIN_BEATS = 4
MUSIC_KIND = "synthetic accompaniment on the dance's tempo map"


# ----------------------------------------------------------------------------- detection

def kinematic_beats(joints: np.ndarray, sigma: float = SPEED_SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """Motion beats (M,) frames of joints (T, 24, 3) and their strengths (M,) >= 0.

    The beats are `midget.beats.motion_beats` (BA's definition); the strength of
    each is the prominence of its minimum on the smoothed speed curve (m/frame).
    """
    curve = smoothed_speed(joints, sigma)
    beats = motion_beats(joints, sigma)
    peaks, props = find_peaks(-curve, prominence=0)
    prominence = dict(zip(peaks.tolist(), props["prominences"].tolist()))
    strength = np.array([prominence.get(int(b), 0.0) for b in beats], dtype=np.float64)
    return beats, strength


def beat_weights(strength: np.ndarray) -> np.ndarray:
    """Strengths -> fitting weights in [0, 1]: relative to the median beat, capped at 1."""
    s = np.asarray(strength, dtype=np.float64)
    med = float(np.median(s)) if len(s) else 0.0
    return np.clip(s / med, 0.0, 1.0) if med > 0 else np.ones_like(s)


# ----------------------------------------------------------------------------- tempo

def _pulse_autocorrelation(beats: np.ndarray, weights: np.ndarray, n_frames: int) -> np.ndarray:
    x = np.zeros(n_frames)
    np.add.at(x, np.clip(np.round(beats).astype(np.int64), 0, n_frames - 1), weights)
    x = gaussian_filter1d(x, PULSE_SIGMA)
    x = x - x.mean()
    ac = np.correlate(x, x, "full")[n_frames - 1:]  # (n_frames,) lags 0..n-1
    return ac / ac[0] if ac[0] > 0 else ac


def estimate_period(beats, weights, n_frames: int, fps: float = 60.0,
                    bpm_range: tuple[float, float] = BPM_RANGE) -> float:
    """Global beat period (frames) of a beat pulse train: its autocorrelation peak
    inside `bpm_range`, refined by a parabola through the peak and its neighbours."""
    lo, hi = bpm_range
    if not (0 < lo < hi):
        raise MidgetError(f"tempo range must be 0 < low < high BPM, got {lo}-{hi}")
    p_min, p_max = 60.0 * fps / hi, 60.0 * fps / lo
    ac = _pulse_autocorrelation(np.asarray(beats, float), np.asarray(weights, float), n_frames)
    lags = np.arange(int(np.ceil(p_min)), min(int(np.floor(p_max)), n_frames - 2) + 1)
    if len(lags) == 0:
        raise MidgetError(f"motion of {n_frames} frames is too short for a tempo of {lo:g}-{hi:g} BPM")
    k = int(lags[np.argmax(ac[lags])])
    a, b, c = ac[k - 1], ac[k], ac[k + 1]
    denom = a - 2 * b + c
    shift = 0.5 * (a - c) / denom if denom < 0 else 0.0
    return float(np.clip(k + np.clip(shift, -0.5, 0.5), p_min, p_max))


def _initial_phase(beats: np.ndarray, weights: np.ndarray, period: float) -> float:
    """Grid phase (frames, in [0, period)) that the weighted beats fit best (2-frame kernel)."""
    phases = np.arange(0.0, period, 0.25)
    d = (beats[None, :] - phases[:, None] + period / 2) % period - period / 2  # (P, M)
    score = (weights[None, :] * np.exp(-0.5 * (d / 2.0) ** 2)).sum(1)
    return float(phases[int(np.argmax(score))])


def smooth_grid(k: np.ndarray, b: np.ndarray, w: np.ndarray, prior: np.ndarray, smooth: float) -> np.ndarray:
    """Grid t (K,) minimising sum w (t[k] - b)^2 + smooth * sum (second difference of t)^2
    (+ 1e-6 * sum (t - prior)^2, which only matters where nothing else pins t down)."""
    n = len(prior)
    eps = 1e-6
    diag = np.full(n, eps)
    rhs = eps * np.asarray(prior, dtype=np.float64)
    np.add.at(diag, k, w)
    np.add.at(rhs, k, w * b)
    d2 = sparse.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(n - 2, n))  # (K-2, K) second difference
    a = sparse.diags(diag) + smooth * (d2.T @ d2)                      # (K, K) symmetric, banded
    return spsolve(a.tocsc(), rhs)


@dataclass
class TempoMap:
    """A beat grid fitted to detected motion beats."""
    beats: np.ndarray        # (B,) beat positions in frames (fractional), covering [0, n_frames)
    n_frames: int
    fps: float
    detected: np.ndarray     # (M,) the detected beats (frames) it was fitted to
    inlier: np.ndarray       # (M,) bool: detected beats within `tolerance` of a grid beat

    @property
    def periods(self) -> np.ndarray:
        """(B,) local beat period (frames) at each beat (the interval to the next one)."""
        ibi = np.diff(self.beats)
        return np.append(ibi, ibi[-1])

    @property
    def bpm(self) -> float:
        """Median tempo of the grid."""
        return 60.0 * self.fps / float(np.median(np.diff(self.beats)))

    def seconds(self) -> np.ndarray:
        return self.beats / self.fps


def _track(beats: np.ndarray, weights: np.ndarray, period: float, tolerance: float,
           adapt: float = 0.3) -> np.ndarray:
    """Beat indices (M,) float (NaN for beats off the beat) from the strongest beat outwards.

    Each next beat is counted from the last accepted one at the running period: it is
    accepted when it lies within `tolerance` periods of a whole number of beats, and the
    period follows accepted one- and two-beat intervals. Counting relative to the last
    accepted beat keeps the count right through tempo changes and gaps; beats weaker than
    a quarter of the median are not counted (they are weighted low in the fit anyway).
    """
    k = np.full(len(beats), np.nan)
    start = int(np.argmax(weights))
    k[start] = 0.0
    for step in (1, -1):                                       # forwards, then backwards in time
        anchor, p = start, period
        for i in range(start + step, len(beats) if step > 0 else -1, step):
            if weights[i] < 0.25:
                continue
            n = step * (beats[i] - beats[anchor]) / p
            r = round(n)
            if r >= 1 and abs(n - r) < tolerance:
                k[i] = k[anchor] + step * r
                if r <= 2:
                    p += adapt * (step * (beats[i] - beats[anchor]) / r - p)
                anchor = i
    return k


def _assign(grid: np.ndarray, beats: np.ndarray) -> np.ndarray:
    """Index of the nearest grid beat for each beat."""
    i = np.clip(np.searchsorted(grid, beats), 1, len(grid) - 1)
    return np.where(beats - grid[i - 1] < grid[i] - beats, i - 1, i)


def _rigid_start(b, w, period: float, n_frames: int):
    """Beat indices and a prior grid from one constant-tempo grid at the best phase."""
    first = _initial_phase(b, w, period) - period             # one grid beat before frame 0
    prior = first + period * np.arange(int(np.ceil((n_frames - first) / period)) + 2)
    return _assign(prior, b), np.ones(len(b), bool), prior


def _tracked_start(b, w, period: float, n_frames: int, tolerance: float):
    """Beat indices and a prior grid from counting beats outwards (`_track`)."""
    counted = _track(b, w, period, tolerance)
    on = np.isfinite(counted)
    k = counted[on].astype(np.int64)
    lo, hi = b[on][np.argmin(k)], b[on][np.argmax(k)]
    before = int(np.ceil(lo / period)) + 1                     # grid beats before the first counted one
    after = int(np.ceil((n_frames - hi) / period)) + 1
    prior = lo - before * period + period * np.arange(int(k.max() - k.min()) + before + after + 1)
    full = np.zeros(len(b), np.int64)
    full[on] = k - k.min() + before
    return full, on, prior


def _refine(b, w, start, period: float, n_frames: int, smooth: float, tolerance: float, iterations: int):
    """Fit the grid to the starting assignment, then alternate nearest-beat assignment and fit."""
    k, use, prior = start
    grid = smooth_grid(k[use], b[use], w[use], prior, smooth)
    for _ in range(iterations):
        k = _assign(grid, b)
        inlier = np.abs(b - grid[k]) < tolerance * np.gradient(grid)[k]
        grid = smooth_grid(k, b, w * inlier, prior, smooth)
    return grid


def _objective(grid, b, w, smooth: float, tolerance: float) -> float:
    """The fit's cost with outliers capped: sum w min(r^2, (tolerance P)^2) + smooth sum (d2 t)^2."""
    k = _assign(grid, b)
    cap = (tolerance * np.gradient(grid)[k]) ** 2
    return float(np.sum(w * np.minimum((b - grid[k]) ** 2, cap)) + smooth * np.sum(np.diff(grid, 2) ** 2))


def fit_tempo_map(beats, strength, n_frames: int, fps: float = 60.0,
                  bpm_range: tuple[float, float] = BPM_RANGE, smooth: float = SMOOTH,
                  tolerance: float = TOLERANCE, iterations: int = 8) -> TempoMap:
    """Fit a smooth beat grid through detected beats (frames) with strengths (see the module)."""
    b = np.asarray(beats, dtype=np.float64).reshape(-1)
    w0 = beat_weights(strength)
    if len(b) < MIN_BEATS or np.count_nonzero(w0) < MIN_BEATS:
        raise MidgetError(f"only {len(b)} kinematic beats in {n_frames} frames: too few to fit a tempo")
    period = estimate_period(b, w0, n_frames, fps, bpm_range)
    fits = [_refine(b, w0, start, period, n_frames, smooth, tolerance, iterations)
            for start in (_rigid_start(b, w0, period, n_frames), _tracked_start(b, w0, period, n_frames, tolerance))]
    grid = min(fits, key=lambda g: _objective(g, b, w0, smooth, tolerance))
    k = _assign(grid, b)
    inlier = np.abs(b - grid[k]) < tolerance * np.gradient(grid)[k]
    keep = (grid >= 0) & (grid < n_frames)
    return TempoMap(beats=grid[keep], n_frames=int(n_frames), fps=float(fps), detected=b, inlier=inlier)


def tempo_map_from_motion(dancers: list[np.ndarray], fps: float = 60.0, **kwargs) -> TempoMap:
    """One tempo map for dancers who danced together (joints (T, 24, 3) each, same T):
    the grid is fitted to the kinematic beats of all of them."""
    if not dancers:
        raise MidgetError("no motion to take a tempo map from")
    n = max(len(j) for j in dancers)
    found = [kinematic_beats(j) for j in dancers]
    beats = np.concatenate([f[0] for f in found])
    strength = np.concatenate([f[1] for f in found])
    order = np.argsort(beats, kind="stable")
    return fit_tempo_map(beats[order], strength[order], n, fps, **kwargs)


def hit_rate(motion_beat_frames, music_beat_frames, tol: float = 2.0) -> float:
    """Fraction of motion beats with a music beat within ±tol frames (NaN without motion beats)."""
    m = np.asarray(motion_beat_frames, dtype=np.float64).reshape(-1)
    g = np.asarray(music_beat_frames, dtype=np.float64).reshape(-1)
    if len(m) == 0:
        return float("nan")
    if len(g) == 0:
        return 0.0
    return float(np.mean(np.abs(m[:, None] - g[None, :]).min(1) <= tol))


# ----------------------------------------------------------------------------- music

@dataclass
class Accompaniment:
    audio: np.ndarray        # (N,) float32 in [-1, 1] at `sample_rate`
    sample_rate: int
    plan: music.TrackPlan
    kicks: list[float]       # seconds

    def beats_json(self, tempo: TempoMap, music_id: str, dancer: int) -> dict:
        """The beats file of one dancer, in the synthetic corpus's layout plus the tempo map."""
        p = self.plan
        return {
            "beats": _r(p.beats_in_track()), "downbeats": _r(p.downbeats_in_track()), "kicks": _r(self.kicks),
            "sections": p.section_times(), "bpm": round(p.bpm, 4), "meter": p.meter,
            "swing": round(p.swing, 4), "tempo_drift": 0.0, "phrase_bars": p.phrase_bars,
            "style": p.style.name, "music": music_id, "dancer": int(dancer), "fps": int(round(tempo.fps)),
            "sample_rate": self.sample_rate, "seconds": p.seconds, "music_kind": MUSIC_KIND,
            "tempo_curve_bpm": _r(60.0 * tempo.fps / tempo.periods[:len(p.beats_in_track())]),
        }


def _r(x) -> list[float]:
    return [round(float(v), 6) for v in x]


def accompaniment(tempo: TempoMap, style: str = "latin", seed: int = 0, seconds: float | None = None) -> Accompaniment:
    """Render a track of `style` on the tempo map's beats, `seconds` long (default: the motion's length)."""
    if style not in music.STYLE_SPECS:
        raise MidgetError(f"unknown music style {style!r}; available: {', '.join(music.STYLES)}")
    seconds = tempo.n_frames / tempo.fps if seconds is None else float(seconds)
    rng = np.random.default_rng(seed)
    plan = music.plan_track(music.STYLE_SPECS[style], seconds, rng, beats=tempo.seconds())
    audio, kicks = music.render_track(plan, rng)
    return Accompaniment(audio=audio, sample_rate=music.SR, plan=plan, kicks=kicks)
