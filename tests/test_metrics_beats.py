"""Beat Align Score and Beat Consistency against known answers (σ = 3 frames, 60 fps)."""

import json
import math

import numpy as np
import pytest
from scipy.signal import argrelextrema

from midget.beats import (beat_align_by_shift, beat_align_score, beat_consistency, beat_frames,
                          beat_frames_from_flags, clip_to_motion, load_beats_json,
                          local_minima, motion_beats, smoothed_speed)
from midget.skeleton import rest_pose

PERIOD = 30                      # 120 BPM at 60 fps
PHASE = 7


def pulsing_walk(frames: int = 400) -> np.ndarray:
    """The whole body steps along x; its speed dips to near zero every PERIOD frames,
    exactly at frames PHASE + k·PERIOD (speed index t = displacement p[t+1] - p[t])."""
    t = np.arange(frames - 1)
    step = 0.01 * (1.02 - np.cos(2 * np.pi * (t - PHASE) / PERIOD))
    x = np.concatenate([[0.0], np.cumsum(step)])
    return rest_pose()[None] + x[:, None, None] * np.array([1.0, 0.0, 0.0])


def interior_beats(frames: int) -> np.ndarray:
    b = np.arange(PHASE, frames - 1, PERIOD)
    return b[(b >= 20) & (b < frames - 22)]         # away from the smoothing's reflected ends


def test_static_pose_has_no_motion_beats():
    assert len(motion_beats(np.repeat(rest_pose()[None], 100, axis=0))) == 0


def test_minima_match_scipy_argrelextrema():
    rng = np.random.default_rng(0)
    c = np.round(rng.normal(size=500), 1)           # ties included
    np.testing.assert_array_equal(local_minima(c), argrelextrema(c, np.less)[0])


def test_motion_beats_sit_at_the_speed_minima():
    walk = pulsing_walk()
    beats = motion_beats(walk)
    want = interior_beats(len(walk))
    assert set(want) <= set(beats)
    assert len(smoothed_speed(walk)) == len(walk) - 1


def test_beats_on_the_minima_score_one_and_three_frames_off_exp_minus_half():
    walk = pulsing_walk()
    music = interior_beats(len(walk))
    dance = motion_beats(walk)
    assert beat_align_score(music, dance) == 1.0
    assert beat_align_score(music + 3, dance) == pytest.approx(math.exp(-0.5), rel=1e-12)
    assert beat_align_score(music - 3, dance) == pytest.approx(math.exp(-0.5), rel=1e-12)


def test_ba_by_shift_peaks_where_the_dance_meets_the_music():
    walk = pulsing_walk()
    music = interior_beats(len(walk)) + 4            # the music 4 frames after the dance's stops
    shifts = [-6, -4, -2, 0, 2, 4, 6]
    ba = beat_align_by_shift(music, walk, shifts)
    assert ba[shifts.index(4)] == 1.0                 # moving the dance 4 frames later aligns it
    assert ba[shifts.index(2)] == pytest.approx(math.exp(-4 / 18), rel=1e-12)   # 2 frames off
    assert ba[shifts.index(0)] == pytest.approx(beat_align_score(clip_to_motion(music, len(walk)),
                                                                 motion_beats(walk)))
    assert ba.argmax() == shifts.index(4)


def test_ba_and_bc_by_hand():
    music, dance = [10, 50], [12, 40, 49]
    e = lambda d: math.exp(-d * d / 18.0)
    assert beat_align_score(music, dance) == pytest.approx((e(2) + e(1)) / 2)
    assert beat_consistency(music, dance) == pytest.approx((e(2) + e(10) + e(1)) / 3)
    assert beat_align_score(music, []) == 0.0
    assert math.isnan(beat_align_score([], dance))


def test_beat_sources(tmp_path):
    np.testing.assert_array_equal(beat_frames([0.5, 1.0, 1.25]), [30, 60, 75])
    np.testing.assert_array_equal(beat_frames([3, 9], unit="frames"), [3, 9])
    flags = np.zeros(20)
    flags[[2, 11]] = 1.0
    np.testing.assert_array_equal(beat_frames_from_flags(flags), [2, 11])
    np.testing.assert_array_equal(clip_to_motion(np.array([-1, 0, 98, 99, 150]), 100), [0, 98])
    p = tmp_path / "song.json"
    p.write_text(json.dumps({"beats": [0.5, 1.0], "downbeats": [0.5], "sections": []}))
    np.testing.assert_array_equal(load_beats_json(p), [30, 60])


def test_bad_beats_file_is_a_one_line_error(tmp_path):
    from midget.errors import MidgetError
    p = tmp_path / "bad.json"
    p.write_text('{"beat": [1, 2]}')
    with pytest.raises(MidgetError, match="bad.json"):
        load_beats_json(p)
