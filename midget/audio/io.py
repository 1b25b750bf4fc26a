"""Reading audio files: any format libsndfile reads, any rate, any channel count.

`load_audio` returns float32 samples in [-1, 1] for integer files (float files
are passed through unscaled, so clipped material keeps its overs). Resampling
uses soxr (a band-limited polyphase resampler), never linear interpolation.
`AudioStream` reads the same files block by block, with the same checks, so a
file of any length (a three-hour set) is played, recorded or danced to in
bounded memory; `load_audio` is that stream read to the end.

Bad files raise a one-line `MidgetError` naming the file: missing, empty
(0 bytes), no samples, truncated (the header promises more than the file
holds), corrupt, in a container or codec libsndfile cannot decode (an MP4/AAC
file, MP3 or WMA inside a WAV), or containing non-finite samples. A file named
with the wrong extension is read by its content. Non-finite samples (NaN/inf,
possible only in float files) are refused rather than silently zeroed: a file
that holds them is damaged, and training on a patched copy would hide that. The
live path is different: the engine replaces non-finite input with 0 and counts
it, because a glitch in a live stream must not stop the show. An Ogg stream
states no length, so an Ogg file cut at a page boundary reads as a shorter file.
The MP3 decoder's own notes on damaged frames are kept off the terminal; the
error says what is wrong.
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
import tempfile

import numpy as np
import soundfile as sf
import soxr

from midget.errors import MidgetError

# Extensions libsndfile 1.2 decodes (it sniffs the content; these are for messages).
SUPPORTED_EXTENSIONS = (".wav", ".wave", ".flac", ".ogg", ".oga", ".opus", ".mp3",
                        ".aif", ".aiff", ".aifc", ".au", ".caf", ".w64", ".rf64")

RESAMPLE_QUALITY = "HQ"
BLOCK = 1 << 16                      # frames per read when a whole file is loaded
MPEG_FORMATS = ("MP3", "MPEG")      # libsndfile's names for MPEG audio (decoded by libmpg123)

# WAV format tags libsndfile decodes, and names for common ones it does not.
_WAV_DECODED = {0x0001, 0x0002, 0x0003, 0x0006, 0x0007, 0x0011, 0x0031, 0x0040, 0xFFFE}
_WAV_CODECS = {0x0050: "MPEG audio", 0x0055: "MPEG Layer 3", 0x00FF: "AAC", 0x1610: "AAC",
               0x0161: "Windows Media Audio", 0x0162: "Windows Media Audio Pro",
               0x2000: "AC-3", 0x2001: "DTS"}
# Containers recognised by their first bytes: (offset, magic, name).
_CONTAINERS = ((4, b"ftyp", "MP4/M4A (AAC or ALAC)"), (0, b"\x30\x26\xb2\x75", "ASF/WMA"),
               (0, b"MThd", "MIDI (notes, not audio)"), (0, b"\x1a\x45\xdf\xa3", "Matroska/WebM"))
CONVERT_HINT = "convert it to WAV, FLAC, Ogg or MP3 (e.g. ffmpeg -i IN out.wav)"


def load_audio(path, sr: int | None = None, mono: bool = True) -> tuple[np.ndarray, int]:
    """Read an audio file; returns (samples, sample_rate).

    samples: float32, shape (n,) when `mono` (channels averaged, so a 5.1 file
    becomes the mean of its six channels) or (n, channels) otherwise.
    `sr`: resample to this rate with soxr; None keeps the file's rate.
    """
    with AudioStream(path, mono=mono, quiet=True) as stream:
        data = stream.read_all()
        file_sr = stream.samplerate
    if sr is not None and int(sr) != file_sr:
        data = resample(data, file_sr, int(sr))
        file_sr = int(sr)
    return np.ascontiguousarray(data, dtype=np.float32), int(file_sr)


class AudioStream:
    """An audio file read block by block (bounded memory), with `load_audio`'s checks.

    The file-level problems (missing, empty, corrupt header, unsupported codec, a WAV
    whose header promises more data than the file holds) raise at construction; a
    decoding failure raises from the `read` that meets it. With `strict` (files read
    whole), the end of the stream raises too when the file held fewer frames than its
    header promised or non-finite samples; without it (a file played live) the end is
    just the end, the shortfall is noted in `warning`, and non-finite samples pass
    through for the live path to replace. A file without samples always raises.
    `read` returns float32 (k,) blocks when `mono` (channels averaged) or
    (k, channels); an empty block means the end. `quiet` keeps the MP3 decoder's
    notes off the terminal during reads too (it always does while opening); leave it
    off where other threads write to stderr, since the notes are silenced process-wide.
    """

    def __init__(self, path, mono: bool = True, strict: bool = True, quiet: bool = False):
        self.path = os.fspath(path)
        self.mono, self.strict = mono, strict
        self.warning = ""
        info = _open_info(self.path)
        self.format = info.format
        self.samplerate, self.channels = int(info.samplerate), int(info.channels)
        self._quiet = quiet and self.format in MPEG_FORMATS
        self._declared = _declared_frames(self.path, info)
        if self.format in ("WAV", "WAVEX") and self._declared is not None and info.frames < self._declared:
            raise MidgetError(f"{self.path}: truncated: the header declares {self._declared} frames, "
                              f"only {info.frames} are present")
        self.frames = int(info.frames)      # libsndfile's count (an estimate for some formats)
        try:
            with _quiet_stderr(self.format in MPEG_FORMATS):
                self._file = sf.SoundFile(self.path)
        except (sf.LibsndfileError, RuntimeError) as exc:
            raise MidgetError(f"{self.path}: corrupt or unreadable audio ({_lib_message(exc)})") from None
        self.pos = 0                         # frames delivered so far
        self.nonfinite = 0

    @property
    def duration(self) -> float:
        return self.frames / self.samplerate

    def read(self, n: int) -> np.ndarray:
        """The next n frames (fewer at the end, empty after it)."""
        try:
            with _quiet_stderr(self._quiet):
                data = self._file.read(int(n), dtype="float32", always_2d=True)
        except (sf.LibsndfileError, RuntimeError, ValueError) as exc:
            # the header opened but the data did not decode: cut short or damaged
            raise MidgetError(f"{self.path}: truncated or corrupt audio ({_lib_message(exc)})") from None
        if self.strict and len(data) and not np.isfinite(data).all():
            self.nonfinite += int(data.size - np.count_nonzero(np.isfinite(data)))
        self.pos += len(data)
        if len(data) < n:            # the end: what the whole file says is known now
            self._check_end()
        return downmix(data) if self.mono else data

    def _check_end(self) -> None:
        if self.pos == 0:
            raise MidgetError(f"{self.path}: no audio samples (zero-length {self.format} file)")
        if self._declared is not None and self.pos < self._declared:
            short = (f"{self.path}: truncated: the header declares {self._declared} frames, "
                     f"only {self.pos} are present")
            if self.strict:
                raise MidgetError(short)
            self.warning = short
        if self.nonfinite:
            raise MidgetError(f"{self.path}: {self.nonfinite} non-finite samples (NaN/inf); "
                              "the file is corrupt")

    def blocks(self, n: int = BLOCK):
        """Blocks of n frames until the end (the end's checks included)."""
        while True:
            block = self.read(n)
            if not len(block):
                return
            yield block

    def __iter__(self):
        return self.blocks(BLOCK)

    def read_all(self) -> np.ndarray:
        """Everything left, in one array (filled block by block: no second copy)."""
        shape = (self.frames - self.pos,) if self.mono else (self.frames - self.pos, self.channels)
        out = np.empty((max(shape[0], 0),) + shape[1:], np.float32)
        n, extra = 0, []
        for block in self:
            k = min(len(block), len(out) - n)
            out[n:n + k] = block[:k]
            n += k
            if k < len(block):           # the decoder found more than libsndfile counted
                extra.append(block[k:])
        return np.concatenate([out[:n], *extra]) if extra else out[:n]

    def seek(self, frame: int) -> None:
        self._file.seek(int(frame))
        self.pos = int(frame)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "AudioStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def downmix(data: np.ndarray) -> np.ndarray:
    """(n,) or (n, channels) -> (n,) float32, the mean of the channels."""
    data = np.asarray(data)
    if data.ndim == 1:
        return data.astype(np.float32, copy=False)
    if data.shape[1] == 1:
        return np.ascontiguousarray(data[:, 0], dtype=np.float32)
    return data.mean(axis=1, dtype=np.float64).astype(np.float32)


def resample(data: np.ndarray, sr_in: int, sr_out: int) -> np.ndarray:
    """Whole-array band-limited resampling with soxr; (n,) or (n, channels)."""
    if sr_in <= 0 or sr_out <= 0:
        raise MidgetError(f"sample rate must be positive, got {sr_in} -> {sr_out}")
    if sr_in == sr_out:
        return data
    return soxr.resample(np.ascontiguousarray(data, dtype=np.float32), sr_in, sr_out,
                         quality=RESAMPLE_QUALITY)


def _open_info(path: str):
    """sf.info with the file-level checks first, so each failure gets its own message."""
    if not os.path.exists(path):
        raise MidgetError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MidgetError(f"{path}: is a directory, not an audio file")
    if not os.path.isfile(path):
        raise MidgetError(f"{path}: not a regular file")
    if os.path.getsize(path) == 0:
        raise MidgetError(f"{path}: empty file (0 bytes)")
    try:
        with _quiet_stderr(path.lower().endswith(".mp3")):
            return sf.info(path)
    except (sf.LibsndfileError, RuntimeError) as exc:
        why = _unsupported(path)
        if why:
            raise MidgetError(f"{path}: {why}; {CONVERT_HINT}") from None
        raise MidgetError(f"{path}: corrupt or unreadable audio ({_lib_message(exc)})") from None


def _unsupported(path: str) -> str | None:
    """Why libsndfile cannot read a file it refused, when the reason is a known format."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        return f"cannot read ({exc.strerror or exc})"
    ext = os.path.splitext(path)[1].lower()
    for offset, magic, name in _CONTAINERS:
        if head[offset:offset + len(magic)] == magic:
            return f"unsupported audio format {ext!r} ({name})" if ext not in SUPPORTED_EXTENSIONS \
                else f"unsupported audio format: the file is {name} despite its {ext} name"
    if ext and ext not in SUPPORTED_EXTENSIONS:
        return f"unsupported audio format {ext!r} (readable: wav, flac, ogg, mp3, aiff, ...)"
    tag = _wav_format_tag(path)
    if tag is not None and tag not in _WAV_DECODED:
        name = _WAV_CODECS.get(tag, "unknown codec")
        return f"unsupported codec in a WAV file: format tag 0x{tag:04X} ({name})"
    return None


def _lib_message(exc: Exception) -> str:
    msg = " ".join(str(exc).split())
    # libsndfile prefixes "Error opening '<path>': "; the path is already in our message.
    if ": " in msg and msg.startswith("Error opening"):
        msg = msg.split(": ", 1)[1]
    if "does not exist or is not a regular file" in msg:  # what it says of undecodable MP3
        msg = "no decodable audio stream"
    return msg.rstrip(".")


@contextlib.contextmanager
def _quiet_stderr(enabled: bool = True):
    """Send what native code writes to file descriptor 2 to a scratch file meanwhile.

    libmpg123 prints notes about damaged frames straight to stderr; the one-line error
    raised afterwards is the message. Process-wide, so used only around decoder calls
    in threads that own the terminal.
    """
    if not enabled:
        yield
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _declared_frames(path: str, info) -> int | None:
    """Frames the header promises, when it says so independently of the file size.

    libsndfile quietly shortens a WAV whose data chunk runs past the end of the
    file, so the RIFF header is read directly; for other formats libsndfile's own
    count (e.g. an MP3's Xing header) is the promise.
    """
    if info.format in ("WAV", "WAVEX"):
        return _wav_declared_frames(path)
    return info.frames if info.frames > 0 else None


def _wav_chunks(path: str):
    """(chunk id, size, payload or None) of a RIFF/WAVE file; payload read for 'fmt '."""
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return
        while True:
            chunk = fh.read(8)
            if len(chunk) < 8:
                return
            cid, size = chunk[:4], struct.unpack("<I", chunk[4:])[0]
            if cid == b"fmt ":
                yield cid, size, fh.read(size)
                fh.seek(size & 1, os.SEEK_CUR)
            else:
                yield cid, size, None
                if cid == b"data":
                    return
                fh.seek(size + (size & 1), os.SEEK_CUR)


def _wav_format_tag(path: str) -> int | None:
    try:
        for cid, _, payload in _wav_chunks(path):
            if cid == b"fmt " and len(payload) >= 2:
                return struct.unpack("<H", payload[:2])[0]
    except OSError:
        pass
    return None


def _wav_declared_frames(path: str) -> int | None:
    """Frames declared by a RIFF/WAVE 'data' chunk, or None if not stated."""
    block_align = None
    for cid, size, payload in _wav_chunks(path):
        if cid == b"fmt " and len(payload) >= 14:
            block_align = struct.unpack("<H", payload[12:14])[0]
        elif cid == b"data":
            # 0 and 0xFFFFFFFF mark a stream written without a final size.
            if not block_align or size in (0, 0xFFFFFFFF):
                return None
            return size // block_align
    return None
