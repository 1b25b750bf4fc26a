"""Geometric features of hand-built poses flip the expected relations (facts.md §4)."""

import numpy as np

from midget.metrics.geometric import HL, HW, NUM_FEATURES, geometric_features, geometric_relations
from midget.skeleton import fk_np, rest_pose

HANDS_ABOVE_NECK = (2, 3)        # nplane chest->neck, wrist above neck
ELBOW_BENT = (6, 7)
FEET_APART = 18
KNEE_BENT = (19, 20)             # right, left
ANKLE_RAISED = (16, 17)          # right, left above the floor
LYING = 28
ROOT_FAST = 31


def pose(**rotations) -> np.ndarray:
    """One SMPL pose from axis-angle rotations by joint index: pose(j5=(1.57, 0, 0))."""
    aa = np.zeros((24, 3))
    for key, value in rotations.items():
        aa[int(key[1:])] = value
    return fk_np(aa[None])[0]


def held(p: np.ndarray, frames: int = 3) -> np.ndarray:
    return np.repeat(p[None], frames, axis=0)


def feats(p: np.ndarray) -> np.ndarray:
    return geometric_features(held(p))


def test_shape_and_rest_pose_baseline():
    g = feats(rest_pose())
    assert g.shape == (NUM_FEATURES,)
    assert set(np.unique(g)) <= {0.0, 1.0}
    for i in HANDS_ABOVE_NECK + KNEE_BENT + ANKLE_RAISED + (FEET_APART, LYING, ROOT_FAST):
        assert g[i] == 0.0, i


def test_hands_above_head():
    up = pose(j16=(0, 0, np.pi / 2), j17=(0, 0, -np.pi / 2))    # both arms straight up
    assert up[20, 1] > up[15, 1] and up[21, 1] > up[15, 1]
    g = feats(up)
    assert g[2] == 1.0 and g[3] == 1.0
    assert g[6] == 0.0 and g[7] == 0.0                        # arms still straight


def test_elbow_bent_90_degrees():
    g = feats(pose(j18=(0, np.pi / 2, 0), j19=(0, -np.pi / 2, 0)))
    assert g[6] == 1.0 and g[7] == 1.0


def test_right_knee_bent_90_degrees():
    bent = pose(j5=(np.pi / 2, 0, 0))                         # shin swings back (-z)
    thigh, shin = bent[2] - bent[5], bent[8] - bent[5]
    cos = thigh @ shin / np.linalg.norm(thigh) / np.linalg.norm(shin)
    assert abs(cos) < 0.1                                     # 90 ± 6 degrees (bones not axis-aligned)
    g = feats(bent)
    assert g[19] == 1.0 and g[20] == 0.0
    assert g[16] == 1.0 and g[17] == 0.0                      # the right ankle left the floor


def test_feet_apart():
    wide = pose(j1=(0, 0, np.pi / 6), j2=(0, 0, -np.pi / 6))
    spread = (wide[8] - wide[7]) @ (wide[2] - wide[1]) / np.linalg.norm(wide[2] - wide[1])
    assert spread > 2.1 * HW
    assert feats(wide)[FEET_APART] == 1.0


def test_lying_down_is_horizontal():
    assert feats(pose(j0=(np.pi / 2, 0, 0)))[LYING] == 1.0


def test_fast_threshold_uses_the_120_fps_frame_time():
    # root speed = step * 120 m/s against 2.3 * hl
    limit = 2.3 * HL / 120.0
    for step, expected in ((1.1 * limit, 1.0), (0.9 * limit, 0.0)):
        walk = held(rest_pose(), 5) + np.arange(5)[:, None, None] * np.array([step, 0, 0])
        assert geometric_features(walk)[ROOT_FAST] == expected


def test_frames_are_averaged_and_zero_length_bones_count_false():
    seq = np.stack([rest_pose(), rest_pose(), pose(j5=(np.pi / 2, 0, 0))])
    r = geometric_relations(seq)
    assert r.shape == (2, NUM_FEATURES) and r.dtype == bool
    assert geometric_features(seq)[19] == 0.5
    collapsed = held(np.zeros((24, 3)))                       # every direction is zero: NaN
    assert np.all(geometric_features(collapsed)[[6, 7, 19, 20, 23, 28]] == 0.0)
