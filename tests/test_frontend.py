"""The causal music frontend: streaming == offline, known answers on synthetic signals."""

import tracemalloc

import numpy as np
import pytest
import soundfile as sf

from midget.audio.bench import beat_flag_stats, benchmark_signal
from midget.audio.features import (BEAT_FLAG, FEATURE_NAMES, MusicFrontend, bpm_of, column,
                                   feature_dim, feature_names, tempogram_bpms)
from midget.audio.signals import click_track, sine
from midget.config import FeatureConfig, load_config
from midget.errors import MidgetError

CFG = FeatureConfig()
FPS = CFG.fps


def col(name):
    return column(CFG, name)


def chroma(F):
    return F[:, col("chroma_C"):col("chroma_B") + 1]


def stream(fe, x, sr, rng, max_seconds=10.0):
    """Push x in random blocks: log-uniform from 1 sample to max_seconds, plus runs of tiny ones."""
    fe.reset()
    out, i = [], 0
    while i < len(x):
        if rng.random() < 0.3:
            n = int(rng.integers(1, 40))
        else:
            n = int(np.exp(rng.uniform(0.0, np.log(max_seconds * sr))))
        out.append(fe.push(x[i:i + n], sr))
        i += n
    out.append(fe.flush())
    return np.concatenate(out)


# ------------------------------------------------------------------ layout

def test_feature_layout_and_config_sizes():
    assert len(set(FEATURE_NAMES)) == len(FEATURE_NAMES) == feature_dim(CFG) == 116
    assert FEATURE_NAMES == feature_names(CFG)
    assert FEATURE_NAMES[column(CFG, BEAT_FLAG)] == "beat"
    with pytest.raises(MidgetError, match="unknown feature"):
        column(CFG, "nope")
    small = FeatureConfig(n_mels=16, n_mfcc=13, tempogram_bins=20)
    assert feature_dim(small) == 16 + 26 + 12 + 8 + 20
    x, _ = click_track(120, 3, 30720)
    assert MusicFrontend(small).extract(x, 30720).shape == (180, feature_dim(small))
    # the config round-trips through the checkpoint dict form
    assert load_config(FeatureConfig, CFG.__dict__.copy()) == CFG
    bpms = tempogram_bpms(CFG)
    assert bpms[0] == pytest.approx(60.0) and bpms[-1] == pytest.approx(240.0)


@pytest.mark.parametrize("sr,n", [(30720, 1000), (30720, 1024), (44100, 12345), (48000, 7),
                                  (8000, 80001), (192000, 1)])
def test_frame_count(sr, n):
    # frames = ceil(samples at 30720 Hz / 512); flush zero-pads the last one
    F = MusicFrontend().extract(np.zeros(n, np.float32), sr)
    assert len(F) == int(np.ceil(round(n * 30720 / sr) / 512))
    assert F.dtype == np.float32


# ------------------------------------------------------------------ streaming == offline

@pytest.mark.parametrize("sr,kind", [(30720, "float"), (44100, "float"), (48000, "int16 stereo")])
def test_streaming_equals_offline_bit_for_bit(sr, kind):
    rng = np.random.default_rng(sr)
    x, _ = benchmark_signal(16.0, sr, bpm=128)
    if kind == "int16 stereo":
        x = (np.stack([x, 0.5 * x], axis=1) * 20000).astype(np.int16)
    offline = MusicFrontend().extract(x, sr)
    streamed = stream(MusicFrontend(), x, sr, rng)
    assert offline.shape == streamed.shape == (16 * 60, 116)
    assert np.array_equal(offline, streamed)
    again = stream(MusicFrontend(), x, sr, rng)          # other block sizes, same answer
    assert np.array_equal(offline, again)


def test_reset_reuses_the_object_and_file_equals_array(tmp_path):
    x, _ = benchmark_signal(6.0, 44100)
    path = tmp_path / "song.wav"
    sf.write(path, x, 44100, subtype="FLOAT")
    fe = MusicFrontend()
    a = fe.extract(x, 44100)
    b = fe.extract(str(path))
    assert np.array_equal(a, b)
    with pytest.raises(MidgetError, match="after flush"):
        fe.push(x[:10], 44100)
    fe.reset()
    fe.push(x[:100], 44100)
    with pytest.raises(MidgetError, match="sample rate changed"):
        fe.push(x[:100], 48000)
    with pytest.raises(MidgetError, match="sample rate"):
        MusicFrontend().extract(x)


# ------------------------------------------------------------------ beats and tempo

@pytest.mark.parametrize("sr", [44100, 48000])
@pytest.mark.parametrize("bpm", [90, 120, 150])
def test_click_track_tempo_and_beat_flags(bpm, sr):
    x, times = click_track(bpm, 20.0, sr)
    F = MusicFrontend().extract(x, sr)
    tempo = bpm_of(F[8 * 60:, col("tempo")])
    assert np.all(np.abs(tempo - bpm) <= 2.0), (tempo.min(), tempo.max())
    stats = beat_flag_stats(F[:, col(BEAT_FLAG)], times, FPS, tol=2)
    assert stats["lock_s"] is not None and stats["lock_s"] < 8.0
    assert stats["recall"] >= 0.9 and stats["precision"] >= 0.9, stats
    assert abs(stats["mean_delay_ms"]) <= 2 * 1000 / FPS
    print(f"\n{bpm} BPM at {sr} Hz: lock {stats['lock_s']:.2f} s, recall {stats['recall']:.0%}, "
          f"beat flag mean delay {stats['mean_delay_ms']:+.1f} ms")


def test_beat_phase_follows_the_beat():
    x, times = click_track(120, 16.0, 44100)
    F = MusicFrontend().extract(x, 44100)
    s, c = F[:, col("beat_sin")], F[:, col("beat_cos")]
    assert np.all(s[:60] == 0) and np.all(c[:60] == 0)        # no beat yet: no phase
    flags = np.flatnonzero(F[:, col(BEAT_FLAG)])
    assert np.all(c[flags[2:]] > 0.9)                         # phase ~0 on the beat
    half = flags[2:-1] + 15                                   # half a period (30 frames) later
    assert np.all(c[half] < -0.9)
    np.testing.assert_allclose(s ** 2 + c ** 2, np.where(np.arange(len(F)) >= flags[0], 1, 0), atol=1e-5)


def test_tempogram_peaks_at_the_click_tempo():
    x, _ = click_track(120, 12.0, 44100)
    F = MusicFrontend().extract(x, 44100)
    tg = F[-1, col("tempo_conf") + 1:]
    bpms = tempogram_bpms(CFG)
    assert np.all(np.abs(F[:, col("tempo_conf") + 1:]) <= 1.0 + 1e-6)
    mid = (bpms > 80) & (bpms < 180)                          # one octave around 120
    assert abs(bpms[mid][np.argmax(tg[mid])] - 120) < 6.0
    assert tg[np.argsort(np.abs(bpms - 120))[:2]].min() > 0.5     # the two bins around 120


def test_resampler_delay_is_accounted_for():
    # one click at 3.0 s: the onset envelope peaks in the same frame at every input rate
    peaks = []
    for sr in (30720, 44100, 48000, 8000, 192000):
        x, _ = click_track(1.0, 5.0, sr, offset=3.0)
        F = MusicFrontend().extract(x, sr)
        peaks.append(int(np.argmax(F[:, col("onset_strength")])))
    assert len(set(peaks)) == 1 and abs(peaks[0] - 180) <= 1, peaks


def test_beat_flag_stats_known_answer():
    flags = np.zeros(100)
    flags[[10, 31, 49, 70, 95]] = 1            # beats at frames 10, 30, 50, 70, 90
    s = beat_flag_stats(flags, np.array([10, 30, 50, 70, 90]) / 60.0, 60.0, tol=2)
    assert s["lock_s"] == pytest.approx(10 / 60)
    assert s["recall"] == pytest.approx(4 / 5)
    assert s["precision"] == pytest.approx(4 / 4)        # the flag at 95 is past the last beat + tol
    assert s["mean_delay_ms"] == pytest.approx(0.0)      # delays 0, +1, -1, 0


# ------------------------------------------------------------------ pitch, silence, robustness

@pytest.mark.parametrize("signal", ["song", "silence"])
def test_mel_and_mfcc_equal_aubios_own_objects(signal):
    """The one-product band features against aubio.filterbank and aubio.mfcc fed the same
    spectra (the frontend's DC-blocked hops through aubio.pvoc, at the internal rate)."""
    import aubio

    from midget.audio.features import MFCC_FILTERS, MEL_FLOOR, dc_block
    from midget.audio.io import resample
    from midget.data.synthetic import render_song

    sr, hop, win = CFG.sample_rate, CFG.hop, CFG.win
    x = resample(*render_song("house", 3.0, seed=0), sr) if signal == "song" else np.zeros(sr, np.float32)
    F = MusicFrontend().extract(x, sr)
    pvoc, mel = aubio.pvoc(win, hop), aubio.filterbank(CFG.n_mels, win)
    mel.set_mel_coeffs(float(sr), float(CFG.mel_fmin), float(min(CFG.mel_fmax, sr / 2)))
    mfcc, state = aubio.mfcc(win, MFCC_FILTERS, CFG.n_mfcc, sr), np.zeros(1)
    for t in range(len(x) // hop):
        h, state = dc_block(x[t * hop:(t + 1) * hop], state)
        spec = pvoc(h)
        np.testing.assert_allclose(F[t, :CFG.n_mels], np.log10(np.maximum(mel(spec), MEL_FLOOR)),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(F[t, col("mfcc_00"):col("mfcc_00") + CFG.n_mfcc], mfcc(spec),
                                   rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("freq,pc", [(440.0, "A"), (523.25, "C"), (349.23, "F")])
def test_sine_peaks_its_chroma_bin(freq, pc):
    F = MusicFrontend().extract(sine(freq, 2.0, 44100), 44100)
    names = FEATURE_NAMES[col("chroma_C"):col("chroma_B") + 1]
    peak = np.argmax(chroma(F)[10:], axis=1)
    assert np.all(np.array(names)[peak] == f"chroma_{pc}")


def test_silence_is_finite_and_quiet():
    F = MusicFrontend().extract(np.zeros(44100 * 6, np.float32), 44100)
    assert np.isfinite(F).all()
    for name in ("onset", BEAT_FLAG, "beat_sin", "beat_cos", "onset_strength"):
        assert np.all(F[:, col(name)] == 0), name
    assert np.all(F[:, col("rms_db")] == -100.0)
    assert np.all(chroma(F) == 0) and np.all(F[:, col("tempo_conf") + 1:] == 0)


@pytest.mark.parametrize("kind", ["dc", "clipped", "noise", "hot"])
def test_hostile_signals_stay_finite_and_bounded(kind):
    sr, rng = 44100, np.random.default_rng(1)
    x = {
        "dc": np.full(sr * 6, 0.5, np.float32),
        "clipped": np.clip(8 * sine(200, 6, sr), -1, 1),
        "noise": (0.5 * rng.standard_normal(sr * 6)).astype(np.float32),
        "hot": 30 * sine(200, 6, sr),                  # far past full scale (float input)
    }[kind]
    F = MusicFrontend().extract(x, sr)
    assert np.isfinite(F).all() and np.abs(F).max() < 1e3
    assert np.all(np.abs(F[:, col("tempo_conf") + 1:]) <= 1.0 + 1e-6)
    if kind == "dc":   # a constant offset is inaudible: only the step at the start shows
        assert F[30:, col("onset")].sum() == 0 and np.all(F[60:-1, col("rms_db")] < -60)   # the last frame: zero padding


def test_channels_are_averaged_and_nonfinite_input_is_zeroed():
    x, _ = benchmark_signal(4.0, 48000)
    mono = MusicFrontend().extract(x, 48000)
    assert np.array_equal(MusicFrontend().extract(np.stack([x, x], 1), 48000), mono)
    assert np.array_equal(MusicFrontend().extract(np.repeat(x[:, None], 6, 1), 48000), mono)  # 5.1
    bad = x.copy()
    bad[1000:1100] = np.nan
    bad[5000] = np.inf
    fixed = x.copy()
    fixed[1000:1100] = 0
    fixed[5000] = 0
    fe = MusicFrontend()
    got = fe.extract(bad, 48000)
    assert fe.nonfinite == 101
    assert np.array_equal(got, MusicFrontend().extract(fixed, 48000))


@pytest.mark.parametrize("sr", [8000, 192000])
def test_extreme_input_rates_track_tempo(sr):
    x, times = click_track(120, 12.0, sr)
    F = MusicFrontend().extract(x, sr)
    assert np.isfinite(F).all()
    assert abs(bpm_of(F[-1, col("tempo")]) - 120) <= 2.0
    assert beat_flag_stats(F[:, col(BEAT_FLAG)], times, FPS)["recall"] >= 0.9


def test_memory_is_bounded_while_streaming():
    x, _ = benchmark_signal(10.0, 44100)
    fe = MusicFrontend()
    for i in range(0, len(x), 441):        # warm up: 10 s
        fe.push(x[i:i + 441], 44100)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    for _ in range(2):                      # 20 s more, 10 ms blocks
        for i in range(0, len(x), 441):
            fe.push(x[i:i + 441], 44100)
    grown = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    assert grown < 64 * 1024, grown
    assert 30 * 60 - 5 <= fe.frames <= 30 * 60     # all but the resampler's held-back tail
    assert 0 < fe.latency_samples < 1024
    direct = MusicFrontend()
    direct.push(np.zeros(1000, np.float32), 30720)
    assert direct.latency_samples == 0 and direct.frames == 1   # no resampler at 30720 Hz


@pytest.mark.slow
def test_ten_minute_file(tmp_path):
    x, times = benchmark_signal(600.0, 22050, bpm=100)
    path = tmp_path / "long.flac"
    sf.write(path, x, 22050)
    F = MusicFrontend().extract(str(path))
    assert F.shape == (36000, 116) and np.isfinite(F).all()
    assert abs(bpm_of(F[-1, col("tempo")]) - 100) <= 2.0
    assert beat_flag_stats(F[:, col(BEAT_FLAG)], times, FPS)["recall"] >= 0.9


# ------------------------------------------------------------------ beats on the synthetic corpus

def _drum_track(style, seconds=24.0):
    """The first seed's track (as `render_song` renders it) with drums throughout and a
    steady tempo: a breakdown section has no drums and no beat to follow, and a drifting
    tempo is followed by aubio's period estimate only with a lag of a few frames."""
    from midget.data.synth.music import STYLE_SPECS, plan_track, render_track
    for seed in range(20):
        rng = np.random.default_rng(seed)
        plan = plan_track(STYLE_SPECS[style], seconds, rng)
        starts = [plan.beat_times[s.start_bar * plan.meter] for s in plan.sections if s.name == "breakdown"]
        if plan.drift == 0 and all(t >= seconds for t in starts):
            audio, _ = render_track(plan, rng)
            return audio, plan, seed
    raise AssertionError(f"no steady {style} track with drums throughout")


@pytest.mark.parametrize("style", ["house", "hiphop", "breakbeat", "pop", "latin", "funk", "waltz"])
def test_beat_flags_follow_the_synthetic_corpus_beats(style):
    # off-beat open hats, claps and bass (house, latin) pull aubio's grid half a beat off;
    # the fitted grid must land on the metadata beats once locked (scored from 8 s on).
    # 85%: one or two misses around a tempo drift or a phrase fill are tolerated, a grid
    # on the off-beat (0%) or at half/double tempo (about 50% recall or precision) is not.
    audio, plan, seed = _drum_track(style)
    F = MusicFrontend().extract(audio, 30720)
    flags = F[:, col(BEAT_FLAG)].copy()
    flags[:int(8 * FPS)] = 0
    beats = plan.beats_in_track()
    stats = beat_flag_stats(flags, beats[beats >= 8.0 - 2 / FPS], FPS, tol=2)
    print(f"\n{style} (seed {seed}): recall {stats['recall']:.0%}, precision {stats['precision']:.0%}")
    assert stats["recall"] >= 0.85 and stats["precision"] >= 0.85, stats
    on = np.flatnonzero(flags)
    assert np.all(F[on, col("beat_cos")] > 0.9)          # the phase restarts on every flag


def test_fitted_beat_grid_streams_bit_for_bit():
    # a track where the grid leaves aubio's off-beat lock: blocking must not change a bit
    audio, _, _ = _drum_track("latin", seconds=16.0)
    offline = MusicFrontend().extract(audio, 30720)
    streamed = stream(MusicFrontend(), audio, 30720, np.random.default_rng(3), max_seconds=2.0)
    assert np.array_equal(offline, streamed)
    aubio_grid = MusicFrontend(FeatureConfig(beat_phase_window=0)).extract(audio, 30720)
    assert not np.array_equal(offline[:, col(BEAT_FLAG)], aubio_grid[:, col(BEAT_FLAG)])
