"""Real motion capture as a corpus: retargeting (midget.data.realmotion), music on the
dance's tempo map (midget.data.tempomap) and mixed corpora (midget.data.mix)."""

import json
import shutil
import wave
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from midget import skeleton as sk
from midget.config import preset
from midget.data import bvh as B
from midget.data import mix as M
from midget.data import realmotion as R
from midget.data import tempomap as TM
from midget.data.aistpp import AISTDataset, load_motion_pkl
from midget.data.paired import load_paired
from midget.data.synth import music
from midget.data.synthetic import generate_corpus
from midget.data.windows import load_split
from midget.errors import MidgetError
from midget.beats import load_beats_json
from midget.train.loop import resolve_data

FPS = 60


LEAD_FILE = Path(__file__).resolve().parent / "data" / "bvh" / "cmu_60_01_salsa_lead.bvh"


@pytest.fixture(scope="module")
def lead_file():
    return LEAD_FILE


@pytest.fixture(scope="module")
def lead(lead_file) -> R.Retargeted:
    return R.retarget_file(lead_file)


# ----------------------------------------------------------------------------- retargeting

def test_retarget_real_file_has_smpl_bones_and_feet_on_the_floor(lead):
    j = lead.joints
    assert j.shape == (1121, 24, 3) and j.dtype == np.float32   # 2242 frames at 120 fps -> 60 fps
    assert np.isfinite(j).all()
    bones = np.linalg.norm(j[:, 1:] - j[:, list(sk.PARENTS[1:])], axis=-1)
    assert np.abs(bones - sk.BONE_LENGTHS[1:]).max() < 1e-5
    lowest = j[:, list(R.FOOT_JOINTS), 1].min(axis=1)             # the lowest foot joint per frame
    assert abs(np.median(lowest)) < 0.01                           # on the floor in the typical frame
    assert np.percentile(lowest, 5) > -0.03                        # and not sinking through it
    assert 1.2 < lead.scale < 1.5                                  # the file is a shrunken copy
    err = lead.errors_mm()
    assert err.shape == (1121, 24) and err[:, 0].max() < 1e-3      # pelvis placed on the source's
    assert 40 < err.mean() < 100                                   # proportions differ (measured 74)


def test_retarget_of_a_scaled_smpl_skeleton_gives_the_motion_back(data_dir, monkeypatch):
    """A real SMPL motion written as a BVH at 0.8 scale and 120 fps, retargeted through the
    identity name map: scale 1.25, every other frame of the motion (up to the floor), no error."""
    from midget.data import aistpp
    monkeypatch.setattr(aistpp, "_warned_scaling", False)  # the reader warns once per process
    with pytest.warns(UserWarning, match="no smpl_scaling"):
        seq = load_motion_pkl(data_dir / "sample_smpl_motion.pkl")
    bvh = B.joints_to_bvh(seq.joints.astype(np.float64), fps=120.0)
    j60 = seq.joints[::2].astype(np.float64)                       # 120 -> 60 fps keeps every other frame
    bvh.offsets = bvh.offsets * 0.8
    bvh.end_sites = {k: v * 0.8 for k, v in bvh.end_sites.items()}
    bvh.motion[:, :3] *= 0.8                                       # the root's position channels
    identity = {n: n for n in sk.JOINT_NAMES}
    r = R.retarget(bvh, identity, fps=60.0)
    assert r.scale == pytest.approx(1.25, rel=1e-9)
    assert r.joints.shape == j60.shape
    delta = r.joints.astype(np.float64) - j60
    assert np.abs(delta[..., [0, 2]]).max() < 2e-5
    assert np.abs(delta[..., 1] - delta[0, 0, 1]).max() < 2e-5      # one vertical shift: the floor
    assert r.errors_mm().max() < 0.05


def test_floor_is_where_the_planted_foot_rests():
    """A walker whose toes rest 3 cm up while planted, with a few frames of noise 10 cm
    below: the floor is 3 cm, not the noise."""
    t = np.arange(600) / FPS
    joints = np.repeat(sk.rest_pose()[None], len(t), 0).astype(np.float64)
    lift = np.clip(np.sin(2 * np.pi * t), 0, None) * 0.1            # one foot swings, then rests
    joints[:, [8, 11], 1] += lift[:, None]
    joints[..., 1] += 0.03 - joints[0, list(R.FOOT_JOINTS), 1].min()
    joints[::97, 10, 1] = -0.07                                     # marker noise through the floor
    assert R.floor_height(joints) == pytest.approx(0.03, abs=1e-9)


# ----------------------------------------------------------------------------- tempo map

def known_beat_motion(seconds=30.0, bpm0=96.0, bpm1=112.0, missing=(9, 10, 25), extra=(4, 17, 30)):
    """Joints whose mean joint speed stops on every beat of an accelerating grid, except
    beats `missing` (moving straight through) and with extra pauses half a beat after the
    beats `extra`. Returns joints, the true beat frames and the extra pauses' frames."""
    frames = np.arange(int(seconds * FPS))
    bpm = bpm0 + (bpm1 - bpm0) * frames / FPS / seconds
    phase = np.cumsum(bpm / 60.0) / FPS + 0.3                       # beats elapsed at each frame
    speed = 1.05 - np.cos(2 * np.pi * phase)
    for m in missing:
        near = np.abs(phase - m) < 0.5
        speed[near] = 2.05 + 0.2 * np.cos(np.pi * (phase[near] - m))
    for e in extra:
        speed *= 1.0 - 0.9 * np.exp(-0.5 * ((phase - e - 0.5) / 0.08) ** 2)
    joints = np.repeat(sk.rest_pose()[None], len(frames), 0).astype(np.float64)
    joints[..., 0] += 0.01 * np.cumsum(speed)[:, None]
    true = np.interp(np.arange(1, int(phase[-1]) + 1), phase, frames)
    extras = np.interp(np.asarray(extra) + 0.5, phase, frames)
    return joints, true, extras


def test_tempo_map_recovers_known_beats_through_gaps_and_extra_pauses():
    joints, true, extras = known_beat_motion()
    detected, _ = TM.kinematic_beats(joints)
    assert np.abs(detected[:, None] - extras[None]).min(0).max() <= 2   # the extras are detected
    tempo = TM.tempo_map_from_motion([joints])
    grid = np.round(tempo.beats)
    assert len(grid) == len(true)
    assert np.abs(true[:, None] - grid[None]).min(1).max() <= 2         # every beat, the missing ones too
    assert np.abs(extras[:, None] - grid[None]).min(1).min() > 10       # no music beat on an extra pause
    on_beat = np.abs(detected[:, None] - true[None]).min(1) <= 2
    assert TM.hit_rate(detected[on_beat], grid) == 1.0
    bpm = 60.0 * FPS / np.diff(tempo.beats)
    assert bpm[0] == pytest.approx(96.0, abs=2.5) and bpm[-1] == pytest.approx(112.0, abs=2.5)


def test_tempo_map_of_a_real_dance_is_phase_locked_to_its_beats(lead):
    detected, _ = TM.kinematic_beats(lead.joints)
    tempo = TM.tempo_map_from_motion([lead.joints])
    assert 70.0 <= tempo.bpm <= 140.0
    rate = TM.hit_rate(detected, np.round(tempo.beats))
    period = float(np.median(np.diff(tempo.beats)))
    assert rate >= 2 * 5 / period                                      # twice chance (measured 0.32)
    for shift in (-8, -5, 5, 8, period / 2):                           # shifted grids fit worse
        assert TM.hit_rate(detected, np.round(tempo.beats + shift)) < rate


def test_accompaniment_is_played_on_the_tempo_map():
    joints, _, _ = known_beat_motion(seconds=10.0)
    tempo = TM.tempo_map_from_motion([joints])
    song = TM.accompaniment(tempo, style="latin", seed=3)
    assert song.audio.shape == (10 * music.SR,) and np.isfinite(song.audio).all()
    plan_beats = song.plan.beats_in_track()
    given = tempo.seconds()
    assert np.allclose(plan_beats[:len(given)], given, atol=1e-9)     # the music's beats are the map's
    assert len(song.kicks) > 0                                         # latin: a kick on every beat
    assert np.abs(np.asarray(song.kicks)[:, None] - plan_beats[None]).min(1).max() < 1.0 / music.SR
    meta = song.beats_json(tempo, "mSA01", 60)
    assert meta["music_kind"] == TM.MUSIC_KIND and meta["beats"] == [round(b, 6) for b in plan_beats]


def test_plan_track_refuses_bad_beat_times():
    rng = np.random.default_rng(0)
    for bad in ([1.0], [0.5, 0.4, 1.0], [-0.1, 0.5], [0.0, np.nan]):
        with pytest.raises(MidgetError, match="beat times"):
            music.plan_track(music.STYLE_SPECS["latin"], 5.0, rng, beats=bad)


# ----------------------------------------------------------------------------- import

def _cut(src: B.BVH, start: int, frames: int) -> B.BVH:
    return replace(src, motion=src.motion[start:start + frames].copy())


@pytest.fixture(scope="module")
def mini_src(tmp_path_factory, lead_file):
    """Three 6 s files of the lead's motion named as a couple's trial 1 and a test trial."""
    d = tmp_path_factory.mktemp("bvh")
    full = B.read_bvh(lead_file)
    for name, start in (("60_01", 240), ("61_01", 480), ("60_13", 1200)):
        B.write_bvh(d / f"{name}.bvh", _cut(full, start, 720))
    return d


@pytest.fixture(scope="module")
def mini_corpus(tmp_path_factory, mini_src):
    out = tmp_path_factory.mktemp("real") / "corpus"
    report = R.import_bvh_dir(mini_src, out, progress=False)
    return out, report


def test_import_writes_a_corpus_the_reader_loads_with_trial_splits(mini_src, mini_corpus):
    out, report = mini_corpus
    ds = AISTDataset(out)
    lead1, follow1, lead13 = (R.sequence_name(60, 1), R.sequence_name(61, 1), R.sequence_name(60, 13))
    assert ds.names("train") == [lead1, follow1]
    assert ds.names("test") == [lead13] and ds.names("val") == []
    for name, file in ((lead1, "60_01"), (follow1, "61_01"), (lead13, "60_13")):
        seq = ds.load(name, require_music=True)
        again = R.retarget_file(mini_src / f"{file}.bvh")
        assert seq.joints.shape == (360, 24, 3)
        assert np.abs(seq.joints - again.joints).max() < 1e-5       # the pickle holds the retarget
        meta = json.loads(seq.beats_path.read_text())
        assert meta["music_kind"] == TM.MUSIC_KIND and meta["fps"] == 60
        assert all(0 <= b < 6.0 for b in meta["beats"]) and len(meta["beats"]) >= 6
    assert ds.music_path(lead1) == ds.music_path(follow1) == out / "wavs" / "mSA01.wav"
    with wave.open(str(out / "wavs" / "mSA01.wav")) as w:
        assert w.getframerate() == music.SR and w.getnframes() == 6 * music.SR
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and "not to be resold" in manifest["licence"]
    assert manifest["music"] == TM.MUSIC_KIND
    rows = {r["name"]: r for r in manifest["sequences"]}
    assert rows[lead1]["role"] == "lead" and rows[follow1]["role"] == "follow"
    err = rows[lead1]["retarget_error_mm"]
    assert 0 < err["mean"] < err["max"]
    for row in manifest["sequences"]:  # the hit rate written is the one a reader of the files gets
        detected = json.loads((out / "beats" / f"{row['name']}.json").read_text())["motion_beats"]
        got = TM.hit_rate(detected, load_beats_json(out / "beats" / f"{row['name']}.json"))
        assert row["beat_hit_rate_2f"] == pytest.approx(got, abs=1e-4)
    assert report["seconds_taken"] > 0 and report["trials"][0]["music"] == "mSA01"


def test_import_bad_input_is_one_line(tmp_path, mini_src, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "odd").mkdir()
    (tmp_path / "odd" / "dance.bvh").write_text("HIERARCHY\n")
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "other.txt").write_text("x")
    cases = [
        ([str(tmp_path / "nope"), "--out", str(tmp_path / "o1")], "no such directory"),
        ([str(tmp_path / "empty"), "--out", str(tmp_path / "o2")], "no .bvh files"),
        ([str(tmp_path / "odd"), "--out", str(tmp_path / "o3")], "SUBJECT_TRIAL.bvh"),
        ([str(mini_src), "--out", str(tmp_path / "o4"), "--name-map", "mixamo"], "unknown name map"),
        ([str(mini_src), "--out", str(tmp_path / "a_file" / "x")], "cannot write"),
        ([str(mini_src), "--out", str(tmp_path / "full")], "not an empty directory"),
        ([str(mini_src), "--out", str(tmp_path / "o5"), "--preview", str(tmp_path / "p.jpg")], "expected a .png"),
    ]
    for args, message in cases:
        assert main(["data", "import-bvh", *args, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


def test_cli_import_bvh_reimports_into_its_own_corpus(mini_src, mini_corpus, tmp_path, capsys):
    out = tmp_path / "corpus"
    shutil.copytree(mini_corpus[0], out)                   # an earlier import is rewritten in place
    (out / "motions" / "gSA_sFM_cAll_d61_mSA09_ch09.pkl").write_bytes(b"stale")
    assert main(["data", "import-bvh", str(mini_src), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "3 sequences, 2 trials" in text and "retargeting error mean" in text
    assert sorted(p.name for p in (out / "motions").iterdir()) == sorted(
        f"{R.sequence_name(s, t)}.pkl" for s, t in ((60, 1), (61, 1), (60, 13)))
    for name in ("wavs/mSA01.wav", "splits/crossmodal_train.txt", f"beats/{R.sequence_name(60, 13)}.json"):
        assert (out / name).read_bytes() == (mini_corpus[0] / name).read_bytes()   # the same bytes again


@pytest.mark.gl
def test_preview_renders_source_beside_result(mini_src, tmp_path):
    from PIL import Image

    from app.commands.data import preview_png
    png = tmp_path / "preview.png"
    preview_png(mini_src / "60_01.bvh", png)
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape == (400, 640, 3)
    left, right = img[:, :320], img[:, 320:]
    grey = (np.abs(left - [140, 153, 179]).sum(-1) < 60).sum()      # the source, in grey-blue
    orange = (np.abs(right - [255, 140, 51]).sum(-1) < 90).sum()    # the result, in orange
    assert grey > 500 and orange > 500
    assert (np.abs(right - [140, 153, 179]).sum(-1) < 30).sum() < 50  # each on its own side


# ----------------------------------------------------------------------------- mixing

def test_parse_mix():
    assert M.parse_mix("mix:synthetic:12x8=0.7,aistpp:/d/x=0.3") == [("synthetic:12x8", 0.7), ("aistpp:/d/x", 0.3)]
    for bad, message in (("mix:", "no sources"), ("mix:a=0.5,b", "not SPEC=WEIGHT"), ("mix:a=x", "not a number"),
                         ("mix:a=0", "must be positive"), ("mix:a=1,mix:b=1", "another mix")):
        with pytest.raises(MidgetError, match=message):
            M.parse_mix(bad)


@pytest.fixture(scope="module")
def synthetic_small(tmp_path_factory):
    """Three tracks of 6 s (one per split), two dancers each."""
    return generate_corpus(tmp_path_factory.mktemp("syn") / "c", count=6, seconds=6.0, seed=3, progress=False)


def _source_share(windows, names_of_real, draws: int, seed: int) -> float:
    ks = windows.draw(draws, torch.Generator().manual_seed(seed))
    real = torch.tensor([windows.names[windows.index[int(k)][0]] in names_of_real for k in range(len(windows))])
    return real[ks].double().mean().item()


def test_mixed_corpus_loads_and_samples_by_weight(synthetic_small, mini_corpus, tmp_path):
    real = mini_corpus[0]
    spec = f"mix:{synthetic_small}=0.3,aistpp:{real}=0.7"
    root = resolve_data(spec, "tiny", tmp_path)
    assert resolve_data(spec, "tiny", tmp_path) == root                # reused, not rebuilt elsewhere
    ds = AISTDataset(root)
    syn_train = AISTDataset(synthetic_small).names("train")
    real_train = AISTDataset(real).names("train")
    assert ds.names("train") == [M.tagged_name(n, "M0") for n in syn_train] + [M.tagged_name(n, "M1") for n in real_train]
    assert ds.names("test") == ([M.tagged_name(n, "M0") for n in AISTDataset(synthetic_small).names("test")]
                                + [M.tagged_name(R.sequence_name(60, 13), "M1")])
    mixed = ds.load(M.tagged_name(real_train[0], "M1"), require_music=True)
    assert np.array_equal(mixed.joints, AISTDataset(real).load(real_train[0]).joints)
    assert mixed.music_path.resolve() == (real / "wavs" / "mSA01.wav").resolve()

    windows = load_split(root, "train", window=64, stride=16)
    tagged_real = {M.tagged_name(n, "M1") for n in real_train}
    uniform = np.mean([windows.names[i] in tagged_real for i, _ in windows.index])
    assert abs(uniform - 0.7) > 0.05                                   # the weight is not the window count
    assert _source_share(windows, tagged_real, 20000, seed=1) == pytest.approx(0.7, abs=0.015)
    heavy = load_split(resolve_data(f"mix:{synthetic_small}=9,{real}=1", "tiny", tmp_path), "train", 64, 16)
    assert _source_share(heavy, {M.tagged_name(n, "M1") for n in real_train}, 20000, seed=2) == pytest.approx(0.1, abs=0.01)
    assert load_split(real, "train", 64, 16).weights is None           # a plain corpus samples uniformly


def test_a_corpus_and_a_mix_say_where_their_data_came_from(synthetic_small, mini_corpus, tmp_path):
    """What `train gpt` stores in a bundle's info["sources"]: the manifest's source and
    licence (citation) lines, and for a mix each source with its weight."""
    from midget.data.provenance import provenance

    real = mini_corpus[0]
    manifest = json.loads((real / "manifest.json").read_text())
    (only,) = provenance(real)
    assert only["source"] == R.SOURCE and only["licence"] == R.LICENCE == manifest["licence"]
    mixed = provenance(resolve_data(f"mix:{synthetic_small}=1,aistpp:{real}=3", "tiny", tmp_path))
    assert [e["weight"] for e in mixed] == [0.25, 0.75]
    assert mixed[0] == {"name": synthetic_small.name, "generator": "midget.data.synthetic", "weight": 0.25}
    assert mixed[1] == {**only, "weight": 0.75}
    assert provenance(tmp_path / "no-such-corpus") == [{"name": "no-such-corpus"}]


def test_paired_windows_of_a_mix_sample_by_weight(synthetic_small, mini_corpus, tmp_path):
    real = mini_corpus[0]
    root = resolve_data(f"mix:{synthetic_small}=0.25,{real}=0.75", "tiny", tmp_path)
    paired = load_paired(root, "train", 64, 16, preset("tiny").features)
    tagged_real = {M.tagged_name(n, "M1") for n in AISTDataset(real).names("train")}
    assert _source_share(paired.motion, tagged_real, 20000, seed=4) == pytest.approx(0.75, abs=0.015)
    raw, feats, beats, beat_in = paired.sample(8, torch.Generator().manual_seed(0))
    assert raw.shape == (8, 64, 24, 3) and feats.shape[:2] == (8, 64) and beats.shape == (8, 64)
    assert beat_in.shape == (8, 64, 0)                        # loaded without beat inputs
