import ctypes.util
import sys

import numpy as np
import pytest

from app import audio_input
from midget.errors import MidgetError


def test_ring_wraps_and_keeps_the_clock():
    r = audio_input.RingBuffer(10)
    r.write(np.arange(6, dtype=np.float32))
    assert r.read(4) == (0, pytest.approx(np.arange(4)))
    r.write(np.arange(6, 13, dtype=np.float32))        # wraps around the end
    start, got = r.read()
    assert start == 4 and np.array_equal(got, np.array([4, 5, 6, 7, 8, 9, 10, 11, 12], np.float32))
    assert r.written == 13 and r.available() == 0 and r.dropped == 0


def test_ring_drops_oldest_when_consumer_is_behind():
    r = audio_input.RingBuffer(8)
    r.write(np.arange(5, dtype=np.float32))
    r.write(np.arange(5, 12, dtype=np.float32))        # 12 written, capacity 8
    assert r.dropped == 4
    start, got = r.read()
    assert start == 4 and np.array_equal(got, np.arange(4, 12, dtype=np.float32))
    r.write(np.arange(100, dtype=np.float32))          # a block larger than the ring
    start, got = r.read()
    assert r.written == 112 and start == 104 and np.array_equal(got, np.arange(92, 100, dtype=np.float32))


def test_array_source_in_virtual_time_delivers_everything():
    audio = np.random.default_rng(0).standard_normal((1000, 2)).astype(np.float32)
    src = audio_input.ArraySource(audio, 8000, blocksize=300)
    got = []
    while not src.finished:
        src.read_virtual()
        got.append(src.ring.read()[1])
    np.testing.assert_allclose(np.concatenate(got), audio.mean(1), atol=1e-7)
    assert src.clock_samples == 1000 and src.stats.blocks == 4


def test_array_source_real_time_feeder_follows_the_clock():
    audio = np.zeros(4000, np.float32)                 # 0.5 s at 8 kHz
    src = audio_input.ArraySource(audio, 8000, playback=False, blocksize=400)
    import time
    t0 = time.perf_counter()
    src.start()
    while not src.finished:
        time.sleep(0.01)
    elapsed = time.perf_counter() - t0
    src.stop()
    assert src.clock_samples == 4000
    assert elapsed > 0.4                               # fed at real-time pace, not at once


def test_missing_portaudio_is_one_line(monkeypatch):
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    monkeypatch.delitem(sys.modules, "sounddevice", raising=False)
    import importlib.util
    spec = importlib.util.find_spec("_sounddevice_data")
    if spec is not None:
        pytest.skip("sounddevice bundles its own PortAudio here")
    with pytest.raises(MidgetError, match="PortAudio library not found; install the PortAudio library"):
        audio_input.import_sounddevice()


class FakeDefault:
    device = (-1, -1)


class NoInputs:
    """A sounddevice-shaped module with no input devices (stands in for the machine)."""
    default = FakeDefault()

    @staticmethod
    def query_devices():
        return [{"name": "HDMI out", "max_input_channels": 0, "max_output_channels": 2}]


def test_no_input_device_is_one_line():
    with pytest.raises(MidgetError, match="no audio input device found; .*--input FILE"):
        audio_input.find_input_device(NoInputs, None)


def test_device_by_name():
    class Two(NoInputs):
        @staticmethod
        def query_devices():
            return [{"name": "HDMI out", "max_input_channels": 0},
                    {"name": "USB Audio CODEC", "max_input_channels": 2},
                    {"name": "Built-in Mic", "max_input_channels": 1}]
    assert audio_input.find_input_device(Two, "usb") == 1
    assert audio_input.find_input_device(Two, None) == 1    # default invalid -> first input
    with pytest.raises(MidgetError, match="no input device matches 'focusrite'; available: 'USB Audio CODEC', 'Built-in Mic'"):
        audio_input.find_input_device(Two, "focusrite")


@pytest.mark.audio_device
def test_real_microphone_delivers_samples():
    try:
        src = audio_input.MicSource()
    except MidgetError as exc:
        pytest.skip(str(exc))
    import time
    src.start()
    time.sleep(0.3)
    src.stop()
    assert src.clock_samples > 0
