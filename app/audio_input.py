"""Audio sources for the live engine: microphone/line-in, a file (played or not), synthetic.

Every source writes into a `RingBuffer` and nothing else: the sounddevice callbacks
only copy their block into the ring and count overflows/underflows (python-sounddevice's
own advice); the engine's worker thread drains the ring. The ring also keeps the
audio clock: `RingBuffer.written` is the number of samples that have arrived since the
start, whether or not the consumer has read them yet, so the engine schedules by
samples received and never by wall time.

Sources share one interface: `start()`, `stop()`, `ring`, `samplerate`, `finished`
(a file or synthetic source has delivered everything), `stats` (overflows, underflows,
blocks). `read_virtual(block)` pulls the next block directly without any device or
clock, for tests, rendering and soak runs ("virtual time"). A source that stops
delivering (device unplugged, file read error) says why in `failed`;
`RecoveringSource` wraps a live input so the clock runs on through silence and the
input is reopened with backoff. Files are streamed from disk (`FileSource`), so a
source's memory does not depend on the length of the file.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from midget.errors import MidgetError

PORTAUDIO_HINT = ("install the PortAudio library (Debian: apt-get install libportaudio2, which "
                  "`make setup` does) or use --input FILE --no-playback")


@dataclass
class SourceStats:
    overflows: int = 0     # input blocks the device reported as overflowed
    underflows: int = 0    # output blocks the device ran dry on (file playback)
    dropped: int = 0       # samples the ring discarded because the consumer fell behind
    blocks: int = 0


class RingBuffer:
    """Single-producer single-consumer ring of mono float32 samples.

    `write` never blocks and never allocates: when the consumer is a whole ring
    behind, the oldest unread samples are dropped (counted), which is what a live
    show wants. `read` returns (first_sample_index, samples) so the consumer knows
    exactly where in the audio clock it is, even after a drop.
    """

    def __init__(self, capacity: int):
        self.buf = np.zeros(int(capacity), dtype=np.float32)
        self.capacity = int(capacity)
        self.written = 0      # samples ever written (the audio clock)
        self.read_pos = 0     # samples ever consumed or dropped
        self.dropped = 0
        self.last_write = 0.0  # perf_counter() of the newest write (latency measurement)
        self._lock = threading.Lock()

    def write(self, block: np.ndarray) -> None:
        n = len(block)
        with self._lock:
            if n >= self.capacity:  # keep only the newest capacity samples
                skip = n - self.capacity
                block, n = block[skip:], self.capacity
                self.written += skip
            start = self.written % self.capacity
            first = min(n, self.capacity - start)
            self.buf[start:start + first] = block[:first]
            self.buf[:n - first] = block[first:]
            self.written += n
            behind = self.written - self.read_pos - self.capacity
            if behind > 0:
                self.dropped += behind
                self.read_pos += behind
            self.last_write = time.perf_counter()

    def available(self) -> int:
        with self._lock:
            return self.written - self.read_pos

    def read(self, max_samples: int | None = None) -> tuple[int, np.ndarray]:
        with self._lock:
            n = self.written - self.read_pos
            if max_samples is not None:
                n = min(n, max_samples)
            start_index = self.read_pos
            start = start_index % self.capacity
            first = min(n, self.capacity - start)
            out = np.concatenate([self.buf[start:start + first], self.buf[:n - first]])
            self.read_pos += n
        return start_index, out


def _downmix(block: np.ndarray) -> np.ndarray:
    return block[:, 0] if block.shape[1] == 1 else block.mean(axis=1)


def import_sounddevice():
    """sounddevice, or a one-line MidgetError saying how to get PortAudio."""
    try:
        import sounddevice
    except OSError as exc:
        raise MidgetError(f"audio unavailable: {exc}; {PORTAUDIO_HINT}") from None
    return sounddevice


def list_devices() -> str:
    sd = import_sounddevice()
    return str(sd.query_devices())


def find_input_device(sd, name: str | None):
    """Index of the input device whose name contains `name` (None: the default input)."""
    try:
        devices = sd.query_devices()
    except Exception as exc:  # PortAudio errors come in several types
        raise MidgetError(f"cannot list audio devices ({exc}); {PORTAUDIO_HINT}") from None
    inputs = [(i, d) for i, d in enumerate(devices) if d["max_input_channels"] > 0]
    if not inputs:
        raise MidgetError("no audio input device found; connect one, or use --input FILE "
                          "(see --list-devices)")
    if name is None:
        default = sd.default.device[0] if isinstance(sd.default.device, (list, tuple)) else sd.default.device
        if default is None or default < 0 or devices[default]["max_input_channels"] <= 0:
            return inputs[0][0]
        return default
    hits = [i for i, d in inputs if name.lower() in d["name"].lower()]
    if not hits:
        names = ", ".join(repr(d["name"]) for _, d in inputs)
        raise MidgetError(f"no input device matches {name!r}; available: {names}")
    return hits[0]


class _Source:
    samplerate: int

    def __init__(self, ring_seconds: float):
        self.ring = RingBuffer(int(self.samplerate * ring_seconds))
        self.stats = SourceStats()
        self.finished = False
        self.failed = ""       # why the source stopped delivering (device gone, read error)

    def start(self) -> None: ...

    def stop(self) -> None: ...

    @property
    def clock_samples(self) -> int:
        """Samples received so far: the audio clock."""
        return self.ring.written


class MicSource(_Source):
    """Microphone or line-in through sounddevice."""

    def __init__(self, device: str | None = None, samplerate: int | None = None,
                 blocksize: int = 256, latency: str | float = "low", ring_seconds: float = 10.0):
        self.sd = import_sounddevice()
        self.device = find_input_device(self.sd, device)
        info = self.sd.query_devices(self.device)
        self.name = info["name"]
        self.samplerate = int(samplerate or info["default_samplerate"])
        self.blocksize, self.latency = blocksize, latency
        super().__init__(ring_seconds)
        self.stream = None
        self._closing = False

    def _callback(self, indata, frames, time_info, status):  # audio thread: copy and count only
        if status.input_overflow:
            self.stats.overflows += 1
        self.stats.blocks += 1
        self.ring.write(indata[:, 0] if indata.shape[1] == 1 else indata.mean(axis=1))

    def _finished(self) -> None:  # PortAudio: the stream became inactive
        if not self._closing:
            self.failed = f"input device {self.name!r} stopped"

    def start(self) -> None:
        self._closing = False
        try:
            self.stream = self.sd.InputStream(device=self.device, channels=1, samplerate=self.samplerate,
                                              blocksize=self.blocksize, latency=self.latency,
                                              dtype="float32", callback=self._callback,
                                              finished_callback=self._finished)
            self.stream.start()
        except Exception as exc:
            raise MidgetError(f"cannot open input device {self.name!r}: {exc}") from None

    def stop(self) -> None:
        self._closing = True
        if self.stream is not None:
            try:
                self.stream.stop()
            finally:
                self.stream.close()
                self.stream = None


class _BlockSource(_Source):
    """A source that yields its audio block by block: played, fed at real-time pace, or
    pulled in virtual time. Subclasses provide `_read(n)` -> (channels (k, C), mono (k,))."""

    channels: int = 1

    def __init__(self, playback: bool, blocksize: int, ring_seconds: float):
        self.playback, self.blocksize = playback, blocksize
        super().__init__(ring_seconds)
        self._stream = None
        self._thread = None
        self._stop = threading.Event()

    def _read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _next(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n frames; in the device and feeder threads a failure marks the source
        failed (`failed` says why) instead of escaping into PortAudio or killing the thread."""
        try:
            return self._read(n)
        except Exception as exc:
            self.failed = str(exc) if isinstance(exc, MidgetError) else f"{type(exc).__name__}: {exc}"
            empty = np.zeros((0, self.channels), np.float32)
            return empty, empty[:, 0]

    def read_virtual(self, n: int | None = None) -> np.ndarray:
        """Pull the next block with no device and no clock (virtual time); a read error
        raises here (the caller decides what a failed source means)."""
        _, mono = self._read(n or self.blocksize)
        if len(mono):
            self.ring.write(mono)
            self.stats.blocks += 1
        return mono

    def _out_callback(self, outdata, frames, time_info, status):  # audio thread
        if status.output_underflow:
            self.stats.underflows += 1
        chans, mono = self._next(frames)
        n = len(mono)
        outdata[:n] = chans[:, :outdata.shape[1]] if chans.shape[1] >= outdata.shape[1] else chans[:, :1]
        outdata[n:] = 0
        if n:
            self.ring.write(mono)
        self.stats.blocks += 1

    def _feed(self) -> None:
        t0 = time.perf_counter()
        sent = 0
        while not self._stop.is_set() and not self.finished and not self.failed:
            _, mono = self._next(self.blocksize)
            if len(mono):
                self.ring.write(mono)
                self.stats.blocks += 1
            sent += len(mono)
            ahead = sent / self.samplerate - (time.perf_counter() - t0)
            if ahead > 0:
                self._stop.wait(ahead)

    def start(self) -> None:
        self._stop.clear()
        if self.playback:
            sd = import_sounddevice()
            try:
                self._stream = sd.OutputStream(samplerate=self.samplerate, channels=min(self.channels, 2),
                                               blocksize=self.blocksize, dtype="float32",
                                               callback=self._out_callback)
                self._stream.start()
            except Exception as exc:
                raise MidgetError(f"cannot open audio output for playback ({exc}); use --no-playback") from None
        else:
            self._thread = threading.Thread(target=self._feed, name="file-feeder", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._stream is not None:
            self._stream.stop()
            self._stream.close()
            self._stream = None
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None


class ArraySource(_BlockSource):
    """Audio already in memory (a synthetic signal, a test), fed in real time.

    With `playback`, the sound card's output callback is the clock: each block it plays
    is copied into the ring at the same moment. Without playback, a feeder thread
    writes blocks at real-time pace (or `read_virtual` pulls them with no clock at all).
    """

    def __init__(self, audio: np.ndarray, samplerate: int, playback: bool = False,
                 blocksize: int = 512, ring_seconds: float = 10.0, loop: bool = False):
        audio = np.asarray(audio, dtype=np.float32)
        self.audio = audio if audio.ndim == 2 else audio[:, None]  # (N, channels) for playback
        self.channels = self.audio.shape[1]
        self.mono = _downmix(self.audio).astype(np.float32)
        self.samplerate = int(samplerate)
        self.loop = loop
        super().__init__(playback, blocksize, ring_seconds)
        self.pos = 0

    @property
    def duration(self) -> float:
        return len(self.mono) / self.samplerate

    def _read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n frames (channels, mono); shorter or empty at the end."""
        if self.loop and self.pos >= len(self.mono):
            self.pos = 0
        a, b = self.pos, min(self.pos + n, len(self.mono))
        self.pos = b
        if b >= len(self.mono) and not self.loop:
            self.finished = True
        return self.audio[a:b], self.mono[a:b]


class FileSource(_BlockSource):
    """An audio file streamed from disk block by block: memory stays bounded however long
    the file (a three-hour set holds one block, not three hours, in memory).

    The file is checked when opened (missing, empty, corrupt, unsupported codec, a WAV
    cut short: one-line MidgetErrors); a file whose compressed stream ends before its
    header said simply ends there (`warning` says so). `start=N` begins at frame N, so
    a reopened file goes on where it stopped. The file stays open
    across stop/start (another model takes over the same source); it closes with the
    source object.
    """

    def __init__(self, path, playback: bool = False, blocksize: int = 512,
                 ring_seconds: float = 10.0, start: int = 0):
        from midget.audio.io import AudioStream

        self.path = str(path)
        self.file = AudioStream(path, mono=False, strict=False)
        self.samplerate, self.channels = self.file.samplerate, self.file.channels
        super().__init__(playback, blocksize, ring_seconds)
        if self.file.frames <= 0:              # libsndfile counts none: make sure there are some
            self.file.read(1)                  # (raises for a file without samples)
            self.file.seek(0)
        if start:
            self.file.seek(start)
        self._lock = threading.Lock()

    @property
    def duration(self) -> float:
        return self.file.duration

    @property
    def pos(self) -> int:
        """Frames of the file delivered so far."""
        return self.file.pos

    @property
    def warning(self) -> str:
        return self.file.warning

    def _read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            chans = self.file.read(n)
        if len(chans) < n:
            self.finished = True
        return chans, _downmix(chans)


class RecoveringSource(_Source):
    """A live input that survives its device: when the inner source fails (it raises,
    reports `failed`, or delivers nothing for `stall_s` while running), the audio
    clock keeps running on silence, so the engine keeps dancing and rendering, and the
    input is reopened with exponential backoff (`backoff_s` doubling up to
    `max_backoff_s`) until it is back. The wrapped source writes straight into this
    source's ring and statistics: one clock and one set of counters across reopenings.

    Backoff is timed by the audio clock (samples of silence), so virtual-time runs
    retry deterministically; in real time the silence is written at real-time pace.
    `reopen(previous)` builds the replacement (a file resumes at `previous.pos`).
    """

    def __init__(self, reopen, first=None, backoff_s: float = 0.5, max_backoff_s: float = 8.0,
                 stall_s: float = 1.0, ring_seconds: float = 10.0):
        self.reopen_fn = reopen
        self.inner = first if first is not None else reopen(None)   # the first open fails loudly
        self._failed_source = None
        self._started = 0.0
        self.samplerate = self.inner.samplerate
        super().__init__(ring_seconds)
        self.backoff_s, self.max_backoff_s, self.stall_s = backoff_s, max_backoff_s, stall_s
        self._adopt(self.inner)
        self.lost = 0                # times the input was lost
        self.reopened = 0            # times it came back
        self.last_error = ""
        self.silence_samples = 0     # samples of silence written while the input was away
        self._wait = backoff_s       # current backoff
        self._since_try = 0          # silence samples since the last reopening attempt
        self._thread = None
        self._stop = threading.Event()

    # ------------------------------------------------------------------ state

    @property
    def ok(self) -> bool:
        return self.inner is not None

    @property
    def finished(self) -> bool:
        return self.inner is not None and self.inner.finished

    @finished.setter
    def finished(self, value) -> None:  # _Source.__init__ sets it; the inner source decides
        pass

    @property
    def retry_in_s(self) -> float:
        """Seconds of audio clock until the next reopening attempt (0 when the input is up)."""
        return 0.0 if self.ok else max(0.0, self._wait - self._since_try / self.samplerate)

    def status(self) -> str:
        """One line for the HUD: empty while the input is up."""
        if self.ok:
            return ""
        return (f"input lost ({self.last_error}); dancing to silence, "
                f"reopening in {self.retry_in_s:.1f} s")

    def _adopt(self, src) -> None:
        src.ring, src.stats = self.ring, self.stats
        self.inner = src

    def _lose(self, reason: str) -> None:
        src, self.inner = self.inner, None
        self._failed_source = src
        self.lost += 1
        self.last_error = reason
        self._wait, self._since_try = self.backoff_s, 0
        try:
            src.stop()
        except Exception:   # a vanished device may fail to close as well
            pass

    def _try_reopen(self) -> bool:
        self._since_try = 0
        try:
            src = self.reopen_fn(self._failed_source)
            if src.samplerate != self.samplerate:
                raise MidgetError(f"input came back at {src.samplerate} Hz, the session runs at "
                                  f"{self.samplerate} Hz")
            self._adopt(src)
            if self._thread is not None:
                src.start()
        except Exception as exc:
            self.inner = None
            self.last_error = str(exc) if isinstance(exc, MidgetError) else f"{type(exc).__name__}: {exc}"
            self._wait = min(self._wait * 2, self.max_backoff_s)
            return False
        self.reopened += 1
        self._wait = self.backoff_s
        return True

    def _silence(self, n: int) -> np.ndarray:
        block = np.zeros(n, np.float32)
        self.ring.write(block)
        self.silence_samples += n
        self._since_try += n
        return block

    # ------------------------------------------------------------------ virtual time

    def read_virtual(self, n: int | None = None) -> np.ndarray:
        n = n or getattr(self.inner or self._failed_source, "blocksize", 512)
        if self.inner is None and self._since_try >= self._wait * self.samplerate:
            self._try_reopen()
        if self.inner is not None:
            try:
                if self.inner.failed:
                    raise MidgetError(self.inner.failed)
                return self.inner.read_virtual(n)
            except Exception as exc:
                self._lose(str(exc) if isinstance(exc, MidgetError) else f"{type(exc).__name__}: {exc}")
        return self._silence(n)

    # ------------------------------------------------------------------ real time

    def start(self) -> None:
        self._stop.clear()
        if self.inner is not None:       # else the watcher reopens it
            self.inner.start()
        self._started = time.perf_counter()
        self._thread = threading.Thread(target=self._watch, name="input-watch", daemon=True)
        self._thread.start()

    def _watch(self, period: float = 0.01) -> None:
        """Watch the inner source; while it is away, write silence at real-time pace."""
        lost_at, written = time.perf_counter(), 0     # (started while the input was away)
        while not self._stop.wait(period):
            now = time.perf_counter()
            if self.inner is not None:
                quiet = now - max(self.ring.last_write, self._started)
                why = self.inner.failed or (f"no audio for {quiet:.1f} s" if quiet > self.stall_s
                                            and not self.inner.finished else "")
                if not why:
                    continue
                self._lose(why)
                lost_at, written = now, 0
            due = int((now - lost_at) * self.samplerate) - written
            if due > 0:
                self._silence(due)
                written += due
            if self._since_try >= self._wait * self.samplerate and self._try_reopen():
                self._started = time.perf_counter()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.inner is not None:
            self.inner.stop()


def open_source(spec: str, playback: bool = True, samplerate: int | None = None,
                blocksize: int = 256, latency: str | float = "low", start: int = 0) -> _Source:
    """`mic`, `mic:NAME`, `synthetic[:STYLE]`, or a file path -> a source (not started).

    A file is streamed from disk (bounded memory), from frame `start`.
    """
    if spec == "mic" or spec.startswith("mic:"):
        return MicSource(spec[4:] or None, samplerate, blocksize, latency)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        from midget.data.synthetic import render_song
        audio, sr = render_song(style=spec[10:] or None, seconds=120.0, seed=0)
        return ArraySource(audio, sr, playback=playback, blocksize=blocksize, loop=True)
    return FileSource(Path(spec), playback=playback, blocksize=blocksize, start=start)


def open_live_source(spec: str, playback: bool = True, samplerate: int | None = None,
                     blocksize: int = 256, latency: str | float = "low") -> RecoveringSource:
    """`open_source` wrapped to survive the input going away: reopened with backoff (a
    device by the same name and rate, a file from where it stopped)."""
    def reopen(previous):
        rate = samplerate if previous is None else previous.samplerate
        start = getattr(previous, "pos", 0) if isinstance(previous, FileSource) else 0
        return open_source(spec, playback, rate, blocksize, latency, start=start)
    return RecoveringSource(reopen)
