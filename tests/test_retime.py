"""Real dance re-timed onto synthetic songs (midget/retime.py, docs/retime.md), on a few seconds of
real motion: the CMU salsa lead of tests/data/bvh, cut into two train dances and a held-out test one."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from midget import skeleton as sk
from midget.beats import beat_align_by_shift, clip_to_motion
from midget.data.aistpp import write_splits
from midget.errors import MidgetError
from midget.retime import (DIP_RISE, RetimeConfig, build_graph, load_sources, make_song, parse_music, retime_corpus,
                           retime_dance, song_grid)

ROOT = Path(__file__).resolve().parents[1]
BVH = ROOT / "tests" / "data" / "bvh" / "cmu_60_01_salsa_lead.bvh"
DWM = ROOT.parent / "shared" / "data" / "dwm"
TRAIN = ("gSA_sFM_cAll_d60_mSA01_ch01", "gSA_sFM_cAll_d60_mSA02_ch02")
TEST = "gSA_sFM_cAll_d60_mSA03_ch03"
CUTS = {TRAIN[0]: (0, 560), TRAIN[1]: (560, 900), TEST: (900, 1121)}
STYLES = ("house", "hiphop", "latin")       # waltz songs take waltz sources only: the salsa has none
SECONDS = 6.0
CFG = RetimeConfig()


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    from midget.data.realmotion import retarget_file
    from midget.export import save_motion
    from midget.motion import Motion

    out = tmp_path_factory.mktemp("salsa")
    (out / "motions").mkdir()
    joints = retarget_file(BVH).joints                     # (1121, 24, 3) at 60 fps
    for name, (a, b) in CUTS.items():
        save_motion(out / "motions" / f"{name}.pkl", Motion(joints=joints[a:b], fps=60.0))
    write_splits(out, {"train": list(TRAIN), "val": [], "test": [TEST]})
    return out


@pytest.fixture(scope="module")
def graph(source):
    return build_graph(load_sources([source]).dances, CFG)


@pytest.fixture(scope="module")
def dances(graph):
    """One walk over each of three songs: (song, grid, dance)."""
    out = []
    for i, style in enumerate(STYLES):
        song = make_song(i, style, SECONDS, seed=0)
        n = int(SECONDS * 60)
        out.append((song, song_grid(song.plan.beat_times, n), retime_dance(graph, song, 1, 0, n, CFG)))
    return out


@pytest.fixture(scope="module")
def corpus(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rt") / "straight"
    retime_corpus([source], out, 3, SECONDS, styles=STYLES, progress=False)
    return out


def test_segments_run_from_motion_beat_to_song_beat(dances, graph):
    for _, grid, d in dances:
        segs = d["segments"]
        assert segs[0].out[0] == grid[0] <= 0 and segs[-1].out[1] == grid[-1] >= len(d["root"])
        for a, b in zip(segs, segs[1:]):
            assert a.out[1] == b.out[0] and a.beats[1] == b.beats[0]     # they tile the song's grid
        for s in segs:
            assert s.out == (grid[s.beats[0]], grid[s.beats[1]])         # ends on the song's beats
            nodes = graph.dances[s.dance].nodes
            assert s.src[0] in nodes and s.src[1] in nodes               # from motion beat to motion beat
            ends = s.source_time(np.array(s.out), CFG)
            np.testing.assert_allclose(ends, s.src, atol=1e-6)           # played exactly onto the beats


def test_playback_speed_stays_within_the_warp_and_dips_on_inner_beats(dances):
    """Knots and middle within 1 +- max_warp; a dip takes mid depth off the speed on its song
    beat and adds at most mid 0.446 depth each side (a little more where two dips are near)."""
    lo, hi = 1 - CFG.max_warp, 1 + CFG.max_warp
    dipped = 0
    for _, _, d in dances:
        for s in d["segments"]:
            a, b = s.warp_range(CFG)
            assert lo - 1e-9 <= a <= b <= hi + 1e-9
            slow, fast = s.speed_range(CFG)
            mid, depth = s.mid_rate(CFG), s.dip(CFG)
            assert depth == (CFG.dip_depth if s.dips else 0.0)
            assert a - mid * depth - 2e-3 <= slow and fast <= b + mid * DIP_RISE * depth + 1e-2
            tau = s.knot_frames(CFG)
            for beat in s.dips:              # alone in the middle: the speed there is mid (1 - depth)
                alone = all(abs(beat - other) > 6 * CFG.dip_frames for other in s.dips if other != beat)
                if alone and s.out[0] + tau + 3 * CFG.dip_frames < beat < s.out[1] - tau - 3 * CFG.dip_frames:
                    at = s.source_time(np.array([beat - 1e-3, beat + 1e-3]), CFG)
                    np.testing.assert_allclose((at[1] - at[0]) / 2e-3, mid * (1 - depth), rtol=1e-3)
                    dipped += 1
    assert dipped > 0


def test_bones_are_smpl_bones_and_the_root_is_continuous(dances):
    for _, _, d in dances:
        j = d["joints"]
        np.testing.assert_allclose(j, sk.fk_np(d["rotations"], d["root"]), atol=1e-9)
        bones = np.linalg.norm(j[:, 1:] - j[:, sk.PARENTS[1:]], axis=-1)   # (T, 23)
        assert np.ptp(bones, axis=0).max() < 1e-9
        np.testing.assert_allclose(bones[0], sk.BONE_LENGTHS[1:], atol=1e-9)
        step = np.linalg.norm(np.diff(d["root"], axis=0), axis=-1)      # (T-1,) m a frame
        assert step.max() < 0.06                                        # no jump at any join (3.6 m/s)
        joins = [s for s in d["segments"] if s.join is not None and 0 < s.out[0] < len(j) - 1]
        for s in joins:
            f = int(np.ceil(s.out[0]))
            assert step[f - 1] < 0.04


def test_joins_are_within_their_bounds(dances):
    n = 0
    for _, _, d in dances:
        for s in d["segments"]:
            if s.join is not None and not s.join.get("out_of_bound"):
                n += 1
                assert s.join["pose"] <= CFG.max_pose and s.join["velocity"] <= CFG.max_velocity
    assert n > 0


def test_a_built_dance_keeps_the_songs_beat(dances):
    """BA against the song's beats, and against the same beats moved by half a beat (chance)."""
    on, off = [], []
    for song, _, d in dances:
        beats = np.round(np.asarray(song.plan.beats_in_track()) * 60).astype(np.int64)
        half = int(round(30 * 60 / song.plan.bpm))
        ba = beat_align_by_shift(clip_to_motion(beats, len(d["joints"])), d["joints"], [0, half, -half])
        on.append(ba[0])
        off.append(ba[1:].mean())
    assert np.mean(on) > 0.45 and np.mean(on) > np.mean(off) + 0.2


def test_held_out_dances_give_no_segment(corpus):
    m = json.loads((corpus / "manifest.json").read_text())
    assert m["complete"] and m["held_out"] == [TEST]
    used = set()
    for f in (corpus / "beats").glob("*.json"):
        for s in json.loads(f.read_text())["retime"]["segments"]:
            used.add(s["source"])
    assert used <= set(TRAIN) and used


def test_a_resumed_build_equals_a_straight_one(corpus, source, tmp_path):
    out = tmp_path / "resumed"
    retime_corpus([source], out, 1, SECONDS, styles=STYLES, progress=False)     # stopped after one song
    stale = sorted((out / "motions").glob("*.pkl"))[0]
    stale.with_name(stale.name + ".part").write_bytes(b"half")                   # a file cut short
    retime_corpus([source], out, 3, SECONDS, styles=STYLES, progress=False)
    files = lambda d: sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file()  # noqa: E731
                             and not p.name.endswith(".part"))
    assert files(out) == files(corpus)
    for rel in files(corpus):
        assert (out / rel).read_bytes() == (corpus / rel).read_bytes(), rel


def test_a_finished_corpus_is_left_as_it_is(corpus, source):
    stamps = {p: p.stat().st_mtime_ns for p in corpus.rglob("*") if p.is_file()}
    m = retime_corpus([source], corpus, 3, SECONDS, styles=STYLES, progress=False)
    assert m["complete"] and m["unchanged"]
    assert {p: p.stat().st_mtime_ns for p in corpus.rglob("*") if p.is_file()} == stamps


def test_music_spec_and_sources_are_checked(tmp_path):
    assert parse_music("synthetic:20") == (20, 32.0) and parse_music("synthetic:5x12.5") == (5, 12.5)
    for bad in ("synthetic", "synthetic:0", "aist:3", "synthetic:3x2"):
        with pytest.raises(MidgetError, match="--music"):
            parse_music(bad)
    with pytest.raises(MidgetError, match="no such source directory"):
        retime_corpus([tmp_path / "nowhere"], tmp_path / "out", 1, progress=False)


def test_the_command_line_says_what_is_wrong_in_one_line(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for args, want in ((["--music", "synthetic:x"], "--music synthetic:x"),
                       (["--music", "synthetic:2"], "nowhere: no such source directory")):
        r = subprocess.run([sys.executable, "-m", "midget", "data", "retime", str(tmp_path / "nowhere"),
                            "--out", str(tmp_path / "o"), *args], capture_output=True, text=True, env=env)
        assert r.returncode != 0 and want in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.skipif(not DWM.is_dir(), reason="needs ../shared/data/dwm")
def test_dance_with_melody_test_dances_are_held_out(tmp_path):
    raw = tmp_path / "dwm"
    raw.mkdir()
    for name in ("DANCE_C_4", "DANCE_C_8"):             # C_4 is in the test split, C_8 trains
        (raw / name).symlink_to(DWM / name)
    m = retime_corpus([raw], tmp_path / "out", 1, 8.0, styles=("latin",), progress=False)
    assert m["held_out"] == ["gDC_sFM_cAll_d00_mDC04_ch04"]
    meta = json.loads(next((tmp_path / "out" / "beats").glob("*.json")).read_text())
    assert {s["source"] for s in meta["retime"]["segments"]} == {"gDC_sFM_cAll_d00_mDC08_ch08"}
