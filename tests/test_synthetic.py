"""The synthetic corpus: layout, determinism, physical plausibility, beats in dance and audio."""

import json
import wave

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from midget import skeleton
from midget.data.aistpp import AISTDataset, music_id
from midget.data.synth import body, choreo, moves, music
from midget.data.synthetic import STYLES, generate_corpus
from midget.errors import MidgetError
from midget.beats import beat_align_score, motion_beats

SECONDS = 12.0


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """Two dances on each of seven tracks, one track per style."""
    root = generate_corpus(tmp_path_factory.mktemp("synth") / "c", count=14, seconds=SECONDS, seed=3,
                           progress=False)
    ds = AISTDataset(root)
    seqs = [ds.load(n) for n in ds.names("all")]
    metas = {s.name: json.loads(s.beats_path.read_text()) for s in seqs}
    return root, ds, seqs, metas


def _music_beat_frames(meta, n_frames):
    b = np.round(np.asarray(meta["beats"]) * 60).astype(int)
    return b[(b >= 0) & (b < n_frames - 1)]


def test_layout_loads_through_the_reader(corpus):
    root, ds, seqs, metas = corpus
    assert len(seqs) == 14
    splits = {s: ds.names(s) for s in ("train", "val", "test")}
    assert sorted(sum(splits.values(), [])) == ds.names("all")
    music_sets = {s: {music_id(n) for n in names} for s, names in splits.items()}
    assert not (music_sets["train"] & music_sets["test"]) and not (music_sets["train"] & music_sets["val"])
    assert len(music_sets["test"]) == 1 and len(music_sets["val"]) == 1
    for s in seqs:
        assert s.joints.shape == (int(SECONDS * 60), 24, 3) and s.music_path.is_file()
        assert s.name[1:3] == music_id(s.name)[1:3]           # genre code = style code
    with wave.open(str(seqs[0].music_path)) as w:
        assert (w.getframerate(), w.getsampwidth(), w.getnchannels()) == (music.SR, 2, 1)
        assert w.getnframes() == int(SECONDS * music.SR)
    assert {m["style"] for m in metas.values()} == set(STYLES)


def test_same_seed_same_bytes_and_idempotent(tmp_path):
    a = generate_corpus(tmp_path / "a", 3, 6.0, seed=11, styles=["house", "waltz"], progress=False)
    b = generate_corpus(tmp_path / "b", 3, 6.0, seed=11, styles=["house", "waltz"], progress=False)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 3 + 2 + 3 + 4 + 1                     # motions, wavs, beats, splits, manifest
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    stamp = (a / "manifest.json").stat().st_mtime_ns
    generate_corpus(a, 3, 6.0, seed=11, styles=["house", "waltz"], progress=False)
    assert (a / "manifest.json").stat().st_mtime_ns == stamp     # already there: nothing rewritten
    generate_corpus(a, 2, 6.0, seed=12, styles=["house"], progress=False)   # other arguments: rewritten
    assert len(list((a / "motions").glob("*.pkl"))) == 2
    assert json.loads((a / "manifest.json").read_text())["args"]["seed"] == 12


def test_bad_arguments_and_foreign_directories(tmp_path):
    with pytest.raises(MidgetError, match="count"):
        generate_corpus(tmp_path / "x", 0, 10, 0, progress=False)
    with pytest.raises(MidgetError, match="unknown style 'polka'"):
        generate_corpus(tmp_path / "x", 2, 10, 0, styles=["polka"], progress=False)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("keep me")
    with pytest.raises(MidgetError, match="not empty"):
        generate_corpus(tmp_path / "mine", 2, 10, 0, progress=False)


def test_bones_exact_finite_feet_on_floor_root_in_area(corpus):
    _, _, seqs, _ = corpus
    for s in seqs:
        j = s.joints.astype(np.float64)
        assert np.isfinite(j).all() and np.isfinite(s.poses).all()
        bones = np.linalg.norm(j[:, 1:] - j[:, list(skeleton.PARENTS[1:])], axis=-1)
        np.testing.assert_allclose(bones, np.broadcast_to(skeleton.BONE_LENGTHS[1:], bones.shape), atol=2e-6)
        floor = j[:, :, 1].min(axis=1)
        assert floor.min() >= -0.01                               # nothing below the floor
        assert np.median(floor) < 0.005                           # and standing on it, not floating
        assert np.abs(j[:, 0, [0, 2]]).max() <= 1.5               # pelvis within the 3 m x 3 m floor


def test_planted_feet_do_not_slide(corpus):
    # A toe joint within 1 cm of the floor in two consecutive frames is planted. The feet
    # are pinned by IK, so planted toes should move less than 2 cm/s on average (0.3 mm a
    # frame, invisible) and 99% of planted frames under 5 cm/s; contact detectors on real
    # mocap call a foot planted below roughly 10-20 cm/s.
    _, _, seqs, _ = corpus
    speeds = []
    for s in seqs:
        toes = s.joints[:, [10, 11]].astype(np.float64)
        planted = (toes[1:, :, 1] < 0.01) & (toes[:-1, :, 1] < 0.01)
        v = np.linalg.norm(np.diff(toes[:, :, [0, 2]], axis=0), axis=-1) * 60
        speeds.append(v[planted])
    v = np.concatenate(speeds)
    assert len(v) > 0.5 * sum(len(s.joints) for s in seqs)       # mostly standing on at least one foot
    assert v.mean() < 0.02 and np.percentile(v, 99) < 0.05


def test_joint_limits_and_no_pops(corpus):
    _, _, seqs, _ = corpus
    for s in seqs:
        aa = s.poses.reshape(len(s.poses), 24, 3)
        for knee in (4, 5):                  # pure flexion about x, never backwards
            assert np.abs(aa[:, knee, 1:]).max() < 1e-9
            assert aa[:, knee, 0].min() >= 0.05 and aa[:, knee, 0].max() <= 2.7
        left, right = aa[:, 18], aa[:, 19]   # elbows: flexion about y (mirrored), never backwards
        assert np.abs(left[:, [0, 2]]).max() < 1e-9 and np.abs(right[:, [0, 2]]).max() < 1e-9
        assert left[:, 1].max() <= 1e-9 and right[:, 1].min() >= -1e-9
        assert max(-left[:, 1].min(), right[:, 1].max()) <= 2.5
        speed = np.linalg.norm(np.diff(s.joints, axis=0), axis=-1) * 60
        assert speed.max() < 15.0            # no joint jumps 25 cm between two frames


def test_kinematic_beats_land_on_music_beats(corpus):
    _, _, seqs, metas = corpus
    rng = np.random.default_rng(0)
    hits = total = 0
    ba, ba_random_beats, ba_random_motion = [], [], []
    for s in seqs:
        beats = _music_beat_frames(metas[s.name], len(s.joints))
        mb = motion_beats(s.joints)
        d = np.abs(beats[:, None] - mb[None, :]).min(axis=1)
        hits += int((d <= 2).sum())
        total += len(beats)
        ba.append(beat_align_score(beats, mb))
        ba_random_beats.append(beat_align_score(np.sort(rng.integers(0, len(s.joints) - 1, len(beats))), mb))
        walk = gaussian_filter1d(np.cumsum(rng.normal(0, 0.01, s.joints.shape), axis=0), 5, axis=0)
        ba_random_motion.append(beat_align_score(beats, motion_beats(walk)))
    assert hits / total >= 0.7
    assert np.mean(ba) > np.mean(ba_random_beats) + 0.3
    assert np.mean(ba) > np.mean(ba_random_motion) + 0.3


def _low_band(path):
    """The wav's samples low-passed at 300 Hz (the kick drum's body)."""
    from scipy.signal import butter, sosfilt
    with wave.open(str(path)) as w:
        x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2").astype(np.float64) / 32768
    return sosfilt(butter(4, 300, "lowpass", fs=music.SR, output="sos"), x)


def _rise(low, times, win=0.03):
    """Low-band energy in the `win` seconds after each time over the energy just before."""
    n = int(win * music.SR)
    idx = np.round(np.asarray(times) * music.SR).astype(int)
    idx = idx[(idx >= n) & (idx < len(low) - n)]
    after = np.array([np.sum(low[i:i + n] ** 2) for i in idx])
    before = np.array([np.sum(low[i - n:i] ** 2) for i in idx])
    return after / (before + 1e-12)


def test_audio_kicks_are_where_the_metadata_says(corpus):
    _, _, seqs, metas = corpus
    rng = np.random.default_rng(1)
    jumps, control = [], []
    for s in seqs[::2]:
        meta = metas[s.name]
        kicks = np.asarray(meta["kicks"])
        assert len(kicks) > 0
        low = _low_band(s.music_path)
        at_kicks = _rise(low, kicks)
        elsewhere = _rise(low, rng.uniform(0.1, SECONDS - 0.1, 200))
        jumps.append(np.mean(at_kicks > 2.0))            # the low band doubles at the kick times
        control.append(np.mean(elsewhere > 2.0))         # and rarely anywhere else
        # kicks sit on the metadata's (swung) 16th-note grid
        beats = np.asarray(meta["beats"])
        beats = np.append(beats, 2 * beats[-1] - beats[-2])          # the beat after the end
        frac = np.arange(4) / 4 + (np.arange(4) % 2) * (meta["swing"] - 0.5) * 0.5
        grid = (beats[:-1, None] + np.diff(beats)[:, None] * frac[None]).ravel()
        assert np.abs(kicks[:, None] - grid[None]).min(axis=1).max() < 0.001
    # (a kick a 16th after another, as in breakbeats, can ring into the next: hence not 100%)
    assert np.mean(jumps) >= 0.9 and min(jumps) >= 0.7
    assert np.mean(control) < 0.25


def test_music_plan_ground_truth():
    specs = music.STYLE_SPECS
    assert len(STYLES) >= 6 and len({s.code for s in specs.values()}) == len(STYLES)
    assert {s.meter for s in specs.values()} == {3, 4}
    rng = np.random.default_rng(5)
    for name in STYLES:
        plan = music.plan_track(specs[name], 30.0, rng)
        lo, hi = specs[name].bpm
        assert lo <= plan.bpm <= hi
        ibi = np.diff(plan.beats_in_track())
        assert np.all(np.abs(ibi * plan.bpm / 60 - 1) <= 0.031)    # at most 3% drift
        np.testing.assert_allclose(plan.downbeats_in_track(), plan.beats_in_track()[::plan.meter])
        assert {s.name for s in plan.sections} <= set(music.SECTION_ENERGY)


def test_library_and_dancers(corpus):
    _, _, seqs, metas = corpus
    assert len(moves.MOVES) >= 16
    used = {m["lower"] for meta in metas.values() for m in meta["moves"]} | \
           {m["upper"] for meta in metas.values() for m in meta["moves"]}
    assert len(used) >= 10
    by_music = {}
    for s in seqs:
        by_music.setdefault(music_id(s.name), []).append(s)
    a, b = next(v for v in by_music.values() if len(v) == 2)
    assert a.name.split("_d")[1][:2] != b.name.split("_d")[1][:2]    # two dancers, one song
    assert np.abs(a.joints - b.joints).mean() > 0.02                # and two different dances


def test_energy_follows_sections(corpus):
    _, _, seqs, metas = corpus
    energy = {"breakdown": [], "loud": []}
    for s in seqs:
        speed = np.linalg.norm(np.diff(s.joints, axis=0), axis=-1).mean(axis=1)
        for sec in metas[s.name]["sections"]:
            a, b = int(sec["start"] * 60), int(sec["end"] * 60)
            if b - a > 60:
                energy["breakdown" if sec["name"] == "breakdown" else "loud"].append(speed[a:b].mean())
    if energy["breakdown"]:
        assert np.mean(energy["breakdown"]) < 0.8 * np.mean(energy["loud"])


def _joints(poses, root):
    """Forward kinematics in numpy (the corpus loader's FK, without its per-call cost)."""
    r = body.aa_to_matrix(poses.reshape(len(poses), 24, 3))
    world_r, world_p = [None] * 24, [None] * 24
    for j, p in enumerate(skeleton.PARENTS):
        if p < 0:
            world_r[j], world_p[j] = r[:, j], root + skeleton.OFFSETS[j]
        else:
            world_r[j] = world_r[p] @ r[:, j]
            world_p[j] = world_p[p] + world_r[p] @ skeleton.OFFSETS[j]
    return np.stack(world_p, 1)


def test_drops_are_the_most_energetic_and_breakdowns_the_calmest():
    # Mean joint speed pooled per section kind over 28 dances of 24 s (14 tracks, every
    # style twice, two dancers a track; danced without rendering the audio).
    # Over 8 independent seeds of this size drops move 1.26-1.65x as fast as grooves (mean
    # 1.47) and breakdowns at most 0.7x grooves; before drops got their own vocabulary and
    # size they came out at 0.94x grooves. 1.2x is a clear margin above that and below
    # the seed-to-seed spread.
    seed, seconds, speeds = 0, 24.0, {}
    for track in range(14):
        rng = np.random.default_rng([seed, track])
        plan = music.plan_track(music.STYLE_SPECS[STYLES[track % len(STYLES)]], seconds, rng)
        for k in range(2):
            dancer = choreo.make_dancer(1 + (2 * track + k) % 10, seed)
            poses, root, _ = choreo.dance(plan, dancer, np.random.default_rng([seed, track, k]), int(seconds * 60))
            j = _joints(poses, root)
            if track == 0 and k == 0:
                np.testing.assert_allclose(j[:120], skeleton.smpl_to_joints(poses[:120], root[:120]), atol=1e-5)
            speed = np.linalg.norm(np.diff(j, axis=0), axis=-1).mean(axis=1) * 60      # m/s per frame
            for sec in plan.section_times():
                a, b = int(sec["start"] * 60), min(int(sec["end"] * 60), len(speed))
                if b - a > 60:
                    speeds.setdefault(sec["name"], []).append(speed[a:b])
    mean = {name: float(np.concatenate(v).mean()) for name, v in speeds.items()}
    assert {"breakdown", "groove", "build", "drop"} <= set(mean)
    assert mean["drop"] > 1.2 * mean["groove"]
    assert mean["drop"] == max(mean.values())
    assert mean["breakdown"] == min(mean[k] for k in ("breakdown", "groove", "build", "drop"))
    assert mean["breakdown"] < 0.8 * mean["groove"]


def test_cli_writes_a_corpus(tmp_path, capsys):
    from app.cli import main
    assert main(["data", "synth", "--out", str(tmp_path / "c"), "--count", "2", "--seconds", "5",
                 "--seed", "1", "--quiet", "--styles", "latin"]) == 0
    assert len(list((tmp_path / "c" / "motions").glob("gLT_*.pkl"))) == 2
    assert main(["data", "synth", "--out", str(tmp_path / "d"), "--count", "2", "--styles", "polka"]) == 2
    assert "unknown style" in capsys.readouterr().err


@pytest.mark.slow
def test_corpus_in_processes_is_the_same_bytes_as_in_one(tmp_path):
    from midget.data.synth.corpus import generate_corpus

    one = generate_corpus(tmp_path / "one", 6, 4.0, 0, progress=False)
    two = generate_corpus(tmp_path / "two", 6, 4.0, 0, progress=False, workers=2)
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file()) and len(files) > 10
    assert all((one / f).read_bytes() == (two / f).read_bytes() for f in files)
