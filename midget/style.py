"""Dance styles: a bundle's style names checked (`check_style`), and `auto`: a style from the music.

A style-conditioned GPT (`GPTConfig.styles`, the style names in embedding order) adds one
learned embedding per style to every music token (midget/models/gpt.py). A training
sequence's style comes from the genre code of its name (`midget.data.genres.style_of`, the one
mapping training uses). Here:

- `auto`: the style picked from what the causal frontend has heard (`StyleFollower`, the last
  12 s of feature frames): the tempo and the meter of an onset envelope (the frontend's onset
  strength plus the rise of its low mel bands): the beat period is the envelope's strongest
  autocorrelation lag at 75-164 BPM, and the bar has 3 beats when the accents of the beats
  repeat better every 3 beats than every 4 (docs/style.md says why not the tempo column and the beat flags). Each known style has a typical tempo range and meter (`PROFILES`: the
  synthetic styles' own ranges, the ballroom dances' competition tempi); the style whose
  profile the music fits best among the bundle's styles wins (`pick_style`). Tempo and meter
  tell the ballroom dances apart (waltz 3/4; rumba, cha-cha, tango 4/4 at rising tempi); the
  synthetic 4/4 styles overlap in tempo (latin 92-106, funk 96-114, pop 100-124 BPM), and there
  the nearest range centre decides, which is a guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from midget.audio.features import column
from midget.data.synth.music import STYLE_SPECS
from midget.errors import MidgetError

AUTO = "auto"


def check_style(style: str | None, styles: tuple[str, ...], where: str = "--style") -> str | None:
    """A requested style (a name, "auto" or None) against a bundle's styles: the name, AUTO or
    None; a one-line error for a name it does not know, or for any name when it has none."""
    if style is None or style == AUTO:
        return style
    if not styles:
        raise MidgetError(f"{where} {style}: this bundle has no styles (it was trained without --styles); "
                          "leave --style out or use auto")
    if style not in styles:
        raise MidgetError(f"{where}: unknown style {style!r}; this bundle knows {', '.join(styles)} (or auto)")
    return style


# ----------------------------------------------------------------------------- auto

@dataclass(frozen=True)
class Profile:
    """A style's typical music: tempo range (BPM, as a beat tracker counts beats) and beats a bar."""
    bpm: tuple[float, float]
    meter: int


def _ballroom() -> dict[str, Profile]:
    # Competition tempi (WDSF: bars a minute x beats a bar): slow waltz 28-30 bars of 3/4,
    # tango 31-33 of 2/4 counted in quarters at the tracker's 124-136, cha-cha 30-32 of 4/4,
    # rumba 25-27 of 4/4, widened to what Dance with Melody's songs measure (docs/dwm.md:
    # cha-cha 116-124, rumba 80-90, tango 129, waltz 84-88 BPM).
    return {"waltz": Profile((80.0, 108.0), 3), "rumba": Profile((76.0, 108.0), 4),
            "cha-cha": Profile((112.0, 127.0), 4), "tango": Profile((127.0, 136.0), 4)}


@lru_cache(maxsize=1)
def profiles() -> dict[str, Profile]:
    """Style name -> Profile for every style `auto` can pick: the synthetic styles' own
    (midget/data/synth/music.py) and the ballroom dances'; the synthetic waltz range
    (84-108, 3/4) covers the ballroom one."""
    out = {name: Profile(tuple(map(float, spec.bpm)), spec.meter) for name, spec in STYLE_SPECS.items()}
    for name, p in _ballroom().items():
        out.setdefault(name, p)
    return out


PROFILES_NOTE = "tempo/meter profiles in midget/style.py"
OCTAVE_COST = 0.35       # a tempo off by an octave (a half/double lock) costs this much
METER_COST = 1.0         # a meter that contradicts the music's
METER_MARGIN = 0.1       # how much better the beat accents must repeat at 3 beats than at 4 for 3/4
BEAT_BPM = (75.0, 164.0) # the beat period is searched in this range (a waltz's half-beats are above it)
HALF_BEATS_BPM = 140.0   # a beat period faster than this is taken as half-beats (a waltz's eighths)
MIN_SECONDS = 4.0        # history before tempo and meter count
HISTORY_S = 12.0         # the follower reads the last seconds of frames
HOLD_CHUNKS = 15         # a new winner must lead this many chunks in a row (2 s) to be taken
LOW_MELS = 6             # the mel bands whose rise is the low (bass, kick) accent envelope


def tempo_cost(bpm: float, lo: float, hi: float) -> float:
    """Distance (octaves) of `bpm` from [lo, hi], a half or double tempo allowed at OCTAVE_COST,
    plus a small pull to the range's centre that breaks ties between overlapping ranges."""
    if not (bpm > 0 and np.isfinite(bpm)):
        return 0.0
    best = np.inf
    for k, extra in ((1.0, 0.0), (0.5, OCTAVE_COST), (2.0, OCTAVE_COST)):
        b = bpm * k
        d = 0.0 if lo <= b <= hi else min(abs(np.log2(b / lo)), abs(np.log2(b / hi)))
        best = min(best, d + extra + 0.01 * abs(np.log2(b / np.sqrt(lo * hi))))
    return float(best)


def pick_style(bpm: float, meter: int | None, styles: tuple[str, ...]) -> str:
    """The style of `styles` with a profile whose tempo and meter fit best (bpm 0 / meter None:
    unknown); ties go to the earlier style."""
    table = profiles()
    known = [s for s in styles if s in table]
    if not known:
        raise MidgetError(f"--style auto: none of this bundle's styles ({', '.join(styles)}) has one of the "
                          f"{PROFILES_NOTE}; name a style")

    def cost(s):
        p = table[s]
        return tempo_cost(bpm, *p.bpm) + (METER_COST if meter is not None and meter != p.meter else 0.0)
    return min(known, key=cost)


def _autocorr(x: np.ndarray, lag: int) -> float:
    """Autocorrelation of x (mean removed) at `lag`, 1 at lag 0, unbiased for the overlap."""
    x = x - x.mean()
    den = float((x * x).sum())
    if lag < 1 or len(x) <= lag or den <= 1e-12:
        return 0.0
    return float((x[:-lag] * x[lag:]).sum() / den * len(x) / (len(x) - lag))


def accent_envelope(frames: np.ndarray, cfg) -> np.ndarray:
    """(F-1,) the onset envelope `auto` reads: the frontend's onset strength plus the rise of the
    low mel bands (the bass and kick that mark a bar's first beat), each divided by its spread."""
    onset = frames[1:, column(cfg, "onset_strength")].astype(np.float64)
    mel = frames[:, column(cfg, "mel_00"):column(cfg, "mel_00") + LOW_MELS].astype(np.float64)
    low = np.maximum(np.diff(mel, axis=0), 0.0).sum(1)
    env = sum(e / e.std() for e in (onset, low) if e.std() > 1e-6) if len(onset) else onset
    # smoothed over +-2 frames: a beat period that is no whole number of frames still lines up
    return np.convolve(env, np.array([1, 2, 3, 2, 1]) / 9.0, "same") if np.ndim(env) and len(env) > 4 else env


def beat_period(env: np.ndarray, fps: float) -> float:
    """The beat period (frames, fractional) of an envelope: its strongest autocorrelation lag
    within BEAT_BPM, refined by a parabola through the lags beside it."""
    lags = np.arange(int(np.ceil(60 * fps / BEAT_BPM[1])), int(np.floor(60 * fps / BEAT_BPM[0])) + 1)
    r = np.array([_autocorr(env, int(k)) for k in lags])
    i = int(np.argmax(r))
    if 0 < i < len(r) - 1 and r[i - 1] - 2 * r[i] + r[i + 1] < 0:
        return float(lags[i] + 0.5 * (r[i - 1] - r[i + 1]) / (r[i - 1] - 2 * r[i] + r[i + 1]))
    return float(lags[i])


def grid_accents(env: np.ndarray, period: float, reach: int = 3) -> np.ndarray:
    """The accent of every beat of the envelope's best-fitting grid of this period: the largest
    envelope value within +-reach frames of each beat."""
    n = len(env)
    def beats(phase):
        return np.round(phase + period * np.arange(int((n - 1 - reach - phase) // period) + 1)).astype(int)
    phase = max(range(int(period)), key=lambda ph: float(env[beats(ph)].sum()))
    return np.array([env[max(b - reach, 0):b + reach + 1].max() for b in beats(phase)])


def tempo_and_meter(frames: np.ndarray, cfg) -> tuple[float, int | None]:
    """(bpm, meter) of feature frames (F, D): the beat period of the accent envelope, then the
    accents of its beats: a 3/4 bar repeats them every 3 beats, a 4/4 bar every 4 (or 2), so the
    meter is 3 when their autocorrelation at lag 3 beats the one at lag 4 by METER_MARGIN, else
    4. A period faster than HALF_BEATS_BPM is taken as half-beats: the stronger half of them are
    the beats, at half that tempo. (0, None) with less than MIN_SECONDS."""
    fps = cfg.fps
    if len(frames) < MIN_SECONDS * fps:
        return 0.0, None
    env = accent_envelope(frames, cfg)
    if not np.any(env):
        return 0.0, None
    period = beat_period(env, fps)
    acc = grid_accents(env, period)
    if 60 * fps / period > HALF_BEATS_BPM:  # a lock on half-beats: the stronger half are the beats
        acc = max(acc[0::2], acc[1::2], key=lambda a: float(a.mean()))
        period *= 2
    meter = 3 if _autocorr(acc, 3) > _autocorr(acc, 4) + METER_MARGIN else 4
    return 60 * fps / period, meter


def music_style(frames: np.ndarray, cfg, styles: tuple[str, ...]) -> tuple[str, float, int | None]:
    """(style, bpm, meter) of feature frames (F, D) of the frontend config `cfg`."""
    bpm, meter = tempo_and_meter(np.asarray(frames), cfg)
    return pick_style(bpm, meter, styles), bpm, meter


class StyleFollower:
    """`auto` over a stream: fed the frontend's frames chunk by chunk (`note`), it keeps the
    last HISTORY_S seconds and after each chunk says the style (`style`). Until MIN_SECONDS
    are heard the style is the bundle's first one with a profile; while the history fills (to
    HISTORY_S) the winner of `music_style` is taken at once; after that a new winner is taken
    only once it has led HOLD_CHUNKS chunks in a row, so the dance does not flicker between two close
    styles. Deterministic in the frames: a stream cut into other blocks follows the same styles."""

    def __init__(self, cfg, styles: tuple[str, ...]):
        self.cfg, self.styles = cfg, tuple(styles)
        self.keep = int(HISTORY_S * cfg.fps)
        pick_style(0.0, None, self.styles)        # refuses a bundle none of whose styles has a profile
        self.reset()

    def reset(self) -> None:
        self.frames = None
        self.style = pick_style(0.0, None, self.styles)
        self.bpm, self.meter = 0.0, None
        self._lead, self._count = None, 0

    def note(self, frames: np.ndarray) -> str:
        """Append one chunk's frames (n, D); return the style after them."""
        f = np.asarray(frames, np.float32)
        self.frames = f if self.frames is None else np.concatenate([self.frames, f])[-self.keep:]
        winner, self.bpm, self.meter = music_style(self.frames, self.cfg, self.styles)
        if self.meter is None:
            return self.style
        if len(self.frames) < self.keep:   # the history is still filling: each chunk knows more
            self.style = winner
        elif winner == self.style:
            self._lead, self._count = None, 0
        else:
            self._count = self._count + 1 if winner == self._lead else 1
            self._lead = winner
            if self._count >= HOLD_CHUNKS:
                self.style, self._lead, self._count = winner, None, 0
        return self.style
