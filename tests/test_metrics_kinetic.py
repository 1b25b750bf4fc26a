"""Kinetic features against hand-computed values (facts.md §4)."""

import numpy as np
import pytest

from midget.metrics.evaluate import CUT_FRAMES, motion_features
from midget.metrics.kinetic import kinetic_features, windowed_velocity
from midget.skeleton import rest_pose

DT = 1.0 / 60.0


def still(frames: int, at=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.repeat(rest_pose()[None] + np.asarray(at), frames, axis=0)


def per_joint(k: np.ndarray) -> np.ndarray:
    return k.reshape(24, 3)          # columns: KE_h, KE_v, EE


def test_static_pose_has_zero_kinetic_energy():
    k = per_joint(kinetic_features(still(50), energy="corrected"))
    assert np.all(k == 0.0)


def test_faithful_energy_of_a_static_pose_is_the_precedence_slip():
    # v2 = 0 and v1 = p - p / dt, so each term is (0 - p (1 - 1/dt)) / dt: |p| * 59 * 60.
    pose = still(20, at=(0.3, 1.0, -0.2))
    k = per_joint(kinetic_features(pose))
    expected = np.linalg.norm(pose[0], axis=-1) * (1.0 / DT - 1.0) / DT
    np.testing.assert_allclose(k[:, 2], expected, rtol=1e-12)
    np.testing.assert_array_equal(k[:, :2], 0.0)


def test_constant_velocity_gives_v_squared():
    v = 1.7                                          # m/s along x, horizontal for y-up
    t = np.arange(40)[:, None, None]
    joints = still(40) + np.array([v * DT, 0.0, 0.0]) * t
    vel = windowed_velocity(joints)
    np.testing.assert_allclose(vel[..., 0], v, rtol=1e-12)     # every frame, edges included
    k = per_joint(kinetic_features(joints, energy="corrected"))
    np.testing.assert_allclose(k[:, 0], v ** 2, rtol=1e-12)
    np.testing.assert_allclose(k[:, 1], 0.0, atol=1e-20)
    np.testing.assert_allclose(k[:, 2], 0.0, atol=1e-6)     # no acceleration


def test_vertical_motion_and_the_up_axis_option():
    v = 0.9
    t = np.arange(30)[:, None, None]
    joints = still(30) + np.array([0.0, v * DT, 0.0]) * t
    k = per_joint(kinetic_features(joints))
    np.testing.assert_allclose(k[:, 1], v ** 2, rtol=1e-12)
    np.testing.assert_allclose(k[:, 0], 0.0, atol=1e-20)
    kz = per_joint(kinetic_features(joints, up="z"))          # y is horizontal when z is up
    np.testing.assert_allclose(kz[:, 0], v ** 2, rtol=1e-12)


def test_windowed_velocity_clips_terms_at_the_ends():
    # T = 8 frames, one joint jumps by a between frames 0 and 1 (displacement m = 1).
    # Frame i averages m in [i-2, i+2] ∩ [1, 7]: i=1 -> 3 terms, i=2 -> 4, i=3 -> 5 (all
    # containing the jump), i >= 4 -> none of them contain it.
    a = 0.06
    joints = still(8)
    joints[1:, 5, 0] += a
    vel = windowed_velocity(joints)[:, 5, 0]
    np.testing.assert_allclose(vel, np.array([1 / 3, 1 / 4, 1 / 5, 0, 0, 0, 0]) * a / DT, rtol=1e-12)
    ke_h = per_joint(kinetic_features(joints))[5, 0]
    assert ke_h == pytest.approx((1 / 9 + 1 / 16 + 1 / 25) * (a / DT) ** 2 / 7, rel=1e-12)


def test_corrected_energy_of_a_single_jump_by_hand():
    # Same jump. Corrected terms (v2 - v1)/dt for m = 1..6: m=1: (0 - a/dt)/dt, rest 0.
    # Frame i averages m in [i-2, i+2] ∩ [1, 6]: i=1: 3 terms, i=2: 4, i=3: 5, i>=4: none.
    a = 0.06
    joints = still(8)
    joints[1:, 5, 0] += a
    ee = per_joint(kinetic_features(joints, energy="corrected"))[5, 2]
    assert ee == pytest.approx((1 / 3 + 1 / 4 + 1 / 5) * a / DT ** 2 / 7, rel=1e-12)


def test_evaluation_features_cut_at_1200_frames_and_subtract_frame0_root():
    rng = np.random.default_rng(1)
    walk = np.cumsum(rng.normal(0, 0.004, (1500, 24, 3)), axis=0) + rest_pose()
    k, g = motion_features(walk)
    k0, g0 = motion_features(walk[:CUT_FRAMES])
    np.testing.assert_array_equal(k, k0)
    np.testing.assert_array_equal(g, g0)
    moved = walk + np.array([3.0, 0.5, -2.0])
    k1, g1 = motion_features(moved)
    np.testing.assert_allclose(k1, k, rtol=1e-9)      # the faithful energy depends on position,
    np.testing.assert_array_equal(g1, g)              # so this holds only through the subtraction
    assert not np.allclose(kinetic_features(moved), kinetic_features(walk), rtol=1e-3)
