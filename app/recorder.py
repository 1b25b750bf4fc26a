"""Session recording: the input audio and the generated dance, appended to disk as they arrive.

A session directory holds append-only streams that survive the process being killed
at any moment, plus the outputs built from them when the recording stops:

- ``manifest.json``: bundle, seed, settings, input, start time, the dance style (``style``:
  its name, "auto" or null for a model without styles; written at the start; updated with the
  outputs when they are built, and ``style_changes``: the chunk where each style began).
- ``audio.wav``: the input audio, mono float32 at the source's rate. Samples are
  appended raw behind a WAV header whose sizes are patched when the session is
  finalised or recovered (the header written at the start claims zero samples).
- ``poses.json``: the layout of the two pose streams (dancers, joints, dtypes, the
  audio sample at which the recording started in the dance session's clock); written
  once, when the first audio block arrives.
- ``poses.f32``: one record per pose chunk, little-endian float32 joints (N, 8, 24, 3).
- ``rotations.f32`` (a rigged model, `vqvae.pose = "rotations"`; `poses.json` says so): one
  record per pose chunk, little-endian float32 local rotations (N, 8, 24, 3, 3), the model's
  own, whose forward kinematics the joints are.
- ``codes.i32``: one record per pose chunk, little-endian int32: chunk number, audio
  heard when it was generated (ms since the recording started), upper codes (N),
  lower codes (N).
- ``recording.lock``: the recording process's id while it is writing.

Outputs (`build_outputs`, the same code for a clean stop and for `midget recover`):
``session.npz`` (joints, fps, codes, timestamps; a rigged model's rotations beside the
joints), ``dancer_K.bvh`` per dancer (a rigged model's own rotations, else IK of the joints,
as `midget.export.save_motion` writes a Motion) and optionally ``session.mp4`` (rendered
headless with the recorded audio).

Threads. The engine's worker calls `Recorder.on_chunk` after each audio block; it only
puts the block and the new chunks (references, no copies of joints) on a queue. The
recorder's own writer thread takes them off and writes each record with one
unbuffered write into files opened at the start, so a record is in the operating
system's hands as soon as it is written (a killed process loses only what is still
queued, milliseconds), and calls fsync at most once a second (a power cut or kernel
crash loses at most about the last second). The worker never touches the disk, so a
slow or full disk never stalls generation: in live use a full queue or a failed write
(disk full, directory gone) stops the recording with a message and the show goes on.

Recovery truncates every stream to its last whole record, patches the WAV header and
builds the outputs from what is there.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import queue
import struct
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from midget import __version__
from midget.config import CODE_FRAMES, FPS
from midget.errors import MidgetError
from midget.skeleton import NUM_JOINTS

FORMAT = "midget-session-1"
MANIFEST, LAYOUT, POSES, CODES, AUDIO, LOCK = (
    "manifest.json", "poses.json", "poses.f32", "codes.i32", "audio.wav", "recording.lock")
ROTATIONS = "rotations.f32"
NPZ, VIDEO = "session.npz", "session.mp4"
SYNC_S = 1.0            # fsync at most this often (and at least this often while recording)
QUEUE_ITEMS = 8192      # audio blocks queued before a live recording gives up (~40 s at 256)
WAV_HEADER = 58         # RIFF + fmt (18 bytes, IEEE float) + fact + data chunk headers

Say = Callable[[str], None]


# ----------------------------------------------------------------------------- WAV stream

def wav_header(samplerate: int, samples: int) -> bytes:
    """A mono IEEE-float32 WAV header for `samples` samples (WAVE_FORMAT_IEEE_FLOAT + fact).

    WAV sizes are 32-bit: past 4 GiB (6.2 hours at 48 kHz) they are written as the
    maximum, which readers such as ffmpeg take as "read to the end of the file".
    """
    cap = 0xFFFFFFFF
    data = samples * 4
    return (b"RIFF" + struct.pack("<I", min(WAV_HEADER - 8 + data, cap)) + b"WAVE"
            + b"fmt " + struct.pack("<IHHIIHHH", 18, 3, 1, samplerate, samplerate * 4, 4, 32, 0)
            + b"fact" + struct.pack("<II", 4, min(samples, cap))
            + b"data" + struct.pack("<I", min(data, cap)))


def finish_wav(path: Path) -> tuple[int, int]:
    """Truncate a recorded audio.wav to whole samples and patch its sizes; (samples, rate)."""
    try:
        with open(path, "r+b") as f:
            head = f.read(WAV_HEADER)
            if len(head) < WAV_HEADER or head[:4] != b"RIFF" or head[8:12] != b"WAVE" or head[12:16] != b"fmt ":
                raise MidgetError(f"{path}: not a recorded session audio stream (bad header)")
            (sr,) = struct.unpack("<I", head[24:28])
            size = os.fstat(f.fileno()).st_size - WAV_HEADER
            samples = size // 4
            f.truncate(WAV_HEADER + samples * 4)
            f.seek(0)
            f.write(wav_header(sr, samples))
    except OSError as exc:
        raise MidgetError(f"{path}: cannot finish the audio ({exc.strerror or exc})") from None
    return samples, sr


# ----------------------------------------------------------------------------- layout

@dataclass
class Layout:
    """What `poses.json` says: enough to read the pose and code streams back."""

    dancers: int
    samplerate: int
    start_sample: int        # dance-session audio samples before the recording's first one
    fps: float = FPS
    joints: int = NUM_JOINTS
    frames_per_record: int = CODE_FRAMES
    dtype: str = "<f4"
    codes_dtype: str = "<i4"
    codes_fields: tuple = ("chunk", "heard_ms", "up[dancers]", "down[dancers]")
    rotations: bool = False  # a rotations.f32 stream beside poses.f32 (absent from older layouts: no)

    @property
    def pose_values(self) -> int:
        return self.dancers * self.frames_per_record * self.joints * 3

    @property
    def rotation_values(self) -> int:
        return self.dancers * self.frames_per_record * self.joints * 9

    @property
    def code_values(self) -> int:
        return 2 + 2 * self.dancers

    @property
    def first_frame(self) -> int:
        """The dance session's motion frame shown at the recording's time 0."""
        return int(round(self.start_sample * self.fps / self.samplerate))

    def to_json(self) -> str:
        d = asdict(self)
        d["codes_fields"] = list(self.codes_fields)
        d["record_shape"] = [self.dancers, self.frames_per_record, self.joints, 3]
        return json.dumps(d, indent=2) + "\n"

    @classmethod
    def read(cls, path: Path) -> "Layout":
        try:
            d = json.loads(path.read_text())
            lay = cls(dancers=int(d["dancers"]), samplerate=int(d["samplerate"]),
                      start_sample=int(d["start_sample"]), fps=float(d["fps"]),
                      joints=int(d["joints"]), frames_per_record=int(d["frames_per_record"]),
                      rotations=bool(d.get("rotations", False)))
        except FileNotFoundError:
            raise MidgetError(f"{path}: missing (no audio block was recorded)") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise MidgetError(f"{path}: unreadable pose layout ({exc})") from None
        if (d.get("dtype"), d.get("codes_dtype")) != (lay.dtype, lay.codes_dtype) or lay.dancers < 1:
            raise MidgetError(f"{path}: unsupported layout (dtype {d.get('dtype')}, dancers {lay.dancers})")
        return lay


def _write_json(path: Path, text: str) -> None:
    """Replace a small file atomically (a crash leaves the old or the new one)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- writing

class SessionWriter:
    """The open append-only files of one session directory (used by the writer thread)."""

    def __init__(self, directory: Path, manifest: dict):
        self.dir = directory
        try:
            directory.mkdir(parents=True, exist_ok=True)
            if any(directory.iterdir()):
                raise MidgetError(f"{directory}: not empty; choose a new directory for the recording")
            _write_json(directory / MANIFEST, json.dumps(manifest, indent=2) + "\n")
            (directory / LOCK).write_text(f"{os.getpid()}\n")
            self.audio = open(directory / AUDIO, "wb", buffering=0)
            self.audio.write(wav_header(manifest["samplerate"], 0))
            self.poses = open(directory / POSES, "wb", buffering=0)
            self.codes = open(directory / CODES, "wb", buffering=0)
        except OSError as exc:
            raise MidgetError(f"{directory}: cannot record here ({exc.strerror or exc})") from None
        self.rotations = None     # rotations.f32, opened by `begin` for a rigged model
        self.layout: Layout | None = None
        self.samples = 0

    def _streams(self) -> list:
        return [f for f in (self.audio, self.poses, self.rotations, self.codes) if f is not None]

    def begin(self, layout: Layout) -> None:
        self.layout = layout
        if layout.rotations:      # before the layout that names it: a crash leaves no layout without it
            self.rotations = open(self.dir / ROTATIONS, "wb", buffering=0)
        _write_json(self.dir / LAYOUT, layout.to_json())

    @staticmethod
    def _append(f, data: bytes) -> None:
        view = memoryview(data)
        while len(view):  # an unbuffered write may be short (the disk filling up)
            n = f.write(view)
            if not n:
                raise OSError(28, "No space left on device")
            view = view[n:]

    def write_audio(self, samples: np.ndarray) -> None:
        self._append(self.audio, np.ascontiguousarray(samples, "<f4").tobytes())
        self.samples += len(samples)

    def write_chunk(self, index: int, joints: np.ndarray, up: np.ndarray, down: np.ndarray,
                    rotations: np.ndarray | None = None) -> None:
        lay = self.layout
        if lay.rotations and rotations is None:
            raise MidgetError(f"chunk {index} has no rotations, but the recording is of a rigged model")
        heard_ms = int(self.samples * 1000 // lay.samplerate)
        codes = np.concatenate([[index, heard_ms], up, down]).astype("<i4")
        self._append(self.poses, np.ascontiguousarray(joints, "<f4").tobytes())
        if lay.rotations:
            self._append(self.rotations, np.ascontiguousarray(rotations, "<f4").tobytes())   # (N, 8, 24, 3, 3)
        self._append(self.codes, codes.tobytes())

    def sync(self) -> None:
        for f in self._streams():
            os.fsync(f.fileno())

    def close(self, sync: bool = True) -> None:
        for f in self._streams():
            try:
                if sync:
                    os.fsync(f.fileno())
            finally:
                f.close()


_STOP = object()


class Recorder:
    """Records an engine's audio and dance into a session directory; see the module docstring.

    `start()` creates the directory (a MidgetError if it cannot) and attaches to the
    engine's `on_chunk` hook; `stop()` detaches and lets the writer thread finish the
    streams and build the outputs; `wait()` blocks until it has. `say` receives
    one-line status messages (saved, stopped by an error) from the writer thread.
    `realtime=False` (virtual-time engines) makes `on_chunk` wait for queue space
    instead of giving up, since nothing live is waiting on it.
    """

    def __init__(self, directory, engine, settings: dict | None = None, say: Say = print,
                 realtime: bool = True, video: bool = False, video_size=(1280, 720), avatar=None):
        self.dir = Path(directory)
        self.avatar = avatar      # a midget.avatar.Avatar the video draws the dancers as (None: skeletons)
        self.engine = engine
        self.settings = dict(settings or {})
        self.say = say
        self.realtime, self.video, self.video_size = realtime, video, tuple(video_size)
        self.error = ""
        self.outputs: dict = {}
        self.skipped = 0          # chunks for another number of dancers than the recording's
        self.note = ""            # why the recording ended early, for the manifest
        self.style_changes: list[dict] = []   # {"chunk", "style"} where each style began (manifest)
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_ITEMS)
        self._accepting = False
        self._first = True
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._files: SessionWriter | None = None

    # ------------------------------------------------------------------ control

    def manifest(self) -> dict:
        eng, sess = self.engine, self.engine.session
        o = sess.options
        return {"format": FORMAT, "version": __version__,
                "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                "bundle": eng.bundle.name, "seed": o.seed, "temperature": o.temperature,
                "top_k": o.top_k, "beat_guide": o.beat_guide, "dancers": o.dancers,
                "smooth": o.smooth, "foot_lock": o.foot_lock,
                "lookahead_codes": sess.lookahead,
                "style": "auto" if sess.auto_style else sess.style, "styles": list(sess.styles),
                "samplerate": int(eng.source.samplerate), "fps": FPS, "settings": self.settings}

    def start(self) -> "Recorder":
        self._files = SessionWriter(self.dir, self.manifest())
        self._accepting = True
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self.engine.on_chunk = self.on_chunk
        return self

    @property
    def active(self) -> bool:
        """Accepting audio and poses (False once stopped or stopped by an error)."""
        return self._accepting

    def stop(self, note: str = "") -> None:
        """Stop recording; the writer thread finishes the streams and builds the outputs.
        `note` (e.g. "interrupted") goes into the manifest's result."""
        if note and not self.note:
            self.note = note
        with self._lock:
            if self.engine.on_chunk == self.on_chunk:
                self.engine.on_chunk = None
            was = self._accepting
            self._accepting = False
        if was:
            self._queue.put(_STOP)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the outputs are built (or the recording failed); True when done."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    # ------------------------------------------------------------------ engine side

    def on_chunk(self, chunks, samples) -> None:
        """The engine worker's hook: queue the block and its chunks, never touch the disk."""
        with self._lock:
            if not self._accepting:
                return
            head = None
            if self._first:
                self._first = False
                sess = self.engine.session
                start = sess.frontend.samples_in - len(samples)
                dancers = chunks[0].joints.shape[0] if chunks else sess.n
                head = Layout(dancers=dancers, samplerate=int(self.engine.source.samplerate),
                              start_sample=int(start), rotations=self.engine.rigged)
            for c in chunks:      # the dance style of each chunk: where it changes, for the manifest
                if c.style is not None and (not self.style_changes or self.style_changes[-1]["style"] != c.style):
                    self.style_changes.append({"chunk": int(c.index), "style": c.style})
            item = (head, np.asarray(samples, np.float32),
                    [(c.index, c.joints, c.codes_up, c.codes_down, c.rotations) for c in chunks])
            try:
                self._queue.put(item, block=not self.realtime)
            except queue.Full:
                self._accepting = False
                self._fail("recording stopped: the disk is not keeping up")

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        files = self._files
        next_sync = time.monotonic() + SYNC_S
        try:
            while True:
                try:
                    item = self._queue.get(timeout=SYNC_S)
                except queue.Empty:
                    item = None
                if item is _STOP or (item is None and self.error):
                    break  # stopped, or on_chunk gave up and everything queued is written
                if item is not None:
                    self._write(files, *item)
                if time.monotonic() >= next_sync:
                    files.sync()
                    next_sync = time.monotonic() + SYNC_S
            files.close()
        except (OSError, MidgetError) as exc:
            self._accepting = False
            try:
                files.close(sync=False)
            except OSError:
                pass
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            self._fail(f"recording stopped: {reason} ({self.dir}); "
                       f"`midget recover {self.dir}` rebuilds what was written")
            return
        if self.error:  # stopped by an error raised in on_chunk
            return
        try:
            self.outputs = build_outputs(self.dir, video=self.video, size=self.video_size, note=self.note,
                                         avatar=self.avatar)
            if self.style_changes:
                _set_manifest(self.dir, style_changes=self.style_changes)
        except MidgetError as exc:
            self._fail(f"recording kept as streams only: {exc}")
            return
        self.say(f"recording saved: {self.dir} ({self.outputs['seconds']:.1f} s)")

    def _write(self, files: SessionWriter, head, samples, chunks) -> None:
        if head is not None:
            files.begin(head)
        files.write_audio(samples)
        for index, joints, up, down, rotations in chunks:
            if joints.shape[0] != files.layout.dancers:  # the dancer count changed under us:
                self.skipped += 1                         # the outputs hold the pose over it
                continue
            files.write_chunk(index, joints, up, down, rotations)

    def _fail(self, message: str) -> None:
        self.error = message
        self.say(message)


# ----------------------------------------------------------------------------- reading back

@dataclass
class Streams:
    """What a session directory holds, cut to whole records."""

    layout: Layout
    audio_samples: int
    chunk: np.ndarray        # (R,) chunk numbers
    heard_ms: np.ndarray     # (R,) audio heard (since the recording started) when generated
    joints: np.ndarray       # (R, N, 8, 24, 3) float32
    codes_up: np.ndarray     # (R, N)
    codes_down: np.ndarray   # (R, N)
    rotations: np.ndarray | None = None   # (R, N, 8, 24, 3, 3) float32: a rigged model's; None: joints only


def _whole_records(path: Path, record_bytes: int) -> int:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return 0
    return size // record_bytes


def read_streams(directory) -> Streams:
    """Truncate every stream of a session to its last whole record and read it back."""
    d = Path(directory)
    if not (d / MANIFEST).is_file():
        raise MidgetError(f"{d}: not a recorded session (no {MANIFEST})")
    layout = Layout.read(d / LAYOUT)
    samples, sr = finish_wav(d / AUDIO)
    if sr != layout.samplerate:
        raise MidgetError(f"{d / AUDIO}: sample rate {sr} differs from {LAYOUT} ({layout.samplerate})")
    streams = [(POSES, layout.pose_values * 4), (CODES, layout.code_values * 4)]
    if layout.rotations:
        streams.append((ROTATIONS, layout.rotation_values * 4))
    records = min(_whole_records(d / name, rec) for name, rec in streams)
    rot = None
    try:
        for name, rec in streams:
            with open(d / name, "ab") as f:
                f.truncate(records * rec)
        poses = np.fromfile(d / POSES, dtype="<f4", count=records * layout.pose_values)
        codes = np.fromfile(d / CODES, dtype="<i4", count=records * layout.code_values)
        if layout.rotations:
            rot = np.fromfile(d / ROTATIONS, dtype="<f4", count=records * layout.rotation_values)
    except OSError as exc:
        raise MidgetError(f"{d}: cannot read the pose streams ({exc.strerror or exc})") from None
    n, per = layout.dancers, layout.frames_per_record
    poses = poses.reshape(records, n, per, layout.joints, 3)
    codes = codes.reshape(records, layout.code_values)
    if rot is not None:
        rot = rot.reshape(records, n, per, layout.joints, 3, 3)                    # (R, N, 8, 24, 3, 3)
    return Streams(layout, samples, codes[:, 0].copy(), codes[:, 1].copy(), poses,
                   codes[:, 2:2 + n].astype(np.int64), codes[:, 2 + n:].astype(np.int64), rot)


def frames_on_grid(chunk: np.ndarray, joints: np.ndarray, first_frame: int, frames: int) -> np.ndarray:
    """Chunks (R,) with joints (R, N, 8, J, 3) -> (N, frames, J, 3) from motion frame `first_frame`.

    Frames no chunk covers (chunks the engine skipped to catch up, or the start of a
    recording begun inside a chunk) hold the nearest earlier pose, or the first one.
    """
    r, n, per = joints.shape[:3]
    out = np.zeros((n, frames) + joints.shape[3:], np.float32)
    have = np.zeros(frames, bool)
    for i in range(r):
        lo = int(chunk[i]) * per - first_frame
        a, b = max(lo, 0), min(lo + per, frames)
        if a < b:
            out[:, a:b] = joints[i][:, a - lo:b - lo]
            have[a:b] = True
    if not have.any():
        raise MidgetError("no recorded pose falls inside the recorded audio")
    src = np.where(have, np.arange(frames), -1)
    src = np.maximum.accumulate(src)
    src[src < 0] = np.argmax(have)
    return out[:, src]


def build_outputs(directory, video: bool = False, size=(1280, 720), progress: bool = False,
                  note: str = "", avatar=None) -> dict:
    """session.npz, dancer_K.bvh (and session.mp4) from a session's streams: finalise = recover.
    A rigged model's rotations go into the npz (``rotations``, beside ``joints``) and are the
    BVH's rotations; without them the BVH is IK of the joints.

    The dance covers the recorded audio (the frames a crash cut short are not invented):
    `frames` = the lesser of the audio's length and the last recorded chunk. `note` says
    in the manifest's result why the recording ended early (interrupted, disk full).
    `avatar` (a midget.avatar.Avatar): the video draws the dancers as it.
    """
    from midget.export import save_motion
    from midget.motion import Motion

    d = Path(directory)
    _check_not_recording(d)
    s = read_streams(d)
    lay = s.layout
    if not len(s.chunk):
        raise MidgetError(f"{d}: no pose was recorded")
    audio_frames = int(np.ceil(s.audio_samples / lay.samplerate * lay.fps))
    pose_end = int(s.chunk.max()) * lay.frames_per_record + lay.frames_per_record - lay.first_frame
    frames = min(audio_frames, pose_end)
    if frames <= 0:
        raise MidgetError(f"{d}: the recorded poses and audio do not overlap")
    joints = frames_on_grid(s.chunk, s.joints, lay.first_frame, frames)     # (N, T, 24, 3)
    rotations = (None if s.rotations is None else
                 frames_on_grid(s.chunk, s.rotations, lay.first_frame, frames))  # (N, T, 24, 3, 3)
    one = lay.dancers == 1
    arrays = {"joints": joints[0] if one else joints, "fps": np.float64(lay.fps),
              "codes_up": s.codes_up[:, 0] if one else s.codes_up.T,
              "codes_down": s.codes_down[:, 0] if one else s.codes_down.T,
              "chunk_index": s.chunk.astype(np.int64),
              "timestamps": (s.chunk * lay.frames_per_record - lay.first_frame) / lay.fps,
              "generated_at": s.heard_ms / 1000.0}
    if rotations is not None:
        arrays["rotations"] = rotations[0] if one else rotations
    try:
        tmp = d / (NPZ + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, d / NPZ)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise MidgetError(f"{d / NPZ}: cannot write ({exc.strerror or exc})") from None
    paths = [str(d / NPZ)]
    for k in range(lay.dancers):
        rot = None if rotations is None else rotations[k]
        paths.append(str(save_motion(d / f"dancer_{k}.bvh", Motion(joints[k], lay.fps, rotations=rot))))
    if video:
        from app.video import render_video
        paths.append(render_video(joints, d / VIDEO, audio_path=d / AUDIO, size=size,
                                  fps=lay.fps, progress=progress, rotations=rotations, avatar=avatar)["path"])
    result = {"frames": frames, "seconds": frames / lay.fps, "chunks": int(len(s.chunk)),
              **({"note": note} if note else {}),
              "audio_seconds": s.audio_samples / lay.samplerate, "outputs": paths}
    _update_manifest(d, result)
    return result


def _set_manifest(d: Path, **fields) -> None:
    """Add top-level fields to a finished session's manifest."""
    try:
        manifest = json.loads((d / MANIFEST).read_text())
        manifest.update(fields)
        _write_json(d / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    except (OSError, ValueError) as exc:
        raise MidgetError(f"{d / MANIFEST}: cannot update ({exc})") from None


def _update_manifest(d: Path, result: dict) -> None:
    """The outputs and the finishing time into the manifest; the session is no longer being written."""
    _set_manifest(d, finished=_dt.datetime.now().astimezone().isoformat(timespec="seconds"), result=dict(result))
    try:
        (d / LOCK).unlink(missing_ok=True)
    except OSError as exc:
        raise MidgetError(f"{d / LOCK}: cannot remove ({exc.strerror})") from None


def _check_not_recording(d: Path) -> None:
    """Refuse to rebuild a session another live process is still writing."""
    try:
        pid = int((d / LOCK).read_text().strip())
    except (OSError, ValueError):
        return
    if pid == os.getpid():
        return
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return
    except PermissionError:
        pass
    raise MidgetError(f"{d}: still being recorded by process {pid} "
                      f"(delete {d / LOCK} if that process is not a recorder)")


def new_session_dir(parent) -> Path:
    """A fresh session directory name under `parent`: the local start time, made unique."""
    base = Path(parent) / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d, k = base, 2
    while d.exists():
        d, k = base.with_name(f"{base.name}-{k}"), k + 1
    return d
