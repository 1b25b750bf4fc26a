"""The live engine: audio source -> DanceSession -> timeline, scheduled by the audio clock.

Threads. The source's audio callback only copies into its ring buffer. One worker
thread drains the ring into the `DanceSession` and writes each pose chunk into the
`Timeline`, keyed by motion frame (60 per second of audio). The render loop (another
thread, or the main one) asks `pose_at(audio_time)` and never waits for generation.

Clock. Everything is timed by samples received (`source.clock_samples`): the
timeline is indexed by audio frames, the renderer's "now" is the audio clock minus a
fixed display delay, so wall-clock jitter in generation never moves the dance against
the music. If generation falls behind (more than `max_backlog_s` of audio waiting in
the ring), the session catches up by generating only the newest chunk of the backlog
and counting the skipped ones (`dropped`); the timeline holds the last pose over the
gap. Nothing ever blocks the audio callback or the render loop.

Rotations. A rigged model (`vqvae.pose = "rotations"`, `Engine.rigged`) emits each chunk's
local joint rotations beside its joints; the timeline keeps them frame by frame with the
joints, so whoever takes poses from it (the VMC sender) gets the model's own rotations and
needs no IK. Between two frames such a pose is interpolated as a pose on the skeleton (each
local rotation along the shortest arc, the root linearly, the joints their forward
kinematics), so the bones keep SMPL's length at every instant; a "joints" model's joints are
interpolated linearly, as always. The recorder takes the rotations from the chunks themselves.

Virtual time. `run_virtual()` pulls the source block by block with no device and no
clock, as fast as the CPU allows; the timeline then equals offline `generate()` of the
same audio and seed (the test of the one-path invariant).

Faults. The show goes on through each of them, and `EngineStats` counts it for the HUD:
- samples the ring dropped (the worker fell a whole ring behind) are replaced by
  silence of the same length, so the dance stays on the audio clock (`gaps`);
- non-finite input samples become 0 (`bad_samples`);
- an exception inside generation starts a new dance with the next seed from the seed
  pose, on the same audio clock (`errors`, `last_error`);
- a chunk with NaN/Inf joints is never shown: it and the rest of its block are
  discarded, the timeline holds the last good pose, and a new dance starts (`bad_chunks`);
- the recorder hook still receives every audio block, so recordings keep their clock.
- a pose the renderer asks for beyond the newest generated frame (its chunk is late) is
  the newest one held: `pose_now` counts it (`late_frames`, longest `late_hold_ms`).

The beat clock. `clock_command` hands a VJ control (tap, nudge, halve / double, lock, reset,
an external clock's BPM and beats) to the session's frontend (`BeatControl`,
midget/audio/beatcontrol.py), stamped with the audio clock when it was given, in frames of the
session's stream; the worker applies it when it computes that frame, so the caller (a key
handler, the OSC input) only queues, and a virtual-time run with commands at given times is
as deterministic as one without. `inherit_clock` carries a stopped engine's overrides (a tapped
or external clock, halving / doubling, nudge, lock) over to a new one (another model).

Steps come one chunk of audio apart; `step_due_in_s` says from the audio clock when the
next one is due and `wait_for_step` waits for it, so a render loop can keep its frames
out of the way of generation.
An input that disappears is the source's business (`RecoveringSource`): the clock runs
on through silence, which the engine dances to like any other audio.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from midget import skeleton as sk
from midget.audio.beatcontrol import BeatControl
from midget.audio.features import bpm_of
from midget.bundle import Bundle
from midget.config import CODE_FRAMES, FPS
from midget.errors import MidgetError
from midget.generate import DanceSession, PoseChunk
from midget.options import GenerationOptions


def interpolate_pose(rot_a: np.ndarray, rot_b: np.ndarray, root_a: np.ndarray, root_b: np.ndarray,
                     w: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose a fraction `w` of the way from pose a to pose b, on SMPL's skeleton: local
    rotations (..., 24, 3, 3) along the shortest arc (R_a exp(w log(R_a^T R_b))), the root
    (..., 3) linearly. Returns (joints (..., 24, 3) float32, rotations (..., 24, 3, 3) float32)."""
    ra = torch.as_tensor(rot_a, dtype=torch.float64)                          # (..., 24, 3, 3)
    rb = torch.as_tensor(rot_b, dtype=torch.float64)
    step = sk.matrix_to_axis_angle(ra.transpose(-1, -2) @ rb)                 # (..., 24, 3)
    rot = ra @ sk.axis_angle_to_matrix(w * step)                              # (..., 24, 3, 3)
    root = (1 - w) * torch.as_tensor(root_a, dtype=torch.float64) + w * torch.as_tensor(root_b, dtype=torch.float64)
    return sk.fk(rot, root).float().numpy(), rot.float().numpy()


class Timeline:
    """The newest `seconds` of generated frames per dancer, keyed by motion frame index.

    Bounded ring storage (constant memory for sessions of any length). Gaps (dropped
    chunks) are filled by holding the last pose, so every frame up to `end` is defined.
    `rotations=True` (a rigged model) keeps each frame's local rotations beside its joints:
    every chunk must then bring them, and poses between frames are interpolated on the
    skeleton (`interpolate_pose`).
    """

    def __init__(self, dancers: int, seconds: float = 20.0, rotations: bool = False):
        self.cap = int(seconds * FPS)
        self.frames = np.zeros((self.cap, dancers, 24, 3), np.float32)
        self.rotations = (np.zeros((self.cap, dancers, 24, 3, 3), np.float32)    # (cap, N, 24, 3, 3)
                          if rotations else None)
        self.end = 0                     # one past the newest frame written
        self.first = 0                   # the first frame written (a timeline may start mid-show)
        self.lock = threading.Lock()

    @property
    def dancers(self) -> int:
        return self.frames.shape[1]

    def add(self, chunk: PoseChunk, offset: int = 0) -> None:
        """Write a chunk at its frames (+ `offset`: where its session started on the clock)."""
        start = chunk.start_frame + offset
        data = np.swapaxes(chunk.joints, 0, 1)           # (8, N, 24, 3)
        rots = None
        if self.rotations is not None:
            if chunk.rotations is None:
                raise MidgetError(f"chunk {chunk.index} has no rotations, but its timeline is a rigged model's")
            rots = np.swapaxes(chunk.rotations, 0, 1)    # (8, N, 24, 3, 3)
        with self.lock:
            if self.end == 0:
                self.first = start
            if start > self.end and self.end > 0:         # hold the last pose over a gap
                gap = np.arange(self.end, start) % self.cap
                self.frames[gap] = self.frames[(self.end - 1) % self.cap].copy()
                if rots is not None:
                    self.rotations[gap] = self.rotations[(self.end - 1) % self.cap].copy()
            idx = np.arange(start, start + len(data)) % self.cap
            self.frames[idx] = data
            if rots is not None:
                self.rotations[idx] = rots
            self.end = max(self.end, start + len(data))

    def pose_at(self, frame: float) -> np.ndarray | None:
        """(N, 24, 3) at a fractional frame, linearly interpolated; clamped to what exists
        (the newest frame is held when asked for the future). None before any frame."""
        return self.sample(frame)[0]

    def sample(self, frame: float) -> tuple[np.ndarray | None, float]:
        """(`pose_at(frame)`, held): `held` > 0 is how many frames `frame` lies beyond the
        newest one, whose pose then stands in for it (its chunk is late); 0 otherwise."""
        pose, _, held = self.sample_pose(frame)
        return pose, held

    def sample_pose(self, frame: float) -> tuple[np.ndarray | None, np.ndarray | None, float]:
        """(joints (N, 24, 3), local rotations (N, 24, 3, 3) or None, held) at a fractional
        frame, as `sample`. With rotations (a rigged model) a pose between two frames is
        interpolated on the skeleton (`interpolate_pose`), so its joints are the forward
        kinematics of its rotations; at a whole frame both are the model's own."""
        with self.lock:
            if self.end == 0:
                return None, None, 0.0
            held = max(0.0, frame - (self.end - 1))
            lo_limit = max(self.first, self.end - self.cap)
            f = min(max(frame, lo_limit), self.end - 1)
            i = int(np.floor(f))
            w = f - i
            a = self.frames[i % self.cap].copy()
            ra = None if self.rotations is None else self.rotations[i % self.cap].copy()
            if w == 0 or i + 1 >= self.end:
                return a, ra, held
            b = self.frames[(i + 1) % self.cap].copy()
            rb = None if self.rotations is None else self.rotations[(i + 1) % self.cap].copy()
        if ra is None:
            return (1 - w) * a + w * b, None, held
        joints, rot = interpolate_pose(ra, rb, a[:, 0], b[:, 0], w)              # (N, 24, 3), (N, 24, 3, 3)
        return joints, rot, held

    def window(self, start: int, stop: int) -> np.ndarray:
        """Frames [start, stop) as (N, T, 24, 3) (they must still be in the ring)."""
        with self.lock:
            idx = np.arange(start, stop) % self.cap
            return np.swapaxes(self.frames[idx], 0, 1).copy()

    def rotation_window(self, start: int, stop: int) -> np.ndarray | None:
        """The local rotations of frames [start, stop) as (N, T, 24, 3, 3); None without rotations."""
        if self.rotations is None:
            return None
        with self.lock:
            idx = np.arange(start, stop) % self.cap
            return np.swapaxes(self.rotations[idx], 0, 1).copy()


@dataclass
class EngineStats:
    steps: int = 0
    dropped: int = 0
    step_ms_p50: float = 0.0
    step_ms_p99: float = 0.0
    latency_ms_p50: float = 0.0
    latency_ms_p99: float = 0.0
    load: float = 0.0             # step time / chunk duration (133 ms)
    bpm: float = 0.0
    beat_phase: float = 0.0       # 0..1 since the last beat
    beat: bool = False            # a beat flag in the newest chunk
    overflows: int = 0            # input blocks the device reported as overflowed
    ring_dropped: int = 0         # samples the ring dropped (the worker fell behind)
    gaps: int = 0                 # times dropped samples were replaced by silence
    bad_samples: int = 0          # non-finite input samples replaced by 0
    errors: int = 0               # exceptions inside generation (each: a new dance)
    bad_chunks: int = 0           # chunks with NaN/Inf joints discarded (each: a new dance)
    last_error: str = ""
    late_frames: int = 0          # frames shown from a held pose because their chunk was late
    late_hold_ms: float = 0.0     # the longest such hold: how far the shown pose trailed the clock


class Engine:
    """Runs a DanceSession on a source in a worker thread (or in virtual time)."""

    def __init__(self, bundle: Bundle, source, options: GenerationOptions | None = None,
                 display_delay_s: float | None = None, max_backlog_s: float = 0.25, on_chunk=None):
        self.bundle, self.source = bundle, source
        self.session = DanceSession(bundle, options)
        self.rigged = bundle.cfg.vqvae.pose == "rotations"   # chunks bring their local rotations
        self.timeline = Timeline(self.session.n, rotations=self.rigged)
        # the session starts at the ring's read position: an engine built mid-stream
        # (another model) keeps the dance on the audio clock
        self._consumed = source.ring.read_pos      # samples of the clock fed to the session
        self._stream_start = self._consumed        # the session's frame 0 on the clock
        self.beat_control = BeatControl(FPS)       # the VJ's overrides of the beat clock
        self.session.frontend.control = self.beat_control
        self.frame_offset = int(round(self._consumed * FPS / source.samplerate))
        chunk_s = CODE_FRAMES / FPS
        # lookahead 0: chunk t is computed when its audio starts; show it after a margin
        # for the step itself. lookahead 1: it needs its own audio first (+1 chunk).
        self.display_delay_s = (display_delay_s if display_delay_s is not None
                                else 0.04 + chunk_s * self.session.lookahead)
        self.max_backlog = int(max_backlog_s * source.samplerate)
        self.on_chunk = on_chunk          # e.g. the recorder: called with (chunk, audio block)
        self.paused = False
        self.stats = EngineStats()
        self._step_ms: deque = deque(maxlen=512)
        self._lat_ms: deque = deque(maxlen=512)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()     # session changes (controls) vs. the worker
        self._chunk_samples = source.samplerate * CODE_FRAMES / FPS
        self._step_clock: int | None = None   # the clock (samples fed) of the newest step's block
        self._stepped = threading.Condition()

    # ------------------------------------------------------------------ processing

    def process(self, samples: np.ndarray, arrived: float | None = None,
                catch_up: bool | None = None) -> list[PoseChunk]:
        """Feed one block read from the ring; returns the chunks it produced (and showed).
        `catch_up` (default: whether the ring holds more than the backlog allows)
        generates only the newest chunk the block completes."""
        samples = np.asarray(samples, np.float32)
        self._consumed += len(samples)
        finite = np.isfinite(samples)
        if not finite.all():
            self.stats.bad_samples += int(samples.size - np.count_nonzero(finite))
            samples = np.where(finite, samples, np.float32(0.0))
        behind = self.source.ring.available() > self.max_backlog if catch_up is None else catch_up
        t0 = time.perf_counter()
        chunks: list[PoseChunk] = []
        with self._lock:
            try:
                if self.paused:
                    self.session.frontend.push(samples, self.source.samplerate)  # keep the beat tracker fed
                else:
                    chunks = self._checked(self.session.push(samples, self.source.samplerate,
                                                             catch_up=behind))
            except Exception as exc:  # the show goes on: a new dance from the seed pose
                self.stats.errors += 1
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
                self.session.new_dance(self.session.seed + 1)
        dt = (time.perf_counter() - t0) * 1000
        for c in chunks:
            self.timeline.add(c, self.frame_offset)
        if chunks:
            self._step_ms.append(dt / len(chunks))
            if arrived is not None:
                self._lat_ms.append((time.perf_counter() - arrived) * 1000)
        if self.on_chunk is not None:
            self.on_chunk(chunks, samples)
        self._update_stats(bool(chunks))
        if chunks:
            self._step_clock = self._consumed
            with self._stepped:
                self._stepped.notify_all()
        return chunks

    def _checked(self, chunks: list[PoseChunk]) -> list[PoseChunk]:
        """Chunks up to the first with non-finite joints (or rotations); from there on, a new dance."""
        for i, c in enumerate(chunks):
            bad = ("joints" if not np.isfinite(c.joints).all() else
                   "rotations" if c.rotations is not None and not np.isfinite(c.rotations).all() else None)
            if bad:
                self.stats.bad_chunks += len(chunks) - i
                self.stats.last_error = f"non-finite {bad} in chunk {c.index}"
                self.session.new_dance(self.session.seed + 1)
                return chunks[:i]
        return chunks

    def drain(self, arrived: float | None = None) -> list[PoseChunk]:
        """Process everything waiting in the ring; samples the ring dropped since the last
        read are replaced by silence of their length first (blocks of at most a second,
        catching up: the worker was a whole ring behind, and that audio is gone anyway)."""
        start, samples = self.source.ring.read()
        gap = start - self._consumed
        out: list[PoseChunk] = []
        if gap > 0:
            self.stats.gaps += 1
            step = int(self.source.samplerate)
            for k in range(0, gap, step):
                out += self.process(np.zeros(min(step, gap - k), np.float32), catch_up=True)
        if len(samples):
            out += self.process(samples, arrived)
        return out

    def _update_stats(self, stepped: bool) -> None:
        s, sess = self.stats, self.session
        s.dropped = sess.dropped
        s.overflows = self.source.stats.overflows
        s.ring_dropped = self.source.ring.dropped
        if stepped:
            s.steps += 1
            steps = np.fromiter(self._step_ms, float)
            s.step_ms_p50, s.step_ms_p99 = np.percentile(steps, [50, 99])
            s.load = s.step_ms_p50 / (CODE_FRAMES / FPS * 1000)
            if self._lat_ms:
                lat = np.fromiter(self._lat_ms, float)
                s.latency_ms_p50, s.latency_ms_p99 = np.percentile(lat, [50, 99])
        f = sess.last_frame
        if f is not None:
            fe = sess.frontend
            col = {n: i for i, n in enumerate(fe.names)}
            s.bpm = float(bpm_of(f[col["tempo"]]))
            s.beat_phase = float(np.arctan2(f[col["beat_sin"]], f[col["beat_cos"]]) / (2 * np.pi)) % 1.0
            s.beat = bool(f[col["beat"]] > 0)

    def step_due_in_s(self) -> float | None:
        """Seconds of audio clock until the next generation step is due: steps come one chunk
        (133 ms of audio) apart, each when the block completing its chunk arrives; 0 or less
        while the step is due or running. None when there is nothing to expect (no step yet,
        paused, or the expected step is a whole chunk overdue: generation fell behind)."""
        if self.paused or self._step_clock is None:
            return None
        due = self._step_clock + self._chunk_samples - self.source.clock_samples
        return None if due < -self._chunk_samples else due / self.source.samplerate

    def wait_for_step(self, timeout: float) -> bool:
        """Block until the next step has finished (True) or `timeout` seconds passed."""
        steps = self.stats.steps
        with self._stepped:
            return self._stepped.wait_for(lambda: self.stats.steps != steps, timeout)

    def recent_latencies_ms(self) -> np.ndarray:
        """Audio-to-pose latencies (ms) of the most recent chunks (up to 512)."""
        return np.fromiter(self._lat_ms, float)

    def recent_step_ms(self) -> np.ndarray:
        """Per-chunk step times (ms) of the most recent generating blocks (up to 512)."""
        return np.fromiter(self._step_ms, float)

    def run_virtual(self, block: int | None = None, until_s: float | None = None) -> None:
        """Drain the source in virtual time (no device, no clock): to its end (then the
        session is flushed), or until the audio clock reaches `until_s` seconds."""
        while not self.source.finished:
            if until_s is not None and self.audio_time >= until_s:
                return
            self.source.read_virtual(block)
            self.drain()
        with self._lock:
            chunks = self._checked(self.session.flush())
        for c in chunks:
            self.timeline.add(c, self.frame_offset)
        if self.on_chunk is not None and chunks:
            self.on_chunk(chunks, np.zeros(0, np.float32))

    def _work(self) -> None:
        while not self._stop.is_set():
            if self.source.ring.available() == 0:
                if self.source.finished:
                    break
                self._stop.wait(0.002)
                continue
            try:
                self.drain(self.source.ring.last_write)
            except Exception as exc:  # outside generation (a hook): count it, keep the worker alive
                self.stats.errors += 1
                self.stats.last_error = f"{type(exc).__name__}: {exc}"

    # ------------------------------------------------------------------ control

    def start(self) -> None:
        self.source.start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._work, name="engine", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.source.stop()

    @property
    def audio_time(self) -> float:
        """Seconds of audio received: the clock."""
        return self.source.clock_samples / self.source.samplerate

    def display_time(self) -> float:
        return self.audio_time - self.display_delay_s

    def pose_now(self) -> np.ndarray | None:
        """(N, 24, 3) for the renderer: the pose at the audio clock minus the display delay.
        A pose asked for beyond the newest generated frame is the newest one held: while the
        dance runs (not paused) that is a late frame, a visible fault, counted in the stats."""
        return self.pose_rotations_now()[0]

    def pose_rotations_now(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(`pose_now()`, its local rotations (N, 24, 3, 3)): one sample of the timeline for
        the window and the avatar senders alike. The rotations are a rigged model's own (the
        joints are their forward kinematics); None for a "joints" model."""
        pose, rot, held = self.timeline.sample_pose(self.display_time() * FPS)
        if held > 0 and not self.paused:
            s = self.stats
            s.late_frames += 1
            s.late_hold_ms = max(s.late_hold_ms, held * 1000.0 / FPS)
        return pose, rot

    def clock_command(self, kind: str, value: float | None = None, at_s: float | None = None) -> None:
        """A beat clock control (BeatControl's kinds) from any thread, stamped with the audio
        clock now (or `at_s` seconds of the session's stream): the worker applies it at that frame."""
        if at_s is None:
            at_s = (self.source.clock_samples - self._stream_start) / self.source.samplerate
        self.beat_control.command(kind, at_s * FPS, value)

    def inherit_clock(self, other: "Engine") -> None:
        """Go on with another (stopped) engine's beat clock overrides: its tapped or external
        clock, halving / doubling, nudge and lock (BeatControl.handover), moved onto this
        session's stream by the audio clock between the two sessions' starts."""
        shift = (other._stream_start - self._stream_start) * FPS / self.source.samplerate
        for frame, kind, value in other.beat_control.handover():
            self.beat_control.command(kind, frame + shift, value)

    def toggle_pause(self) -> None:
        self.paused = not self.paused

    def new_seed(self) -> None:
        with self._lock:
            self.session.new_dance(self.session.seed + 1)

    def set_style(self, style: str | None) -> None:
        """Dance in style NAME or "auto" from the next step on (DanceSession.set_style)."""
        with self._lock:
            self.session.set_style(style)

    def set_temperature(self, t: float) -> None:
        with self._lock:
            self.session.set_temperature(t)

    def set_dancers(self, n: int) -> None:
        with self._lock:
            self.session.new_dance(dancers=n)
            self.timeline = Timeline(n, rotations=self.rigged)
