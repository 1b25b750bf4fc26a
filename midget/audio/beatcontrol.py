"""The VJ's hand on the beat clock: tap tempo, nudge, halve / double, lock, reset, an external clock.

A `BeatControl` sits on a `MusicFrontend` (`frontend.control`) and rewrites, frame by frame,
what its beat tracker says (the `beat`, `beat_sin`, `beat_cos` and `tempo` columns), so every
consumer of the features follows the override: the music extractor, beat guidance's
`BeatClock`, the GPT's beat inputs, the HUD and the OSC sender. Commands come from any thread
(the window's keys, the OSC input) as (kind, frame, value), stamped with the stream frame the
user acted at; the frontend's consumer applies each when it computes that frame, so the result
depends only on the stamped commands, never on how the audio was blocked (streaming = offline
holds with overrides too). With no command the tracker's values pass through untouched.

Commands (`KINDS`):

- ``tap``: two or more taps, each less than `TAP_GAP_S` after the one before, set the period
  (the least-squares slope of tap times against their count) and the phase (a beat on the last
  tap, as fitted). A tracker that can be reseeded ("learned", "pll") restarts from that lock and
  follows the music from there; the grid cannot, so the tapped clock then runs on its own.
- ``nudge``: value seconds (negative: earlier); every beat moves by the sum of the nudges.
- ``scale``: value 2 (double) or 0.5 (halve) the tempo; the tracker is held within the octave
  it is in ("learned"), so it cannot leave the choice on its own.
- ``lock``: the tempo stays at the current one; the tracker follows the phase only. Again:
  unlocked (the tempo follows the tracker once more).
- ``reset``: back to the tracker as it is, every override dropped.
- ``bpm`` / ``beat``: an external clock (`midget live --clock-osc`): the tempo in BPM, and a beat
  at the stamped frame. The clock then runs on those alone until ``reset``.

Sources (`source`, what the HUD shows): "tracker", "tapped", "external", "locked".

The output clock. With an override the beats come from a flywheel (period `period`, next beat
`next`, continuous frames) anchored to a reference grid: the tracker's last beat and period
(tracker, tapped, locked), the taps (a grid tracker after taps), or the external beats. Every
frame the flywheel's next beat is moved onto the reference grid's nearest beat (plus the
nudge); a frame is flagged when the flywheel's next beat falls inside it.
"""

from __future__ import annotations

import math
import threading
from collections import deque

import numpy as np

from midget.errors import MidgetError

KINDS = ("tap", "nudge", "scale", "lock", "reset", "bpm", "beat")
SOURCES = ("tracker", "tapped", "external", "locked")
TAP_GAP_S = 2.0           # a tap longer than this after the previous one starts a new count
NUDGE_S = 0.01            # one nudge key press
# The VJ's buttons (the window's keys, the OSC input's addresses) -> (command kind, value)
BUTTONS = {"tap": ("tap", None), "earlier": ("nudge", -NUDGE_S), "later": ("nudge", NUDGE_S),
           "halve": ("scale", 0.5), "double": ("scale", 2.0), "lock": ("lock", None), "reset": ("reset", None)}
BPM_RANGE = (20.0, 400.0)  # external or tapped tempi outside this are refused


def fit_taps(frames) -> tuple[float, float]:
    """(period, last beat) of tap frames t_0 < ... < t_n-1, n >= 2: the least-squares line
    t_i = a + i P; the last beat is a + (n - 1) P."""
    t = np.asarray(frames, np.float64)
    i = np.arange(len(t), dtype=np.float64)
    period, a = np.polyfit(i, t, 1)
    return float(period), float(a + i[-1] * period)


class BeatControl:
    """VJ overrides of one stream's beat clock (see the module docstring)."""

    def __init__(self, fps: float = 60.0):
        self.fps = float(fps)
        self._queue: deque = deque()
        self._lock = threading.Lock()
        self.reset()

    # -------------------------------------------------------------- any thread

    def command(self, kind: str, frame: float, value: float | None = None) -> None:
        """Queue a command stamped with the stream frame it belongs to (fractional)."""
        if kind not in KINDS:
            raise MidgetError(f"beat clock: unknown command {kind!r}; known: {', '.join(KINDS)}")
        if kind == "scale" and value not in (0.5, 2.0):
            raise MidgetError(f"beat clock: scale must be 0.5 (halve) or 2 (double), got {value!r}")
        if kind == "bpm":
            if value is None or not math.isfinite(value) or not BPM_RANGE[0] <= value <= BPM_RANGE[1]:
                raise MidgetError(f"beat clock: bpm must be {BPM_RANGE[0]:g} to {BPM_RANGE[1]:g}, got {value!r}")
        if kind == "nudge" and (value is None or not math.isfinite(value) or abs(value) > 1.0):
            raise MidgetError(f"beat clock: nudge must be a number of seconds within +-1, got {value!r}")
        with self._lock:
            self._queue.append((float(frame), kind, None if value is None else float(value)))

    def status(self) -> str:
        """What the HUD shows: the source, and the halving / doubling and nudge in force."""
        words = [self.source]
        if self.scale != 1.0:
            words.append("x2" if self.scale > 1 else "x1/2")
        if self.offset:
            words.append(f"{self.offset / self.fps * 1000:+.0f} ms")
        return " ".join(words)

    def handover(self) -> list[tuple[float, str, float | None]]:
        """Commands (frame, kind, value), in this stream's frames, that rebuild the overrides in
        force on a fresh stream (another model's session takes over the show, app/live.py): an
        external clock as its BPM stamped on its last beat, a tapped one as two taps a period
        apart ending on its last beat (a tracker that can be reseeded restarts from them), then
        the halving / doubling, the nudge and a tempo lock (kept where the clock has a period of
        its own: tapped, external); commands still queued follow. Call it once the stream's
        consumer has stopped."""
        out = []
        base = self._unlocked if self.source == "locked" else self.source
        period, last = self._ref_period, self._ref_last
        if self.active and base in ("external", "tapped") and period > 0 and last is not None:
            if base == "external":
                out.append((last, "bpm", 60.0 * self.fps / period))
            elif period <= TAP_GAP_S * self.fps:
                out += [(last - period, "tap", None), (last, "tap", None)]
        at = out[-1][0] if out else float(self._last_out if self._last_out is not None else 0.0)
        if self.active:
            for _ in range(int(round(abs(math.log2(self.scale))))):
                out.append((at, "scale", 2.0 if self.scale > 1 else 0.5))
            nudge = self.offset / self.fps
            while abs(nudge) > 1e-12:
                step = max(-1.0, min(1.0, nudge))
                out.append((at, "nudge", step))
                nudge -= step
            if self._locked_period and base in ("external", "tapped"):
                out.append((at, "lock", None))
        with self._lock:
            out += [(f, kind, value) for f, kind, value in self._queue]
        return out

    # -------------------------------------------------------------- the consumer

    def reset(self) -> None:
        """Back to the tracker (the state of a fresh stream; queued commands stay)."""
        self.source = "tracker"
        self.scale = 1.0            # output tempo / reference tempo
        self.offset = 0.0           # frames every beat is moved by (nudges)
        self.active = False         # False: the tracker's values pass through
        self._taps: list[float] = []
        self._ref_last = None       # the reference grid: a beat (frames) ...
        self._ref_period = 0.0      # ... and its period
        self._own = False           # the reference is this control's own (taps on a grid, external)
        self._locked_period = 0.0
        self._unlocked = "tracker"  # the source to go back to when unlocked
        self._next = None           # the flywheel's next beat
        self._last_out = None
        self._parity = 0            # halving: which of the reference's beats are kept
        self._count = 0             # reference beats seen since the parity was set

    def frame(self, t: int, tracker, beat: bool, phase: float, bpm: float) -> tuple[bool, float, float]:
        """Frame `t`'s (beat, phase, bpm) after the overrides; `tracker` is the frontend's tracker
        object (reseeded when it can be), beat / phase / bpm what it said for this frame."""
        while True:
            with self._lock:
                if not self._queue or self._queue[0][0] >= t + 1:
                    break
                f, kind, value = self._queue.popleft()
            self._apply(t, f, kind, value, tracker, bpm)
        if not self.active:
            return beat, phase, bpm
        if not self._own:                                   # the tracker's grid is the reference
            if beat:
                self._ref_last = float(t)
                self._count += 1
            if bpm > 0:
                self._ref_period = 60.0 * self.fps / bpm
        return self._flywheel(t)

    # -------------------------------------------------------------- internals

    def _apply(self, t: int, f: float, kind: str, value, tracker, bpm: float) -> None:
        if kind == "reset":
            if hasattr(tracker, "release"):
                tracker.release()
            self.reset()
            return
        if kind == "tap":
            if self._taps and f - self._taps[-1] > TAP_GAP_S * self.fps:
                self._taps = []
            self._taps.append(f)
            if len(self._taps) >= 2:
                period, last = fit_taps(self._taps)
                if not BPM_RANGE[0] <= 60.0 * self.fps / period <= BPM_RANGE[1]:
                    return
                self._start("tapped", period, last, own=not hasattr(tracker, "reseed"))
                self.scale = 1.0
                if not self._own:
                    nxt = last + period
                    while nxt < t + 1:
                        nxt += period
                    tracker.reseed(period, nxt)
            return
        if kind == "bpm":
            period = 60.0 * self.fps / value
            last = self._ref_last if self._own and self.source == "external" and self._ref_last is not None else f
            self._start("external", period, last, own=True)
            self.scale = 1.0
            return
        if kind == "beat":
            if self.source != "external":
                period = self._ref_period or (60.0 * self.fps / bpm if bpm > 0 else 0.0)
                if not period > 0:
                    return                                 # a beat without any tempo yet
                self._start("external", period, f, own=True)
            else:
                self._ref_last = f
            self._next = None                             # a beat is a downbeat: the flywheel re-anchors
            return
        self.active = True
        if kind == "nudge":
            self.offset += value * self.fps
        elif kind == "scale":
            self.scale *= value
            if abs(self.scale - 1.0) < 1e-9:
                self.scale = 1.0
            self._parity, self._count = self._count % 2, 0
            if not self._own and hasattr(tracker, "hold") and self._ref_period > 0 and self.source == "tracker":
                tracker.hold(self._ref_period / math.sqrt(2), self._ref_period * math.sqrt(2))
        elif kind == "lock":
            period = self._ref_period or (60.0 * self.fps / bpm if bpm > 0 else 0.0)
            if self._locked_period:                        # unlock
                self._locked_period = 0.0
                self.source = self._unlocked
                if not self._own and hasattr(tracker, "release"):
                    tracker.release()
            elif period > 0:
                self._unlocked = self.source
                self._locked_period = period
                self.source = "locked"
                if not self._own and hasattr(tracker, "hold"):
                    tracker.hold(period - 0.5, period + 0.5)

    def _start(self, source: str, period: float, last: float, own: bool) -> None:
        self.active = True
        self.source = source
        self._own = own
        self._ref_period, self._ref_last = period, last
        self._locked_period = 0.0
        self._next = None
        self._count = 0

    def _flywheel(self, t: int) -> tuple[bool, float, float]:
        ref_p = self._ref_period
        if not ref_p > 0 or self._ref_last is None:
            return False, float("nan"), 0.0
        period = (self._locked_period or ref_p) / self.scale
        if self.scale < 1.0:                               # halving: every other reference beat
            anchor = self._ref_last - (ref_p if (self._count - self._parity) % 2 else 0.0)
        else:
            anchor = self._ref_last
        anchor += self.offset
        if self._next is None:                             # the first grid beat from the last frame on
            self._next = anchor + period * math.ceil((t - 1 - anchor) / period)
        else:                                              # onto the reference grid's nearest beat
            g = anchor + period * round((self._next - anchor) / period)
            if abs(g - self._next) < period / 2:
                self._next = g
        beat = False
        if t + 1 > self._next:
            if self._last_out is None or t - self._last_out >= 0.5 * period:
                beat = True
                self._last_out = t
            while self._next < t + 1:
                self._next += period
        if self._last_out is None:
            return beat, float("nan"), 60.0 * self.fps / period
        phase = ((t + 1 - self._last_out) / max(self._next - self._last_out, 1.0)) % 1.0
        return beat, float(phase), 60.0 * self.fps / period
