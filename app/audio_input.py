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
clock, for tests, rendering and soak runs ("virtual time").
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

    def _callback(self, indata, frames, time_info, status):  # audio thread: copy and count only
        if status.input_overflow:
            self.stats.overflows += 1
        self.stats.blocks += 1
        self.ring.write(indata[:, 0] if indata.shape[1] == 1 else indata.mean(axis=1))

    def start(self) -> None:
        try:
            self.stream = self.sd.InputStream(device=self.device, channels=1, samplerate=self.samplerate,
                                              blocksize=self.blocksize, latency=self.latency,
                                              dtype="float32", callback=self._callback)
            self.stream.start()
        except Exception as exc:
            raise MidgetError(f"cannot open input device {self.name!r}: {exc}") from None

    def stop(self) -> None:
        if self.stream is not None:
            self.stream.stop()
            self.stream.close()
            self.stream = None


class ArraySource(_Source):
    """Audio already in memory (a loaded file or a synthetic signal), fed in real time.

    With `playback`, the sound card's output callback is the clock: each block it plays
    is copied into the ring at the same moment. Without playback, a feeder thread
    writes blocks at real-time pace (or `read_virtual` pulls them with no clock at all).
    """

    def __init__(self, audio: np.ndarray, samplerate: int, playback: bool = False,
                 blocksize: int = 512, ring_seconds: float = 10.0, loop: bool = False):
        audio = np.asarray(audio, dtype=np.float32)
        self.audio = audio if audio.ndim == 2 else audio[:, None]  # (N, channels) for playback
        self.mono = _downmix(self.audio).astype(np.float32)
        self.samplerate = int(samplerate)
        self.playback, self.blocksize, self.loop = playback, blocksize, loop
        super().__init__(ring_seconds)
        self.pos = 0
        self._stream = None
        self._thread = None
        self._stop = threading.Event()

    @property
    def duration(self) -> float:
        return len(self.mono) / self.samplerate

    def _next(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n frames (channels, mono); shorter or empty at the end."""
        if self.loop and self.pos >= len(self.mono):
            self.pos = 0
        a, b = self.pos, min(self.pos + n, len(self.mono))
        self.pos = b
        if b >= len(self.mono) and not self.loop:
            self.finished = True
        return self.audio[a:b], self.mono[a:b]

    def read_virtual(self, n: int | None = None) -> np.ndarray:
        """Pull the next block with no device and no clock (virtual time)."""
        _, mono = self._next(n or self.blocksize)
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
        while not self._stop.is_set() and not self.finished:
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
                self._stream = sd.OutputStream(samplerate=self.samplerate, channels=min(self.audio.shape[1], 2),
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


def open_source(spec: str, playback: bool = True, samplerate: int | None = None,
                blocksize: int = 256, latency: str | float = "low") -> _Source:
    """`mic`, `mic:NAME`, `synthetic[:STYLE]`, or a file path -> a source (not started)."""
    if spec == "mic" or spec.startswith("mic:"):
        return MicSource(spec[4:] or None, samplerate, blocksize, latency)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        from midget.data.synthetic import render_song
        audio, sr = render_song(style=spec[10:] or None, seconds=120.0, seed=0)
        return ArraySource(audio, sr, playback=playback, blocksize=blocksize, loop=True)
    path = Path(spec)
    from midget.audio.io import load_audio
    audio, sr = load_audio(path, mono=False)
    return ArraySource(audio, sr, playback=playback, blocksize=blocksize)
