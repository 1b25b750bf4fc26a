"""FootLock (midget/footlock.py): known answers on motion built by forward kinematics."""

import time

import numpy as np
import pytest
import torch

from midget import skeleton as sk
from midget.errors import MidgetError
from midget.footlock import ANKLES, FootLock, HIPS, KNEES, TOES
from midget.metrics import physical as ph
from midget.options import GenerationOptions

FPS = 60
CHUNK = 8
LEGS = [j for side in range(2) for j in (HIPS[side], KNEES[side], ANKLES[side], TOES[side])]


def leg_pose(hip: float, knee: float) -> np.ndarray:
    """Axis-angle (24, 3): both legs bent (hip flexion < 0, knee flexion > 0 about x), feet
    flat, arms down."""
    aa = np.zeros((24, 3))
    for h, k, a in zip(HIPS, KNEES, ANKLES):
        aa[h, 0], aa[k, 0], aa[a, 0] = hip, knee, -(hip + knee)
    aa[16], aa[17] = [0, 0, -1.2], [0, 0, 1.2]
    return aa


def motion(root_xz, aa=None, lift_left=False, sink=0.0):
    """(1, T, 24, 3) joints and (1, T, 24, 3, 3) rotations, float32: the pose `aa` (bent legs
    by default) with the root moving horizontally by root_xz (T, 2), toes on y = -sink; with
    `lift_left` the left leg is raised high (its foot 10+ cm up)."""
    t_len = len(root_xz)
    aa = leg_pose(-0.4, 0.8) if aa is None else aa
    aa = np.repeat(aa[None], t_len, 0)
    if lift_left:
        aa[:, HIPS[0], 0], aa[:, KNEES[0], 0], aa[:, ANKLES[0], 0] = -1.0, 1.2, -0.2
    rot = sk.axis_angle_to_matrix(torch.as_tensor(aa))
    rest = sk.fk(rot)                                                    # root at the origin
    ground = rest[:, [10, 11], 1].min() if not lift_left else rest[:, 11, 1].min()
    root = torch.zeros(t_len, 3, dtype=torch.float64)
    root[:, 0], root[:, 2] = torch.as_tensor(root_xz[:, 0]), torch.as_tensor(root_xz[:, 1])
    root[:, 1] = -ground - sink
    joints = sk.fk(rot, root)
    return joints.numpy()[None].astype(np.float32), rot.numpy()[None].astype(np.float32)


def sway(t_len=120, amplitude=0.04, hz=0.5):
    t = np.arange(t_len) / FPS
    return np.stack([amplitude * np.sin(2 * np.pi * hz * t), np.zeros(t_len)], -1)


def chunked(lock, joints, rotations):
    outs_j, outs_r = [], []
    for s in range(0, joints.shape[1], CHUNK):
        j, r = lock(joints[:, s:s + CHUNK], None if rotations is None else rotations[:, s:s + CHUNK])
        outs_j.append(j)
        outs_r.append(r)
    return np.concatenate(outs_j, 1), (None if rotations is None else np.concatenate(outs_r, 1))


def fk_of(joints, rotations):
    return sk.fk(torch.as_tensor(rotations, dtype=torch.float64),
                 torch.as_tensor(joints[..., 0, :], dtype=torch.float64)).numpy()


def leg_steps(joints, side):
    legs = [KNEES[side], ANKLES[side], TOES[side]]
    return np.linalg.norm(np.diff(joints[0][:, legs], axis=0), axis=-1)    # (T-1, 3)


# ----------------------------------------------------------------------------- known answers

def test_the_test_motion_is_what_it_says():
    j, r = motion(sway())
    assert np.abs(fk_of(j, r) - j).max() < 1e-5
    assert abs(j[0, :, [10, 11], 1].min()) < 1e-6                        # toes on the floor
    assert ph.foot_sliding(j[0]).speed > 0.05                             # and sliding with the body


@pytest.mark.parametrize("with_rotations", [True, False])
def test_a_body_swaying_over_planted_feet_stops_their_sliding(with_rotations):
    j, r = motion(sway())
    out, out_r = chunked(FootLock(1), j, r if with_rotations else None)
    before, after = ph.foot_sliding(j[0]), ph.foot_sliding(out[0])
    assert before.speed > 0.05 and after.speed < 1e-3, (before, after)
    assert after.contact_share == 1.0
    toes = out[0][:, list(TOES)]
    assert np.abs(toes - toes[:1])[..., [0, 2]].max() < 1e-4              # pinned where they landed
    assert j[0, 0, TOES[0], 1] > 0.005                                     # SMPL's left toe is 7 mm higher:
    assert np.all(np.diff(toes[..., 1], axis=0) <= 1e-7)                   # it settles onto the floor
    assert np.abs(toes[10:, :, 1]).max() < 1e-6
    assert np.array_equal(out[0][:, 0], j[0][:, 0])                       # the root and body are the model's
    upper = [k for k in range(24) if k not in LEGS]
    assert np.array_equal(out[..., upper, :], j[..., upper, :])
    assert (out_r is None) == (not with_rotations)


def test_rotations_stay_the_pose_and_bones_keep_their_length():
    j, r = motion(sway(amplitude=0.06))
    out, out_r = chunked(FootLock(1), j, r)
    assert np.abs(fk_of(out, out_r) - out).max() < 1e-5                  # FK(rotations) == joints
    eye = np.eye(3)
    assert np.abs(out_r @ np.swapaxes(out_r, -1, -2) - eye).max() < 1e-5  # still rotations
    lengths = ph.bone_lengths(out[0])
    assert np.abs(lengths - sk.BONE_LENGTHS[1:]).max() < 1e-5            # SMPL's bones
    assert ph.bone_length_cv(out[0]).max() < 1e-5                          # CV 0 (float rounding)
    assert not np.array_equal(out_r, r)                                    # the legs did move


def test_joints_mode_keeps_each_frames_bone_lengths():
    # a "joints" model's bones stretch from frame to frame: the lock keeps each frame's thigh and
    # shin, and a planted foot is the foot vector of its first frame (so the toe is pinned)
    j, _ = motion(sway(amplitude=0.06))
    j = j + np.random.default_rng(0).normal(0, 0.001, j.shape).astype(np.float32)
    lock = FootLock(1)
    out, _ = chunked(lock, j, None)
    assert lock.stats["contacts"] == 2 and lock.stats["releases"] == 0
    bones = [b for b, (c, _) in enumerate(ph.BONES) if c not in TOES]
    assert np.abs(ph.bone_lengths(out[0])[:, bones] - ph.bone_lengths(j[0])[:, bones]).max() < 1e-5
    feet = [b for b, (c, _) in enumerate(ph.BONES) if c in TOES]
    assert np.allclose(ph.bone_lengths(out[0])[:, feet], ph.bone_lengths(j[0])[:1, feet], atol=1e-5)
    assert ph.foot_sliding(out[0]).speed < 1e-3 < 0.05 < ph.foot_sliding(j[0]).speed


def test_a_foot_in_the_air_is_left_alone():
    j, r = motion(sway(), lift_left=True)
    assert j[0, :, TOES[0], 1].min() > 0.1
    lock = FootLock(1)
    out, out_r = chunked(lock, j, r)
    left = [HIPS[0], KNEES[0], ANKLES[0], TOES[0]]
    assert np.array_equal(out[..., left, :], j[..., left, :])             # bit for bit
    assert np.array_equal(out_r[..., left, :, :], r[..., left, :, :])
    right_toe = out[0][:, TOES[1]]
    assert np.abs(right_toe - right_toe[:1]).max() < 1e-4                 # the other one is held


def test_nothing_planted_nothing_changed():
    j, r = motion(sway(), lift_left=True)
    j[..., 1] += 0.2                                                       # the whole body 20 cm up
    out, out_r = chunked(FootLock(1), j, r)
    assert np.array_equal(out, j) and np.array_equal(out_r, r)


def test_no_foot_below_the_floor():
    j, r = motion(sway(), sink=0.02)                                      # the model's toes 2 cm under
    assert j[0, :, list(TOES), 1].min() < -0.019
    out, out_r = chunked(FootLock(1), j, r)
    assert out[0][:, list(ANKLES) + list(TOES), 1].min() > -1e-6
    assert ph.ground_penetration(out[0])[1] < 1e-6
    assert np.abs(fk_of(out, out_r) - out).max() < 1e-5


def test_a_lifted_foot_sinking_through_the_floor_is_held_on_it():
    # the raw toe goes from 6 cm up to 3 cm below the floor and back: the output never goes under
    t_len = 60
    j, r = motion(np.zeros((t_len, 2)))
    dip = 0.06 - 0.09 * np.sin(np.pi * np.arange(t_len) / (t_len - 1))
    j[..., 1] += dip[None, :, None].astype(np.float32)
    out, out_r = chunked(FootLock(1), j, r)
    assert j[0, :, list(TOES), 1].min() < -0.029
    assert out[0][:, list(TOES) + list(ANKLES), 1].min() > -1e-6
    assert np.abs(fk_of(out, out_r) - out).max() < 1e-5


@pytest.mark.parametrize("with_rotations", [True, False])
def test_release_is_blended_with_a_bounded_step(with_rotations):
    # the body drifts 0.3 m/s: the pin lets go at `max_drift`, then blends out; the ankle's and
    # the toe's step never exceed the model's own by more than release_speed / fps
    t_len = 120
    root = np.stack([0.3 * np.arange(t_len) / FPS, np.zeros(t_len)], -1)
    j, r = motion(root)
    lock = FootLock(1, step_height=0.0)           # the release alone (a step adds its own rise)
    out, _ = chunked(lock, j, r if with_rotations else None)
    assert lock.stats["drifted"] >= 2 and lock.stats["contacts"] >= 4     # both feet, twice or more
    bound = lock.release_speed / FPS
    for side in range(2):
        added = leg_steps(out, side) - leg_steps(j, side)                  # knee, ankle, toe
        assert added[:, 1:].max() <= bound + 1e-4, added[:, 1:].max()
        assert added[:, 0].max() <= 2 * bound, added[:, 0].max()          # the knee follows the IK
    toe_speed = np.linalg.norm(np.diff(out[0][:, list(TOES)][..., [0, 2]], axis=0), axis=-1) * FPS
    assert (toe_speed < 1e-3).mean() > 0.5       # held most of the time; a steady drift is caught up in blends


def test_a_pin_out_of_reach_is_approached_softly_then_let_go():
    # nearly straight legs, the body moving away from the planted feet: the knees straighten
    # softly (no snap), the pin lets go when the leg cannot reach it, and the blend is bounded
    t_len = 90
    root = np.stack([0.4 * np.arange(t_len) / FPS, np.zeros(t_len)], -1)
    j, r = motion(root, aa=leg_pose(-0.1, 0.2))
    lock = FootLock(1, max_drift=1.0, max_turn=90.0, step_height=0.0)
    out, out_r = chunked(lock, j, r)
    assert lock.stats["unreachable"] >= 2
    bound = lock.release_speed / FPS
    for side in range(2):
        added = leg_steps(out, side) - leg_steps(j, side)              # knee, ankle, toe
        assert added.max() <= bound + 1e-4, added.max()               # a hard clamp: the knee 1.7 cm
    assert np.abs(fk_of(out, out_r) - out).max() < 1e-5


def test_release_when_the_foot_lifts_is_smooth():
    # planted, then the raw left foot rises quickly: the lock lets go on the first frames of the
    # lift and the output's steps stay within the raw steps plus the bound
    t_len = 80
    j, r = motion(sway(t_len, amplitude=0.05))
    lifted, r_lift = motion(sway(t_len, amplitude=0.05), lift_left=True)
    w = np.clip((np.arange(t_len) - 40) / 10, 0, 1)[None, :, None, None]   # frames 40..50: lift
    mix_j = ((1 - w) * j + w * lifted).astype(np.float32)
    lock = FootLock(1)
    out, _ = chunked(lock, mix_j, None)
    assert lock.stats["lifted"] + lock.stats["fast"] >= 1
    added = leg_steps(out, 0) - leg_steps(mix_j, 0)
    assert added[:, 1:].max() <= lock.release_speed / FPS + 1e-4
    assert np.array_equal(out[0, -10:, [KNEES[0], ANKLES[0], TOES[0]]], mix_j[0, -10:, [KNEES[0], ANKLES[0], TOES[0]]])


@pytest.mark.parametrize("with_rotations", [True, False])
def test_a_foot_gliding_over_the_floor_steps_then_lands(with_rotations):
    # the body glides 0.6 m/s with its toes on the floor for 72 frames, then stands: each foot
    # lets go of its pin, rises at most step_rise a frame to step_height (5 cm) and travels
    # there, then lands where it is when the body stops and settles onto the floor
    t_len, go = 144, 72
    x = 0.6 * np.minimum(np.arange(t_len), go) / FPS
    j, r = motion(np.stack([x, np.zeros(t_len)], -1))
    lock = FootLock(1)
    out, out_r = chunked(lock, j, r if with_rotations else None)
    assert lock.stats["steps"] == 2 and lock.stats["contacts"] == 4      # planted, stepped, landed
    toes = out[0][:, list(TOES)]                                          # (T, 2, 3)
    assert np.abs(toes[40:go, :, 1] - lock.step_height).max() < 1e-5      # travelling 5 cm up
    rise = np.diff(toes[:go, :, 1], axis=0)
    assert rise[:, 1].max() <= lock.step_rise + 1e-6                      # up at most 0.5 m/s (the
    assert rise[:, 0].max() <= lock.step_rise + lock.release_speed / FPS  # left one also blends out its settling)
    assert ph.foot_sliding(j[0]).speed > 0.3 and ph.foot_sliding(out[0]).speed < 0.01
    landed = toes[go + 1:]
    assert np.abs(landed - landed[:1])[..., [0, 2]].max() < 1e-6          # lands where it is
    assert np.all(np.diff(landed[..., 1], axis=0) <= 1e-7)                # and settles
    assert np.abs(toes[-1, :, 1]).max() < 1e-6                            # onto the floor
    assert np.array_equal(out[0][:, 0], j[0][:, 0])                       # the body is the model's
    if with_rotations:
        assert np.abs(fk_of(out, out_r) - out).max() < 1e-5
    # step_height 0: no steps, the toes stay on the floor
    flat, _ = chunked(FootLock(1, step_height=0.0), j, r if with_rotations else None)
    assert np.abs(flat[0][:, list(TOES), 1]).max() < 0.01


def test_hysteresis_no_flicker():
    # planted at 2 cm, then the toes hover between 2.5 and 4.2 cm (above the 3 cm entry height
    # every other frame, below the 5 cm exit height): one contact per foot, held throughout
    t_len = 64
    j, r = motion(np.zeros((t_len, 2)))
    up = np.full(t_len, 0.02)
    up[8:] = np.where(np.arange(t_len - 8) % 2 == 0, 0.035, 0.025)
    j[..., 1] += up[None, :, None].astype(np.float32)
    lock = FootLock(1, exit_vspeed=1.0)            # 1 cm a frame is 0.6 m/s: not a rise here
    out, _ = chunked(lock, j, r)
    assert lock.stats["contacts"] == 2 and lock.stats["releases"] == 0
    assert ph.foot_sliding(out[0]).speed is None or ph.foot_sliding(out[0]).speed < 1e-6
    flicker = FootLock(1, exit_height=0.03, exit_vspeed=1.0)   # no hysteresis: lets go and replants
    chunked(flicker, j, r)
    assert flicker.stats["releases"] >= 2


# ----------------------------------------------------------------------------- state and causality

def test_chunking_does_not_change_the_result():
    j, r = motion(sway(160, amplitude=0.15))                               # drifts, releases, replants
    a, ar = chunked(FootLock(1), j, r)
    whole_j, whole_r = FootLock(1)(j, r)
    np.testing.assert_allclose(a, whole_j, atol=1e-6)
    np.testing.assert_allclose(ar, whole_r, atol=1e-6)
    odd = FootLock(1)
    parts = [odd(j[:, s:e], r[:, s:e]) for s, e in ((0, 3), (3, 50), (50, 51), (51, 160))]
    np.testing.assert_allclose(np.concatenate([p[0] for p in parts], 1), whole_j, atol=1e-6)


def test_same_chunks_same_output_and_reset_restores():
    j, r = motion(sway(160, amplitude=0.15))
    lock = FootLock(1)
    first = chunked(lock, j, r)
    assert lock.stats["releases"] > 0
    again = chunked(lock, j, r)                   # state carried: the second pass starts planted
    lock.reset()
    fresh = chunked(lock, j, r)
    other = chunked(FootLock(1), j, r)
    assert np.array_equal(fresh[0], first[0]) and np.array_equal(fresh[1], first[1])
    assert np.array_equal(other[0], first[0])
    assert not np.array_equal(again[0], first[0])


def test_causal_later_frames_do_not_change_earlier_output():
    j, r = motion(sway(96, amplitude=0.1))
    k = 5 * CHUNK
    base = chunked(FootLock(1), j, r)[0]
    j2 = j.copy()
    j2[:, k:, :, 0] += 0.3                                                  # a different future
    changed = chunked(FootLock(1), j2, r)[0]
    assert np.array_equal(base[:, :k], changed[:, :k])


def test_dancers_are_independent():
    a, ar = motion(sway(64, amplitude=0.06))
    b, br = motion(sway(64, amplitude=0.12, hz=1.0), lift_left=True)
    both, both_r = chunked(FootLock(2), np.concatenate([a, b]), np.concatenate([ar, br]))
    one = chunked(FootLock(1), a, ar)
    two = chunked(FootLock(1), b, br)
    np.testing.assert_allclose(both[:1], one[0], atol=1e-6)
    np.testing.assert_allclose(both[1:], two[0], atol=1e-6)


def test_refusals():
    j, r = motion(sway(16))
    lock = FootLock(1)
    lock(j[:, :8], r[:, :8])
    with pytest.raises(MidgetError, match="reset"):
        lock(j[:, 8:], None)                       # rotations, then none
    lock.reset()
    lock(j[:, 8:], None)                           # fine after a reset
    with pytest.raises(MidgetError, match="shape"):
        lock(np.concatenate([j, j]), None)         # two dancers into a one-dancer lock
    with pytest.raises(MidgetError, match="rotations"):
        FootLock(1)(j, r[:, :, :10])
    with pytest.raises(MidgetError):
        FootLock(0)
    with pytest.raises(MidgetError, match="hysteresis"):
        FootLock(1, enter_height=0.05, exit_height=0.03)
    lock.reset(dancers=2)
    assert lock(np.concatenate([j, j]), None)[0].shape == (2, 16, 24, 3)


def test_inputs_are_not_changed():
    j, r = motion(sway(32))
    j0, r0 = j.copy(), r.copy()
    out, out_r = FootLock(1)(j, r)
    assert np.array_equal(j, j0) and np.array_equal(r, r0)
    assert out.dtype == np.float32 and out_r.dtype == np.float32


# ----------------------------------------------------------------------------- cost (printed, not asserted)

@pytest.mark.parametrize("dancers", [1, 4])
def test_cost_per_chunk(dancers, capsys):
    j, r = motion(sway(8 * 60, amplitude=0.15))
    j, r = np.repeat(j, dancers, 0), np.repeat(r, dancers, 0)
    for rotations in (r, None):
        lock = FootLock(dancers)
        times = []
        for s in range(0, j.shape[1], CHUNK):
            t0 = time.perf_counter()
            lock(j[:, s:s + CHUNK], None if rotations is None else rotations[:, s:s + CHUNK])
            times.append(time.perf_counter() - t0)
        ms = np.array(times[5:]) * 1e3
        with capsys.disabled():
            print(f"\nFootLock {dancers} dancer(s), {'rotations' if rotations is not None else 'joints'}: "
                  f"{np.median(ms):.3f} ms per chunk median, p99 {np.percentile(ms, 99):.3f} ms")


def test_the_session_locks_what_it_emits_and_keeps_its_own_motion():
    """DanceSession's foot lock changes the legs of what leaves the session, never the codes
    (the model and the beat guidance keep the decoded motion), and a rigged model's output
    is still the forward kinematics of its rotations."""
    from conftest import tiny_bundle
    from midget import skeleton as sk
    from midget.audio.signals import click_track
    from midget.generate import generate
    from test_rig import rig_bundle

    audio = click_track(120, 4.0, 44100)[0]
    for b in (tiny_bundle(), rig_bundle()):
        locked = generate(b, audio, 44100, options=GenerationOptions(seed=2))
        raw = generate(b, audio, 44100, options=GenerationOptions(seed=2, foot_lock=False))
        np.testing.assert_array_equal(locked.codes_up, raw.codes_up)
        np.testing.assert_array_equal(locked.codes_down, raw.codes_down)
        legs = [1, 2, 4, 5, 7, 8, 10, 11]
        others = [j for j in range(24) if j not in legs]
        np.testing.assert_array_equal(locked.joints[:, others], raw.joints[:, others])
        if locked.rotations is not None:
            fk = sk.fk(torch.as_tensor(locked.rotations, dtype=torch.float64),
                       torch.as_tensor(locked.joints[:, 0], dtype=torch.float64)).numpy()
            np.testing.assert_allclose(fk, locked.joints, atol=1e-5)
