"""load_audio: formats, rates, channels, a real resampler, and one-line errors."""

import numpy as np
import pytest
import soundfile as sf

from midget.audio.io import load_audio, resample
from midget.audio.signals import sine
from midget.errors import MidgetError


def tone(seconds=1.0, sr=44100, freq=440.0):
    return sine(freq, seconds, sr, amplitude=0.5)


@pytest.mark.parametrize("subtype,tol", [("PCM_16", 1 / 32768), ("PCM_24", 1e-6), ("PCM_32", 1e-8),
                                         ("PCM_U8", 1 / 128), ("FLOAT", 0.0), ("DOUBLE", 1e-7)])
def test_wav_sample_formats_round_trip(tmp_path, subtype, tol):
    x = tone()
    path = tmp_path / f"{subtype}.wav"
    sf.write(path, x, 44100, subtype=subtype)
    y, sr = load_audio(path)
    assert sr == 44100 and y.dtype == np.float32 and y.shape == x.shape
    assert np.abs(y - x).max() <= tol + 1e-7


@pytest.mark.parametrize("ext", ["flac", "ogg", "mp3"])
def test_compressed_formats_decode(tmp_path, ext):
    x = tone(2.0)
    path = tmp_path / f"a.{ext}"
    sf.write(path, x, 44100)
    y, sr = load_audio(path)
    assert sr == 44100 and abs(len(y) - len(x)) <= 1152       # an MP3 frame at most
    n = min(len(x), len(y))
    if ext == "flac":
        assert np.abs(y[:n] - x[:n]).max() < 1e-4                 # lossless (16 bit)
    else:
        # lossy: the decoder may shift the signal a little; the 440 Hz tone must survive
        spec = np.abs(np.fft.rfft(y[4410:n - 4410]))
        freqs = np.fft.rfftfreq(n - 8820, 1 / 44100)
        assert abs(freqs[np.argmax(spec)] - 440) < 2
        assert 0.3 < np.sqrt(np.mean(y[4410:n - 4410] ** 2)) / np.sqrt(np.mean(x ** 2)) < 1.2


def test_channels_downmix_and_keep(tmp_path):
    left, right = tone(), 0.5 * tone(freq=660)
    path = tmp_path / "st.wav"
    sf.write(path, np.stack([left, right], 1), 44100, subtype="FLOAT")
    mono, _ = load_audio(path)
    np.testing.assert_allclose(mono, (left + right) / 2, atol=1e-7)
    both, _ = load_audio(path, mono=False)
    assert both.shape == (len(left), 2)
    six = np.stack([left * (k + 1) / 6 for k in range(6)], 1)     # 5.1
    sf.write(tmp_path / "51.wav", six, 48000, subtype="FLOAT")
    m51, sr = load_audio(tmp_path / "51.wav")
    assert sr == 48000
    np.testing.assert_allclose(m51, six.mean(1), atol=1e-7)


def test_resampling_is_band_limited(tmp_path):
    # a 14 kHz tone survives 44.1k -> 30720 (new Nyquist 15360); an 18 kHz tone is
    # removed instead of aliasing to 30720 - 18000 = 12720 Hz, as interpolation would
    sr = 44100
    for freq, keep in ((14000.0, True), (18000.0, False)):
        path = tmp_path / f"{int(freq)}.wav"
        sf.write(path, tone(1.0, sr, freq), sr, subtype="FLOAT")
        y, out_sr = load_audio(path, sr=30720)
        assert out_sr == 30720 and len(y) == 30720
        rms = np.sqrt(np.mean(y[1000:-1000] ** 2))
        if keep:
            assert rms == pytest.approx(0.5 / np.sqrt(2), rel=0.02)
            spec = np.abs(np.fft.rfft(y))
            assert abs(np.argmax(spec) * 30720 / len(y) - freq) < 2
        else:
            assert rms < 1e-3
    up = resample(tone(1.0, 8000), 8000, 192000)
    assert len(up) == 192000


def test_missing_empty_directory(tmp_path):
    for path, msg in [(tmp_path / "nope.wav", "no such file"), (tmp_path, "is a directory")]:
        with pytest.raises(MidgetError, match=msg) as e:
            load_audio(path)
        assert str(path) in str(e.value)
    empty = tmp_path / "empty.wav"
    empty.write_bytes(b"")
    with pytest.raises(MidgetError, match=r"empty file \(0 bytes\)"):
        load_audio(empty)


def test_zero_length_audio(tmp_path):
    path = tmp_path / "zero.wav"
    sf.write(path, np.zeros(0, np.float32), 44100)
    with pytest.raises(MidgetError, match="zero-length") as e:
        load_audio(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("ext", ["wav", "mp3", "flac"])
def test_truncated_files(tmp_path, ext):
    full = tmp_path / f"full.{ext}"
    sf.write(full, tone(2.0), 44100)
    data = full.read_bytes()
    cut = tmp_path / f"cut.{ext}"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(MidgetError, match="truncated|corrupt") as e:
        load_audio(cut)
    msg = str(e.value)
    assert str(cut) in msg and "\n" not in msg


def test_corrupt_and_unsupported(tmp_path):
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"this is not audio at all " * 40)
    with pytest.raises(MidgetError, match="corrupt or unreadable") as e:
        load_audio(junk)
    assert str(junk) in str(e.value) and "\n" not in str(e.value)
    m4a = tmp_path / "song.m4a"
    m4a.write_bytes(b"\x00\x00\x00\x20ftypM4A " + bytes(200))
    with pytest.raises(MidgetError, match="unsupported audio format '.m4a'"):
        load_audio(m4a)


def test_non_finite_samples_are_refused(tmp_path):
    x = tone()
    x[100:110] = np.nan
    x[500] = np.inf
    path = tmp_path / "nan.wav"
    sf.write(path, x, 44100, subtype="FLOAT")
    with pytest.raises(MidgetError, match="11 non-finite samples") as e:
        load_audio(path)
    assert str(path) in str(e.value)


def test_clipped_float_files_keep_their_overs(tmp_path):
    x = 3.0 * tone()
    path = tmp_path / "hot.wav"
    sf.write(path, x, 44100, subtype="FLOAT")
    y, _ = load_audio(path)
    assert np.abs(y).max() == pytest.approx(1.5, rel=1e-4)
