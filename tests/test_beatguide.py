"""Beat guidance (midget/beatguide.py): the beat clock's answers, the chunk score by hand,
and what guidance does to a dance on a click track."""
import numpy as np
import pytest

from midget.audio.features import BEAT_FLAG, FeatureConfig, column, feature_dim
from midget.audio.signals import click_track
from midget.beatguide import SIGMA, BeatClock, chunk_scores, near_beats
from midget.generate import DanceSession, generate
from midget.beats import beat_align_score, motion_beats
from midget.options import GenerationOptions
from conftest import tiny_bundle


def frames_with_beats(n, beats, bpm=120.0):
    cfg = FeatureConfig()
    f = np.zeros((n, feature_dim(cfg)), np.float32)
    f[beats, column(cfg, BEAT_FLAG)] = 1.0
    f[:, column(cfg, "tempo")] = bpm / 120.0
    return cfg, f


@pytest.mark.parametrize("blocks", [[200], [3, 50, 1, 46, 100], [1] * 200])
def test_clock_gives_heard_flags_then_predicted_beats(blocks):
    cfg, f = frames_with_beats(200, [10, 40, 70])           # 120 BPM: a beat every 30 frames
    clock, i = BeatClock(cfg), 0
    for n in blocks:
        clock.note(f[i:i + n])
        i += n
    np.testing.assert_array_equal(clock.around(60, 120, heard=75), [70, 100])   # flag, then predicted
    np.testing.assert_array_equal(clock.around(80, 120, heard=75), [100])
    np.testing.assert_array_equal(clock.around(60, 120, heard=70), [70, 100])   # 70 not heard yet
    np.testing.assert_array_equal(clock.around(0, 60, heard=200), [10, 40])
    # the flags stopped after 70: the grid goes on while the last flag is at most 1.5
    # periods (45 frames) old, then nothing is predicted any more
    np.testing.assert_array_equal(clock.around(60, 200, heard=116), [70, 130, 160, 190])
    np.testing.assert_array_equal(clock.around(60, 200, heard=117), [70])
    clock.forget(60)
    np.testing.assert_array_equal(clock.around(60, 120, heard=75), [70, 100])
    with pytest.raises(ValueError, match="not in the clock's memory"):
        clock.around(0, 60, heard=30)


def test_clock_predicts_nothing_without_a_tempo():
    cfg, f = frames_with_beats(100, [10, 40], bpm=0.0)
    clock = BeatClock(cfg)
    clock.note(f)
    np.testing.assert_array_equal(clock.around(0, 100, heard=50), [10, 40])


def test_chunk_score_by_hand():
    """All joints move 1 cm a frame along x; candidate A pauses on frames 2-4 around a beat
    at frame 3, B does not: score = sum of speed (1 - 4 near) over the moving frames."""
    f = np.arange(8)
    near = near_beats(f, np.array([3.0]))
    np.testing.assert_allclose(near, np.exp(-(f - 3.0) ** 2 / (2 * SIGMA ** 2)))
    steps_a = np.where(np.isin(f, [2, 3, 4]), 0.0, 0.01)
    steps_b = np.full(8, 0.01)
    chunks = np.zeros((1, 2, 8, 24, 3))
    chunks[0, 0, :, :, 0] = np.cumsum(steps_a)[:, None]
    chunks[0, 1, :, :, 0] = np.cumsum(steps_b)[:, None]
    got = chunk_scores(np.zeros((1, 1, 24, 3)), chunks, near, jerk=0.0)
    want = [(steps_a * (1 - 4 * near)).sum(), (steps_b * (1 - 4 * near)).sum()]
    np.testing.assert_allclose(got[0], want, rtol=1e-12)
    assert got[0, 0] > got[0, 1]
    assert near_beats(f, np.array([])).tolist() == [0.0] * 8


def test_chunk_score_jerk_term_by_hand():
    """Still before the chunk, no beats: A starts at 1 cm a frame at once, B speeds up by
    2.5 mm a frame to 1 cm. A's third differences are 1 cm, -1 cm, then 0 (shake 0.02 m),
    B's 2.5 mm where it starts speeding up and -2.5 mm where it stops (shake 0.005 m): A moves
    more (wins without the jerk term), B wins with it."""
    near = np.zeros(8)
    steps_a = np.full(8, 0.01)
    steps_b = np.minimum(0.0025 * np.arange(1, 9), 0.01)
    chunks = np.zeros((1, 2, 8, 24, 3))
    chunks[0, 0, :, :, 0] = np.cumsum(steps_a)[:, None]
    chunks[0, 1, :, :, 0] = np.cumsum(steps_b)[:, None]
    still = np.zeros((1, 3, 24, 3))
    np.testing.assert_allclose(chunk_scores(still, chunks, near, jerk=0.0)[0], [0.08, steps_b.sum()], rtol=1e-12)
    got = chunk_scores(still, chunks, near, jerk=5.0)[0]
    np.testing.assert_allclose(got, [0.08 - 5.0 * 0.02, steps_b.sum() - 5.0 * 0.005], rtol=1e-9)
    assert got[1] > got[0]
    # one frame of history is held: the same as three still frames there
    np.testing.assert_allclose(chunk_scores(still[:, :1], chunks, near, jerk=5.0)[0], got, rtol=1e-12)


def test_guidance_puts_the_pauses_of_a_dance_on_the_clicks():
    """Random tiny weights, a 120 BPM click track: with 8 draws a step the dance's kinetic
    beats land nearer the clicks than plain sampling's, for every seed tried (a bundle that
    records no jerk penalty is scored without the jerk term)."""
    sr = 44100
    audio, times = click_track(120, 12.0, sr)
    beats = np.round(times * 60)
    bundle = tiny_bundle()
    for seed in range(3):
        # the decoder's own motion, which guidance scores (the foot lock reshapes random legs,
        # the smoothing delays the pauses)
        plain = generate(bundle, audio, sr, options=GenerationOptions(seed=seed, beat_guide=0, foot_lock=False, smooth=0.0)).joints
        guided = generate(bundle, audio, sr, options=GenerationOptions(seed=seed, beat_guide=8, foot_lock=False, smooth=0.0)).joints
        ba_plain = beat_align_score(beats, motion_beats(plain))
        ba_guided = beat_align_score(beats, motion_beats(guided))
        print(f"seed {seed}: BA plain {ba_plain:.3f}, guided {ba_guided:.3f}")
        assert ba_guided > ba_plain + 0.1


def test_the_jerk_penalty_is_the_bundles():
    """The shipped models record theirs; a bundle without one scores without the term."""
    from midget.bundle import read_info

    jerk = lambda info: GenerationOptions().for_bundle(info).guide_jerk  # noqa: E731
    assert jerk(read_info("default")) == 1.5
    assert jerk(read_info("ballroom")) == 1.5
    assert jerk({}) == 0.0
    assert DanceSession(tiny_bundle(), GenerationOptions(beat_guide=2)).options.guide_jerk == 0.0
