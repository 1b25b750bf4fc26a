"""Recording checks: session streams, crash recovery, a full disk, the live app's record key.

Every check compares what was recorded with what the generation path produces for the
same audio and seed (the engine in virtual time equals offline `generate`, bit for bit),
so a recovered session must hold exactly the poses generated up to what reached the disk.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import soundfile as sf
import torch

from app.audio_input import ArraySource
from app.cli import main
from app.engine import Engine
from app.recorder import (AUDIO, CODES, LOCK, NPZ, POSES, ROTATIONS, Recorder, build_outputs, finish_wav,
                          frames_on_grid, wav_header)
from conftest import ROOT, tiny_bundle
from midget.audio.signals import click_track
from midget.bundle import save_bundle
from midget.data.bvh import from_smpl, joints_to_bvh, read_bvh, smpl_joints
from midget.errors import MidgetError
from midget.generate import generate
from midget.options import GenerationOptions

SR = 48000


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One intra-op thread here and in the subprocesses (ONE_THREAD): two threads on a busy
    2-core machine make the tiny model several times slower; results are the same."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


ONE_THREAD = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def bundle():
    return tiny_bundle()


@pytest.fixture(scope="module")
def bundle_dir(bundle, tmp_path_factory):
    return save_bundle(bundle, tmp_path_factory.mktemp("bundle") / "tiny")


def song(seconds: float) -> np.ndarray:
    return click_track(120, seconds, SR)[0]


def write_song(path, seconds: float) -> np.ndarray:
    audio = song(seconds)
    sf.write(path, audio, SR, subtype="FLOAT")
    return audio


def record_virtual(bundle, audio, directory, dancers=1, seed=0, block=512) -> Recorder:
    eng = Engine(bundle, ArraySource(audio, SR, blocksize=block), GenerationOptions(dancers=dancers, seed=seed))
    rec = Recorder(directory, eng, realtime=False, say=lambda _: None).start()
    eng.run_virtual()
    rec.stop()
    assert rec.wait(30) and not rec.error
    return rec


def assert_bvh_holds(path, joints) -> None:
    """The BVH file is the IK of these joints: same frames, same skeleton pose when read back."""
    got = smpl_joints(read_bvh(path))
    assert got.shape == joints.shape
    np.testing.assert_allclose(got, smpl_joints(joints_to_bvh(joints)), atol=1e-5)


def midget_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "midget", *map(str, args)]


# ----------------------------------------------------------------------------- pure parts

def tear_and_recover(d, before: dict, junk) -> None:
    """Append torn records (a crash mid-write) to the given streams, drop session.npz, recover:
    the rebuilt npz equals `before`."""
    for name, n in junk:
        with open(d / name, "ab") as f:
            f.write(b"\x7f" * n)
    (d / NPZ).unlink()
    assert main(["recover", str(d)]) == 0
    after = np.load(d / NPZ)
    for k, v in before.items():
        assert np.array_equal(after[k], v), k


def test_wav_stream_is_cut_to_whole_samples_and_its_header_patched(tmp_path):
    path = tmp_path / "a.wav"
    x = np.random.default_rng(0).standard_normal(1001).astype(np.float32)
    path.write_bytes(wav_header(22050, 0) + x.astype("<f4").tobytes() + b"\x01\x02\x03")
    assert finish_wav(path) == (1001, 22050)
    y, sr = sf.read(path, dtype="float32")
    assert sr == 22050 and np.array_equal(y, x)
    assert finish_wav(path) == (1001, 22050)           # idempotent


def test_frames_on_grid_holds_over_gaps_and_before_the_first_chunk():
    joints = np.stack([np.full((1, 8, 1, 3), v, np.float32) for v in (1.0, 2.0, 4.0)])
    got = frames_on_grid(np.array([1, 2, 4]), joints, first_frame=5, frames=40)[0, :, 0, 0]
    want = [1.0] * 11 + [2.0] * 8 + [2.0] * 8 + [4.0] * 8 + [4.0] * 5   # frames 5..44
    # frames 5..7 precede chunk 1 (frames 8..15): held back from it; chunk 3 missing: held
    assert got.tolist() == want[:3] + [1.0] * 8 + [2.0] * 8 + [2.0] * 8 + [4.0] * 8 + [4.0] * 5


# ----------------------------------------------------------------------------- sessions

def test_recorded_session_equals_offline_generation(bundle, tmp_path):
    audio = song(2.5)
    rec = record_virtual(bundle, audio, tmp_path / "s", dancers=2, seed=3)
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=3, dancers=2))
    with np.load(tmp_path / "s" / NPZ) as z:
        assert np.array_equal(z["joints"], offline.joints)               # (2, T, 24, 3)
        assert np.array_equal(z["codes_up"], offline.codes_up)
        assert np.array_equal(z["codes_down"], offline.codes_down)
        assert float(z["fps"]) == 60.0
        assert np.array_equal(z["timestamps"], np.arange(offline.codes_up.shape[1]) * 8 / 60)
        assert np.all(np.diff(z["generated_at"]) >= 0) and z["generated_at"][-1] <= 2.5
        assert "rotations" not in z                                      # a "joints" model: none
    y, sr = sf.read(tmp_path / "s" / AUDIO, dtype="float32")
    assert sr == SR and np.array_equal(y, audio)
    assert not (tmp_path / "s" / ROTATIONS).exists()
    for k in range(2):
        assert_bvh_holds(tmp_path / "s" / f"dancer_{k}.bvh", offline.joints[k])
    assert rec.outputs["frames"] == offline.frames and not (tmp_path / "s" / LOCK).exists()


@pytest.fixture(scope="module")
def rig():
    from test_rig import rig_bundle
    return rig_bundle()


def test_a_rigged_session_records_the_models_rotations(rig, tmp_path):
    """A rigged model's rotations are recorded beside its joints, equal to offline generation's,
    and each dancer's BVH is written from them (not IK): read back, it is the recorded pose."""
    audio = song(2.0)
    record_virtual(rig, audio, tmp_path / "s", dancers=2, seed=3)
    offline = generate(rig, audio, SR, options=GenerationOptions(seed=3, dancers=2))
    with np.load(tmp_path / "s" / NPZ) as z:
        joints, rot = z["joints"], z["rotations"]                         # (2, T, 24, 3), (2, T, 24, 3, 3)
    assert np.array_equal(joints, offline.joints) and np.array_equal(rot, offline.rotations)
    for k in range(2):
        got = smpl_joints(read_bvh(tmp_path / "s" / f"dancer_{k}.bvh"))
        np.testing.assert_allclose(got, smpl_joints(from_smpl(rot[k], joints[k][:, 0])), atol=1e-6)
        assert np.abs(got - joints[k]).max() < 1e-5                       # the shown pose, 0.01 mm
        assert np.abs(got - smpl_joints(joints_to_bvh(joints[k]))).max() < 1e-4   # ... as IK's would be,
    head = lambda b: b.motion[:, 3:].reshape(b.frames, 24, 3)[:, b.index("head")]   # but its head is the model's
    ik = joints_to_bvh(joints[0])
    assert np.abs(head(read_bvh(tmp_path / "s" / "dancer_0.bvh")) - head(ik)).max() > 1.0    # degrees


def test_recovery_of_a_rigged_session_keeps_its_rotations(rig, tmp_path):
    """Torn writes on every stream, rotations included, rebuild the same outputs; a rotation
    record that never reached the disk drops its chunk from every output (nothing half-posed)."""
    d = tmp_path / "s"
    record_virtual(rig, song(2.0), d)
    before = dict(np.load(d / NPZ))
    assert before["rotations"].shape == before["joints"].shape[:-1] + (3, 3)
    tear_and_recover(d, before, ((POSES, 1000), (ROTATIONS, 3000), (CODES, 5), (AUDIO, 3)))
    record = 8 * 24 * 9 * 4                                              # one chunk of one dancer's rotations
    size = (d / ROTATIONS).stat().st_size
    with open(d / ROTATIONS, "r+b") as f:      # the last chunk's rotations and part of the one before: lost
        f.truncate(size - record - 100)
    res = build_outputs(d)
    last = np.load(d / NPZ)
    chunks = len(before["chunk_index"])
    assert res["chunks"] == chunks - 2 and res["frames"] == (chunks - 2) * 8
    for k in ("joints", "rotations"):
        assert np.array_equal(last[k], before[k][:res["frames"]]), k


def test_recording_started_mid_stream_is_aligned_to_its_audio(bundle, tmp_path):
    audio = song(3.0)
    eng = Engine(bundle, ArraySource(audio, SR, blocksize=512), GenerationOptions(seed=1))
    for _ in range(50):                                   # 50 blocks = 25600 samples = 32 frames
        eng.source.read_virtual()
        eng.process(eng.source.ring.read()[1])
    rec = Recorder(tmp_path / "s", eng, realtime=False, say=lambda _: None).start()
    eng.run_virtual()
    rec.stop()
    assert rec.wait(30)
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=1)).joints
    with np.load(tmp_path / "s" / NPZ) as z:
        got, first = z["joints"], int(z["chunk_index"][0])
    skip = first * 8 - 32                                 # frames held until the first new chunk
    assert 0 <= skip <= 8 and len(got) == len(offline) - 32
    np.testing.assert_array_equal(got[skip:], offline[32 + skip:])
    assert np.all(got[:skip] == got[skip])
    assert np.array_equal(sf.read(tmp_path / "s" / AUDIO, dtype="float32")[0], audio[25600:])


def test_recovery_cuts_torn_records_and_rebuilds_the_same_outputs(bundle, tmp_path):
    d = tmp_path / "s"
    record_virtual(bundle, song(2.0), d)
    before = dict(np.load(d / NPZ))
    tear_and_recover(d, before, ((POSES, 1000), (CODES, 5), (AUDIO, 3)))


def test_recover_refuses_what_is_not_a_finished_session(tmp_path, bundle):
    with pytest.raises(MidgetError, match="not a recorded session"):
        build_outputs(tmp_path)
    d = tmp_path / "s"
    record_virtual(bundle, song(1.0), d)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (d / LOCK).write_text(f"{sleeper.pid}\n")
        with pytest.raises(MidgetError, match=f"still being recorded by process {sleeper.pid}"):
            build_outputs(d)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert build_outputs(d)["frames"] == 60                # the writer is gone: fine again
    with pytest.raises(MidgetError, match="not empty"):
        Recorder(d, Engine(bundle, ArraySource(song(1.0), SR))).start()


# ----------------------------------------------------------------------------- crashes

@pytest.mark.slow
def test_sigkill_midway_loses_at_most_a_second(bundle, bundle_dir, tmp_path):
    audio = write_song(tmp_path / "song.wav", 5.0)
    d = tmp_path / "session"
    proc = subprocess.Popen(midget_cmd("record", tmp_path / "song.wav", "--out", d, "--realtime",
                                       "--bundle", bundle_dir, "--seed", 2),
                            cwd=ROOT, env=ONE_THREAD, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    line = proc.stdout.readline()                         # printed just before the feed starts
    t0 = time.monotonic()
    assert line.startswith("recording"), line + proc.stderr.read()
    time.sleep(2.5)
    heard = time.monotonic() - t0                         # audio fed by the time of the kill
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and not (d / NPZ).exists()
    assert main(["recover", str(d)]) == 0
    y, _ = sf.read(d / AUDIO, dtype="float32")
    kept = len(y) / SR
    print(f"SIGKILL after {heard:.2f} s of audio: recovered {kept:.2f} s")
    assert heard - 1.0 <= kept <= heard + 0.1 and kept < 5.0
    assert np.array_equal(y, audio[:len(y)])
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=2)).joints
    with np.load(d / NPZ) as z:
        got, chunks = z["joints"], z["chunk_index"]
    assert np.array_equal(chunks, np.arange(len(chunks)))  # nothing skipped to keep up
    assert len(got) >= int(np.ceil(kept * 60)) - 8         # poses cover the audio to a chunk
    np.testing.assert_array_equal(got, offline[:len(got)])
    assert_bvh_holds(d / "dancer_0.bvh", offline[:len(got)])


def _limit_file_size(limit: int):
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    return apply


@pytest.mark.slow
def test_full_disk_stops_the_recording_not_the_engine(bundle, bundle_dir, tmp_path):
    audio = write_song(tmp_path / "song.wav", 4.0)
    d = tmp_path / "session"
    limit = 300_000                                       # audio.wav reaches it after ~1.5 s
    res = subprocess.run(midget_cmd("record", tmp_path / "song.wav", "--out", d, "--bundle", bundle_dir),
                         cwd=ROOT, env=ONE_THREAD, capture_output=True, text=True,
                         preexec_fn=_limit_file_size(limit),
                         timeout=120)
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=0))
    assert res.returncode == 1, res.stderr
    assert "recording stopped: File too large" in res.stderr and f"midget recover {d}" in res.stderr
    assert f"generated {offline.codes_up.shape[0]} chunks" in res.stdout   # the show went on
    assert (d / AUDIO).stat().st_size <= limit
    assert main(["recover", str(d)]) == 0
    y, _ = sf.read(d / AUDIO, dtype="float32")
    assert 1.0 < len(y) / SR < 1.6 and np.array_equal(y, audio[:len(y)])
    with np.load(d / NPZ) as z:
        np.testing.assert_array_equal(z["joints"], offline.joints[:len(z["joints"])])


# ----------------------------------------------------------------------------- live app

def test_live_record_key_and_an_unwritable_directory(bundle, bundle_dir, tmp_path):
    from app.live import LiveApp, LiveOptions

    audio = write_song(tmp_path / "song.wav", 2.0)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    app = LiveApp(LiveOptions(input=str(tmp_path / "song.wav"), bundle=str(bundle_dir), playback=False,
                              record=str(blocker / "sessions")))
    app.on_key("record")                                   # cannot create a directory in a file
    assert not app.recording and "cannot record here" in app.hud().message
    app.opts.record = str(tmp_path / "sessions")
    app.on_key("record")
    assert app.recording and app.hud(app.recording).recording
    app.engine.run_virtual()
    app.on_key("record")
    assert not app.recording
    rec = app._recorders[-1]
    assert rec.wait(30) and not rec.error
    (session,) = (tmp_path / "sessions").iterdir()
    with np.load(session / NPZ) as z:
        np.testing.assert_array_equal(z["joints"], generate(bundle, audio, SR, options=GenerationOptions(seed=0)).joints)
    assert "recording saved" in app.hud().message
