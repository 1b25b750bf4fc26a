"""Non-stationary cases for the beat clock (midget/audio/transitions.py) and their scores
(beateval.transition_scores, `midget beats --transitions`): known answers on click tracks."""

import json

import numpy as np
import pytest
import soundfile as sf

from midget.audio.beateval import transition_scores
from midget.audio.signals import click_track, sine
from midget.audio.transitions import (breakdown, crossfade, harmonic_part, pick_cases, silence_then_music,
                                      steady, tempo_ramp)

SR = 22050


def test_crossfade_takes_each_songs_beats_on_its_side():
    a, ta = click_track(100, 60.0, SR)
    b, tb = click_track(125, 60.0, SR)
    case = crossfade(a, ta, b, tb, SR, at_s=30.0, fade_s=8.0, b_from_s=20.0, after_s=20.0)
    assert case.t0 == 30.0 and case.before_s == 4.0
    assert len(case.audio) == int(round(54.0 * SR))           # 26 s of A, 8 s of fade, 20 s of B
    before, after = case.beats[case.beats < 30.0], case.beats[case.beats >= 30.0]
    assert np.allclose(np.diff(before), 0.6) and np.allclose(np.diff(after), 0.48)
    # B's beats (0.5 s + k 0.48 s of B) from its 20 s on land 20 - 26 = 6 s earlier in the mix
    assert np.min(np.abs(after[:, None] - (6.5 + 0.48 * np.arange(200))[None]), axis=1).max() < 1e-6


def test_tempo_ramp_moves_the_beats_with_the_audio():
    a, ta = click_track(120, 80.0, SR)
    case = tempo_ramp(a, ta, SR, at_s=20.0, ramp_s=16.0, rate=1.25, after_s=20.0)
    ibi = np.diff(case.beats)
    assert np.allclose(ibi[case.beats[1:] < 20.0], 0.5, atol=1e-3)
    assert np.allclose(ibi[case.beats[:-1] > 37.0], 0.4, atol=1e-3)      # 0.5 s / 1.25
    assert case.t0 == 36.0 and case.before_s == 16.0                     # timed from the new tempo on
    # the clicks are where the reference says: the audio's peaks lie on the moved beats
    env = np.abs(case.audio)
    for b in case.beats[case.beats > 40.0][:5]:
        i = int(b * SR)
        assert env[i:i + 200].max() > 0.3


def test_breakdown_removes_the_percussion_and_keeps_the_tone():
    clicks, times = click_track(120, 70.0, SR)
    tone = sine(330.0, 70.0, SR, 0.2)
    x = (clicks + tone).astype(np.float32)
    h = harmonic_part(x[SR * 10:SR * 20], SR)
    click_energy = float(np.sum(clicks[SR * 10:SR * 20] ** 2))
    left = h - tone[SR * 10:SR * 20]
    assert np.sum(left[2048:-2048] ** 2) < 0.1 * click_energy         # 10 dB less percussion
    assert abs(np.std(h[2048:-2048]) / np.std(tone[SR * 10:SR * 20]) - 1.0) < 0.2
    case = breakdown(x, times, SR, start_s=24.0, beats=64, after_s=10.0)
    assert case.before_s == pytest.approx(32.0) and case.t0 == pytest.approx(times[np.argmin(np.abs(times - 24)) + 64])


def test_silence_then_music():
    a, ta = click_track(120, 50.0, SR)
    case = silence_then_music(a, ta, SR, silence_s=10.0, music_s=40.0)
    assert not case.audio[:10 * SR].any() and case.t0 == 10.0
    assert np.allclose(case.beats, ta[ta < 40.0] + 10.0)


def test_transition_scores_known_answers():
    ref = np.arange(0.0, 60.0, 0.5)
    s = transition_scores(ref + 0.01, ref, t0=30.0, before_s=4.0)
    assert s["relock_s"] == 0.0 and s["lost"] == 0 and s["octave"] == 0 and s["f_after"] == 1.0
    est = np.concatenate([ref[ref < 26.0], ref[ref >= 35.0]])          # nothing from 26 to 35 s
    s = transition_scores(est, ref, t0=30.0, before_s=4.0)
    # F over [t, t + 8) (16 beats, precision 1) reaches 0.8 with 11 of them matched: 5 missing,
    # t = 32.25; lost: the 13 beats from 26 to 32 s
    assert s["relock_s"] == pytest.approx(2.25) and s["lost"] == 13
    double = np.concatenate([ref[ref < 30.0], np.arange(30.0, 60.0, 0.25)])
    s = transition_scores(double, ref, t0=30.0)
    assert s["relock_s"] is None and s["octave"] == 7                 # 28 s of 4 s windows at x2
    assert not steady(np.arange(0, 50, 0.5)) and steady(np.arange(0, 100, 0.5))


def test_cli_transitions_on_click_tracks(tmp_path, capsys):
    from app.cli import main

    tracks = []
    for bpm in (100, 124):
        x, t = click_track(bpm, 90.0, SR)
        x = (x + sine(220.0, 90.0, SR, 0.05)).astype(np.float32)
        sf.write(tmp_path / f"c{bpm}.wav", x, SR)
        tracks.append({"name": f"c{bpm}", "path": str(tmp_path / f"c{bpm}.wav"), "beats": t.tolist()})
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"tracks": tracks}))
    assert [k for k, _ in pick_cases(tracks, 1)] == ["crossfade", "tempo_ramp", "breakdown", "silence_then_music"]
    out = tmp_path / "tr.json"
    assert main(["beats", "--reference", str(ref), "--transitions", "--cases", "1", "--trackers", "pll",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [c["kind"] for c in data["cases"]] == ["crossfade", "tempo_ramp", "breakdown", "silence_then_music"]
    for c in data["cases"]:
        assert c["scores"]["pll"]["relock_s"] is not None and c["scores"]["pll"]["relock_s"] <= 8.0, c
    assert "re-lock" in capsys.readouterr().out
