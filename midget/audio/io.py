"""Reading audio files: any format libsndfile reads, any rate, any channel count.

`load_audio` returns float32 samples in [-1, 1] for integer files (float files
are passed through unscaled, so clipped material keeps its overs). Resampling
uses soxr (a band-limited polyphase resampler), never linear interpolation.

Bad files raise a one-line `MidgetError` naming the file: missing, empty
(0 bytes), no samples, truncated (the header promises more than the file
holds), corrupt or in a format libsndfile cannot decode, or containing
non-finite samples. Non-finite samples (NaN/inf, possible only in float files)
are refused rather than silently zeroed: a file that holds them is damaged,
and training on a patched copy would hide that. The live path is different:
`MusicFrontend.push` replaces non-finite input with 0 and counts it, because a
glitch in a live stream must not stop the show.
"""

from __future__ import annotations

import os
import struct

import numpy as np
import soundfile as sf
import soxr

from midget.errors import MidgetError

# Extensions libsndfile 1.2 decodes (it sniffs the content; these are for messages).
SUPPORTED_EXTENSIONS = (".wav", ".wave", ".flac", ".ogg", ".oga", ".opus", ".mp3",
                        ".aif", ".aiff", ".aifc", ".au", ".caf", ".w64", ".rf64")

RESAMPLE_QUALITY = "HQ"


def load_audio(path, sr: int | None = None, mono: bool = True) -> tuple[np.ndarray, int]:
    """Read an audio file; returns (samples, sample_rate).

    samples: float32, shape (n,) when `mono` (channels averaged, so a 5.1 file
    becomes the mean of its six channels) or (n, channels) otherwise.
    `sr`: resample to this rate with soxr; None keeps the file's rate.
    """
    path = os.fspath(path)
    info = _open_info(path)
    try:
        data, file_sr = sf.read(path, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError) as exc:
        # the header opened but the data did not decode: cut short or damaged
        raise MidgetError(f"{path}: truncated or corrupt audio ({_lib_message(exc)})") from None
    n = data.shape[0]
    if n == 0:
        raise MidgetError(f"{path}: no audio samples (zero-length {info.format} file)")
    declared = _declared_frames(path, info)
    if declared is not None and n < declared:
        raise MidgetError(f"{path}: truncated: the header declares {declared} frames, "
                          f"only {n} are present")
    bad = int(data.size - np.count_nonzero(np.isfinite(data)))
    if bad:
        raise MidgetError(f"{path}: {bad} non-finite samples (NaN/inf); the file is corrupt")
    if mono:
        data = downmix(data)
    if sr is not None and int(sr) != file_sr:
        data = resample(data, file_sr, int(sr))
        file_sr = int(sr)
    return np.ascontiguousarray(data, dtype=np.float32), int(file_sr)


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
    if os.path.getsize(path) == 0:
        raise MidgetError(f"{path}: empty file (0 bytes)")
    try:
        return sf.info(path)
    except (sf.LibsndfileError, RuntimeError) as exc:
        ext = os.path.splitext(path)[1].lower()
        if ext and ext not in SUPPORTED_EXTENSIONS:
            raise MidgetError(f"{path}: unsupported audio format {ext!r} (readable: wav, flac, "
                              f"ogg, mp3, aiff, ...)") from None
        raise MidgetError(f"{path}: corrupt or unreadable audio ({_lib_message(exc)})") from None


def _lib_message(exc: Exception) -> str:
    msg = " ".join(str(exc).split())
    # libsndfile prefixes "Error opening '<path>': "; the path is already in our message.
    if ": " in msg and msg.startswith("Error opening"):
        msg = msg.split(": ", 1)[1]
    return msg.rstrip(".")


def _declared_frames(path: str, info) -> int | None:
    """Frames the header promises, when it says so independently of the file size.

    libsndfile quietly shortens a WAV whose data chunk runs past the end of the
    file, so the RIFF header is read directly; for other formats libsndfile's own
    count (e.g. an MP3's Xing header) is the promise.
    """
    if info.format in ("WAV", "WAVEX"):
        return _wav_declared_frames(path)
    return info.frames if info.frames > 0 else None


def _wav_declared_frames(path: str) -> int | None:
    """Frames declared by a RIFF/WAVE 'data' chunk, or None if not stated."""
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return None
        block_align = None
        while True:
            chunk = fh.read(8)
            if len(chunk) < 8:
                return None
            cid, size = chunk[:4], struct.unpack("<I", chunk[4:])[0]
            if cid == b"fmt ":
                fmt = fh.read(size)
                if len(fmt) >= 14:
                    block_align = struct.unpack("<H", fmt[12:14])[0]
                fh.seek(size & 1, os.SEEK_CUR)
            elif cid == b"data":
                # 0 and 0xFFFFFFFF mark a stream written without a final size.
                if not block_align or size in (0, 0xFFFFFFFF):
                    return None
                return size // block_align
            else:
                fh.seek(size + (size & 1), os.SEEK_CUR)
