import numpy as np
import pytest
import torch

from app.audio_input import ArraySource
from app.engine import Engine, Timeline
from conftest import tiny_bundle
from midget import skeleton as sk
from midget.audio.signals import click_track
from midget.errors import MidgetError
from midget.generate import PoseChunk, generate
from midget.options import GenerationOptions


@pytest.fixture(scope="module")
def bundle():
    return tiny_bundle()


def chunk(index, value, n=1):
    return PoseChunk(index, np.full((n, 8, 24, 3), value, np.float32), np.zeros(n, int), np.zeros(n, int))


def test_timeline_interpolates_holds_and_bounds_memory():
    tl = Timeline(dancers=1, seconds=1.0)
    assert tl.pose_at(0) is None
    tl.add(chunk(0, 0.0))
    tl.add(chunk(1, 8.0))
    assert tl.pose_at(7.5)[0, 0, 0] == pytest.approx(4.0)   # halfway between frame 7 (0) and 8 (8)
    assert tl.pose_at(100)[0, 0, 0] == 8.0                   # the future holds the newest pose
    tl.add(chunk(3, 24.0))                                    # chunk 2 dropped: held over the gap
    assert tl.pose_at(20)[0, 0, 0] == 8.0 and tl.end == 32
    for i in range(4, 400):                                   # hours would not grow it
        tl.add(chunk(i, float(i)))
    assert tl.frames.shape[0] == 60 and tl.pose_at(0)[0, 0, 0] == pytest.approx(399 - 7)


def test_engine_in_virtual_time_equals_offline_generate(bundle):
    audio, _ = click_track(120, 3.0, 48000)
    src = ArraySource(audio, 48000, blocksize=777)
    eng = Engine(bundle, src, GenerationOptions(seed=5))
    eng.run_virtual()
    offline = generate(bundle, audio, 48000, options=GenerationOptions(seed=5))
    got = eng.timeline.window(0, offline.frames)[0]
    np.testing.assert_array_equal(got, offline.joints)
    assert eng.stats.steps > 0 and eng.stats.dropped == 0 and eng.stats.bpm >= 0
    # a "joints" model: no rotations anywhere, its consumers solve IK as before
    assert not eng.rigged and eng.timeline.rotations is None and eng.timeline.rotation_window(0, 8) is None
    pose, rot = eng.pose_rotations_now()
    assert pose.shape == (1, 24, 3) and rot is None


def test_engine_on_the_audio_clock_in_real_time(bundle):
    audio, _ = click_track(120, 1.5, 16000)
    src = ArraySource(audio, 16000, playback=False, blocksize=160)
    eng = Engine(bundle, src, GenerationOptions(seed=0))
    eng.start()
    import time
    poses = []
    while not src.finished:
        p = eng.pose_now()
        if p is not None:
            poses.append(p)
        time.sleep(0.01)
    time.sleep(0.2)
    eng.stop()
    assert poses and all(p.shape == (1, 24, 3) and np.isfinite(p).all() for p in poses)
    # the timeline covers the audio clock: frames up to what was heard
    assert eng.timeline.end >= int(eng.audio_time * 60) - 16
    assert eng.stats.latency_ms_p50 > 0 and eng.stats.errors == 0


def test_bench_live_reports_every_figure(bundle):
    from app.bench_live import bench_live
    r = bench_live(bundle, seconds=1.5)
    assert r["steps"] > 5
    for k in ("latency_ms_p50", "latency_ms_p99", "step_ms_p50", "load", "trail_frames_p99"):
        assert np.isfinite(r[k]) and r[k] >= 0, k


def test_timeline_sample_says_how_far_a_pose_is_held():
    tl = Timeline(dancers=1, seconds=1.0)
    assert tl.sample(3.0) == (None, 0.0)
    tl.add(chunk(0, 0.0))                                     # frames 0..7
    pose, held = tl.sample(6.5)
    assert held == 0.0 and pose[0, 0, 0] == 0.0
    assert tl.sample(7.0)[1] == 0.0                           # the newest frame itself: on time
    assert tl.sample(7.25)[1] == 0.25                         # needs frame 8 to interpolate
    pose, held = tl.sample(19.0)
    assert held == 12.0 and pose[0, 0, 0] == 0.0
    later = Timeline(dancers=1, seconds=1.0)                  # started mid-show (dancers changed)
    later.add(chunk(5, 3.0))                                  # frames 40..47
    pose, held = later.sample(36.0)                           # before it: its first pose, not zeros
    assert held == 0.0 and (pose == 3.0).all()


def test_late_frames_are_counted_with_the_longest_hold(bundle):
    audio, _ = click_track(120, 2.0, 48000)
    # a display delay of -0.5 s asks for poses half a second ahead of the clock: each is late
    eng = Engine(bundle, ArraySource(audio, 48000, blocksize=480), GenerationOptions(seed=1), display_delay_s=-0.5)
    eng.run_virtual(until_s=1.0)
    ahead = eng.audio_time * 60 + 30 - (eng.timeline.end - 1)   # frames beyond the newest
    assert ahead > 0 and eng.stats.late_frames == 0
    eng.pose_now()
    eng.pose_now()
    assert eng.stats.late_frames == 2
    assert eng.stats.late_hold_ms == pytest.approx(ahead * 1000 / 60)
    eng.toggle_pause()                                       # a paused dance holds on purpose
    eng.pose_now()
    assert eng.stats.late_frames == 2
    on_time = Engine(bundle, ArraySource(audio, 48000, blocksize=480), GenerationOptions(seed=1))   # the default delay
    on_time.run_virtual(until_s=1.0)
    assert on_time.pose_now() is not None and on_time.stats.late_frames == 0


def test_the_next_step_is_due_one_chunk_of_audio_after_the_last(bundle):
    import threading

    audio, _ = click_track(120, 3.0, 48000)
    src = ArraySource(audio, 48000, blocksize=640)          # 10 blocks a chunk (6400 samples)
    eng = Engine(bundle, src, GenerationOptions(seed=2))
    assert eng.step_due_in_s() is None                       # no step yet
    eng.run_virtual(until_s=1.0)
    due = eng.step_due_in_s()
    blocks = round(due * 48000 / 640)
    assert 0 < due <= 8 / 60 and due == pytest.approx(blocks * 640 / 48000)
    steps = eng.stats.steps
    for _ in range(blocks - 1):
        src.read_virtual()
        eng.drain()
    assert eng.stats.steps == steps and eng.step_due_in_s() == pytest.approx(640 / 48000)
    assert not eng.wait_for_step(timeout=0.01)               # nothing steps meanwhile

    def last_block():
        src.read_virtual()
        eng.drain()
    feeder = threading.Timer(0.05, last_block)
    feeder.start()
    assert eng.wait_for_step(timeout=10.0)                   # the block that completes the chunk
    feeder.join()
    assert eng.stats.steps == steps + 1 and eng.step_due_in_s() == pytest.approx(8 / 60)
    eng.toggle_pause()
    assert eng.step_due_in_s() is None


# ----------------------------------------------------------------------------- a rigged model

def turn(axis: int, degrees: float) -> np.ndarray:
    aa = np.zeros(3)
    aa[axis] = np.radians(degrees)
    return sk.axis_angle_to_matrix(torch.as_tensor(aa)).numpy()


def rig_chunk(index: int, rotations: np.ndarray, root) -> PoseChunk:
    """A rigged model's chunk of 8 equal frames: local rotations (24, 3, 3) and their FK on `root`."""
    rot = np.repeat(rotations[None, None], 8, 1).astype(np.float32)                 # (1, 8, 24, 3, 3)
    root = np.tile(np.asarray(root, np.float64), (1, 8, 1))                            # (1, 8, 3)
    joints = sk.fk(torch.as_tensor(rot, dtype=torch.float64), torch.as_tensor(root)).float().numpy()
    return PoseChunk(index, joints, np.zeros(1, int), np.zeros(1, int), rot)


def bones(joints: np.ndarray) -> np.ndarray:
    """(..., 24, 3) -> (..., 23) bone lengths."""
    return np.stack([np.linalg.norm(joints[..., j, :] - joints[..., p, :], axis=-1)
                     for j, p in enumerate(sk.PARENTS) if p >= 0], -1)


def test_a_rigged_timeline_keeps_rotations_and_interpolates_on_the_skeleton():
    tl = Timeline(dancers=1, seconds=1.0, rotations=True)
    rest = np.repeat(np.eye(3)[None], 24, 0)                                          # (24, 3, 3)
    bent = rest.copy()
    bent[0] = turn(1, 90.0)                                                           # the body turned 90 deg about +y
    bent[18] = turn(1, 60.0)                                                          # the left elbow bent 60 deg
    a, b = rig_chunk(0, rest, [0.0, 0.9, 0.0]), rig_chunk(1, bent, [1.0, 0.9, 0.0])
    tl.add(a)
    tl.add(b)
    # a whole frame: the chunk's own joints and rotations
    joints, rot, held = tl.sample_pose(9.0)
    assert held == 0.0 and np.array_equal(joints, b.joints[:, 1]) and np.array_equal(rot, b.rotations[:, 1])
    # halfway from frame 7 (rest) to frame 8 (bent): every rotation half way along its arc, the
    # root half way, the joints their forward kinematics
    joints, rot, held = tl.sample_pose(7.5)
    want = rest.copy()
    want[0], want[18] = turn(1, 45.0), turn(1, 30.0)
    np.testing.assert_allclose(rot[0], want, atol=1e-6)
    want_joints = sk.fk(torch.as_tensor(want), torch.tensor([0.5, 0.9, 0.0], dtype=torch.float64)).numpy()
    np.testing.assert_allclose(joints[0], want_joints, atol=1e-6)
    assert np.abs(bones(joints[0]) - sk.BONE_LENGTHS[1:]).max() < 1e-6                 # SMPL's bones
    # (the joints' straight line would have cut the left forearm, turned 150 degrees, by 20 cm)
    lerp = 0.5 * (a.joints[0, -1] + b.joints[0, 0])
    forearm = sk.JOINT_NAMES.index("left_wrist") - 1                                 # bone k ends at joint k + 1
    assert sk.BONE_LENGTHS[forearm + 1] - bones(lerp)[forearm] == pytest.approx(0.196, abs=1e-3)
    assert np.array_equal(tl.pose_at(7.5), joints)                                   # the window's pose is that one
    # a dropped chunk is held, rotations too; the windows are frame-aligned
    tl.add(rig_chunk(3, rest, [2.0, 0.9, 0.0]))
    assert np.array_equal(tl.rotation_window(16, 24)[0], np.repeat(b.rotations[:, -1], 8, 0))
    assert np.array_equal(tl.window(16, 24)[0], np.repeat(b.joints[:, -1], 8, 0))
    with pytest.raises(MidgetError, match="chunk 4 has no rotations, but its timeline is a rigged model's"):
        tl.add(chunk(4, 0.0))
    assert Timeline(dancers=1).sample_pose(0.0) == (None, None, 0.0)


def test_a_rigged_engine_carries_the_models_rotations_frame_aligned():
    """The engine's timeline holds the rigged model's rotations beside its joints, both equal to
    offline generation's frame for frame, and the pose it hands the window and the senders is
    one pose: the joints are the forward kinematics of the rotations."""
    from test_rig import rig_bundle

    bundle = rig_bundle()
    audio, _ = click_track(120, 2.0, 48000)
    eng = Engine(bundle, ArraySource(audio, 48000, blocksize=777), GenerationOptions(seed=5))
    eng.run_virtual()
    offline = generate(bundle, audio, 48000, options=GenerationOptions(seed=5))
    assert eng.rigged and offline.rotations is not None
    np.testing.assert_array_equal(eng.timeline.window(0, offline.frames)[0], offline.joints)
    np.testing.assert_array_equal(eng.timeline.rotation_window(0, offline.frames)[0], offline.rotations)
    for frame in (10.0, 33.25, 70.5, offline.frames - 1.5):
        joints, rot, _ = eng.timeline.sample_pose(frame)                                # (1, 24, 3), (1, 24, 3, 3)
        posed = sk.fk(torch.as_tensor(rot, dtype=torch.float64), torch.as_tensor(joints[:, 0], dtype=torch.float64))
        assert np.abs(posed.numpy() - joints).max() < 1e-5
    pose, rot = eng.pose_rotations_now()
    assert pose.shape == (1, 24, 3) and rot.shape == (1, 24, 3, 3)
    eng.set_dancers(2)
    assert eng.timeline.rotations is not None and eng.timeline.dancers == 2
