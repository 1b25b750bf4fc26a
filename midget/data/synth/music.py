"""Procedural music: styles, track plans (tempo, beats, sections) and numpy rendering.

A track is planned first (`plan_track`): tempo with optional slow drift, the beat grid
(beat and downbeat times), the bar/phrase structure and one section type per phrase
(intro, groove, build, drop, breakdown). The plan is the ground truth the choreographer
and the tests read. `render_track` then synthesises the audio from the plan: a drum kit
(kick, snare, clap, closed/open hat, toms, style percussion), a bass line, chord pads or
stabs and an optional lead, mixed to mono float at 30720 Hz.

Every hit is placed at an exact sample of the beat grid (16th-note steps, swung on
some styles), so the kick times written to the metadata are where the kicks are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.signal import butter, sosfilt

from midget.errors import MidgetError

SR = 30720
STEPS_PER_BEAT = 4

SECTION_ENERGY = {"intro": 0.35, "groove": 0.65, "build": 0.7, "drop": 1.0, "breakdown": 0.2}
# Phrase-to-phrase section transitions (a small Markov chain over song form).
_NEXT_SECTION = {
    "intro": (("groove", 0.6), ("build", 0.4)),
    "groove": (("build", 0.45), ("groove", 0.2), ("breakdown", 0.2), ("drop", 0.15)),
    "build": (("drop", 1.0),),
    "drop": (("breakdown", 0.4), ("drop", 0.3), ("groove", 0.3)),
    "breakdown": (("build", 0.7), ("groove", 0.3)),
}
_DRUM_SECTIONS = ("groove", "build", "drop")


@dataclass(frozen=True)
class Style:
    """A music style: tempo range, meter, rhythm patterns and timbre ranges.

    Patterns are strings of 16th-note steps (16 a bar in 4/4, 12 in 3/4): '.' rest,
    'x' accent, 'o' normal, 'g' ghost. Bass strings use 'R' root, 'F' fifth, 'O' octave,
    'T' third, '-' hold, '.' rest. Each instrument lists variants (A for grooves, B for drops).
    """
    name: str
    code: str
    bpm: tuple[float, float]
    meter: int
    swing: tuple[float, float]            # 0.5 = straight 16ths, 0.66 = triplet feel
    drift_prob: float
    kick: tuple[str, ...]
    snare: tuple[str, ...]
    hat: tuple[str, ...]
    bass: tuple[str, ...]
    clap: tuple[str, ...] = ()
    ohat: tuple[str, ...] = ()
    perc: tuple[str, ...] = ()             # clave / cowbell / shaker line
    perc_kind: str = "shaker"
    chords: str = "pad"                    # "pad" (sustained), or a stab pattern string
    progressions: tuple[tuple[tuple[int, str], ...], ...] = ()
    kick_pitch: tuple[float, float] = (48.0, 58.0)   # Hz, end of the pitch sweep
    kick_decay: tuple[float, float] = (0.18, 0.3)
    bass_wave: str = "saw"
    bass_cutoff: float = 600.0
    lead_prob: float = 0.5
    lead_wave: str = "square"


_MINOR = (((0, "m"), (8, ""), (3, ""), (10, "")), ((0, "m"), (5, "m"), (7, "m"), (0, "m")),
          ((0, "m"), (10, ""), (8, ""), (7, "")))
_MAJOR = (((0, ""), (7, ""), (9, "m"), (5, "")), ((0, ""), (5, ""), (7, ""), (5, "")),
          ((9, "m"), (5, ""), (0, ""), (7, "")))

STYLE_SPECS: dict[str, Style] = {s.name: s for s in (
    Style("house", "HS", (118, 130), 4, (0.5, 0.5), 0.2,
          kick=("x...x...x...x...",), snare=("................",), clap=("....x.......x...",),
          hat=("..x...x...x...x.", "g.x.g.x.g.x.g.xg"), ohat=("", "..o...o...o...o."),
          bass=("..R-..R-..R-..O-", "R.R-..R-F.R-..O-"), chords="...x..x....x..x.",
          progressions=_MINOR, kick_pitch=(48, 56), kick_decay=(0.22, 0.32), bass_wave="saw",
          lead_prob=0.4),
    Style("hiphop", "HH", (84, 98), 4, (0.56, 0.64), 0.3,
          kick=("x......x..x.....", "x.....x...xx...."), snare=("....x.......x...",),
          hat=("x.x.x.x.x.x.x.x.", "x.xgx.x.x.xgx.xg"),
          bass=("R-----..R---F-..", "R-----.RR---..O-"), chords="pad",
          progressions=_MINOR, kick_pitch=(42, 50), kick_decay=(0.35, 0.55), bass_wave="sine",
          bass_cutoff=400.0, lead_prob=0.5, lead_wave="sine"),
    Style("breakbeat", "BB", (130, 158), 4, (0.5, 0.54), 0.2,
          kick=("x.x.......xx....", "x.x.......x..x.."), snare=("....x..g.g..x..g", "....x..g.x..x..."),
          hat=("x.x.x.x.x.x.x.x.",), ohat=("", "......o.......o."),
          bass=("R-.R..F-R-..O-..", "R--.R-..F--.R-.."), chords="pad",
          progressions=_MINOR, kick_pitch=(50, 60), kick_decay=(0.15, 0.22), bass_wave="square",
          bass_cutoff=500.0, lead_prob=0.6),
    Style("pop", "PP", (100, 124), 4, (0.5, 0.52), 0.25,
          kick=("x.......x.x.....", "x...x...x...x..."), snare=("....x.......x...",),
          clap=("....x.......x...",), hat=("x.x.x.x.x.x.x.x.",),
          bass=("R-..R-..R-..F-..", "R-R-R-R-F-F-O-F-"), chords="x-------x-------",
          progressions=_MAJOR, kick_pitch=(50, 58), kick_decay=(0.2, 0.28), bass_wave="saw",
          bass_cutoff=700.0, lead_prob=0.7),
    Style("latin", "LT", (92, 106), 4, (0.5, 0.53), 0.3,
          kick=("x...x...x...x...",), snare=("...x..x....x..x.",),
          hat=("..x...x...x...x.",), perc=("x..x..x...x.x...", "x..x...x..x.x..."),
          perc_kind="clave", bass=("R--F..R-..F-R-..", "R..F..R.R..F..O."), chords="..x..x....x..x..",
          progressions=_MINOR, kick_pitch=(46, 54), kick_decay=(0.2, 0.3), bass_wave="sine",
          bass_cutoff=500.0, lead_prob=0.5),
    Style("funk", "FK", (96, 114), 4, (0.55, 0.62), 0.35,
          kick=("x.x....x..x.....", "x..x...x..x..x.."), snare=("....x..g.g..x..g",),
          hat=("xgxgxgxgxgxgxgxg",), ohat=("", "..............o."), perc=("xgogxgogxgogxgog",),
          perc_kind="shaker", bass=("R..RO.R..F.RT.R.", "R.RO..R.F.F..OR."), chords="..x...x.g.x...x.",
          progressions=_MINOR, kick_pitch=(48, 56), kick_decay=(0.18, 0.26), bass_wave="square",
          bass_cutoff=900.0, lead_prob=0.4),
    Style("waltz", "WZ", (84, 108), 3, (0.5, 0.5), 0.4,
          kick=("x...........",), snare=("....o...o...",), hat=("x...x...x...",),
          bass=("R-----......", "R-------F---"), chords="....x...x...",
          progressions=(((0, ""), (5, ""), (7, ""), (0, "")), ((0, "m"), (5, "m"), (7, ""), (0, "m"))),
          kick_pitch=(50, 58), kick_decay=(0.25, 0.35), bass_wave="sine", bass_cutoff=400.0,
          lead_prob=0.8, lead_wave="sine"),
)}

STYLES: tuple[str, ...] = tuple(STYLE_SPECS)


# ----------------------------------------------------------------------------- the plan

@dataclass
class Section:
    name: str
    start_bar: int
    bars: int
    energy: float


@dataclass
class TrackPlan:
    """Ground truth of one track. Times in seconds; beats extend one bar past the end."""
    style: Style
    seconds: float
    bpm: float
    meter: int
    swing: float
    drift: float                # relative amplitude of the tempo drift (0 = steady)
    beat_times: np.ndarray      # (B,) every beat, the first at `offset`, past the end
    phrase_bars: int
    sections: list[Section]
    key_root: int               # MIDI note of the tonic (bass octave)
    progression: tuple[tuple[int, str], ...]
    lead: bool
    timbre: dict = field(default_factory=dict)

    @property
    def n_bars(self) -> int:
        return sum(s.bars for s in self.sections)

    def beats_in_track(self) -> np.ndarray:
        b = self.beat_times
        return b[b < self.seconds]

    def downbeats_in_track(self) -> np.ndarray:
        d = self.beat_times[::self.meter]
        return d[d < self.seconds]

    def bar_section(self, bar: int) -> Section:
        for s in self.sections:
            if s.start_bar <= bar < s.start_bar + s.bars:
                return s
        return self.sections[-1]

    def bar_energy(self, bar: int) -> float:
        """Section energy; builds ramp up across their bars."""
        s = self.bar_section(bar)
        if s.name == "build":
            return 0.5 + 0.45 * (bar - s.start_bar + 1) / s.bars
        return s.energy

    def step_time(self, bar: int, step: int) -> float:
        """Time of 16th-note `step` of `bar`, with swing on the off-16ths."""
        beat = bar * self.meter + step // STEPS_PER_BEAT
        frac = (step % STEPS_PER_BEAT) / STEPS_PER_BEAT
        if step % 2 == 1:
            frac += (self.swing - 0.5) * 0.5
        t0, t1 = self.beat_times[beat], self.beat_times[beat + 1]
        return float(t0 + frac * (t1 - t0))

    def section_times(self) -> list[dict]:
        out = []
        for s in self.sections:
            start = self.beat_times[s.start_bar * self.meter]
            end = self.beat_times[(s.start_bar + s.bars) * self.meter]
            if start >= self.seconds:
                break
            out.append({"name": s.name, "start": round(float(start), 6),
                        "end": round(float(min(end, self.seconds)), 6),
                        "start_bar": s.start_bar, "bars": s.bars, "energy": s.energy})
        return out


def _choice(rng: np.random.Generator, options) -> object:
    names, probs = zip(*options)
    return names[int(rng.choice(len(names), p=np.asarray(probs) / sum(probs)))]


def _given_grid(beats, seconds: float, meter: int) -> tuple[np.ndarray, np.ndarray]:
    """A caller's beat times (s), checked and extended at their last beat period so the
    grid covers the track and two bars past it; returns (beat times, inter-beat intervals)."""
    b = np.asarray(beats, dtype=np.float64).reshape(-1)
    if len(b) < 2 or not np.isfinite(b).all() or b[0] < 0 or np.any(np.diff(b) <= 0):
        raise MidgetError("beat times must be at least two increasing, finite, non-negative seconds")
    last = b[-1] - b[-2]
    more = max(0, int(np.ceil((seconds - b[-1]) / last))) + 2 * meter + 2
    b = np.concatenate([b, b[-1] + last * np.arange(1, more + 1)])
    return b, np.diff(b)


def plan_track(style: Style, seconds: float, rng: np.random.Generator, beats=None) -> TrackPlan:
    """Tempo, beat grid, song form and harmony of one track.

    `beats` (seconds, increasing) replaces the planned beat grid with a given one, e.g.
    a dance's own tempo map: the track is then played on those beats (extended at the
    last beat period past the end), its `bpm` is the median tempo and `drift` is 0.
    The random draws are the same either way.
    """
    bpm = float(rng.uniform(*style.bpm))
    swing = float(rng.uniform(*style.swing))
    drift = float(rng.uniform(0.01, 0.03)) if rng.random() < style.drift_prob else 0.0
    offset = float(rng.uniform(0.05, 0.45))
    period = 60.0 / bpm
    n_beats = int(np.ceil((seconds - offset) / (period * (1 - 0.04)))) + 2 * style.meter + 2
    k = np.arange(n_beats)
    phase = rng.uniform(0, 2 * np.pi)
    cycle = rng.uniform(16, 48)  # beats per drift cycle
    ibi = period * (1.0 + drift * np.sin(2 * np.pi * k / cycle + phase))
    beat_times = offset + np.concatenate([[0.0], np.cumsum(ibi[:-1])])
    if beats is not None:
        beat_times, ibi = _given_grid(beats, seconds, style.meter)
        inside = ibi[beat_times[:-1] < seconds]
        bpm, drift = 60.0 / float(np.median(inside if len(inside) else ibi)), 0.0

    bars_needed = int(np.ceil(np.searchsorted(beat_times, seconds) / style.meter)) + 1
    phrase_bars = 8 if (bars_needed >= 24 and rng.random() < 0.5) else 4
    sections, bar = [], 0
    name = _choice(rng, (("intro", 0.35), ("groove", 0.3), ("build", 0.1), ("drop", 0.15), ("breakdown", 0.1)))
    while bar < bars_needed:
        bars = phrase_bars if name != "build" else min(phrase_bars, 4)
        sections.append(Section(name, bar, bars, SECTION_ENERGY[name]))
        bar += bars
        name = _choice(rng, _NEXT_SECTION[name])
    total_beats = bar * style.meter + 1
    if len(beat_times) < total_beats + 1:  # extend the grid to cover the last phrase
        extra = np.arange(1, total_beats + 2 - len(beat_times))
        beat_times = np.concatenate([beat_times, beat_times[-1] + extra * ibi[-1]])
    timbre = {
        "kick_pitch": float(rng.uniform(*style.kick_pitch)),
        "kick_decay": float(rng.uniform(*style.kick_decay)),
        "snare_tone": float(rng.uniform(170, 230)),
        "snare_decay": float(rng.uniform(0.1, 0.2)),
        "hat_cutoff": float(rng.uniform(6000, 9000)),
        "tom_base": float(rng.uniform(90, 130)),
        "pad_cutoff": float(rng.uniform(900, 2200)),
        "detune": float(rng.uniform(0.002, 0.008)),
    }
    return TrackPlan(style=style, seconds=float(seconds), bpm=bpm, meter=style.meter, swing=swing,
                     drift=drift, beat_times=beat_times, phrase_bars=phrase_bars, sections=sections,
                     key_root=int(rng.integers(33, 45)),
                     progression=style.progressions[int(rng.integers(len(style.progressions)))],
                     lead=bool(rng.random() < style.lead_prob), timbre=timbre)


# ----------------------------------------------------------------------------- sounds

@lru_cache(maxsize=64)
def _sos(kind: str, f1: float, f2: float = 0.0, order: int = 2) -> np.ndarray:
    wn = (f1, f2) if kind == "bandpass" else f1
    return butter(order, wn, btype=kind, fs=SR, output="sos")


def _filt(x: np.ndarray, kind: str, f1: float, f2: float = 0.0, order: int = 2) -> np.ndarray:
    return sosfilt(_sos(kind, round(f1, 1), round(f2, 1), order), x)


def _filt_bus(x: np.ndarray, kind: str, f1: float) -> np.ndarray:
    """`_filt` of a whole bus from its first sound on: a filter at rest stays at rest
    through the silence before it, so that stretch is left at zero."""
    start = int(np.argmax(x != 0))
    out = np.zeros_like(x)
    if x[start] != 0:
        out[start:] = _filt(x[start:], kind, f1)
    return out


_TIME = np.arange(8 * SR) / SR


def _t(seconds: float) -> np.ndarray:
    n = int(seconds * SR)
    return _TIME[:n] if n <= len(_TIME) else np.arange(n) / SR



def midi_hz(note) -> np.ndarray:
    return 440.0 * 2.0 ** ((np.asarray(note, dtype=np.float64) - 69) / 12)


def kick_sound(pitch: float, decay: float, rng) -> np.ndarray:
    t = _t(decay * 2.5)
    freq = pitch + (pitch * 3.2) * np.exp(-t / 0.025)
    body = np.sin(2 * np.pi * np.cumsum(freq) / SR) * np.exp(-t / decay)
    click = _filt(rng.standard_normal(len(t)), "highpass", 2000) * np.exp(-t / 0.002) * 0.3
    return body + click


def tom_sound(pitch: float, rng) -> np.ndarray:
    t = _t(0.45)
    freq = pitch * (1 + 0.6 * np.exp(-t / 0.04))
    return np.sin(2 * np.pi * np.cumsum(freq) / SR) * np.exp(-t / 0.16)


def snare_sound(tone: float, decay: float, rng) -> np.ndarray:
    t = _t(decay * 3)
    body = np.sin(2 * np.pi * tone * t) * np.exp(-t / 0.05) * 0.6
    noise = _filt(rng.standard_normal(len(t)), "highpass", 1500) * np.exp(-t / decay)
    return body + noise * 0.8


def clap_sound(rng) -> np.ndarray:
    t = _t(0.3)
    env = sum(np.exp(-np.clip(t - d, 0, None) / 0.004) * (t >= d) for d in (0.0, 0.009, 0.018))
    env = env * 0.6 + np.exp(-t / 0.08) * (t >= 0.018)
    return _filt(rng.standard_normal(len(t)), "bandpass", 900, 3200) * env * 1.6


def hat_sound(cutoff: float, decay: float, rng) -> np.ndarray:
    t = _t(decay * 4)
    return _filt(rng.standard_normal(len(t)), "highpass", cutoff) * np.exp(-t / decay)


def clave_sound(rng) -> np.ndarray:
    t = _t(0.12)
    return np.sin(2 * np.pi * 2500 * t) * np.exp(-t / 0.018)


def shaker_sound(rng) -> np.ndarray:
    t = _t(0.08)
    env = np.minimum(t / 0.008, 1.0) * np.exp(-t / 0.025)
    return _filt(rng.standard_normal(len(t)), "bandpass", 4000, 9000) * env


@lru_cache(maxsize=256)
def tone(freq: float, dur: float, wave: str, attack: float = 0.005, decay: float | None = None,
         release: float = 0.02, detune: float = 0.0) -> np.ndarray:
    """One synth note: oscillator(s) with an attack/decay/release envelope.

    Read-only and cached: songs repeat the same notes bar after bar.
    """
    t = _t(dur + release)
    out = np.zeros_like(t)
    for d in ((0.0,) if detune == 0 else (-detune, detune)):
        ph = freq * (1 + d) * t
        ph = ph - np.floor(ph)               # the phase's fraction (exact, and cheaper than %)
        if wave == "sine":
            out += np.sin(2 * np.pi * ph)
        elif wave == "square":
            out += np.where(ph < 0.5, 1.0, -1.0)
        else:  # saw
            out += 2.0 * ph - 1.0
    env = np.minimum(t / max(attack, 1e-4), 1.0)
    if decay is not None:
        env = env * np.exp(-t / decay)
    env = env * np.clip((dur + release - t) / release, 0.0, 1.0)
    out = out * env / (1 if detune == 0 else 2)
    out.setflags(write=False)
    return out


def _vel(ch: str) -> float:
    return {"x": 1.0, "o": 0.65, "g": 0.3}.get(ch, 0.0)


# ----------------------------------------------------------------------------- rendering

class _Mixer:
    def __init__(self, n: int):
        self.n = n
        self.buses: dict[str, np.ndarray] = {}

    def add(self, bus: str, sound: np.ndarray, t: float, gain: float = 1.0):
        i = int(round(t * SR))
        if i >= self.n or i < 0:
            return
        buf = self.buses.get(bus)
        if buf is None:
            buf = self.buses[bus] = np.zeros(self.n)
        m = min(len(sound), self.n - i)
        buf[i:i + m] += gain * sound[:m]


def _pattern(variants: tuple[str, ...], section: str) -> str:
    if not variants:
        return ""
    return variants[1] if (section == "drop" and len(variants) > 1) else variants[0]


def _chord(plan: TrackPlan, bar: int) -> tuple[int, list[int]]:
    off, quality = plan.progression[bar % len(plan.progression)]
    root = plan.key_root + off
    third = 3 if quality == "m" else 4
    return root, [0, third, 7]


def _render_drums(plan: TrackPlan, mix: _Mixer, snd: dict, rng) -> list[float]:
    """Drum hits bar by bar; returns the kick times."""
    st, steps, kicks = plan.style, plan.meter * STEPS_PER_BEAT, []
    for bar in range(plan.n_bars):
        sec = plan.bar_section(bar)
        if sec.name == "breakdown":
            continue
        last_in_phrase = (bar - sec.start_bar) % plan.phrase_bars == plan.phrase_bars - 1
        fill_from = steps - (8 if rng.random() < 0.4 else 4) if (last_in_phrase and sec.name != "intro") else steps
        lines = {"kick": _pattern(st.kick, sec.name), "snare": _pattern(st.snare, sec.name),
                 "clap": _pattern(st.clap, sec.name), "hat": _pattern(st.hat, sec.name),
                 "ohat": _pattern(st.ohat, sec.name), "perc": _pattern(st.perc, sec.name)}
        if sec.name == "intro":  # sparse: hats, and the kick on the beats only
            lines = {"kick": "".join("x" if i % 4 == 0 and lines["kick"][i] != "." else "."
                                     for i in range(steps)), "hat": lines["hat"]}
        if sec.name == "build":  # four on the floor and a snare roll that tightens
            into = (bar - sec.start_bar) / max(sec.bars, 1)
            every = 4 if into < 0.5 else (2 if into < 0.75 else 1)
            lines["kick"] = "".join("x" if i % 4 == 0 else "." for i in range(steps))
            lines["snare"] = "".join("o" if i % every == 0 else "." for i in range(steps))
            lines["clap"] = ""
            fill_from = steps
        for name, pat in lines.items():
            for i, ch in enumerate(pat[:fill_from]):
                v = _vel(ch)
                if v == 0:
                    continue
                t = plan.step_time(bar, i)
                if name == "kick":
                    kicks.append(t)
                mix.add("drums", snd[name], t, v * (0.6 + 0.4 * sec.energy) if name != "kick" else 1.3 * v)
        for i in range(fill_from, steps):  # fill: toms walking down, snare on the last steps
            t = plan.step_time(bar, i)
            j = i - fill_from
            if (steps - i) <= 2:
                mix.add("drums", snd["snare"], t, 0.9)
            else:
                mix.add("drums", snd["toms"][min(j // 2, 2)], t, 0.9 if j % 2 == 0 else 0.6)
        if bar > 0 and (bar - sec.start_bar) % plan.phrase_bars == 0:  # crash on the phrase's one
            mix.add("drums", snd["crash"], plan.step_time(bar, 0), 0.5)
    return kicks


def _render_bass(plan: TrackPlan, mix: _Mixer):
    st, steps = plan.style, plan.meter * STEPS_PER_BEAT
    for bar in range(plan.n_bars):
        sec = plan.bar_section(bar)
        if sec.name in ("intro",):
            continue
        pat = _pattern(st.bass, sec.name)
        if sec.name == "breakdown":  # one long root note per bar
            pat = "R" + "-" * (steps - 2) + "."
        root, tones = _chord(plan, bar)
        for i, ch in enumerate(pat):
            if ch not in "RFOT":
                continue
            hold = 1
            while i + hold < len(pat) and pat[i + hold] == "-":
                hold += 1
            note = root + {"R": 0, "F": 7, "O": 12, "T": tones[1]}[ch]
            t0 = plan.step_time(bar, i)
            t1 = plan.step_time(bar, i + hold) if i + hold < steps else plan.step_time(bar + 1, 0)
            x = tone(float(midi_hz(note)), max(t1 - t0 - 0.01, 0.03), st.bass_wave, attack=0.004,
                     decay=0.35 if st.bass_wave != "sine" else 0.6)
            mix.add("bass", x, t0, 0.8 if sec.name != "breakdown" else 0.5)


def _pad_voices(plan: TrackPlan, bars: list[int], n: int) -> np.ndarray:
    """Sustained chords on `bars`: three detuned-saw voices with a gliding per-bar pitch.

    Oscillator phases are integrated only over the sounding samples: silent samples add
    nothing to a running phase, so the result is the same as integrating everywhere.
    """
    fade = int(0.15 * SR)
    spans, pitches = [], []
    for bar in bars:
        root, tones = _chord(plan, bar)
        i0 = int(round(plan.step_time(bar, 0) * SR))
        i1 = min(int(round(plan.step_time(bar + 1, 0) * SR)), n)
        if i0 >= n:
            break
        if i1 > i0:
            spans.append((i0, i1))
            pitches.append(midi_hz([root + 24 + x for x in tones]))
    out = np.zeros(n)
    if not spans:
        return out
    lengths = [i1 - i0 for i0, i1 in spans]
    f = np.repeat(np.stack(pitches, 1), lengths, axis=1)    # (3, S) the sounding samples' pitches
    voices = np.zeros(f.shape[1])
    ph, whole = np.empty_like(f), np.empty_like(f)         # reused in place
    d = plan.timbre["detune"]
    for det in (1 - d, 1 + d):
        np.multiply(f, det, out=ph)
        np.cumsum(ph, axis=1, out=ph)
        ph /= SR
        np.floor(ph, out=whole)
        ph -= whole
        ph *= 2.0
        ph -= 1.0                                           # saw in [-1, 1)
        three = ph[0] + ph[1]
        three += ph[2]
        voices += three
    k = 0
    for (i0, i1), m in zip(spans, lengths):
        u = np.arange(m)
        ramp = np.minimum(u / fade, 1.0) * np.minimum((m - u) / fade, 1.0)
        out[i0:i1] = voices[k:k + m] * ramp * 0.5
        k += m
    return out


def _render_chords(plan: TrackPlan, mix: _Mixer):
    st, steps = plan.style, plan.meter * STEPS_PER_BEAT
    pad_bars = []
    for bar in range(plan.n_bars):
        sec = plan.bar_section(bar)
        if st.chords == "pad" or sec.name in ("breakdown", "intro"):
            pad_bars.append(bar)
            continue
        root, tones = _chord(plan, bar)
        notes = [root + 24 + x for x in tones]
        t0, t1 = plan.step_time(bar, 0), plan.step_time(bar + 1, 0)
        for i, ch in enumerate(st.chords):
            v = _vel(ch)
            if ch == "-" or v == 0:
                continue
            hold = 1
            while i + hold < len(st.chords) and st.chords[i + hold] == "-":
                hold += 1
            dur = min(hold * (t1 - t0) / steps, 0.5)
            x = sum(tone(float(midi_hz(nt)), dur, "saw", attack=0.003, decay=0.12 + 0.1 * hold)
                    for nt in notes)
            mix.add("stab", x, plan.step_time(bar, i), 0.3 * v)
    if pad_bars:
        mix.add("pad", _pad_voices(plan, pad_bars, mix.n), 0.0, 0.22)


def _render_lead(plan: TrackPlan, mix: _Mixer, rng):
    if not plan.lead:
        return
    steps = plan.meter * STEPS_PER_BEAT
    scale = np.array([0, 3, 5, 7, 10, 12, 15])
    motif_len = plan.meter * 2  # eighth notes over one bar
    motif = rng.integers(0, len(scale), size=(2, motif_len))
    rests = rng.random((2, motif_len)) < 0.35
    for bar in range(plan.n_bars):
        sec = plan.bar_section(bar)
        if sec.name not in ("drop", "breakdown"):
            continue
        m = bar % 2
        for e in range(motif_len):
            if rests[m, e]:
                continue
            i = e * 2
            t0, t1 = plan.step_time(bar, i), plan.step_time(bar, i + 2) if i + 2 < steps else plan.step_time(bar + 1, 0)
            note = plan.key_root + 36 + scale[motif[m, e]]
            x = tone(float(midi_hz(note)), (t1 - t0) * 0.8, plan.style.lead_wave, attack=0.01, decay=0.3)
            mix.add("lead", x, t0, 0.18 if sec.name == "drop" else 0.12)


def _render_riser(plan: TrackPlan, mix: _Mixer, rng):
    for s in plan.sections:
        if s.name != "build":
            continue
        t0 = plan.beat_times[s.start_bar * plan.meter]
        t1 = plan.beat_times[(s.start_bar + s.bars) * plan.meter]
        t = _t(t1 - t0)
        noise = _filt(rng.standard_normal(len(t)), "highpass", 3000)
        mix.add("fx", noise * (t / t[-1]) ** 2, t0, 0.25)


def _sidechain(kicks: list[float], n: int, depth: float = 0.8, tau: float = 0.07) -> np.ndarray:
    """Gain (n,) that ducks the bass and chords under each kick, as dance mixes do."""
    pump = np.zeros(n)
    shape = np.exp(-_t(5 * tau) / tau)
    for k in kicks:
        i = int(round(k * SR))
        m = min(len(shape), n - i)
        if m > 0:
            pump[i:i + m] = np.maximum(pump[i:i + m], shape[:m])
    return 1.0 - depth * pump


def render_track(plan: TrackPlan, rng: np.random.Generator) -> tuple[np.ndarray, list[float]]:
    """Audio (N,) float32 in [-1, 1] at SR for `plan.seconds`, and the kick times."""
    n = int(round(plan.seconds * SR))
    tb = plan.timbre
    snd = {
        "kick": kick_sound(tb["kick_pitch"], tb["kick_decay"], rng),
        "snare": snare_sound(tb["snare_tone"], tb["snare_decay"], rng),
        "clap": clap_sound(rng),
        "hat": hat_sound(tb["hat_cutoff"], 0.035, rng) * 0.35,
        "ohat": hat_sound(tb["hat_cutoff"] * 0.8, 0.22, rng) * 0.3,
        "crash": hat_sound(4000, 0.8, rng) * 0.5,
        "perc": (clave_sound(rng) * 0.35 if plan.style.perc_kind == "clave" else shaker_sound(rng) * 0.25),
        "toms": [tom_sound(tb["tom_base"] * r, rng) for r in (2.0, 1.5, 1.1)],
    }
    mix = _Mixer(n)
    kicks = _render_drums(plan, mix, snd, rng)
    _render_bass(plan, mix)
    _render_chords(plan, mix)
    _render_lead(plan, mix, rng)
    _render_riser(plan, mix, rng)
    buses = mix.buses
    duck = _sidechain(kicks, n)
    for b in ("bass", "pad", "stab"):
        if b in buses:
            buses[b] = buses[b] * duck
    cutoffs = {"bass": plan.style.bass_cutoff, "pad": tb["pad_cutoff"], "stab": tb["pad_cutoff"],
               "lead": 3500.0}
    for b, fc in cutoffs.items():
        if b in buses:
            buses[b] = _filt_bus(buses[b], "lowpass", fc)
    gains = {"drums": 1.0, "bass": 0.7, "pad": 0.6, "stab": 0.7, "lead": 0.6, "fx": 0.5}
    out = np.zeros(n)
    for name, buf in sorted(buses.items()):
        out += gains[name] * buf
    out = np.tanh(out * 0.9)
    peak = float(np.max(np.abs(out))) or 1.0
    out = out * (0.89 / peak)
    kicks = [k for k in kicks if k < plan.seconds]
    return out.astype(np.float32), kicks
