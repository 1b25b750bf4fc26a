import numpy as np
import pytest
import torch

from midget import skeleton as sk


def load_slice(path):
    """A real AIST++ slice: 150 frames, z-up, 30 fps -> y-up joints."""
    return sk.zup_to_yup(np.loadtxt(path, delimiter=",").reshape(-1, 24, 3))


def random_rotations(n, scale=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    return sk.axis_angle_to_matrix(torch.randn(n, 24, 3, generator=g, dtype=torch.float64) * scale)


def test_constants():
    assert len(sk.JOINT_NAMES) == len(sk.PARENTS) == len(sk.OFFSETS) == 24
    assert sorted(sk.LOWER + sk.UPPER) == list(range(24))
    assert len(sk.UPPER) * 3 == 45 and len(sk.LOWER) * 3 == 27
    assert all(p < j for j, p in enumerate(sk.PARENTS))
    assert sk.JOINT_NAMES[sk.MIRROR[sk.JOINT_NAMES.index("left_wrist")]] == "right_wrist"
    assert sk.MIRROR[0] == 0 and sk.MIRROR[15] == 15


def test_rest_pose_is_the_offsets_accumulated():
    rest = sk.rest_pose()
    # left wrist = pelvis -> spine1 -> spine2 -> spine3 -> left collar -> shoulder -> elbow -> wrist
    chain = [3, 6, 9, 13, 16, 18, 20]
    np.testing.assert_allclose(rest[20], sk.OFFSETS[chain].sum(0), atol=1e-12)
    assert rest[15, 1] - rest[7, 1] > 1.2  # head well above the ankle


@pytest.mark.parametrize("scale", [0.1, 1.0, 3.0])
def test_conversions_round_trip(scale):
    m = random_rotations(200, scale)
    np.testing.assert_allclose(sk.quat_to_matrix(sk.matrix_to_quat(m)), m, atol=1e-10)
    np.testing.assert_allclose(sk.axis_angle_to_matrix(sk.matrix_to_axis_angle(m)), m, atol=1e-10)
    np.testing.assert_allclose(sk.sixd_to_matrix(sk.matrix_to_6d(m)), m, atol=1e-10)
    eye = torch.eye(3, dtype=torch.float64)
    np.testing.assert_allclose(m @ m.transpose(-1, -2), eye.expand_as(m), atol=1e-10)


def test_axis_angle_known_values():
    r = sk.axis_angle_to_matrix(torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64))
    np.testing.assert_allclose(r @ torch.tensor([1.0, 0, 0], dtype=torch.float64), [0, 1, 0], atol=1e-12)
    q = sk.axis_angle_to_quat(torch.tensor([np.pi, 0.0, 0.0], dtype=torch.float64))
    np.testing.assert_allclose(q.abs(), [0, 1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(sk.axis_angle_to_matrix(torch.zeros(3, dtype=torch.float64)), torch.eye(3, dtype=torch.float64))


def test_fk_root_rotation_and_translation():
    rot = torch.eye(3, dtype=torch.float64).repeat(1, 24, 1, 1)
    rot[0, 0] = sk.axis_angle_to_matrix(torch.tensor([0.0, np.pi, 0.0], dtype=torch.float64))
    j = sk.fk(rot, torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64))[0].numpy()
    rest = sk.rest_pose()
    expect = rest * [-1, 1, -1] + [1, 2, 3]  # half turn about y
    np.testing.assert_allclose(j, expect, atol=1e-12)


def test_ik_of_fk_reproduces_random_poses():
    rot = random_rotations(64, 0.8)
    root = torch.randn(64, 3, dtype=torch.float64)
    x = sk.fk(rot, root)
    rot2, root2 = sk.ik(x)
    np.testing.assert_allclose(sk.fk(rot2, root2), x, atol=1e-9)
    # numpy entry points share the path
    np.testing.assert_allclose(sk.fk_np(*sk.ik_np(x.numpy())), x.numpy(), atol=1e-9)


def test_ik_minimal_twist_is_consistent():
    # A pure twist about the left forearm bone is invisible in positions: IK returns none.
    bone = torch.tensor(sk.OFFSETS[20] / np.linalg.norm(sk.OFFSETS[20]))
    rot = torch.eye(3, dtype=torch.float64).repeat(1, 24, 1, 1)
    rot[0, 18] = sk.axis_angle_to_matrix(bone * 1.2)
    x = sk.fk(rot)
    rot2, _ = sk.ik(x)
    np.testing.assert_allclose(rot2[0, 18], torch.eye(3, dtype=torch.float64), atol=1e-9)


def test_fk_ik_round_trip_on_real_aistpp_slices(data_dir):
    files = sorted((data_dir / "aistpp_joints").glob("*.csv"))
    assert len(files) == 5
    for f in files:
        x = load_slice(f)
        back = sk.fk_np(*sk.ik_np(x))
        err_mm = np.linalg.norm(back - x, axis=-1).max() * 1000
        assert err_mm < 1.0, f"{f.name}: {err_mm:.4f} mm"


def test_smpl_round_trip_on_real_sample(data_dir):
    import pickle
    d = pickle.load(open(data_dir / "sample_smpl_motion.pkl", "rb"))
    j = sk.smpl_to_joints(d["smpl_poses"], d["smpl_trans"])
    poses, trans = sk.joints_to_smpl(j.astype(np.float64))
    np.testing.assert_allclose(sk.smpl_to_joints(poses, trans), j, atol=1e-5)


def test_mirror_is_an_involution_and_flips_x():
    x = sk.fk_np(random_rotations(4, 0.5).numpy())
    m = sk.mirror_joints(x)
    np.testing.assert_allclose(sk.mirror_joints(m), x)
    np.testing.assert_allclose(m[:, 20, 0], -x[:, 21, 0])
