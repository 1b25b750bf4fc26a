"""Faults while live: the engine keeps the show going and on the audio clock.

Faults are injected with small real objects: a source that bursts past its ring, a
source whose reads raise (the device unplugged), a model part whose step raises or
returns NaN once, a tmpfs that fills up, a signal. The engine, sources, recorder and
app under test are the real ones. Known answers: the timeline's length equals a clean
run's on the same audio clock, frames before a fault equal offline generation bit for
bit, and what a recording kept equals the offline dance up to where the disk filled.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import soundfile as sf

from app.audio_input import ArraySource, RecoveringSource
from app.engine import Engine
from app.recorder import AUDIO, LOCK, MANIFEST, NPZ, Recorder, build_outputs
from conftest import ROOT, tiny_bundle
from midget.audio.signals import click_track
from midget.bundle import save_bundle
from midget.errors import MidgetError
from midget.generate import generate
from midget.options import GenerationOptions

SR = 8000            # a low rate keeps the frontend cheap; every path is rate-independent
BLOCK = 400          # 50 ms: 0.5 s of backoff is exactly 10 blocks


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # conftest: the live engine runs one thread


@pytest.fixture(scope="module")
def bundle():
    return tiny_bundle()


def song(seconds: float, sr: int = SR) -> np.ndarray:
    return click_track(120, seconds, sr)[0] * 0.5


def clean_end(bundle, samples: int, sr: int = SR) -> int:
    """The timeline length a fault-free engine reaches after `samples` samples."""
    eng = Engine(bundle, ArraySource(np.zeros(samples, np.float32), sr, blocksize=BLOCK))
    eng.run_virtual()
    return eng.timeline.end


# ----------------------------------------------------------------------------- injected faults

class BurstySource(ArraySource):
    """Every `every`-th read delivers `burst` samples at once, as a device does after the
    consumer stalled; the burst overruns the ring and the device reports an overflow."""

    def __init__(self, audio, sr, every: int, burst: int, **kw):
        super().__init__(audio, sr, **kw)
        self.every, self.burst, self.reads = every, burst, 0

    def read_virtual(self, n=None):
        self.reads += 1
        if self.reads % self.every == 0:
            self.stats.overflows += 1
            return super().read_virtual(self.burst)
        return super().read_virtual(n)


class UnpluggedSource(ArraySource):
    """Raises, as a vanished device does, from its `fail_after`-th block on."""

    def __init__(self, audio, sr, fail_after: int, **kw):
        super().__init__(audio, sr, **kw)
        self.fail_after, self.blocks_read = fail_after, 0

    def _read(self, n):
        self.blocks_read += 1
        if self.blocks_read > self.fail_after:
            raise OSError("device unplugged")
        return super()._read(n)


class Reopener:
    """Reopen function: fails `failures` times ("no input device"), then returns `source`."""

    def __init__(self, failures: int, source):
        self.failures, self.source, self.calls = failures, source, []

    def __call__(self, previous):
        self.calls.append(previous)
        if len(self.calls) <= self.failures:
            raise MidgetError("no audio input device found")
        return self.source


class Faulty:
    """A model part whose method `name` misbehaves on its calls numbered in `at` (1-based):
    `fault(result)` replaces the result, or raises."""

    def __init__(self, inner, name: str, at: set[int], fault):
        self.inner, self.name, self.at, self.fault, self.calls = inner, name, at, fault, 0

    def __getattr__(self, attr):
        value = getattr(self.inner, attr)
        if attr != self.name:
            return value

        def wrapped(*args, **kw):
            self.calls += 1
            out = value(*args, **kw)
            return self.fault(out) if self.calls in self.at else out
        return wrapped


def boom(_):
    raise RuntimeError("injected fault")


def nan_frames(out):
    frames, state = out
    return frames * float("nan"), state


# ----------------------------------------------------------------------------- input faults

def test_overflow_bursts_keep_the_timeline_on_the_audio_clock(bundle):
    """Regression: samples the ring dropped were never fed to the session, so after a
    burst the dance ran behind the clock for good (the renderer then showed only the
    newest frame). Dropped samples are now silence of the same length."""
    audio = song(5.0)               # two cycles of 19 blocks + a 1.5 s burst, then 2 blocks
    src = BurstySource(audio, SR, every=20, burst=int(1.5 * SR), blocksize=BLOCK, ring_seconds=1.0)
    eng = Engine(bundle, src)
    eng.run_virtual()
    s = eng.stats
    assert src.reads == 42 and s.overflows == s.gaps == 2
    assert s.ring_dropped == 2 * int(0.5 * SR)          # each burst overran the 1 s ring by 0.5 s
    assert src.clock_samples == len(audio)
    assert eng.timeline.end == clean_end(bundle, len(audio))           # no frame lost or gained
    assert np.isfinite(eng.timeline.window(0, eng.timeline.end)).all()


def test_a_model_switched_mid_stream_stays_on_the_clock(bundle):
    """Regression: an engine built on a running source (the `b` key: next model) started
    its timeline at frame 0 while the clock was minutes in, so the renderer, asking for
    the clock's frame, only ever got the newest one (a dance at 7.5 poses per second)."""
    audio = song(4.0)
    src = ArraySource(audio, SR, blocksize=BLOCK)
    first = Engine(bundle, src)
    first.run_virtual(until_s=1.5)
    second = Engine(tiny_bundle(seed=1), src)
    assert second.frame_offset == 90                   # 1.5 s of audio in
    second.run_virtual()
    assert second.timeline.end == 90 + clean_end(bundle, len(audio) - int(1.5 * SR))
    frame = second.display_time() * 60
    assert 90 < frame < second.timeline.end            # the renderer's frame exists: interpolated
    assert second.timeline.pose_at(frame) is not None


def test_hud_counts_overflows_gaps_and_lost_input(bundle, tmp_path):
    from app.hud import HudState, status_line
    from app.live import LiveApp, LiveOptions

    line = status_line(HudState(bpm=120.0, xruns=3, skipped=2, resets=1, input_lost=True))
    assert line == "BPM 120.0   dancers 1   xruns 3   skipped 2   resets 1   NO INPUT"
    d = save_bundle(bundle, tmp_path / "b")
    src = BurstySource(song(3.0), SR, every=15, burst=int(1.2 * SR), blocksize=BLOCK, ring_seconds=1.0)
    app = LiveApp(LiveOptions(input="test", bundle=str(d)),
                  source=RecoveringSource(lambda prev: src, ring_seconds=1.0))
    app.engine.run_virtual()
    hud = app.hud()
    assert hud.xruns == app.engine.stats.overflows + app.engine.stats.gaps > 0
    assert not hud.input_lost and "xruns" in status_line(hud)


def test_unplugged_input_dances_to_silence_and_comes_back(bundle):
    first, second = song(2.0), song(1.5)
    back = ArraySource(second, SR, blocksize=BLOCK)
    reopen = Reopener(failures=2, source=back)
    src = RecoveringSource(reopen, first=UnpluggedSource(first, SR, fail_after=20, blocksize=BLOCK))
    eng = Engine(bundle, src)
    while src.ok:                                       # up to the failure
        src.read_virtual()
        eng.drain()
    assert src.lost == 1 and "input lost (OSError: device unplugged)" in src.status()
    assert re.search(r"dancing to silence, reopening in 0\.[45] s", src.status())
    eng.run_virtual()
    # retries after 0.5, 1 and 2 s of silence: two failures, then the device is back
    assert len(reopen.calls) == 3 and src.reopened == 1 and src.ok and src.status() == ""
    assert src.silence_samples == int(3.5 * SR)
    heard = 20 * BLOCK + src.silence_samples + len(second)
    assert src.clock_samples == heard
    assert eng.timeline.end == clean_end(bundle, heard)                # the clock never stopped
    assert np.isfinite(eng.timeline.window(0, eng.timeline.end)).all()


def test_silence_while_lost_is_what_the_session_hears(bundle):
    """The audio the engine processed across an outage: the device's samples, then exact
    zeros for the outage, then the new device's samples (checked through the recorder hook)."""
    first, second = song(1.0), song(1.0) * 0.25
    src = RecoveringSource(Reopener(0, ArraySource(second, SR, blocksize=BLOCK)),
                           first=UnpluggedSource(first, SR, fail_after=10, blocksize=BLOCK))
    heard = []
    eng = Engine(bundle, src, on_chunk=lambda chunks, samples: heard.append(samples))
    eng.run_virtual()
    got = np.concatenate(heard)
    n0, gap = 10 * BLOCK, int(0.5 * SR)
    np.testing.assert_array_equal(got[:n0], first[:n0])
    assert not got[n0:n0 + gap].any()
    np.testing.assert_array_equal(got[n0 + gap:], second)


@pytest.mark.slow
def test_unplugged_input_in_real_time(bundle):
    """The threaded path: the watcher notices the failure, writes silence at real-time
    pace (the clock keeps pace with the wall), and the reopened source takes over."""
    src = RecoveringSource(Reopener(1, ArraySource(song(0.6), SR, blocksize=80)),
                           first=UnpluggedSource(song(2.0), SR, fail_after=20, blocksize=80),
                           backoff_s=0.2)
    eng = Engine(bundle, src)
    t0 = time.perf_counter()
    eng.start()
    ends, lost_seen = [], False
    try:
        while not (src.finished and src.ring.available() == 0) and time.perf_counter() - t0 < 10:
            lost_seen |= not src.ok
            ends.append(eng.timeline.end)
            time.sleep(0.02)
        wall = time.perf_counter() - t0
    finally:
        eng.stop()
    assert lost_seen and src.lost == 1 and src.reopened == 1 and eng.stats.errors == 0
    # 0.2 s of audio, 0.2 + 0.4 s of silence (one failed retry), 0.6 s of audio
    assert src.silence_samples == pytest.approx(0.6 * SR, abs=0.06 * SR)
    assert abs(src.clock_samples / SR - wall) < 0.3                     # the clock kept real time
    assert ends == sorted(ends) and ends[-1] >= int(src.clock_samples / SR * 60) - 16


@pytest.mark.slow
def test_a_stalled_input_counts_as_lost(bundle):
    class Stalling(ArraySource):
        def _read(self, n):
            if self.pos >= 8 * 80:
                time.sleep(0.01)
                return self.audio[:0], self.mono[:0]            # delivers nothing, reports nothing
            return super()._read(n)

    src = RecoveringSource(Reopener(0, ArraySource(song(0.3), SR, blocksize=80)),
                           first=Stalling(song(1.0), SR, blocksize=80), backoff_s=0.1, stall_s=0.3)
    eng = Engine(bundle, src)
    eng.start()
    t0 = time.perf_counter()
    while src.reopened == 0 and time.perf_counter() - t0 < 5:
        time.sleep(0.02)
    eng.stop()
    assert src.lost == 1 and src.reopened == 1 and "no audio for 0.3 s" in src.last_error


def test_non_finite_input_samples_become_silence(bundle):
    audio = song(2.0)
    bad = audio.copy()
    bad[1000:1010] = np.nan
    bad[5000] = np.inf
    heard = []
    eng = Engine(bundle, ArraySource(bad, SR, blocksize=BLOCK), on_chunk=lambda c, s: heard.append(s))
    eng.run_virtual()
    fixed = np.where(np.isfinite(bad), bad, 0).astype(np.float32)
    assert eng.stats.bad_samples == 11
    np.testing.assert_array_equal(np.concatenate(heard), fixed)
    offline = generate(bundle, fixed, SR).joints
    np.testing.assert_array_equal(eng.timeline.window(0, len(offline))[0], offline)


# ----------------------------------------------------------------------------- generation faults

def with_part(bundle, part: str, proxy) -> object:
    return dataclasses.replace(bundle, **{part: proxy})


def test_an_exception_in_generation_starts_a_new_dance_on_the_same_clock(bundle):
    """Regression: a failed GPT step left the session's chunk counter one behind the
    music, so every later chunk landed a chunk early on the timeline."""
    audio = song(3.0)
    gpt = Faulty(bundle.gpt, "step", {6}, boom)
    eng = Engine(with_part(bundle, "gpt", gpt), ArraySource(audio, SR, blocksize=BLOCK), GenerationOptions(seed=4))
    eng.run_virtual()
    s = eng.stats
    assert s.errors == 1 and s.last_error == "RuntimeError: injected fault" and eng.session.seed == 5
    assert eng.timeline.end == clean_end(bundle, len(audio))
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=4)).joints
    got = eng.timeline.window(0, eng.timeline.end)[0]
    np.testing.assert_array_equal(got[:8 * 6], offline[:8 * 6])        # chunks 0..5, before the fault
    assert np.isfinite(got).all()
    # chunk 6 was lost and is held; chunk 7 on comes from a new dance (seed 5, seed pose)
    assert np.all(got[48:56] == got[47]) and eng.session.next_chunk == eng.timeline.end // 8


def test_the_worker_thread_survives_a_fault(bundle):
    """Live: the fault happens on the engine's worker thread; it keeps generating."""
    src = ArraySource(song(1.2), SR, blocksize=80)
    eng = Engine(with_part(bundle, "gpt", Faulty(bundle.gpt, "step", {3}, boom)), src)
    eng.start()
    t0 = time.perf_counter()
    while not (src.finished and src.ring.available() == 0) and time.perf_counter() - t0 < 10:
        time.sleep(0.02)
    time.sleep(0.1)
    eng.stop()
    assert eng.stats.errors == 1 and eng.session.seed == 1
    assert eng.timeline.end >= int(1.2 * 60) - 16                      # generated to the end


@pytest.mark.parametrize("part,name,fault", [
    ("vqvae", "decode_step", nan_frames),                                    # NaN joints
    ("gpt", "step", lambda out: tuple(x * float("inf") for x in out)),       # Inf logits
])
def test_non_finite_model_output_is_never_shown(part, name, fault, bundle, tmp_path):
    audio = song(3.0)
    faulty = with_part(bundle, part, Faulty(getattr(bundle, part), name, {5}, fault))
    eng = Engine(faulty, ArraySource(audio, SR, blocksize=BLOCK), GenerationOptions(seed=2))
    rec = Recorder(tmp_path / "s", eng, realtime=False, say=lambda _: None).start()
    shown = []
    while not eng.source.finished:
        eng.source.read_virtual()
        eng.drain()
        p = eng.pose_now()
        if p is not None:
            shown.append(p)
    eng.run_virtual()
    rec.stop()
    assert rec.wait(30) and not rec.error
    s = eng.stats
    assert s.bad_chunks + s.errors == 1 and eng.session.seed == 3
    assert all(np.isfinite(p).all() for p in shown)
    got = eng.timeline.window(0, eng.timeline.end)[0]
    assert np.isfinite(got).all() and eng.timeline.end == clean_end(bundle, len(audio))
    with np.load(tmp_path / "s" / NPZ) as z:
        assert np.isfinite(z["joints"]).all() and len(z["joints"]) == 3 * 60
    # regression: the block whose step failed never reached the recorder, so the recorded
    # audio came out short of the dance
    np.testing.assert_array_equal(sf.read(tmp_path / "s" / AUDIO, dtype="float32")[0], audio)
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=2)).joints
    first_bad = 8 * (5 if part == "gpt" else 4)       # decode_step 1 is the seed chunk 0
    np.testing.assert_array_equal(got[:first_bad], offline[:first_bad])


@pytest.mark.parametrize("realtime", [False, True])
def test_a_file_that_breaks_mid_stream_ends_the_recording_with_a_note(realtime, bundle, tmp_path, capfd):
    """A FLAC cut mid-frame decodes up to the cut, then fails: `record` keeps what was
    recorded (finalised, the manifest says why it stopped) and exits with one line.
    Regression (--realtime): a source that failed instead of finishing was waited for forever."""
    from app.cli import main

    full = tmp_path / "full.flac"
    sf.write(full, song(4.0, 16000), 16000)
    cut = tmp_path / "cut.flac"
    cut.write_bytes(full.read_bytes()[:int(full.stat().st_size * 0.5)])
    d = save_bundle(bundle, tmp_path / "b")
    args = ["record", str(cut), "--out", str(tmp_path / "s"), "--bundle", str(d)]
    assert main(args + (["--realtime"] if realtime else [])) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("midget:")]
    assert len(err) == 1 and err[0].startswith(f"midget: error: {cut}: truncated or corrupt audio (")
    manifest = json.loads((tmp_path / "s" / MANIFEST).read_text())
    assert manifest["result"]["note"].startswith("stopped by an error: ")
    assert 0.3 < manifest["result"]["audio_seconds"] < 3.0 and (tmp_path / "s" / NPZ).exists()


# ----------------------------------------------------------------------------- disk full

@pytest.fixture
def small_disk(tmp_path):
    """A 192 KiB tmpfs (root only; skipped otherwise); `grow()` enlarges it."""
    d = tmp_path / "disk"
    d.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(d)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.decode().strip() or 'not root'})")

    def grow():
        subprocess.run(["mount", "-o", "remount,size=16m", str(d)], check=True)
    yield d, grow
    subprocess.run(["umount", str(d)], check=True)


@pytest.mark.parametrize("realtime", [False, True])
def test_disk_full_stops_the_recording_cleanly_and_the_show_goes_on(realtime, bundle, small_disk):
    disk, grow = small_disk
    audio = song(8.0, 16000)                           # 512 kB of float32 audio: does not fit
    eng = Engine(bundle, ArraySource(audio, 16000, blocksize=512), GenerationOptions(seed=1))
    said = []
    rec = Recorder(disk / "s", eng, realtime=realtime, say=said.append).start()
    eng.run_virtual()                                   # the show: to the end of the song
    rec.stop()
    assert rec.wait(30)
    assert "No space left on device" in rec.error and f"midget recover {disk / 's'}" in rec.error
    assert said == [rec.error] and not rec.active
    offline = generate(bundle, audio, 16000, options=GenerationOptions(seed=1))
    np.testing.assert_array_equal(eng.timeline.window(0, offline.frames)[0], offline.joints)
    grow()                                              # space again: what was written is recoverable
    res = build_outputs(disk / "s")
    y, _ = sf.read(disk / "s" / AUDIO, dtype="float32")
    assert 0.5 < len(y) / 16000 < 3.2 and np.array_equal(y, audio[:len(y)])
    with np.load(disk / "s" / NPZ) as z:
        kept = z["joints"]
    np.testing.assert_array_equal(kept, offline.joints[:len(kept)])
    assert res["frames"] == len(kept) and not (disk / "s" / LOCK).exists()


def test_live_app_shows_a_full_disk_and_keeps_dancing(bundle, small_disk, tmp_path):
    from app.live import LiveApp, LiveOptions

    disk, _ = small_disk
    d = save_bundle(bundle, tmp_path / "b")
    src = ArraySource(song(6.0, 16000), 16000, blocksize=512)
    app = LiveApp(LiveOptions(input="test", bundle=str(d), record=str(disk)),
                  source=RecoveringSource(lambda prev: src))
    app.on_key("record")
    assert app.recording
    app.engine.run_virtual()
    rec = app._recorders[-1]
    assert rec.wait(30) and not app.recording
    assert "recording stopped: No space left on device" in app.hud().message
    assert app.engine.timeline.end >= 6 * 60 and app.engine.stats.errors == 0


# ----------------------------------------------------------------------------- signals

def _record_proc(tmp_path, bundle_dir, *extra):
    sf.write(tmp_path / "song.wav", song(20.0, 16000), 16000, subtype="FLOAT")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "midget", "record", str(tmp_path / "song.wav"),
                             "--out", str(tmp_path / "s"), "--bundle", str(bundle_dir), *extra],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("recording"), line + proc.stderr.read()
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_finalises_the_recording(sig, bundle, tmp_path):
    bundle_dir = save_bundle(bundle, tmp_path / "b")
    proc = _record_proc(tmp_path, bundle_dir, "--realtime")
    time.sleep(1.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig and "midget: interrupted" in err, err
    assert "Traceback" not in err and "recording saved" in err
    d = tmp_path / "s"
    manifest = json.loads((d / MANIFEST).read_text())
    assert manifest["result"]["note"] == "interrupted" and "finished" in manifest
    assert not (d / LOCK).exists()
    with np.load(d / NPZ) as z:
        joints = z["joints"]
    assert 1.0 < manifest["result"]["audio_seconds"] < 19.0
    offline = generate(bundle, tmp_path / "song.wav", options=GenerationOptions(seed=0)).joints
    np.testing.assert_array_equal(joints, offline[:len(joints)])


@pytest.mark.slow
@pytest.mark.gl
def test_a_second_signal_exits_at_once(bundle, tmp_path):
    """The first SIGTERM starts finalising (poses, then a video: seconds of work); the
    second, sent once session.npz exists, ends the process at once. The streams are
    on disk and `midget recover` rebuilds the session."""
    bundle_dir = save_bundle(bundle, tmp_path / "b")
    proc = _record_proc(tmp_path, bundle_dir, "--realtime", "--video")
    time.sleep(4.0)
    proc.send_signal(signal.SIGTERM)
    d = tmp_path / "s"
    t0 = time.monotonic()
    while not (d / NPZ).exists() and proc.poll() is None and time.monotonic() - t0 < 30:
        time.sleep(0.01)
    assert proc.poll() is None, "finalising ended before the second signal"
    t1 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    exited = time.monotonic() - t1
    assert proc.returncode == 128 + signal.SIGTERM and exited < 2.0
    assert not (d / "session.mp4").exists() and "finished" not in json.loads((d / MANIFEST).read_text())
    from app.cli import main
    assert main(["recover", str(d)]) == 0
    assert "finished" in json.loads((d / MANIFEST).read_text())
