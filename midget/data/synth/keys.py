"""Keyframed channels over musical time (beats), eased between keys.

Every channel of the dancer (pelvis, feet, facing, upper body) is a `Keys` track: values
at key times measured in beats, interpolated with an ease curve whose velocity is zero at
both ends of each segment. Keys on the beat are rest keys: every channel comes to rest on the
beat, which is what puts the kinematic beats of the dance on the music's beats. Keys off
the beat (half-beats) shape the path without stopping it, unless the motion turns there. A segment may carry a "bump" (e.g. a foot's lift) added as sin²(πu),
which is also at rest at both ends.
"""

from __future__ import annotations

import numpy as np


def ease(u: np.ndarray, snap: np.ndarray, fluid: float) -> np.ndarray:
    """Monotone, symmetric 0->1 ease with zero end velocity.

    snap = 1 is smoothstep (peak speed 1.5x the mean); larger snaps blend towards the
    sigmoid u³ / (u³ + (1-u)³) (peak 3x the mean): sharper hits, still at rest at the keys
    and symmetric about the segment's middle, so rest points stay on the beat grid.
    `fluid` mixes in a linear ramp, leaving a small velocity at the keys (less robotic).
    """
    smooth = u * u * (3.0 - 2.0 * u)
    sharp = u ** 3 / (u ** 3 + (1.0 - u) ** 3)
    a = np.clip((snap - 1.0) / 1.5, 0.0, 1.0)
    return (1.0 - fluid) * ((1.0 - a) * smooth + a * sharp) + fluid * u


class Keys:
    """A D-dimensional keyframe track. Keys must be added in non-decreasing time."""

    def __init__(self, initial, t0: float = -1.0, all_rest: bool = False):
        v = np.asarray(initial, dtype=np.float64).reshape(-1)
        self.all_rest = all_rest          # every key is a rest (feet: a landing never glides)
        self.dim = len(v)
        self.t: list[float] = [t0]
        self.v: list[np.ndarray] = [v]
        self.bump: list[np.ndarray] = [np.zeros(self.dim)]
        self.snap: list[float] = [1.0]

    @property
    def last(self) -> np.ndarray:
        return self.v[-1].copy()

    def key(self, t: float, value, bump=None, snap: float = 1.0):
        """Value at beat t; `bump` (D,) is added along the segment that ends here."""
        value = np.asarray(value, dtype=np.float64).reshape(self.dim)
        bump = np.zeros(self.dim) if bump is None else np.asarray(bump, dtype=np.float64).reshape(self.dim)
        if t < self.t[-1] - 1e-9:
            raise ValueError(f"key at {t} before the previous key at {self.t[-1]}")
        if t <= self.t[-1] + 1e-9:  # same time: the new key replaces the old one
            self.v[-1], self.snap[-1] = value, snap
            self.bump[-1] = self.bump[-1] + bump
            return
        self.t.append(float(t))
        self.v.append(value)
        self.bump.append(bump)
        self.snap.append(float(snap))

    def hold(self, t: float):
        """Stay at the last value until beat t."""
        if t > self.t[-1] + 1e-9:
            self.key(t, self.v[-1])

    def tangents(self, t: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Per-key velocities (K, D): zero at rest keys, the harmonic mean of the two
        neighbouring slopes at off-beat keys (zero where the motion turns), so paths
        through off-beat keys are smooth and never overshoot (Fritsch-Butland)."""
        m = np.zeros_like(v)
        if len(t) < 3 or self.all_rest:
            return m
        d = (v[1:] - v[:-1]) / (t[1:] - t[:-1])[:, None]       # (K-1, D) secant slopes
        a, b = d[:-1], d[1:]
        same = a * b > 0
        inner = np.where(same, 2 * a * b / np.where(same, a + b, 1.0), 0.0)
        rest = np.abs(t[1:-1] - np.round(t[1:-1])) < 1e-6       # keys on the beat rest
        m[1:-1] = np.where(rest[:, None], 0.0, inner)
        return m

    def evaluate(self, beats: np.ndarray, fluid: float = 0.0, gate: bool = False) -> np.ndarray:
        """Values (T, D) at the (fractional) beat positions `beats` (T,).

        Segments between two rest keys use the snap ease; a segment touching an off-beat
        key is a cubic Hermite with the `tangents` above. With `gate`, segments that carry
        a bump move their other values only in their middle half (a foot leaves the floor
        before it travels and lands before it stops).
        """
        t = np.asarray(self.t)
        v = np.stack(self.v)
        if len(t) == 1:
            return np.repeat(v, len(beats), axis=0)
        i = np.clip(np.searchsorted(t, beats, side="right") - 1, 0, len(t) - 2)
        h = t[i + 1] - t[i]
        u = np.clip((beats - t[i]) / h, 0.0, 1.0)
        snap = np.asarray(self.snap)[i + 1]
        bump = np.stack(self.bump)[i + 1]
        v0, v1 = v[i], v[i + 1]
        m = self.tangents(t, v)
        m0, m1 = m[i], m[i + 1]
        uu = u[:, None]
        hermite = ((2 * uu ** 3 - 3 * uu ** 2 + 1) * v0 + (uu ** 3 - 2 * uu ** 2 + uu) * h[:, None] * m0
                   + (3 * uu ** 2 - 2 * uu ** 3) * v1 + (uu ** 3 - uu ** 2) * h[:, None] * m1)
        s = ease(u, snap, 0.0)[:, None]
        if gate:
            stepping = np.abs(bump).sum(-1) > 0
            ug = np.clip((u - 0.25) / 0.5, 0.0, 1.0)
            s = np.where(stepping[:, None], ease(ug, snap, 0.0)[:, None], s)
        both_rest = (np.abs(m0).sum(-1) == 0) & (np.abs(m1).sum(-1) == 0)
        path = np.where(both_rest[:, None], v0 + (v1 - v0) * s, hermite)
        path = (1.0 - fluid) * path + fluid * (v0 + (v1 - v0) * uu)
        return path + bump * (np.sin(np.pi * u) ** 2)[:, None]
