"""`evaluate` and `midget eval` end to end on small real-data layouts."""

import json
import pathlib
import pickle

import numpy as np
import pytest

from app.cli import main
from midget.data.aistpp import read_pickle_arrays
from midget.errors import MidgetError
from midget.metrics import prepare_joints
from midget.beats import beat_align_score, beat_consistency, clip_to_motion, motion_beats
from midget.metrics.physical import bone_length_cv, physical_scores
from midget.metrics.sources import load_motion_dir, match_name
from midget.skeleton import smpl_to_joints

DATA = pathlib.Path(__file__).resolve().parent / "data"
SLICES = DATA / "aistpp_joints"
TEST = ["gBR_sBM_cAll_d04_mBR0_ch01", "gPO_sBM_cAll_d10_mPO1_ch02"]
TRAIN = ["gBR_sBM_cAll_d05_mBR0_ch03", "gJS_sBM_cAll_d01_mJS3_ch04", "gKR_sBM_cAll_d30_mKR2_ch05"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """An AIST++-layout directory built from the real SMPL sample (127 frames), with
    per-sequence variations, split lists and beats/NAME.json for the test names."""
    root = tmp_path_factory.mktemp("aist")
    for d in ("motions", "splits", "beats"):
        (root / d).mkdir()
    src = read_pickle_arrays(DATA / "sample_smpl_motion.pkl")
    for k, name in enumerate(TEST + TRAIN):
        poses = np.array(src["smpl_poses"], dtype=np.float64) * (1.0 + 0.15 * k)
        trans = np.array(src["smpl_trans"], dtype=np.float64) + k
        with open(root / "motions" / f"{name}.pkl", "wb") as f:
            pickle.dump({"smpl_poses": poses, "smpl_trans": trans * 2.0,
                         "smpl_scaling": np.array([2.0]), "smpl_loss": 0.0}, f)
    (root / "splits" / "crossmodal_test.txt").write_text("\n".join(TEST) + "\n")
    (root / "splits" / "crossmodal_train.txt").write_text("\n".join(TRAIN) + "\n")
    (root / "splits" / "crossmodal_val.txt").write_text("")
    (root / "splits" / "ignore_list.txt").write_text("")
    for k, name in enumerate(TEST):
        beats = list(np.arange(0.2 + 0.1 * k, 2.1, 0.5))
        (root / "beats" / f"{name}.json").write_text(json.dumps({"beats": beats, "downbeats": []}))
    return root


def joints_of(root, name):
    d = read_pickle_arrays(root / "motions" / f"{name}.pkl")
    return smpl_to_joints(d["smpl_poses"], d["smpl_trans"] / d["smpl_scaling"][0])


def test_cli_on_the_real_slices(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["eval", "--generated", str(SLICES), "--real", str(SLICES), "--fps", "30",
               "--up", "z", "--json", str(out), "--plot", str(tmp_path / "plots")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "FID_k" in text and "Div_g" in text and "Ground Truth" in text
    report = json.loads(out.read_text())
    gt = report["rows"]["Ground Truth"]
    assert gt["n"] == 5 and gt["div_k"] == pytest.approx(12.86, abs=0.05)
    assert gt["ba"] is None
    # the physical table: the slices stand ~0.9 m up (AIST++'s frame), so no toe reaches y = 0
    assert "PFC_all" in text and "Jitter" in text
    assert gt["foot_slide"] is None and gt["contact_share"] == 0.0 and gt["penetration_max"] == 0.0
    slices = load_motion_dir(SLICES, up="z", fps=30)
    expected = [physical_scores(j) for j in slices.values()]
    for key in ("pfc", "pfc_5s", "bone_cv_worst", "jitter"):
        assert gt[key] == pytest.approx(np.mean([e[key] for e in expected]), rel=1e-12), key
    seq = [r for r in report["per_sequence"] if r["row"] == "Ground Truth"]
    assert len(seq) == 5 and all("jitter" in r and "pfc" in r for r in seq)
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    assert len(pngs) == 5 and pngs[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_on_an_aistpp_layout_with_beats(dataset, tmp_path, capsys):
    gen_dir = tmp_path / "gen"
    gen_dir.mkdir()
    rng = np.random.default_rng(0)
    generated = {}
    for name in TEST:
        j = joints_of(dataset, name) + rng.normal(0, 0.002, (127, 24, 3)).astype(np.float32)
        np.savez(gen_dir / f"{name}_sample.npz", joints=j, fps=np.float64(60))
        generated[name] = j
    out = tmp_path / "r.json"
    assert main(["eval", "--generated", str(gen_dir), "--real", f"aistpp:{dataset}",
                 "--split", "test", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["n_reference"] == 5
    assert report["rows"]["Ground Truth"]["n"] == 2
    gen_row = report["rows"]["Generated (gen)"]
    assert gen_row["n"] == 2 and gen_row["fid_k"] is not None and gen_row["fid_k"] > 0
    expected = []
    for k, name in enumerate(TEST):
        j = prepare_joints(generated[name])
        music = clip_to_motion(np.round(np.arange(0.2 + 0.1 * k, 2.1, 0.5) * 60).astype(int), len(j))
        expected.append((beat_align_score(music, motion_beats(j)),
                         beat_consistency(music, motion_beats(j))))
    assert gen_row["ba"] == pytest.approx(np.mean([e[0] for e in expected]), rel=1e-12)
    assert gen_row["bc"] == pytest.approx(np.mean([e[1] for e in expected]), rel=1e-12)
    # 2 mm of white noise on every joint: bones are no longer rigid and jitter goes up
    gt_row = report["rows"]["Ground Truth"]
    phys = [physical_scores(prepare_joints(generated[n])) for n in TEST]
    assert gen_row["jitter"] == pytest.approx(np.mean([p["jitter"] for p in phys]), rel=1e-12)
    assert gen_row["jitter"] > gt_row["jitter"] + 1000 and gen_row["bone_cv_worst"] > 0.01 > gt_row["bone_cv_worst"]
    assert "Generated (gen)" in capsys.readouterr().out


def test_real_bones_are_rigid_on_their_own_frames():
    """The slices were made with SMPL's skeleton: on their 30 fps frames (the even frames at
    60 fps) every bone keeps its length to the CSV's precision (CV < 1e-5); the linear
    up-sampling's midpoints shorten bones that turn, so the 60 fps CV is larger."""
    for name, j in load_motion_dir(SLICES, up="z", fps=30).items():
        assert bone_length_cv(j[::2]).max() < 1e-5, name
    assert max(bone_length_cv(j).max() for j in load_motion_dir(SLICES, up="z", fps=30).values()) > 1e-3


def test_name_matching():
    real = TEST + TRAIN
    assert match_name(TEST[0], real) == TEST[0]
    assert match_name(TEST[0] + "_sample", real) == TEST[0]
    assert match_name("dance_of_" + TRAIN[1] + "_v2", real) == TRAIN[1]
    assert match_name("something_else", real) is None


def test_bundle_directory_goes_to_the_generation_branch(tmp_path, dataset, capsys):
    """A directory with bundle.json is a model to generate from, not a motion folder:
    without midget.generate that is said; with it, the broken bundle is named."""
    bundle = tmp_path / "model"
    bundle.mkdir()
    (bundle / "bundle.json").write_text("{}")
    rc = main(["eval", "--generated", str(bundle), "--real", f"aistpp:{dataset}"])
    assert rc == 2
    err = capsys.readouterr().err
    try:
        import midget.generate  # noqa: F401
    except ImportError:
        assert "midget.generate" in err
    else:
        assert "bundle.json" in err and "missing field" in err


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    assert main(["eval", "--generated", str(SLICES), "--real", str(SLICES)]) == 2
    assert "pass --fps" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["eval", "--generated", str(empty), "--real", str(SLICES), "--fps", "30"]) == 2
    assert "no motion files" in capsys.readouterr().err
    with pytest.raises(MidgetError, match=r"expected \(T, 24, 3\)"):
        prepare_joints(np.zeros((10, 23, 3)), name="x.npz")
    with pytest.raises(MidgetError, match="up axis"):
        prepare_joints(np.zeros((10, 24, 3)), up="x")


def test_resampling_and_up_axis_conversion():
    rng = np.random.default_rng(3)
    j30 = rng.normal(size=(11, 24, 3))
    j60 = prepare_joints(j30, fps=30)
    assert j60.shape == (21, 24, 3)
    np.testing.assert_allclose(j60[0::2], j30)
    np.testing.assert_allclose(j60[1::2], (j30[:-1] + j30[1:]) / 2)
    z_up = np.zeros((5, 24, 3))
    z_up[..., 2] = 1.0                                   # everything 1 m up in z-up
    np.testing.assert_allclose(prepare_joints(z_up, up="z")[..., 1], 1.0)


def test_loading_slices_matches_manual_conversion():
    d = load_motion_dir(SLICES, up="z", fps=30)
    name = sorted(d)[0]
    raw = np.loadtxt(SLICES / f"{name}.csv", delimiter=",").reshape(-1, 24, 3)
    np.testing.assert_allclose(d[name][::2], np.stack([raw[..., 0], raw[..., 2], -raw[..., 1]], -1))


def test_music_beats_from_audio_through_the_frontend(tmp_path):
    """Without a beats file the song's beats come from the frontend's beat flags."""
    sf = pytest.importorskip("soundfile")
    from midget.metrics.sources import open_real
    sr, seconds = 30720, 8
    audio = np.zeros(sr * seconds, np.float32)
    clicks = np.arange(0.25, seconds, 0.5)                     # 120 BPM
    for t in clicks:
        i = int(t * sr)
        audio[i:i + 300] += 0.8 * np.hanning(600)[300:] * np.sin(np.arange(300) * 0.3)
    (tmp_path / "wavs").mkdir()
    sf.write(tmp_path / "wavs" / "mBR0.wav", audio, sr)
    name = TEST[0]
    np.savez(tmp_path / f"{name}.npz", joints=np.zeros((600, 24, 3), np.float32), fps=np.float64(60))
    real = open_real(str(tmp_path))
    beats = real.music_beats(name)
    assert len(beats) >= 8                                     # the tracker locks within seconds
    assert np.all(np.abs(np.diff(beats) - 30) <= 1)            # 120 BPM = 30 frames a beat
    offset = (beats[:, None] - np.round(clicks * 60)[None, :]).__abs__().min(axis=1)
    assert offset.max() <= 2


def test_table_columns_stay_apart_with_a_wide_value():
    from midget.metrics.evaluate import Scores, format_table
    table = format_table({"A": Scores(n=1, fid_k=1.0, div_k=3.83, div_g=58689.81, ba=0.25),
                          "B": Scores(n=1, fid_k=2.0)})
    row = table.splitlines()[2].split()
    assert row == ["A", "1.00", "n/a", "3.83", "58689.81", "0.2500", "n/a"]


def test_physical_table_scales_each_column():
    from midget.metrics.evaluate import Scores, format_physical_table
    table = format_physical_table({"A": Scores(n=2, pfc_5s=0.1504, pfc=0.0494, bone_cv_median=0.04,
                                               bone_cv_worst=0.1602, foot_slide=0.2834, contact_share=0.8858,
                                               penetration_mean=0.00029, penetration_max=0.0061, jitter=660.9),
                                   "B": Scores(n=1)})
    lines = table.splitlines()
    assert lines[0].split() == ["Method", "PFC", "PFC_all", "CV_med%", "CV_max%", "Slide", "Floor%",
                                "Pen_mm", "Pmax_mm", "Jitter"]
    assert lines[2].split() == ["A", "0.150", "0.049", "4.00", "16.02", "0.283", "88.6", "0.29", "6.1", "661"]
    assert lines[3].split() == ["B"] + ["n/a"] * 9


def test_energy_row_and_style_agreement():
    """Four real dances, two house (arms swung at 1 Hz, small) and two waltz (arms swung wide,
    slowly): each generated dance, named after a real one, copies a dance of the other style's
    size, so its nearest real dance (its own left out) has the other style; the Ground Truth's
    nearest is its partner of the same style."""
    from midget.metrics import energy as E
    from midget.metrics.evaluate import evaluate, format_energy_table
    from midget.skeleton import rest_pose

    t = np.arange(600) / 60.0

    def dance(amp, hz, phase=0.0):
        j = np.repeat(rest_pose()[None], len(t), 0)
        j[:, 16:, 1] += amp * np.sin(2 * np.pi * hz * t + phase)[:, None]
        j[:, :, 1] -= j[:, :, 1].min()
        return j

    names = ["gHS_sBM_cAll_d01_mHS0001_ch01", "gHS_sBM_cAll_d02_mHS0002_ch01",
             "gWZ_sBM_cAll_d01_mWZ0001_ch01", "gWZ_sBM_cAll_d02_mWZ0002_ch01"]
    real = dict(zip(names, [dance(0.05, 1.0), dance(0.05, 1.0, 1.0), dance(0.4, 0.5), dance(0.4, 0.5, 1.0)]))
    swapped = dict(zip(names, [real[names[2]], real[names[3]], real[names[0]], real[names[1]]]))
    report = evaluate(swapped, real, ground_truth=real)
    gt, gen = report.rows["Ground Truth"], report.rows["Generated"]
    assert gt.style_agreement == 1.0 and gen.style_agreement == 0.0
    assert gen.extra["styles"] == {"house": {"waltz": 2}, "waltz": {"house": 2}}
    assert gen.joint_speed == pytest.approx(np.mean([E.joint_speed(j) for j in real.values()]))
    assert gen.dance_distance == pytest.approx(E.distance_between_dances(list(swapped.values())))
    lines = format_energy_table(report.rows).splitlines()
    assert lines[0].split() == ["Method", "Speed", "Change%", "Spread", "Between", "Style%"]
    assert lines[3].split()[-1] == "0.0" and lines[2].split()[-1] == "100.0"
