import numpy as np
import pytest

from midget import skeleton as sk
from midget.data import bvh
from midget.errors import MidgetError

CMU = "bvh/cmu_60_01_salsa_lead.bvh"


@pytest.fixture(scope="module")
def cmu(request):
    from conftest import DATA
    return bvh.read_bvh(DATA / CMU)


def test_reads_real_cmu_file(cmu):
    assert cmu.frames == 2242 and abs(cmu.fps - 120) < 0.01 and len(cmu.names) == 43
    assert cmu.channels[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    j = cmu.joints()
    head, feet = j[:, cmu.index("head"), 1], np.minimum(j[:, cmu.index("lFoot"), 1], j[:, cmu.index("rFoot"), 1])
    standing = np.median(head - feet)
    assert 0.9 < standing < 1.9  # a person, in metres
    assert abs(j[..., 1].min()) < 0.05  # on the floor


def test_read_write_read_is_exact(cmu, tmp_path):
    bvh.write_bvh(tmp_path / "a.bvh", cmu)
    again = bvh.read_bvh(tmp_path / "a.bvh")
    assert again.names == cmu.names and again.parents == cmu.parents and again.channels == cmu.channels
    assert again.frame_time == cmu.frame_time
    np.testing.assert_array_equal(again.motion, cmu.motion)
    np.testing.assert_array_equal(again.offsets, cmu.offsets)
    assert again.end_sites.keys() == cmu.end_sites.keys()


def test_centimetres_are_detected(cmu, tmp_path):
    cm = bvh.BVH(cmu.names, cmu.parents, cmu.offsets * 100, cmu.channels, cmu.frame_time,
                 cmu.motion.copy(), {k: v * 100 for k, v in cmu.end_sites.items()})
    for j, c, col in cm._columns():
        if c.endswith("position"):
            cm.motion[:, col] *= 100
    bvh.write_bvh(tmp_path / "cm.bvh", cm)
    back = bvh.read_bvh(tmp_path / "cm.bvh")
    np.testing.assert_allclose(back.joints()[:50], cmu.joints()[:50], atol=1e-9)
    np.testing.assert_allclose(bvh.read_bvh(tmp_path / "cm.bvh", unit="m").offsets, cmu.offsets * 100)


def test_channel_order_and_position_channels(tmp_path):
    # A two-joint chain with XYZ order and a position channel on the child.
    text = """HIERARCHY
ROOT a
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT b
  {
    OFFSET 0 1 0
    CHANNELS 4 Yposition Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 90  2 0 0 0
0 0 0 90 0 0  1 0 0 0
"""
    (tmp_path / "t.bvh").write_text(text)
    b = bvh.read_bvh(tmp_path / "t.bvh", unit="m")
    j = b.joints()
    # frame 0: root at (1,2,3) rotated 90 deg about z; child offset (0,2,0) -> (-2,0,0)
    np.testing.assert_allclose(j[0], [[1, 2, 3], [-1, 2, 3]], atol=1e-12)
    # frame 1: 90 deg about x; child offset (0,1,0) -> (0,0,1)
    np.testing.assert_allclose(j[1], [[0, 0, 0], [0, 0, 1]], atol=1e-12)
    assert b.fps == 2.0


def test_smpl_export_round_trip(tmp_path, data_dir):
    x = sk.zup_to_yup(np.loadtxt(data_dir / "aistpp_joints" / "gBR_sBM_cAll_d04_mBR0_ch02_slice0.csv",
                                 delimiter=",").reshape(-1, 24, 3))
    bvh.write_bvh(tmp_path / "s.bvh", bvh.joints_to_bvh(x, fps=30))
    first = bvh.read_bvh(tmp_path / "s.bvh")
    assert first.names[0] == "pelvis" and first.fps == 30
    np.testing.assert_allclose(bvh.smpl_joints(first), x, atol=1e-5)
    bvh.write_bvh(tmp_path / "s2.bvh", first)
    np.testing.assert_array_equal(bvh.read_bvh(tmp_path / "s2.bvh").motion, first.motion)


def test_euler_round_trip_including_gimbal_lock():
    g = np.random.default_rng(0)
    import torch
    m = sk.axis_angle_to_matrix(torch.as_tensor(g.normal(size=(500, 3)))).numpy()
    e = np.radians(bvh.matrix_to_euler(m))
    z, y, x = (bvh._axis_rotation(k, e[:, i]) for i, k in ((0, 2), (1, 1), (2, 0)))
    np.testing.assert_allclose(z @ y @ x, m, atol=1e-10)
    lock = bvh._axis_rotation(1, np.array([np.pi / 2]))[0] @ bvh._axis_rotation(0, np.array([0.3]))[0]
    e = np.radians(bvh.matrix_to_euler(lock[None]))[0]
    r = bvh._axis_rotation(2, e[:1])[0] @ bvh._axis_rotation(1, e[1:2])[0] @ bvh._axis_rotation(0, e[2:])[0]
    np.testing.assert_allclose(r, lock, atol=1e-9)


def test_retarget_cmu_to_smpl(cmu):
    s = bvh.retarget_to_smpl(cmu)
    assert s.shape == (1121, 24, 3)  # 120 fps -> 60 fps
    bones = np.linalg.norm(s[:, 1:] - s[:, list(sk.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(sk.BONE_LENGTHS[1:], bones.shape), atol=1e-5)
    assert abs(s[..., 1].min()) < 1e-6
    assert 0.4 < np.median(s[:, 15, 1] - s[:, 0, 1]) < 0.8  # head above the pelvis: upright
    # not mirrored: with y up, left x forward points down (left hip, toes ahead of ankles)
    left = s[:, 1] - s[:, 2]
    fwd = (s[:, 10] + s[:, 11] - s[:, 7] - s[:, 8]) / 2
    assert (np.cross(left, fwd)[:, 1] < 0).mean() > 0.9
    # the source motion survives: the wrist follows the source hand
    src = cmu.joints()[::2][: len(s)]
    travel_src = np.linalg.norm(np.diff(src[:, cmu.index("hip")], axis=0), axis=-1).sum()
    travel = np.linalg.norm(np.diff(s[:, 0], axis=0), axis=-1).sum()
    assert abs(travel - travel_src) / travel_src < 0.1


@pytest.mark.parametrize("content,match", [
    ("", "does not start with HIERARCHY"),
    ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n",
     "expected 2 frames of 3 values, found 3"),
    ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n}\nMOTION\n", "unknown channel"),
    ("HIERARCHY\nROOT a\n{\nOFFSET 0 0\n", "not a valid BVH"),
])
def test_bad_files_give_one_line_errors(tmp_path, content, match):
    (tmp_path / "bad.bvh").write_text(content)
    with pytest.raises(MidgetError, match=match) as e:
        bvh.read_bvh(tmp_path / "bad.bvh")
    assert "bad.bvh" in str(e.value) and "\n" not in str(e.value)


def test_retarget_names_missing_joint(cmu):
    table = dict(bvh.CMU_DAZ, head="skull")
    with pytest.raises(MidgetError, match="no joint 'skull'"):
        bvh.retarget_to_smpl(cmu, table)
