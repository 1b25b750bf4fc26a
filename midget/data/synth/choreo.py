"""The choreographer: composes primitives over a track's bars and renders SMPL motion.

Per unit of two bars the composer picks a footwork primitive and an arm primitive from
the style's vocabulary, weighted by the dancer's preferences and filtered by the
section's energy (calm in breakdowns, big on drops); the second bar repeats the first
mirrored, the way choreography is built in counts of eight. Movements grow with the
section's energy, and drops favour the big moves (jumps, travelling steps, pumping and
punching arms). A drop may open with a short accent: a freeze hit on the downbeat,
released within two beats into jumps. Phrase ends may turn or jump into the next
phrase. Travelling moves are steered to keep the dancer within a 3 m x 3 m floor, and
turns bring the dancer back towards the front.

`dance` returns SMPL local axis-angle poses (T, 72) and root translation (T, 3) at 60 fps.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from midget.data.synth import body
from midget.data.synth.moves import MOVES, Dancer, Params, Stage, forward_of, left_of
from midget.data.synth.music import TrackPlan

FPS = 60
FLOOR_HALF = 1.5          # the floor is [-1.5, 1.5] m on x and z
CENTER_LIMIT = 1.0        # the stance centre stays within this (pelvis offsets add < 0.3 m)

VOCABULARY: dict[str, tuple[dict, dict]] = {
    "house": ({"bounce": 3, "step_touch": 2, "side_step": 2, "kick_ball_change": 2, "grapevine": 1.5,
               "turn": 1, "jump": 1.5, "march": 1, "hip_sway": 0.5},
              {"groove_arms": 2, "arm_pump": 2.5, "clap": 1.5, "shimmy": 1, "punch": 1, "arms_up": 1.5,
               "arm_wave": 0.5, "body_roll": 0.5}),
    "hiphop": ({"bounce": 4, "step_touch": 1.5, "squat_drop": 2, "hip_sway": 1, "kick_ball_change": 1,
                "turn": 0.7, "march": 1, "side_step": 1, "jump": 1},
               {"groove_arms": 2, "punch": 2, "body_roll": 2, "shimmy": 1.2, "arm_wave": 1.2, "arm_pump": 1}),
    "breakbeat": ({"bounce": 2, "kick_ball_change": 2.5, "jump": 2, "squat_drop": 2, "turn": 1.5,
                   "side_step": 1, "march": 1, "hip_sway": 0.5},
                  {"punch": 2.5, "arm_pump": 1.5, "groove_arms": 1.5, "shimmy": 1, "arms_up": 1,
                   "body_roll": 0.7, "arm_wave": 0.4}),
    "pop": ({"step_touch": 3, "grapevine": 2, "side_step": 1.5, "bounce": 2, "jump": 1, "turn": 1.2,
             "march": 1.2, "hip_sway": 1},
            {"clap": 2.5, "arm_wave": 1.5, "groove_arms": 2, "arms_up": 1.5, "arm_pump": 1, "punch": 0.7}),
    "latin": ({"hip_sway": 3, "step_touch": 2.5, "side_step": 1.5, "turn": 1.5, "bounce": 1.5, "march": 1,
               "grapevine": 1, "jump": 0.7},
              {"shimmy": 2.5, "groove_arms": 2, "arm_wave": 1.5, "clap": 1.2, "body_roll": 1, "arms_up": 0.7}),
    "funk": ({"bounce": 2.5, "kick_ball_change": 2, "side_step": 1.5, "step_touch": 1.5, "grapevine": 1,
              "squat_drop": 1, "turn": 1, "hip_sway": 0.5, "jump": 1.2},
             {"shimmy": 2, "punch": 1.5, "body_roll": 1.5, "groove_arms": 2, "clap": 1.5, "arm_pump": 1,
              "arm_wave": 0.4}),
    "waltz": ({"box_step": 4, "hip_sway": 1.5, "turn": 2, "step_touch": 1.5, "march": 0.7},
              {"waltz_frame": 3, "arm_wave": 2, "groove_arms": 1}),
}
# Section moods: in drops the big moves are favoured and the calm ones set aside, in
# breakdowns the other way round (weights multiply the style's vocabulary), so drops are
# the most energetic sections and breakdowns the calmest.
DROP_WEIGHT = {"jump": 4.0, "turn": 1.5, "grapevine": 2.0, "side_step": 1.8, "kick_ball_change": 1.5,
               "squat_drop": 1.2, "step_touch": 0.8, "bounce": 0.3, "hip_sway": 0.3,
               "punch": 2.5, "arm_pump": 2.5, "clap": 2.0, "arms_up": 1.5, "shimmy": 0.8,
               "arm_wave": 0.5, "body_roll": 0.4, "groove_arms": 0.3}
BREAKDOWN_WEIGHT = {"march": 0.3, "step_touch": 0.6, "bounce": 1.5, "hip_sway": 1.5, "box_step": 1.2,
                    "body_roll": 1.5, "arm_wave": 1.3, "groove_arms": 1.2, "waltz_frame": 1.2}
SECTION_WEIGHT = {"drop": DROP_WEIGHT, "breakdown": BREAKDOWN_WEIGHT}
ACCENT_PROB = 0.6          # share of drops that open with the freeze hit
ACCENT_BEATS = 2           # the hit lands on the downbeat and is released by the third beat
# Arm work that goes with footwork which moves the whole body.
COMPATIBLE_UPPER = {
    "turn": ("groove_arms", "arms_up", "arm_wave", "waltz_frame", "shimmy"),
    "jump": ("arm_pump", "arms_up", "groove_arms", "punch", "clap"),
    "squat_drop": ("punch", "groove_arms", "body_roll", "shimmy", "clap"),
}


def make_dancer(index: int, seed: int) -> Dancer:
    """Dancer `index` of a corpus: its personal style, drawn from (seed, index)."""
    rng = np.random.default_rng([seed, 0x5EED, index])
    names = sorted(MOVES)
    prefs = dict(zip(names, np.exp(rng.normal(0.0, 0.6, len(names)))))
    return Dancer(index=index, amp=float(rng.uniform(0.75, 1.2)), arm_amp=float(rng.uniform(0.7, 1.3)),
                  stance=float(rng.uniform(0.22, 0.32)), height=float(rng.uniform(0.94, 0.95)),
                  snap=float(rng.uniform(1.0, 1.4)), fluid=float(rng.uniform(0.0, 0.2)),
                  down_on_beat=bool(rng.random() < 0.7), turnout=float(rng.uniform(0.08, 0.25)),
                  lead=1 if rng.random() < 0.6 else -1, prefs=prefs)


ARM_VIGOUR = 1.2          # `vigorous`: the arms grow this much faster than the footwork


def vigorous(dancer: Dancer, vigour: float) -> Dancer:
    """The dancer with a person's energy (docs/synthetic-data.md, "Vigour"): every move's size
    (knee bends, weight shifts, steps, travel, lifts) times `vigour`, the arm work times
    1 + ARM_VIGOUR (vigour - 1) on top. vigour 1 is the dancer itself (the default corpus)."""
    if vigour == 1.0:
        return dancer
    return replace(dancer, amp=dancer.amp * vigour, arm_amp=dancer.arm_amp * (1.0 + ARM_VIGOUR * (vigour - 1.0)))


def _pick(rng, weights: dict[str, float]) -> str:
    names = sorted(k for k, w in weights.items() if w > 0)
    w = np.array([weights[k] for k in names])
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _fits(name: str, energy: float) -> bool:
    lo, hi = MOVES[name].energy
    return lo - 1e-9 <= energy <= hi + 1e-9


def _choose(rng, vocab: dict, dancer: Dancer, energy: float, allowed=None, section: str = "") -> str:
    mood = SECTION_WEIGHT.get(section, {})
    weights = {k: w * dancer.prefs.get(k, 1.0) * mood.get(k, 1.0)
               for k, w in vocab.items() if _fits(k, energy) and (allowed is None or k in allowed)}
    if not weights:
        weights = {k: w for k, w in vocab.items() if allowed is None or k in allowed} or {"groove_arms": 1.0}
    return _pick(rng, weights)


def _turn_amount(rng, theta: float, n: int) -> float:
    """A turn that ends facing the front half; back to the front when facing sideways."""
    if abs(theta) > 0.3:
        return -theta + (2 * np.pi * np.sign(-theta) if (n >= 4 and rng.random() < 0.4) else 0.0)
    return float(rng.choice([2 * np.pi, -2 * np.pi, np.pi / 2, -np.pi / 2], p=[0.35, 0.35, 0.15, 0.15]))


def _inside(c: np.ndarray) -> bool:
    return bool(np.all(np.abs(c) <= CENTER_LIMIT))


def _travel(name: str, st: Stage, n: int, p: Params) -> np.ndarray:
    """Displacement of the stance centre a travelling move would make."""
    if name == "side_step":
        return left_of(st.theta) * p.side * 0.28 * p.amp * (n // 2)
    if name == "grapevine":
        return left_of(st.theta) * p.side * 0.52 * p.amp * (n // 4)
    if name == "march":
        return np.asarray(p.direction) * 0.22 * p.amp * (n - 1)
    return np.zeros(2)


def _march_direction(rng, st: Stage) -> tuple[float, float]:
    target = rng.uniform(-0.8, 0.8, 2) if _inside(st.center * 1.4) else -st.center
    d = target - st.center
    norm = np.linalg.norm(d)
    d = d / norm if norm > 1e-6 else forward_of(st.theta)
    return float(d[0]), float(d[1])


def _params(rng, name: str, st: Stage, n: int, side: int, energy: float, bpm: float) -> Params:
    m = MOVES[name]
    speeds = [s for s in m.speeds if not (s > 1 and bpm > 108)]
    p = Params(amp=st.d.amp * (0.25 + 1.1 * energy), side=side, speed=float(rng.choice(speeds)),
               variant=int(rng.integers(m.variants)))
    if m.part == "upper":
        p.amp *= st.d.arm_amp
    if name == "turn":
        p.turn = _turn_amount(rng, st.theta, n)
    if name == "march":
        p.direction = _march_direction(rng, st)
    if m.travels and not _inside(st.center + _travel(name, st, n, p)):
        p.side = -p.side
        if name == "march":
            p.direction = tuple(-np.asarray(p.direction))
    return p


def _lower_ok(name: str, st: Stage, n: int, p: Params) -> bool:
    return not MOVES[name].travels or _inside(st.center + _travel(name, st, n, p))


def _accent(st: Stage, plan: TrackPlan, rng, bar: int, side: int, energy: float) -> dict:
    """A drop's first bar: freeze hit and hit pose on the downbeat, released within
    ACCENT_BEATS, then jumps (bounces in styles without jumps) to the end of the bar."""
    lower_vocab, upper_vocab = VOCABULARY[plan.style.name]
    t0, rest = bar * plan.meter, plan.meter - ACCENT_BEATS
    for name in ("freeze", "hit_pose"):
        MOVES[name].fn(st, t0, ACCENT_BEATS, _params(rng, name, st, ACCENT_BEATS, side, energy, plan.bpm))
    lower = "jump" if "jump" in lower_vocab else "bounce"
    upper = _choose(rng, upper_vocab, st.d, energy, COMPATIBLE_UPPER.get(lower), "drop")
    for name in (lower, upper):
        MOVES[name].fn(st, t0 + ACCENT_BEATS, rest, _params(rng, name, st, rest, side, energy, plan.bpm))
    return {"lower": "freeze", "upper": "hit_pose", "then": [lower, upper]}


def compose(plan: TrackPlan, dancer: Dancer, rng: np.random.Generator) -> tuple[Stage, list[dict]]:
    """Choreograph the whole plan; returns the stage (key tracks) and the move log per bar."""
    lower_vocab, upper_vocab = VOCABULARY[plan.style.name]
    st = Stage(dancer, center=rng.uniform(-0.4, 0.4, 2), facing=float(rng.uniform(-0.3, 0.3)))
    meter, log = plan.meter, []
    bar = 0
    while bar < plan.n_bars:
        sec = plan.bar_section(bar)
        pos = bar - sec.start_bar
        energy = plan.bar_energy(bar)
        side = dancer.lead if rng.random() < 0.65 else -dancer.lead
        if sec.name == "drop" and pos == 0 and rng.random() < ACCENT_PROB:
            move = _accent(st, plan, rng, bar, side, energy)
            log.append({"bar": bar, **move, "side": side, "section": sec.name, "energy": round(energy, 3)})
            bar += 1
            continue
        lower = _choose(rng, lower_vocab, dancer, energy, section=sec.name)
        if pos % plan.phrase_bars >= plan.phrase_bars - 2 and energy >= 0.4 and rng.random() < 0.3:
            can_jump = "jump" in lower_vocab and _fits("jump", energy)
            lower = "turn" if ("turn" in lower_vocab and rng.random() < 0.6) or not can_jump else "jump"
        upper = _choose(rng, upper_vocab, dancer, energy, COMPATIBLE_UPPER.get(lower), sec.name)
        bars = min(2, plan.n_bars - bar)
        per = 2 if (lower == "box_step" and bars == 2) else 1   # the box spans two 3/4 bars
        for rep in range(bars // per):
            t0 = (bar + rep * per) * meter
            n = meter * per
            s = side if rep % 2 == 0 else -side
            lname = lower
            lp = _params(rng, lname, st, n, s, energy, plan.bpm)
            if not _lower_ok(lname, st, n, lp):
                lname, lp = "bounce", _params(rng, "bounce", st, n, s, energy, plan.bpm)
            if lname == "turn" and rep == 1:
                lname, lp = "bounce", _params(rng, "bounce", st, n, s, energy, plan.bpm)
            up = _params(rng, upper, st, n, s, energy, plan.bpm)
            MOVES[lname].fn(st, t0, n, lp)
            MOVES[upper].fn(st, t0, n, up)
            log.append({"bar": bar + rep * per, "lower": lname, "upper": upper, "side": s,
                        "section": sec.name, "energy": round(energy, 3)})
        bar += bars
    return st, log


def beat_positions(beat_times: np.ndarray, n_frames: int, fps: int = FPS) -> np.ndarray:
    """Fractional beat index of every frame; linear before the first beat."""
    t = np.arange(n_frames) / fps
    b = np.interp(t, beat_times, np.arange(len(beat_times), dtype=np.float64))
    before = t < beat_times[0]
    b[before] = (t[before] - beat_times[0]) / (beat_times[1] - beat_times[0])
    return b


def dance(plan: TrackPlan, dancer: Dancer, rng: np.random.Generator, n_frames: int):
    """SMPL motion of `dancer` on `plan`: (poses (T, 72), root (T, 3) metres, move log)."""
    st, log = compose(plan, dancer, rng)
    beats = beat_positions(plan.beat_times, n_frames)
    fl = dancer.fluid
    facing = st.facing.evaluate(beats, fl)[:, 0]
    pelvis = st.pelvis.evaluate(beats, fl)
    feet = {s: st.feet[s].evaluate(beats, 0.0, gate=True) for s in ("L", "R")}
    feet = {s: np.concatenate([f[:, :2], np.maximum(f[:, 2:3], 0.0), f[:, 3:]], 1) for s, f in feet.items()}
    upper = st.upper.evaluate(beats, fl)
    poses, root = body.solve_pose(facing, pelvis, feet, upper, dancer.height)
    return poses, root, log
