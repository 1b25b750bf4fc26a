import pickle
import shutil
import warnings

import numpy as np
import pytest

from midget import skeleton
from midget.data import aistpp
from midget.errors import MidgetError

NAME = "gBR_sBM_cAll_d04_mBR0_ch01"


@pytest.fixture
def dataset(tmp_path, data_dir):
    (tmp_path / "motions").mkdir()
    (tmp_path / "wavs").mkdir()
    (tmp_path / "splits").mkdir()
    shutil.copy(data_dir / "sample_smpl_motion.pkl", tmp_path / "motions" / f"{NAME}.pkl")
    d = pickle.load(open(data_dir / "sample_smpl_motion.pkl", "rb"))
    scaled = dict(d, smpl_trans=d["smpl_trans"] * 93.5, smpl_scaling=np.array([93.5]))
    other = "gPO_sFM_cAll_d10_mPO3_ch05"
    with open(tmp_path / "motions" / f"{other}.pkl", "wb") as f:
        pickle.dump(scaled, f)
    (tmp_path / "wavs" / "mBR0.wav").write_bytes(b"RIFF")
    (tmp_path / "splits" / "crossmodal_train.txt").write_text(f"{NAME}\n{other}\n")
    (tmp_path / "splits" / "crossmodal_test.txt").write_text(f"{other}\n")
    (tmp_path / "splits" / "ignore_list.txt").write_text("gXX_sBM_cAll_d01_mXX0_ch01\n")
    return tmp_path


def test_reads_real_sample_and_warns_about_scaling(dataset, data_dir):
    aistpp._warned_scaling = False
    ds = aistpp.open_source(f"aistpp:{dataset}")
    with pytest.warns(UserWarning, match="no smpl_scaling"):
        seq = ds.load(NAME)
    assert seq.joints.shape == (127, 24, 3) and seq.joints.dtype == np.float32
    assert seq.music_path == dataset / "wavs" / "mBR0.wav"
    # joints are FK of the stored parameters: bone lengths are the skeleton's
    bones = np.linalg.norm(seq.joints[:, 1:] - seq.joints[:, list(skeleton.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(skeleton.BONE_LENGTHS[1:], bones.shape), atol=1e-5)
    # a standing person: head about 0.6 m above the pelvis
    assert 0.4 < (seq.joints[:, 15, 1] - seq.joints[:, 0, 1]).mean() < 0.8


def test_scaling_divides_translation(dataset):
    ds = aistpp.AISTDataset(dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = ds.load(NAME)
    b = ds.load("gPO_sFM_cAll_d10_mPO3_ch05")
    np.testing.assert_allclose(a.trans, b.trans, atol=1e-5)
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-5)


def test_splits_and_missing_music(dataset):
    ds = aistpp.AISTDataset(dataset)
    assert ds.names("train") == [NAME, "gPO_sFM_cAll_d10_mPO3_ch05"]
    assert ds.names("all") == sorted(ds.names("train"))
    with pytest.raises(MidgetError, match="mPO3.wav: music for"):
        ds.split("test", require_music=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = ds.split("train", skip_missing_music=True)
    assert [s.name for s in got] == [NAME] and ds.skipped == 1
    with pytest.raises(MidgetError, match="unknown split 'dev'"):
        ds.names("dev")
    with pytest.raises(MidgetError, match="crossmodal_val.txt: split list not found"):
        ds.names("val")


def test_empty_and_missing_directories(tmp_path):
    with pytest.raises(MidgetError, match="no such dataset directory"):
        aistpp.AISTDataset(tmp_path / "nope")
    with pytest.raises(MidgetError, match="no motions/ folder"):
        aistpp.AISTDataset(tmp_path)
    (tmp_path / "motions").mkdir()
    with pytest.raises(MidgetError, match="no motion files"):
        aistpp.AISTDataset(tmp_path)


def test_corrupt_truncated_and_hostile_pickles(tmp_path, data_dir):
    good = (data_dir / "sample_smpl_motion.pkl").read_bytes()
    (tmp_path / "trunc.pkl").write_bytes(good[: len(good) // 2])
    with pytest.raises(MidgetError, match="trunc.pkl: corrupt or truncated pickle"):
        aistpp.load_motion_pkl(tmp_path / "trunc.pkl")
    (tmp_path / "empty.pkl").write_bytes(b"")
    with pytest.raises(MidgetError, match="empty.pkl: empty file"):
        aistpp.load_motion_pkl(tmp_path / "empty.pkl")

    class Evil:
        def __reduce__(self):
            return (shutil.rmtree, (str(tmp_path / "victim"),))

    (tmp_path / "victim").mkdir()
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"smpl_poses": Evil()}))
    with pytest.raises(MidgetError, match="evil.pkl: not a pickle of arrays .*shutil.rmtree"):
        aistpp.load_motion_pkl(tmp_path / "evil.pkl")
    assert (tmp_path / "victim").is_dir()
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(MidgetError, match="expected a dict of arrays"):
        aistpp.load_motion_pkl(tmp_path / "list.pkl")
    (tmp_path / "nan.pkl").write_bytes(pickle.dumps({"smpl_poses": np.full((3, 72), np.nan), "smpl_trans": np.zeros((3, 3))}))
    with pytest.raises(MidgetError, match="nan.pkl: NaN or Inf"):
        aistpp.load_motion_pkl(tmp_path / "nan.pkl")
    (tmp_path / "none.pkl").write_bytes(pickle.dumps({"smpl_poses": np.zeros((0, 72)), "smpl_trans": np.zeros((0, 3))}))
    with pytest.raises(MidgetError, match="none.pkl: no frames"):
        aistpp.load_motion_pkl(tmp_path / "none.pkl")


def test_names_and_tempo():
    assert aistpp.music_id("gBR_sBM_cAll_d04_mBR0_ch01") == "mBR0"
    assert aistpp.tempo_from_music_id("mBR0") == 80
    assert aistpp.tempo_from_music_id("mJS3") == 110
    assert aistpp.tempo_from_music_id("mHO5") == 135
    with pytest.raises(MidgetError, match="not an AIST\\+\\+ sequence name"):
        aistpp.parse_name("dance01")
