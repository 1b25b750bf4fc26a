"""The movement primitives, authored on the beat grid.

A primitive writes keys (in beats) into a `Stage`: the key tracks of one dancer plus its
current stance (centre on the floor, facing). Lower-body primitives own the pelvis, the
feet and the facing; upper-body primitives own the spine, head, collars and arms; the
composer pairs one of each per bar, as a choreographer combines footwork with arm work.
Every primitive starts and ends in the dancer's stance, keys only on beats and
half-beats (quarter beats at double speed), and lands its hits (step landings, punch
extensions, claps, jump landings) on the beat. Parameters: `amp` (size), `side`
(+1 leads with the left, -1 mirrored), `speed` (cycles per beat: 0.5, 1 or 2).

All lengths are metres, angles radians; +x is the dancer's left at facing 0, +z forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from midget.data.synth.body import pelvis_vector, upper_vector
from midget.data.synth.keys import Keys


@dataclass
class Dancer:
    """A dancer's personal style: the same song gives each dancer a different dance."""
    index: int
    amp: float = 1.0          # overall size of movements
    arm_amp: float = 1.0      # arm work relative to footwork
    stance: float = 0.27      # distance between the ankles (m)
    height: float = 0.945     # wanted pelvis height standing (m); lowered to reach the feet
    snap: float = 1.2         # ease exponent: > 1 hits harder into each key
    fluid: float = 0.1        # linear share of the ease (keeps a little motion at keys)
    down_on_beat: bool = True  # bounce down (True) or up (False) on the beat
    turnout: float = 0.15     # feet yaw outwards (rad)
    lead: int = 1             # preferred lead side
    prefs: dict = field(default_factory=dict)  # move name -> preference multiplier


@dataclass
class Params:
    amp: float = 1.0
    side: int = 1
    speed: float = 1.0
    variant: int = 0
    turn: float = 0.0                      # total yaw of a turn (rad)
    direction: tuple = (0.0, 1.0)          # world travel direction of a walk


def left_of(theta: float) -> np.ndarray:
    return np.array([np.cos(theta), -np.sin(theta)])


def forward_of(theta: float) -> np.ndarray:
    return np.array([np.sin(theta), np.cos(theta)])


class Stage:
    """Key tracks of one dancer being choreographed, and its current stance."""

    def __init__(self, dancer: Dancer, center=(0.0, 0.0), facing: float = 0.0):
        self.d = dancer
        self.center = np.asarray(center, dtype=np.float64)
        self.theta = float(facing)
        self.carry = dict(l_elbow=0.35 + 0.25 * dancer.arm_amp, r_elbow=0.35 + 0.25 * dancer.arm_amp)
        self.facing = Keys([facing])
        self.pelvis = Keys(pelvis_vector())
        self.upper = Keys(upper_vector(**self.carry))
        self.feet = {s: Keys(self.stance_key(s), all_rest=True) for s in ("L", "R")}
        self.box_phase = 0

    # -- stance and keys
    def stance_pos(self, side: str, center=None, theta=None, width=None) -> np.ndarray:
        c = self.center if center is None else np.asarray(center)
        th = self.theta if theta is None else theta
        w = self.d.stance if width is None else width
        return c + left_of(th) * (w / 2 if side == "L" else -w / 2)

    def foot_yaw(self, side: str, theta=None, extra: float = 0.0) -> float:
        th = self.theta if theta is None else theta
        return th + (self.d.turnout + extra) * (1 if side == "L" else -1)

    def stance_key(self, side: str, center=None, theta=None, width=None, pitch=0.0, extra_yaw=0.0):
        x, z = self.stance_pos(side, center, theta, width)
        return [x, z, 0.0, self.foot_yaw(side, theta, extra_yaw), pitch]

    def step(self, side: str, t0: float, t1: float, key, lift: float = 0.05, snap: float = 1.0):
        track = self.feet[side]
        track.hold(t0)
        track.key(t1, key, bump=[0, 0, lift, 0, 0], snap=snap)

    def pel(self, t: float, snap: float = 1.0, **values):
        self.pelvis.key(t, pelvis_vector(**values), snap=snap)

    def up(self, t: float, snap: float = 1.0, **values):
        self.upper.key(t, upper_vector(**{**self.carry, **values}), snap=snap * self.d.snap)

    def face(self, t: float, theta: float):
        self.facing.hold(t)
        self.facing.key(t, [theta])


def _weight(side: str, amount: float) -> float:
    """Pelvis weight (1 = over the left foot) leaning `amount` (0..1) towards `side`."""
    return 0.5 + 0.5 * amount * (1 if side == "L" else -1)


def _lead(p: Params) -> tuple[str, str]:
    return ("L", "R") if p.side > 0 else ("R", "L")


def _arm(side: str, **v) -> dict:
    """Arm values for one side: keys elev, plane, twist, elbow, wrist."""
    return {f"{side}_{k}": x for k, x in v.items()}


def _sides(p: Params) -> tuple[str, str]:
    return ("l", "r") if p.side > 0 else ("r", "l")


# ----------------------------------------------------------------------------- lower body

def bounce(st: Stage, t0: float, n: int, p: Params):
    """Groove bounce: knees give on every beat (or every half-beat), weight rocking."""
    d = 0.035 * p.amp
    step = 0.5 / p.speed
    down, up = (-d, 0.35 * d) if st.d.down_on_beat else (0.35 * d, -d)
    for k in range(int(round(n / step))):
        on = k % 2 == 0
        sway = 0.1 * p.amp * (1 if (k // 2) % 2 == 0 else -1) * p.side if on else 0.0
        st.pel(t0 + k * step, bounce=down if on else up, weight=0.5 + sway,
               pitch=0.05 + (0.04 * p.amp if on else 0))


def step_touch(st: Stage, t0: float, n: int, p: Params):
    """Step out with the lead foot, touch the other beside it; then the other way."""
    lead, trail = _lead(p)
    c, th = st.center, st.theta
    out = st.d.stance / 2 + 0.12 * p.amp
    lv = left_of(th) * p.side
    d = 0.03 * p.amp
    for k in range(n):
        b = t0 + k
        phase = k % 4 if n % 4 == 0 else k % 3
        if k == n - 1:  # return to stance
            st.step(lead, b, b + 1, st.stance_key(lead), lift=0.04)
            st.step(trail, b, b + 1, st.stance_key(trail), lift=0.03)
            st.pel(b, bounce=-d, weight=0.5)
            st.pel(b + 0.5, bounce=0.3 * d, weight=0.5)
            continue
        if phase == 0:
            x, z = c + lv * out
            st.step(lead, b, b + 1, [x, z, 0, st.foot_yaw(lead), 0], lift=0.06 * p.amp)
            w = _weight(lead, 0.7)
        elif phase == 1:
            x, z = c + lv * (out - 0.17)
            st.step(trail, b, b + 1, [x, z, 0, st.foot_yaw(trail), 0.35], lift=0.04)
            w = _weight(lead, 0.8)
        elif phase == 2:
            x, z = c - lv * out
            st.step(trail, b, b + 1, [x, z, 0, st.foot_yaw(trail), 0], lift=0.06 * p.amp)
            w = _weight(trail, 0.7)
        else:
            x, z = c - lv * (out - 0.17)
            st.step(lead, b, b + 1, [x, z, 0, st.foot_yaw(lead), 0.35], lift=0.04)
            w = _weight(trail, 0.8)
        st.pel(b, bounce=-d, roll=0.05 * p.amp * (w - 0.5))
        st.pel(b + 0.5, bounce=0.3 * d)


def side_step(st: Stage, t0: float, n: int, p: Params):
    """Step-close travelling sideways towards the lead side."""
    lead, trail = _lead(p)
    stride = 0.28 * p.amp
    lv = left_of(st.theta) * p.side
    for k in range(0, n - 1, 2):
        b = t0 + k
        c = st.center + lv * stride
        st.step(lead, b, b + 1, st.stance_key(lead, center=c), lift=0.05 * p.amp)
        st.step(trail, b + 1, b + 2, st.stance_key(trail, center=c), lift=0.05 * p.amp)
        for j in range(2):
            st.pel(b + j, bounce=-0.03 * p.amp)
            st.pel(b + j + 0.5, bounce=0.0)
        st.center = c
    if n % 2:
        b = t0 + n - 1
        st.pel(b, bounce=-0.03 * p.amp, weight=0.5)
        st.pel(b + 0.5, bounce=0.0, weight=0.5)


def kick_ball_change(st: Stage, t0: float, n: int, p: Params):
    """Kick (extended on the beat), ball on the "and", change on the next beat.

    Counted "& 1 & 2": the foot rises on the off-beat before the count, so each cycle of
    two beats is bounce, kick, ball, change.
    """
    lead, trail = _lead(p)
    fv = forward_of(st.theta)
    for k in range(0, n - 1, 2):
        b = t0 + k
        home = st.stance_pos(lead)
        kx, kz = home + fv * 0.22 * p.amp
        bx, bz = home - fv * 0.06
        st.step(lead, b + 0.5, b + 1, [kx, kz, 0.16 * p.amp, st.foot_yaw(lead), 0.6], lift=0.0)
        st.step(lead, b + 1, b + 1.5, [bx, bz, 0.0, st.foot_yaw(lead), 0.4], lift=0.0)
        st.step(trail, b + 1.5, b + 2, st.stance_key(trail), lift=0.05)
        st.step(lead, b + 1.5, b + 2, st.stance_key(lead), lift=0.03)
        st.pel(b, bounce=-0.04 * p.amp, weight=0.5, pitch=0.06)
        st.pel(b + 0.5, bounce=0.0, weight=_weight(trail, 0.3), pitch=0.03)
        st.pel(b + 1, bounce=-0.01, weight=_weight(trail, 0.5), pitch=-0.04 * p.amp)
        st.pel(b + 1.5, bounce=-0.03, weight=_weight(lead, 0.3), pitch=0.04)
    if n % 2:
        b = t0 + n - 1
        st.pel(b, bounce=-0.03 * p.amp, weight=0.5)
        st.pel(b + 0.5, bounce=0.0, weight=0.5)


def grapevine(st: Stage, t0: float, n: int, p: Params):
    """Side, cross behind, side, close: travels two strides towards the lead side."""
    lead, trail = _lead(p)
    stride = 0.26 * p.amp
    lv, fv = left_of(st.theta) * p.side, forward_of(st.theta)
    for k in range(0, n - 3, 4):
        b = t0 + k
        c1 = st.center + lv * stride
        c2 = c1 + lv * stride
        bx, bz = c1 + lv * (st.d.stance / 2 + 0.04) - fv * 0.2
        st.step(lead, b, b + 1, st.stance_key(lead, center=c1), lift=0.05)
        st.step(trail, b + 1, b + 2, [bx, bz, 0, st.foot_yaw(trail, extra=-0.2), 0.2], lift=0.05)
        st.step(lead, b + 2, b + 3, st.stance_key(lead, center=c2), lift=0.05)
        st.step(trail, b + 3, b + 4, st.stance_key(trail, center=c2), lift=0.05)
        for j, (w, tw) in enumerate(((_weight(lead, 0.5), 0.0), (_weight(trail, 0.3), -0.15 * p.side),
                                     (_weight(lead, 0.5), 0.0), (0.5, 0.0))):
            st.pel(b + j, bounce=-0.03 * p.amp, weight=0.5 + 0.5 * (w - 0.5), twist=0.5 * tw)
            st.pel(b + j + 0.5, bounce=0.0, weight=w, twist=tw)
        st.center = c2
    rest = n % 4
    for k in range(n - rest, n):
        st.pel(t0 + k, bounce=-0.03 * p.amp, weight=0.5)
        st.pel(t0 + k + 0.5, bounce=0.0, weight=0.5)


def hip_sway(st: Stage, t0: float, n: int, p: Params):
    """Hips sway side to side, one side per beat, weight following."""
    a = p.amp
    for k in range(n):
        sgn = p.side * (1 if k % 2 == 0 else -1)
        st.pel(t0 + k, sway=0.055 * a * sgn, roll=-0.1 * a * sgn, weight=0.5 + 0.3 * sgn,
               twist=0.05 * a * sgn, bounce=-0.02 * a)
        st.pel(t0 + k + 0.5, bounce=-0.005)


def turn(st: Stage, t0: float, n: int, p: Params):
    """Turn on the spot by p.turn radians with small alternating steps, one per half-beat."""
    first, second = ("L", "R") if p.turn > 0 else ("R", "L")
    th0 = st.theta
    st.face(t0, th0)
    for k in range(n):
        b = t0 + k
        th = th0 + p.turn * (k + 1) / n
        st.step(first, b, b + 0.5, st.stance_key(first, theta=th), lift=0.05)
        st.step(second, b + 0.5, b + 1, st.stance_key(second, theta=th), lift=0.05)
        st.facing.key(b + 1, [th])
        st.pel(b, bounce=-0.025, weight=0.5)
        st.pel(b + 0.5, bounce=0.0, weight=_weight(first, 0.4))
    st.theta = th0 + p.turn


def jump(st: Stage, t0: float, n: int, p: Params):
    """Twisting jumps on every beat: crouch on the beat, apex on the off-beat, land on the next.

    Hips and feet twist to alternate sides in the air and the last jump lands square, in
    stance, on the next bar's downbeat. Variant 1 alternates wide and closed landings.
    """
    st.pel(t0, bounce=-0.08 * p.amp, pitch=0.15)
    for k in range(n):
        b = t0 + k
        wide = p.variant == 1 and k % 2 == 0 and k < n - 1
        width = st.d.stance + (0.25 if wide else 0.0)
        tw = 0.2 * p.amp * p.side * (1 if k % 2 == 0 else -1) if k < n - 1 else 0.0
        st.pel(b + 0.5, bounce=0.1 * p.amp, pitch=0.03, twist=0.5 * tw)
        for s in ("L", "R"):
            key = st.stance_key(s, width=width)
            key[3] += tw
            st.step(s, b, b + 1, key, lift=0.1 * p.amp)
        st.pel(b + 1, bounce=-0.08 * p.amp, pitch=0.15, twist=tw)


def squat_drop(st: Stage, t0: float, n: int, p: Params):
    """Drop into a wide squat on the beat, bounce in it, rise on the last beat."""
    depth = min(0.2 + 0.08 * p.amp, 0.3)
    wide = st.d.stance + 0.2
    for s in ("L", "R"):
        st.step(s, t0, t0 + 0.5, st.stance_key(s, width=wide, extra_yaw=0.3), lift=0.04)
    st.pel(t0, bounce=0.0)
    st.pel(t0 + 0.5, bounce=-depth, pitch=0.25, snap=1.8)
    for k in range(1, n - 1):
        st.pel(t0 + k, bounce=-0.85 * depth, pitch=0.2)
        st.pel(t0 + k + 0.5, bounce=-depth, pitch=0.25)
    b = t0 + n - 1
    st.pel(b, bounce=-0.75 * depth, pitch=0.2)
    for s in ("L", "R"):
        st.step(s, b, b + 0.5, st.stance_key(s), lift=0.04)
    st.pel(b + 0.5, bounce=0.0, pitch=0.05)


def march(st: Stage, t0: float, n: int, p: Params):
    """Walk on the beat along p.direction (world), closing the feet on the last beat."""
    d = np.asarray(p.direction, dtype=np.float64)
    stride = 0.22 * p.amp
    lead, trail = _lead(p)
    c0 = st.center
    for k in range(n - 1):
        foot = lead if k % 2 == 0 else trail
        st.step(foot, t0 + k, t0 + k + 1, st.stance_key(foot, center=c0 + d * stride * (k + 1)), lift=0.07)
        st.pel(t0 + k, bounce=-0.025 * p.amp, weight=_weight(foot, 0.2))
        st.pel(t0 + k + 0.5, bounce=0.005, weight=_weight(foot, 0.5))
    c1 = c0 + d * stride * (n - 1)
    last = trail if (n - 1) % 2 == 1 else lead
    other = lead if last == trail else trail
    b = t0 + n - 1
    st.step(last, b, b + 1, st.stance_key(last, center=c1), lift=0.05)
    st.step(other, b, b + 1, st.stance_key(other, center=c1), lift=0.03)
    st.pel(b, bounce=-0.025 * p.amp, weight=0.5)
    st.pel(b + 0.5, bounce=0.0, weight=0.5)
    st.center = c1


def box_step(st: Stage, t0: float, n: int, p: Params):
    """Waltz box: forward, side, close, back, side, close; down on one, rise on two-three."""
    lead, trail = _lead(p)
    s = 0.26 * p.amp
    fv, sv = forward_of(st.theta), -left_of(st.theta) * p.side
    a = st.center
    corners = {"A": a, "B": a + fv * s, "C": a + fv * s + sv * s, "D": a + sv * s}
    plan = (("lead", "B"), ("trail", "C"), ("lead", "C"), ("trail", "D"), ("lead", "A"), ("trail", "A"))
    for k in range(n):
        who, corner = plan[st.box_phase % 6]
        foot = lead if who == "lead" else trail
        b = t0 + k
        st.step(foot, b, b + 1, st.stance_key(foot, center=corners[corner]), lift=0.03)
        count = st.box_phase % 3       # waltz rise and fall: down on one, up through two-three
        st.pel(b, bounce=(-0.04 * p.amp, 0.01, 0.015)[count])
        st.pel(b + 0.5, bounce=(-0.015, 0.015, -0.015)[count])
        st.box_phase += 1
    if st.box_phase % 6 == 3:  # ended half way: close to stance on the front corner
        st.center = corners["C"]


def freeze(st: Stage, t0: float, n: int, p: Params):
    """Hit a low pose on the accent, pulse in it beat by beat, release on the last beat."""
    a = p.amp
    hold = dict(pitch=0.12, roll=0.07 * p.side)
    st.pel(t0, bounce=-0.07 * a, snap=2.2, **hold)
    for k in range(1, n - 1):
        st.pel(t0 + k, bounce=(-0.1 if k % 2 else -0.07) * a, **hold)
    st.pel(t0 + n - 1, bounce=-0.05 * a, pitch=0.1)
    st.pel(t0 + n - 0.5, bounce=0.0, pitch=0.05)


# ----------------------------------------------------------------------------- upper body

def groove_arms(st: Stage, t0: float, n: int, p: Params):
    """Relaxed arms swinging against each other, head nodding on the beat."""
    a = p.amp
    for k in range(n):
        sgn = 1 if k % 2 == 0 else -1
        st.up(t0 + k, l_plane=0.3 + 0.3 * a * sgn, r_plane=0.3 - 0.3 * a * sgn, l_elev=0.35, r_elev=0.35,
              l_elbow=1.0, r_elbow=1.0, head_pitch=0.12 * a, spine_pitch=0.08)
        st.up(t0 + k + 0.5, l_plane=0.3, r_plane=0.3, l_elev=0.3, r_elev=0.3,
              l_elbow=0.8, r_elbow=0.8, head_pitch=0.0, spine_pitch=0.04)


def arm_pump(st: Stage, t0: float, n: int, p: Params):
    """Fist pumped up on the beat (one arm, or both for variant 1), goal post between."""
    a, step = p.amp, 0.5 / p.speed
    one, other = _sides(p)
    arms = (one, other) if p.variant == 1 else (one,)
    for k in range(int(round(n / step))):
        up = k % 2 == 0
        v = {"head_pitch": 0.1 * a if up else -0.05}
        for s in arms:
            v.update(_arm(s, elev=2.55 * min(a, 1.05) if up else 1.45, plane=0.4, twist=-1.3,
                          elbow=0.2 if up else 1.8))
        if p.variant != 1:
            v.update(_arm(other, elev=0.45, plane=0.6, twist=-0.4, elbow=1.4))
        st.up(t0 + k * step, snap=1.2 if up else 1.0, **v)


def arm_wave(st: Stage, t0: float, n: int, p: Params):
    """A wave running through both arms held out to the sides (two beats a cycle)."""
    a = p.amp
    for k in range(2 * n):
        ph = np.pi * k / 2
        v = {"spine_roll": 0.08 * a * np.sin(ph) * p.side}
        for s, off in (("l", 0.0), ("r", np.pi)):
            v.update(_arm(s, elev=1.45 + 0.35 * a * np.sin(ph + off), plane=0.2, twist=-0.3,
                          elbow=0.5 + 0.4 * a * np.sin(ph + off - np.pi / 2) ** 2,
                          wrist=0.4 * a * np.sin(ph + off - np.pi)))
        st.up(t0 + 0.5 * k, **v)


def punch(st: Stage, t0: float, n: int, p: Params):
    """Alternating forward punches extending on the beat, torso turning into each."""
    a, step = p.amp, 1.0 / p.speed
    first, second = _sides(p)
    chamber = dict(elev=0.55, plane=1.1, twist=-1.4, elbow=2.1)
    guard = dict(elev=0.8, plane=1.2, twist=-1.2, elbow=1.7)
    for k in range(int(round(n / step))):
        t = t0 + k * step
        hit, back = (first, second) if k % 2 == 0 else (second, first)
        yaw = -0.3 * a * (1 if hit == "l" else -1)
        st.up(t, snap=1.5, spine_yaw=yaw, **_arm(hit, elev=1.5, plane=1.45, twist=0.0, elbow=0.08),
              **_arm(back, **chamber))
        st.up(t + step / 2, spine_yaw=0.0, **_arm(hit, **guard), **_arm(back, **guard))


def clap(st: Stage, t0: float, n: int, p: Params):
    """Claps in front of the chest on every beat, or on the off-beats of the bar (speed 0.5)."""
    a = p.amp
    shut = dict(elev=1.25, plane=1.4, twist=-0.6, elbow=1.15)
    wide = dict(elev=0.9 * a, plane=0.5, twist=-0.3, elbow=0.7)
    for k in range(n):
        together = p.speed >= 1 or k % 2 == 1
        v = shut if together else dict(elev=1.0 * a, plane=0.15, twist=-0.2, elbow=0.45)
        st.up(t0 + k, snap=1.4, head_pitch=0.08 * a if together else 0.0, **_arm("l", **v), **_arm("r", **v))
        if p.speed >= 1:
            st.up(t0 + k + 0.5, **_arm("l", **wide), **_arm("r", **wide))


def body_roll(st: Stage, t0: float, n: int, p: Params):
    """A wave rolling up the spine over two beats, arms loose."""
    a = p.amp
    shapes = ((0.35, -0.25, 0.0, 0.0), (0.1, 0.0, 0.3, 0.2), (-0.25, 0.1, 0.15, -0.1), (-0.1, 0.0, -0.05, 0.0))
    for k in range(2 * n):
        chest, neck, spine, head = (a * x for x in shapes[k % 4])
        sw = 0.15 * a * np.sin(np.pi * k / 2)
        st.up(t0 + 0.5 * k, chest_pitch=chest, neck_pitch=neck, spine_pitch=spine, head_pitch=head,
              l_elbow=1.0, r_elbow=1.0, l_plane=0.4 + sw, r_plane=0.4 + sw, l_elev=0.35, r_elev=0.35)


def shimmy(st: Stage, t0: float, n: int, p: Params):
    """Shoulders alternating forward and back every half-beat (quarter at speed 2), leaning in."""
    a, step = p.amp, 0.5 / p.speed
    for k in range(int(round(n / step))):
        sgn = p.side * (1 if k % 2 == 0 else -1)
        st.up(t0 + k * step, spine_pitch=0.22, spine_yaw=0.12 * a * sgn, l_collar_fwd=0.18 * a * sgn,
              r_collar_fwd=-0.18 * a * sgn, head_pitch=-0.1,
              **_arm("l", elev=0.7, plane=0.4 + 0.15 * sgn, twist=-0.5, elbow=1.1),
              **_arm("r", elev=0.7, plane=0.4 - 0.15 * sgn, twist=-0.5, elbow=1.1))


def arms_up(st: Stage, t0: float, n: int, p: Params):
    """Both arms overhead, swaying with the torso from side to side on the beat."""
    a = p.amp
    for k in range(n):
        sgn = p.side * (1 if k % 2 == 0 else -1)
        st.up(t0 + k, spine_roll=0.12 * a * sgn, head_roll=0.08 * sgn, head_pitch=-0.1,
              **_arm("l", elev=2.6 + 0.15 * sgn, plane=0.3, twist=-1.0, elbow=0.3, wrist=0.3 * sgn),
              **_arm("r", elev=2.6 - 0.15 * sgn, plane=0.3, twist=-1.0, elbow=0.3, wrist=-0.3 * sgn))
        st.up(t0 + k + 0.5, spine_roll=0.04 * a * sgn, head_pitch=-0.05,
              **_arm("l", elev=2.5, plane=0.3, twist=-1.0, elbow=0.4),
              **_arm("r", elev=2.5, plane=0.3, twist=-1.0, elbow=0.4))


def waltz_frame(st: Stage, t0: float, n: int, p: Params):
    """A partnering frame held high, the torso swaying on the strong beat, head turned."""
    hi, lo = _sides(p)
    for k in range(n):
        strong = k % 3 == 0
        sway = (0.07 if strong else 0.02) * p.amp * p.side * (1 if (k // 3) % 2 == 0 else -1)
        st.up(t0 + k, spine_roll=sway, head_yaw=0.35 * p.side, head_pitch=-0.05 if strong else 0.0,
              **_arm(hi, elev=1.5, plane=0.5, twist=-1.4, elbow=1.6),
              **_arm(lo, elev=1.1, plane=1.2, twist=-0.3, elbow=1.3))


HIT_POSES = (
    lambda s, o: dict(head_yaw=0.3 * (1 if s == "l" else -1), **_arm(s, elev=2.4, plane=0.3, twist=0.0, elbow=0.05),
                      **_arm(o, elev=0.6, plane=-0.2, twist=-1.0, elbow=1.8)),
    lambda s, o: dict(**_arm(s, elev=1.2, plane=1.75, twist=-0.4, elbow=1.6),
                      **_arm(o, elev=1.3, plane=1.7, twist=-0.4, elbow=1.5), head_pitch=0.15),
    lambda s, o: dict(head_pitch=-0.1, **_arm(s, elev=1.65, plane=0.1, twist=0.0, elbow=0.1),
                      **_arm(o, elev=1.65, plane=0.1, twist=0.0, elbow=0.1)),
    lambda s, o: dict(spine_pitch=0.25, head_pitch=0.3, **_arm(s, elev=0.7, plane=0.0, elbow=0.0),
                      **_arm(o, elev=0.7, plane=0.0, elbow=0.0)),
)


def hit_pose(st: Stage, t0: float, n: int, p: Params):
    """Snap into a sharp pose on the accent, pulse chest and head beat by beat, release."""
    s, o = _sides(p)
    pose = HIT_POSES[p.variant % len(HIT_POSES)](s, o)
    pulse = {**pose, "chest_pitch": pose.get("chest_pitch", 0.0) + 0.15,
             "head_pitch": pose.get("head_pitch", 0.0) + 0.15}
    st.up(t0, snap=1.6, **pose)
    for k in range(1, n - 1):
        st.up(t0 + k, **(pulse if k % 2 else pose))
    st.up(t0 + n - 1, l_elbow=0.9, r_elbow=0.9, l_elev=0.4, r_elev=0.4)
    st.up(t0 + n - 0.5)


@dataclass(frozen=True)
class Move:
    name: str
    part: str                      # "lower" or "upper"
    fn: object
    energy: tuple[float, float]    # section energies the move suits
    travels: bool = False
    speeds: tuple[float, ...] = (1.0,)
    variants: int = 1


MOVES: dict[str, Move] = {m.name: m for m in (
    Move("bounce", "lower", bounce, (0.0, 1.0)),
    Move("step_touch", "lower", step_touch, (0.2, 1.0)),
    Move("side_step", "lower", side_step, (0.3, 1.0), travels=True),
    Move("kick_ball_change", "lower", kick_ball_change, (0.55, 1.0)),
    Move("grapevine", "lower", grapevine, (0.4, 1.0), travels=True),
    Move("hip_sway", "lower", hip_sway, (0.0, 0.8)),
    Move("turn", "lower", turn, (0.3, 1.0)),
    Move("jump", "lower", jump, (0.75, 1.0), variants=2),
    Move("squat_drop", "lower", squat_drop, (0.6, 1.0)),
    Move("march", "lower", march, (0.2, 0.9), travels=True),
    Move("box_step", "lower", box_step, (0.0, 1.0)),
    Move("freeze", "lower", freeze, (0.0, 1.0)),
    Move("groove_arms", "upper", groove_arms, (0.0, 1.0)),
    Move("arm_pump", "upper", arm_pump, (0.6, 1.0), speeds=(1.0, 2.0), variants=2),
    Move("arm_wave", "upper", arm_wave, (0.0, 0.8)),
    Move("punch", "upper", punch, (0.6, 1.0), speeds=(1.0, 2.0)),
    Move("clap", "upper", clap, (0.3, 1.0), speeds=(1.0, 0.5)),
    Move("body_roll", "upper", body_roll, (0.2, 0.9)),
    Move("shimmy", "upper", shimmy, (0.4, 1.0)),
    Move("arms_up", "upper", arms_up, (0.7, 1.0)),
    Move("waltz_frame", "upper", waltz_frame, (0.0, 1.0)),
    Move("hit_pose", "upper", hit_pose, (0.0, 1.0), variants=len(HIT_POSES)),
)}
