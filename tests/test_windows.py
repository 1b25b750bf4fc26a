import math
import pickle

import numpy as np
import pytest
import torch

from midget import skeleton as sk
from midget.data import windows as W
from midget.errors import MidgetError


def real_joints(data_dir, name="gBR_sBM_cAll_d04_mBR0_ch02_slice0.csv"):
    """A real AIST++ slice (150 frames), y-up, float64 tensor."""
    j = sk.zup_to_yup(np.loadtxt(data_dir / "aistpp_joints" / name, delimiter=",").reshape(-1, 24, 3))
    return torch.as_tensor(j, dtype=torch.float64)


def test_features_round_trip_and_root_integration(data_dir):
    j = real_joints(data_dir)
    raw = W.joints_to_raw(j)
    # root slot: (vx, y, vz) per frame, v[0] = 0
    root = j[:, 0]
    assert torch.equal(raw[0, 0, [0, 2]], torch.zeros(2, dtype=raw.dtype))
    torch.testing.assert_close(raw[1:, 0, [0, 2]], (root[1:] - root[:-1])[:, [0, 2]])
    torch.testing.assert_close(raw[:, 0, 1], root[:, 1])
    torch.testing.assert_close(raw[:, 1:], j[:, 1:] - j[:, :1])
    # features are a pure re-arrangement: [upper 45 | lower 27]
    feats = W.raw_to_features(raw)
    assert feats.shape == (150, 72)
    torch.testing.assert_close(feats[:, :3], raw[:, 3])          # first upper joint: spine1
    torch.testing.assert_close(feats[:, 45:48], raw[:, 0])       # lower starts with the root slot
    assert torch.equal(W.features_to_raw(feats), raw)
    # integrating the velocity from the first frame gives the joints back
    back = W.raw_to_joints(raw, root[0, [0, 2]])
    torch.testing.assert_close(back, j, atol=1e-9, rtol=0)
    # a window cut from the middle integrates from the root one frame before it
    s = 37
    back = W.raw_to_joints(raw[s:], root[s - 1, [0, 2]])
    torch.testing.assert_close(back, j[s:], atol=1e-9, rtol=0)
    # the same window computed on its own with prev_root matches the cut
    torch.testing.assert_close(W.joints_to_raw(j[s:], prev_root=root[s - 1]), raw[s:])


def test_root_trajectory_integrates_a_known_walk():
    # root moving 1 cm per frame along +x and 2 cm along -z, height 0.9 m
    t = torch.arange(20, dtype=torch.float64)
    j = torch.zeros(20, 24, 3, dtype=torch.float64)
    j[:, :, 0] = 0.01 * t[:, None]
    j[:, :, 1] = 0.9
    j[:, :, 2] = -0.02 * t[:, None]
    raw = W.joints_to_raw(j)
    torch.testing.assert_close(raw[1:, 0], torch.tensor([0.01, 0.9, -0.02], dtype=torch.float64).expand(19, 3))
    out = W.raw_to_joints(raw, torch.tensor([5.0, 7.0], dtype=torch.float64))
    torch.testing.assert_close(out[-1, 0], torch.tensor([5.0 + 0.19, 0.9, 7.0 - 0.38], dtype=torch.float64))


def test_mirror_and_rotation_act_on_features_as_on_joints(data_dir):
    j = real_joints(data_dir, "gKR_sBM_cAll_d30_mKR2_ch02_slice6.csv")
    raw = W.joints_to_raw(j)
    mirrored = torch.as_tensor(sk.mirror_joints(j.numpy()))
    torch.testing.assert_close(W.mirror_raw(raw), W.joints_to_raw(mirrored))
    # mirroring twice is the identity
    assert torch.equal(W.mirror_raw(W.mirror_raw(raw)), raw)
    angle = torch.tensor([0.7], dtype=torch.float64)
    c, s = math.cos(0.7), math.sin(0.7)
    rot = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)  # about +y
    torch.testing.assert_close(W.rotate_raw(raw[None], angle)[0], W.joints_to_raw(j @ rot.T))
    # a quarter turn about +y takes +x to -z (right-handed)
    v = torch.zeros(1, 1, 24, 3, dtype=torch.float64)
    v[..., 0] = 1
    torch.testing.assert_close(W.rotate_raw(v, torch.tensor([math.pi / 2], dtype=torch.float64))[0, 0, 0],
                               torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


def test_augmentation_keeps_bone_lengths_and_height(data_dir):
    j = real_joints(data_dir).float()
    raw = W.joints_to_raw(j)[None].repeat(16, 1, 1, 1)
    aug = W.augment(raw, torch.Generator().manual_seed(3))
    joints = W.raw_to_joints(aug)
    def bones(x):
        return (x[..., 1:, :] - x[..., list(sk.PARENTS[1:]), :]).norm(dim=-1)

    # a rotation keeps every bone; a mirror swaps left and right bones (SMPL is not symmetric)
    plain = bones(j)
    swapped = bones(torch.as_tensor(sk.mirror_joints(j.numpy())))
    got = bones(joints)  # (16, T, 23)
    err = torch.minimum((got - plain).abs().amax((1, 2)), (got - swapped).abs().amax((1, 2)))
    assert err.max() < 1e-5
    torch.testing.assert_close(aug[..., 0, 1], raw[..., 0, 1])  # heights untouched
    # both mirrored and unmirrored windows occur, and rotations differ per window
    assert len({tuple(a[0, 3].tolist()) for a in aug}) == 16


def test_windows_and_statistics():
    assert W.window_starts(100, 64, 16) == [0, 16, 32]
    assert W.window_starts(64, 64, 16) == [0]
    assert W.window_starts(63, 64, 16) == []
    g = torch.Generator().manual_seed(0)
    raws = [torch.randn(n, 24, 3, generator=g) for n in (50, 100, 64)]
    win = W.MotionWindows(raws, ["a", "b", "c"], window=64, stride=16)
    assert len(win) == 3 + 1 and win.index == [(1, 0), (1, 16), (1, 32), (2, 0)]
    # statistics over every frame of the split, short sequences included
    feats = torch.cat([W.raw_to_features(r) for r in raws]).double().numpy()
    norm = win.stats()
    np.testing.assert_allclose(norm.mean.numpy(), feats.mean(0), atol=1e-6)
    np.testing.assert_allclose(norm.std.numpy(), feats.std(0), rtol=1e-5)
    # un-augmented batches are normalised windows of the split; the generator decides which
    x = win.sample(5, torch.Generator().manual_seed(1), norm, augmentation=False)
    assert x.shape == (5, 64, 72)
    windows = torch.stack([norm.apply(W.raw_to_features(win.raw_window(k))) for k in range(len(win))])
    for xi in x:
        assert ((windows - xi).abs().amax((1, 2)) < 1e-6).any()
    again = win.sample(5, torch.Generator().manual_seed(1), norm, augmentation=False)
    assert torch.equal(x, again)
    batches = list(win.batches(3))
    assert [len(b) for b in batches] == [3, 1]


def test_augmented_statistics_are_those_of_the_augmented_frames(data_dir):
    # a real dancer facing one way: hip x barely moves until the window is turned
    raw = W.joints_to_raw(real_joints(data_dir))
    plain, aug = W.feature_stats([raw]), W.feature_stats([raw], augmented=True)
    g = torch.Generator().manual_seed(0)
    frames = raw[:, None].repeat(400, 1, 1, 1)  # every frame as a one-frame window, 400 draws each
    drawn = W.raw_to_features(W.augment(frames, g))[:, 0].double()  # (400 T, 72)
    moving = aug.std > 10 * W.STD_FLOOR
    np.testing.assert_allclose(drawn.mean(0)[moving] / aug.std[moving], aug.mean[moving] / aug.std[moving],
                               atol=0.02)
    np.testing.assert_allclose(drawn.std(0)[moving], aug.std[moving], rtol=0.02)
    # the unturned statistics underrate the turned frames' spread several times over somewhere
    assert (drawn.std(0)[moving] / plain.std[moving]).max() > 3


def test_window_errors():
    with pytest.raises(MidgetError, match="no sequence is at least 64 frames long"):
        W.MotionWindows([torch.zeros(40, 24, 3)], ["a"], window=64, stride=8)
    with pytest.raises(MidgetError, match="not a multiple of 8"):
        W.MotionWindows([torch.zeros(80, 24, 3)], ["a"], window=60, stride=8)


def _write_dataset(root, lengths):
    (root / "motions").mkdir(parents=True)
    (root / "splits").mkdir()
    names = []
    for i, n in enumerate(lengths):
        name = f"gBR_sBM_cAll_d0{i}_mBR0_ch0{i}"
        poses = np.zeros((n, 72))
        trans = np.stack([np.linspace(0, 1, n), np.full(n, 0.9), np.zeros(n)], -1)
        with open(root / "motions" / f"{name}.pkl", "wb") as f:
            pickle.dump({"smpl_poses": poses, "smpl_trans": trans, "smpl_scaling": np.array([1.0])}, f)
        names.append(name)
    return names


def test_load_split_from_an_aistpp_directory(tmp_path):
    names = _write_dataset(tmp_path, [130, 70, 200])
    (tmp_path / "splits" / "crossmodal_train.txt").write_text("\n".join(names[:2]) + "\n")
    (tmp_path / "splits" / "crossmodal_val.txt").write_text("")
    win = W.load_split(tmp_path, "train", window=64, stride=32)
    assert win.names == names[:2] and len(win) == 3 + 1  # starts 0, 32, 64 and 0
    # rest pose moving along +x: root velocity 1/(n-1) m a frame after frame 0
    np.testing.assert_allclose(win.raws[0][1:, 0, 0].numpy(), 1 / 129, rtol=1e-5)
    with pytest.raises(MidgetError, match=r"crossmodal_val.txt: the val split is empty"):
        W.load_split(tmp_path, "val", 64, 64)
    with pytest.raises(MidgetError, match="crossmodal_test.txt: split list not found"):
        W.load_split(tmp_path, "test", 64, 64)
