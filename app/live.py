"""The live application: audio source -> engine -> preview window (+ recorder, VMC/OSC).

`LiveApp` is the composition root of `midget live`: it opens the source and the model,
starts the engine's worker thread and runs the render loop in the main thread. The
loop only reads: the engine's timeline (pose at the audio clock) and its statistics
for the HUD; key actions change the engine between frames. The window draws in a
process of its own by default (`WindowProcess`) and paces the loop (refresh rate or
`fps`); a frame that would still be drawing when the next step is due waits for it. Another model is loaded (and,
with --compile, compiled) on a loader thread while the show goes on, and swapped in
between frames once it is ready. Avatar senders get one
frame per rendered frame and never block (UDP, non-blocking).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from app.audio_input import open_live_source
from app.engine import Engine
from app.hud import HudState, beat_flash
from midget.audio.beatcontrol import BUTTONS
from midget.bundle import available, load_bundle
from midget.device import resolve_device
from midget.errors import MidgetError
from midget.options import GenerationOptions
from midget.style import AUTO, check_style

TEMP_STEP = 0.1
# the beat clock's keys (app/window.py KEY_ACTIONS) -> BeatControl commands and their values
CLOCK_KEYS = {action: BUTTONS[button] for action, button in (
    ("tap", "tap"), ("nudge_earlier", "earlier"), ("nudge_later", "later"), ("halve", "halve"),
    ("double", "double"), ("lock", "lock"), ("clock_reset", "reset"))}


@dataclass
class LiveOptions:
    input: str = "mic"
    bundle: str = "default"
    dance: GenerationOptions = field(default_factory=GenerationOptions)  # how it dances (midget/options.py);
                                   # the keys change seed, temperature, dancers and style (`y`) in the show
    playback: bool = True
    blocksize: int = 256
    latency: str | float = "low"
    fullscreen: bool = False
    width: int = 1280
    height: int = 720
    vmc: str | None = None
    osc: str | None = None
    clock_osc: str | None = None   # [HOST:]PORT the external beat clock's OSC input listens on
    palette: object = None         # the preview's look (app.renderer.Palette; None: its defaults)
    record: str | None = None      # record from the start; sessions go under this directory
    device: object = "auto"        # where the models run (midget.device.resolve_device)
    compile: bool = False          # compiled model steps (Bundle.compile_step), built before the show
    fps: float = 60.0              # the preview's frame rate cap (the display's refresh rate if lower)
    window_process: bool = True    # draw in a process of its own (app.window.WindowProcess)
    window_nice: int = 5           # that process's CPU priority below the show's (os.nice)
    gl_threads: int | None = None  # Mesa llvmpipe's rasteriser threads there (None: Mesa's default)
    yield_to_steps: bool = True    # hold a frame back that would be drawn while a step runs
    avatar: str | None = None      # a .vrm/.glb/.gltf the dancers are drawn as (midget/avatar.py)
    bone_map: str | None = None    # its humanoid bone map, for a plain glTF of unknown names
    vmc_rest: str | None = None    # what VMC rotations are relative to: tpose, smpl or avatar
                                   # (None: the avatar's bind pose with an avatar, else tpose; app/vmc.py)


RECORDINGS = "recordings"          # where `r` puts sessions when --record is not given
FRAME_TIMES = 1 << 15              # frames whose times are kept (9 minutes at 60 fps)
STEP_SLACK_S = 0.008               # a step may come this much before its clock time (block size)


class _Loader:
    """One model load on its own thread: `done` is set with `result` or `error` (one line)."""

    def __init__(self, name: str, load):
        self.name, self.result, self.error = name, None, None
        self.done = threading.Event()
        threading.Thread(target=self._run, args=(load,), name="midget-model-loader", daemon=True).start()

    def _run(self, load) -> None:
        try:
            self.result = load()
        except MidgetError as exc:
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001 (a show goes on; the HUD says what failed)
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.done.set()


def vmc_rest(opts: LiveOptions):
    """What the show's VMC rotations are relative to (app/vmc.py): the avatar's bind pose when
    the show draws one (or `vmc_rest` says "avatar"), else the exact T-pose, or SMPL's rest."""
    from app.vmc import REST_SMPL, REST_TPOSE

    rest = opts.vmc_rest or ("avatar" if opts.avatar else REST_TPOSE)
    if rest == "avatar":
        if not opts.avatar:
            raise MidgetError("--vmc-rest avatar needs --avatar FILE")
        from midget.avatar import load_avatar
        return load_avatar(opts.avatar, opts.bone_map).rest
    if rest not in (REST_TPOSE, REST_SMPL):
        raise MidgetError(f"--vmc-rest {rest!r}: expected tpose, smpl or avatar")
    return rest


class LiveApp:
    """`source`: an already opened source (default: `opts.input`, reopened if it goes away)."""

    def __init__(self, opts: LiveOptions, source=None):
        self.opts = opts
        self.device = resolve_device(opts.device)
        self.bundle = self._load(opts.bundle, opts.dance.dancers)
        self.dance_style = check_style(opts.dance.style, tuple(self.bundle.cfg.gpt.styles))
        self.source = source or open_live_source(opts.input, playback=opts.playback,
                                                 blocksize=opts.blocksize, latency=opts.latency)
        self.engine = Engine(self.bundle, self.source, opts.dance)
        self.senders = []
        if opts.vmc:
            from app.vmc import VMCSender
            self.senders.append(("vmc", VMCSender(opts.vmc, rest=vmc_rest(opts))))
        if opts.osc:
            from app.vmc import OSCSender
            self.senders.append(("osc", OSCSender(opts.osc)))
        self.clock_input = None
        if opts.clock_osc:
            from app.clock_osc import ClockOSC
            # the current engine's clock (another model swaps the engine in)
            self.clock_input = ClockOSC(opts.clock_osc, lambda kind, value: self.engine.clock_command(kind, value))
        self.message = ""
        self._message_until = 0.0
        self.recorder = None
        self._recorders = []           # every recorder started, to wait for their outputs at exit
        self._loading: _Loader | None = None   # a model being loaded for switch_bundle
        self.frame_times: deque = deque(maxlen=FRAME_TIMES)   # perf_counter() as each frame was shown
        self._draw_s: deque = deque(maxlen=30)                # the recent frames' draw times
        self._fps: float | None = None
        self._fps_at = 0.0

    # ------------------------------------------------------------------ controls

    def say(self, text: str, seconds: float = 2.5) -> None:
        self.message, self._message_until = text, time.monotonic() + seconds

    def on_key(self, action: str) -> None:
        eng = self.engine
        if action == "pause":
            eng.toggle_pause()
            self.say("paused" if eng.paused else "resumed")
        elif action == "new_seed":
            eng.new_seed()
            self.say(f"new dancer (seed {eng.session.seed})")
        elif action in ("temp_up", "temp_down"):
            t = eng.session.temperature + (TEMP_STEP if action == "temp_up" else -TEMP_STEP)
            eng.set_temperature(round(t, 2))
            self.say(f"temperature {eng.session.temperature:.1f}")
        elif action == "record":
            if self.recording:
                self.stop_recording()
            else:
                self.start_recording()
        elif action in ("add_dancer", "remove_dancer"):
            n = min(eng.session.n + 1, 16) if action == "add_dancer" else max(eng.session.n - 1, 1)
            with self._new_recording_around():  # a session has one number of dancers
                eng.set_dancers(n)
            self.say(f"{eng.session.n} dancers")
        elif action == "next_style":
            self.next_style()
        elif action in CLOCK_KEYS:
            kind, value = CLOCK_KEYS[action]
            eng.clock_command(kind, value)
            words = {"tap": "tap", "lock": "tempo lock on / off", "reset": "beat clock: tracker",
                     "scale": "tempo x2" if value == 2 else "tempo x1/2",
                     "nudge": f"beat {1000 * (value or 0):+.0f} ms"}
            self.say(words[kind], 1.0)
        elif action == "next_bundle":
            names = available()
            if len(names) > 1:
                current = self.bundle.name
                nxt = names[(names.index(current) + 1) % len(names)] if current in names else names[0]
                self.switch_bundle(nxt)

    def next_style(self) -> None:
        """`y`: the next of auto, then each style of the model, from the next step on."""
        styles = tuple(self.bundle.cfg.gpt.styles)
        if not styles:
            self.say(f"model {self.bundle.name} has no styles (trained without --styles)")
            return
        order = [AUTO, *styles] if self.engine.session.follower is not None else list(styles)  # auto needs a profile
        current = self.dance_style if self.dance_style in order else AUTO
        self.dance_style = order[(order.index(current) + 1) % len(order)]
        self.engine.set_style(self.dance_style)
        self.say(f"style {self.dance_style}")

    def _load(self, name: str, dancers: int):
        bundle = load_bundle(name, device=self.device, precision=self.opts.dance.precision)
        if self.opts.compile:
            from midget.generate import warm_up
            print(f"compiling the steps of model {bundle.name} for {dancers} dancer(s) ...", flush=True)
            warm_up(bundle.compile_step(), self.opts.dance.replace(dancers=dancers))
        return bundle

    def switch_bundle(self, name: str) -> None:
        """Load model `name` on a loader thread (with --compile, compiled and warmed there too,
        which takes seconds to a minute) while the current one keeps dancing; `poll` swaps it in."""
        if self._loading is not None:
            self.say(f"still loading model {self._loading.name}")
            return
        dancers = self.engine.session.n
        self._loading = _Loader(name, lambda: self._load(name, dancers))
        self.say(f"loading model {name} ...", 120.0)

    @property
    def loading(self) -> str | None:
        """The name of the model being loaded, if one is."""
        return None if self._loading is None else self._loading.name

    def poll(self) -> bool:
        """Between frames: swap in the model the loader has finished (or say why it could not
        be loaded; the show keeps the current one). True when a model was swapped in."""
        job = self._loading
        if job is None or not job.done.is_set():
            return False
        self._loading = None
        if job.error is not None:
            self.say(f"model {job.name} not loaded: {job.error}", 6.0)
            return False
        styles = tuple(job.result.cfg.gpt.styles)
        note = ""
        if self.dance_style not in (None, "auto") and self.dance_style not in styles:
            note = f" (it has no style {self.dance_style}: auto)" if styles else ""
            self.dance_style = None            # the new model's default: auto, or no style
        with self._new_recording_around():  # a session has one model and one audio clock
            self.engine.stop()
            self.bundle = job.result
            # the show's settings as they are now, and the new model's own guidance
            old = self.engine
            sess = old.session
            self.engine = Engine(self.bundle, self.source, self.opts.dance.replace(
                dancers=sess.n, temperature=sess.temperature, style=self.dance_style))
            self.engine.inherit_clock(old)     # a tapped or external clock goes on under the new model
            self.engine.start()
        self.say(f"model {job.name}{note}")
        return True

    # ------------------------------------------------------------------ recording

    @property
    def recording(self) -> bool:
        return self.recorder is not None and self.recorder.active

    def start_recording(self) -> None:
        """Record into a new session directory; a failure is shown and the show goes on."""
        from app.recorder import Recorder, new_session_dir

        d = new_session_dir(self.opts.record or RECORDINGS)
        rec = Recorder(d, self.engine, settings={"input": self.opts.input},
                       say=lambda text: self.say(text, 6.0))
        try:
            rec.start()
        except MidgetError as exc:
            self.say(str(exc), 6.0)
            return
        self.recorder = rec
        self._recorders.append(rec)
        self.say(f"recording to {d}")

    def stop_recording(self) -> None:
        """Stop; the recorder's thread finishes the files (it says when they are saved)."""
        if self.recorder is not None:
            self.recorder.stop()
            self.recorder = None

    @contextlib.contextmanager
    def _new_recording_around(self):
        was = self.recording
        if was:
            self.stop_recording()
        yield
        if was:
            self.start_recording()

    # ------------------------------------------------------------------ frames

    def hud(self, recording: bool = False) -> HudState:
        s = self.engine.stats
        msg = self.message if time.monotonic() < self._message_until else ""
        msg = msg or (self.source.status() if hasattr(self.source, "status") else "")
        if s.dropped:
            msg = msg or f"generation behind: {s.dropped} chunks skipped"
        if s.errors or s.bad_chunks:
            msg = msg or f"generation fault, dancer reset ({s.last_error})"
        sess = self.engine.session
        return HudState(bpm=s.bpm or None, beat_flash=beat_flash(s.beat_phase),
                        clock=self.engine.beat_control.status(),
                        style=sess.style, style_auto=sess.auto_style,
                        latency_ms=s.latency_ms_p99 or None, load=s.load or None,
                        dancers=sess.n, temperature=sess.temperature,
                        recording=recording, paused=self.engine.paused, message=msg, fps=self.fps(),
                        xruns=s.overflows + s.gaps, skipped=s.dropped, late=s.late_frames,
                        resets=s.errors + s.bad_chunks, input_lost=not getattr(self.source, "ok", True))

    def fps(self) -> float | None:
        """Frames shown a second over the last second (updated twice a second)."""
        now = time.perf_counter()
        if now - self._fps_at >= 0.5 and len(self.frame_times) >= 2:
            times = self.frame_times
            n = 1
            while n < len(times) and now - times[-1 - n] <= 1.0:
                n += 1
            span = times[-1] - times[-n]
            self._fps, self._fps_at = (n - 1) / span if span > 0 else None, now
        return self._fps

    def send(self, poses, rotations=None) -> None:
        """One frame to every avatar sender; `rotations` (N, 24, 3, 3), a rigged model's own,
        go to VMC as they are (None: VMC solves IK of the joints)."""
        s = self.engine.stats
        t = self.engine.display_time()
        for kind, sender in self.senders:
            if kind == "vmc":
                sender.send_pose(poses[0], t, None if rotations is None else rotations[0])
            else:
                sender.send_frame(list(poses), s.bpm, s.beat, s.beat_phase)

    def _yield_to_generation(self) -> None:
        """On two cores a frame drawn while the engine steps slows the step down (the
        rasteriser's threads take the other core and the caches): a frame that would still
        be drawing when the next step is due waits until that step has finished. The
        steps' times come from the audio clock, so this holds back about one frame a chunk."""
        due = self.engine.step_due_in_s()
        draw = max(self._draw_s, default=0.0)
        if due is not None and due < draw + STEP_SLACK_S:
            self.engine.wait_for_step(timeout=max(due, 0.0) + 0.1)

    def open_window(self):
        """The preview window: in a process of its own (`opts.window_process`) or in this one."""
        from app.window import Window, WindowProcess  # here: glfw and moderngl load only for a window

        o = self.opts
        if o.window_process:
            return WindowProcess(o.width, o.height, on_key=self.on_key, palette=o.palette,
                                 fullscreen=o.fullscreen, fps=o.fps, nice=o.window_nice,
                                 gl_threads=o.gl_threads, avatar=o.avatar, bone_map=o.bone_map)
        return Window(o.width, o.height, on_key=self.on_key, palette=o.palette, fullscreen=o.fullscreen,
                      fps=o.fps, avatar=o.avatar, bone_map=o.bone_map)

    def run(self, until_s: float | None = None) -> int:
        """The show: frames until the window closes, a file source has played out, or the
        audio clock reaches `until_s` seconds."""
        with self.open_window() as win:
            self.engine.start()
            if self.opts.record:
                self.start_recording()
            try:
                self._frames(win, until_s)
            finally:
                self.engine.stop()
                self.stop_recording()
                for rec in self._recorders:
                    rec.wait()
                for _, sender in self.senders:
                    sender.close()
                if self.clock_input is not None:
                    self.clock_input.close()
        return 0

    def _frames(self, win, until_s: float | None) -> None:
        ended = 0.0
        while True:
            self.poll()
            if self.opts.yield_to_steps:
                self._yield_to_generation()
            poses, rotations = self.engine.pose_rotations_now()
            shown = [] if poses is None else list(poses)
            if shown:
                self.send(shown, rotations)
            if not win.frame(shown, hud=self.hud(self.recording), rotations=rotations if shown else None):
                return
            self.frame_times.append(time.perf_counter())
            self._draw_s.append(win.draw_s)
            if until_s is not None and self.engine.audio_time >= until_s:
                return
            if self.source.finished and self.source.ring.available() == 0:
                ended = ended or time.monotonic()
                if time.monotonic() - ended > self.engine.display_delay_s + 0.5:
                    return  # a file source has played out
