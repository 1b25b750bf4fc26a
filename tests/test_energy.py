"""The dance's energy (midget/metrics/energy.py) on motions whose answers are known by hand."""

import numpy as np
import pytest

from midget.errors import MidgetError
from midget.metrics import energy as E
from midget.skeleton import rest_pose


def still(frames: int) -> np.ndarray:
    return np.repeat(rest_pose()[None], frames, 0)                          # (T, 24, 3)


def turned(joints: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])                      # about y
    return joints @ rot.T


def test_joint_speed_of_a_body_gliding_at_one_metre_a_second():
    j = still(121)
    j = j + (np.arange(121) / 60.0)[:, None, None] * np.array([1.0, 0.0, 0.0])
    assert E.joint_speed(j) == pytest.approx(1.0)
    assert E.joint_speed(still(10)) == 0.0


def test_the_pose_ignores_where_the_dancer_stands_and_faces():
    rng = np.random.default_rng(0)
    j = still(5) + rng.normal(0, 0.02, (5, 24, 3))
    moved = turned(j, 1.1) + np.array([2.0, 0.0, -3.0])
    np.testing.assert_allclose(E.dance_pose(moved), E.dance_pose(j), atol=1e-9)
    p = E.dance_pose(turned(still(1), 2.0))[0]
    hips = p[1] - p[2]
    assert np.allclose(p[0], 0) and hips[0] > 0 and abs(hips[2]) < 1e-9   # the hips' axis along +x, left at +x


def test_pose_change_and_spread_of_a_pose_that_flips_every_second():
    """The arms and head (joints 12-23) 0.3 m up in every other second: each 1 s step moves
    12 of 24 joints by 0.3 m, RMS 0.3 sqrt(1/2) = 0.212 m > 0.10; within a 4 s window half the
    frames are 0.15 m above the mean and half below, for those 12 joints."""
    j = still(4 * 60 * 2 + 1)
    up = (np.arange(len(j)) // 60) % 2 == 1
    j[up, 12:, 1] += 0.3
    assert E.pose_change_share(j) == 1.0
    assert E.pose_spread(j) == pytest.approx(0.15 * np.sqrt(12 / 24))
    assert E.pose_change_share(still(300)) == 0.0 and E.pose_spread(still(300)) == pytest.approx(0.0, abs=1e-12)


def test_a_small_sway_is_not_a_change_of_pose():
    j = still(601)
    j[:, 12:, 0] += 0.05 * np.sin(np.arange(601) / 60.0 * 2 * np.pi * 0.7)[:, None]
    assert E.pose_change_share(j) == 0.0


def test_distance_between_dances():
    a, b = still(120), still(120)
    b[:, 20:, 1] += 0.5                       # the hands 0.5 m higher: 4 joints' mean pose moves 0.5 m
    assert E.distance_between_dances([a, a.copy()]) == 0.0
    assert E.distance_between_dances([a, b]) == pytest.approx(np.sqrt(4 * 0.5 ** 2))
    assert E.distance_between_dances([a, b, a]) == pytest.approx(2 / 3 * np.sqrt(4 * 0.5 ** 2))
    with pytest.raises(MidgetError, match="at least two"):
        E.distance_between_dances([a])


def test_style_agreement_by_nearest_real_dance():
    real = np.array([[0.0, 0.0], [0.1, 0.0], [10.0, 10.0], [10.1, 10.0]])
    styles = ["house", "house", "waltz", "waltz"]
    gen = np.array([[0.05, 0.0], [9.9, 10.0], [0.2, 0.1]])
    r = E.style_agreement(gen, ["house", "waltz", "waltz"], real, styles)
    assert r["agreement"] == pytest.approx(2 / 3)
    assert r["table"] == {"house": {"house": 1}, "waltz": {"waltz": 1, "house": 1}}


def test_bad_joints_are_one_line():
    with pytest.raises(MidgetError, match=r"expected joints"):
        E.joint_speed(np.zeros((10, 23, 3)))
