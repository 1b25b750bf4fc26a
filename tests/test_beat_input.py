"""The GPT's beat inputs (`GPTConfig.beat_dim`): what the causal beat clock knows of each
chunk, computed by the same code in training (`beat_inputs` over a whole song) and in
generation (`DanceSession`, step by step), so training sees what live sees."""
import numpy as np
import pytest
import torch

from conftest import tiny_bundle
from midget.audio.features import BEAT_FLAG, TEMPO_SCALE_BPM, MusicFrontend, column
from midget.audio.signals import click_track
from midget.beatguide import BEAT_INPUTS, SIGMA, beat_inputs
from midget.config import CODE_FRAMES, preset
from midget.data.paired import frame_beat_inputs
from midget.errors import MidgetError
from midget.generate import DanceSession, generate
from midget.train import gpt as G
from midget.options import GenerationOptions


def flags_at(beats, frames: int, bpm: float) -> np.ndarray:
    """Feature frames with beat flags at `beats` and a constant tempo column (else zeros)."""
    cfg = preset("tiny").features
    f = np.zeros((frames, MusicFrontend(cfg).dim), np.float32)
    f[beats, column(cfg, BEAT_FLAG)] = 1.0
    f[:, column(cfg, "tempo")] = bpm / TEMPO_SCALE_BPM
    return f


def test_beats_every_30_frames_known_answer():
    """120 BPM at 60 fps: flags at 0, 30, 60, ..., 270, then nothing heard after frame 280."""
    feats = flags_at(np.arange(0, 300, 30), 400, 120.0)
    cfg = preset("tiny").features
    rows = beat_inputs(feats, cfg, lookahead=0)
    assert rows.shape == (50, BEAT_INPUTS) and rows.dtype == np.float32
    assert not rows[0].any()                                  # chunk 0 is the seed
    # chunk 11 (frames 88..95) as heard after frame 88: beats at 60 and 90 (90 heard? no: predicted)
    near = rows[11, :CODE_FRAMES]
    assert near.argmax() == 2 and near[2] == pytest.approx(1.0)   # frame 90 is a beat
    assert near[0] == pytest.approx(np.exp(-4 / (2 * SIGMA ** 2)))
    # the phase at the chunk's first frame: (88 - 60) / 30 of a period
    phase = 2 * np.pi * 28 / 30
    np.testing.assert_allclose(rows[11, CODE_FRAMES:], [np.sin(phase), np.cos(phase)], atol=1e-6)
    # predicted past the last flag (270) while current: chunk 37 (296..303) holds beat 300
    assert rows[37, 300 - 296] == pytest.approx(1.0)
    # 1.5 periods after the last flag the clock stops predicting: no beats, no phase
    assert not rows[45].any()


def test_lookahead_one_hears_the_chunk_itself():
    """A flag off the 30-frame grid inside the chunk: lookahead 1 has heard it, lookahead 0 has
    only the prediction."""
    beats = list(range(0, 120, 30)) + [124]
    feats = flags_at(beats, 200, 120.0)
    cfg = preset("tiny").features
    la0, la1 = beat_inputs(feats, cfg, 0), beat_inputs(feats, cfg, 1)
    assert la1[15, 124 - 120] == pytest.approx(1.0)          # heard: the flag at 124
    assert la0[15, 0] == pytest.approx(1.0)                  # predicted: 90 + 30 = 120
    assert la0[15, 4] < 0.7


def test_frame_rows_repeat_each_chunk():
    feats = flags_at(np.arange(0, 205, 30), 205, 120.0)
    cfg = preset("tiny").features
    rows = frame_beat_inputs(feats, cfg, 0)
    assert rows.shape == (205, BEAT_INPUTS)
    np.testing.assert_array_equal(rows[::CODE_FRAMES][:25], beat_inputs(feats, cfg, 0))
    assert not rows[200:].any()                               # past the last whole chunk


@pytest.fixture(scope="module")
def song():
    audio, _ = click_track(120, 6.0, 44100)
    return audio, 44100


@pytest.mark.parametrize("lookahead", [0, 1])
def test_session_feeds_the_gpt_what_training_computes(song, lookahead, one_torch_thread):
    """Every step's music input in a streamed session = the extractor's token followed by
    `beat_inputs` of the whole song's features, row for row; and the teacher-forced training
    forward (MusicToDance) gives the session's logits."""
    audio, sr = song
    b = tiny_bundle(lookahead=lookahead, beat_dim=BEAT_INPUTS)
    s = DanceSession(b, GenerationOptions(beat_guide=0))
    seen, logits = [], []
    real = s._logits

    def spy(token):
        seen.append(token[0].clone())
        out = real(token)
        logits.append(out[0][0].clone())
        return out

    s._logits = spy
    chunks = []
    for i in range(0, len(audio), 3000):
        chunks += s.push(audio[i:i + 3000], sr)
    chunks += s.flush()
    feats = MusicFrontend(b.cfg.features).extract(audio, sr)
    want = beat_inputs(feats, b.cfg.features, lookahead)
    got = torch.stack(seen)[:, b.cfg.gpt.music_dim:].numpy()          # (steps, E)
    assert got.shape[1] == BEAT_INPUTS and got[:, :CODE_FRAMES].max() > 0.99
    # lookahead 0: the last token conditions a chunk past the song's end, which training never has
    assert len(got) == len(want) - lookahead
    np.testing.assert_array_equal(got[:len(want) - 1], want[1:])

    model = G.MusicToDance(b.cfg)
    model.music.load_state_dict(b.music.state_dict())
    model.gpt.load_state_dict(b.gpt.state_dict())
    model.feat_mean.copy_(b.stats["feat_mean"])
    model.feat_std.copy_(b.stats["feat_std"])
    model.eval()
    n = 8 * CODE_FRAMES * 3
    up = torch.as_tensor(np.array([c.codes_up[0] for c in chunks[:n // CODE_FRAMES]]))[None]
    down = torch.as_tensor(np.array([c.codes_down[0] for c in chunks[:n // CODE_FRAMES]]))[None]
    beat_in = torch.as_tensor(frame_beat_inputs(feats, b.cfg.features, lookahead)[:n])[None]
    with torch.no_grad():
        lu, _, _, _ = model(torch.as_tensor(feats[:n])[None], up, down, 0.0, beat_in)   # (1, N-1, K)
    np.testing.assert_allclose(lu[0].numpy(), torch.stack(logits[:lu.shape[1]]).numpy(), atol=1e-4)


def test_streaming_equals_offline_with_beat_inputs(song):
    audio, sr = song
    b = tiny_bundle(beat_dim=BEAT_INPUTS)
    offline = generate(b, audio, sr, options=GenerationOptions(seed=1))
    s = DanceSession(b, GenerationOptions(seed=1))
    chunks = []
    for i in range(0, len(audio), 777):
        chunks += s.push(audio[i:i + 777], sr)
    chunks += s.flush()
    np.testing.assert_array_equal(np.concatenate([c.joints[0] for c in chunks])[:offline.frames],
                                  offline.joints)


def test_a_token_without_beat_inputs_is_refused():
    b = tiny_bundle(beat_dim=BEAT_INPUTS)
    m = torch.zeros(1, 3, b.cfg.gpt.music_dim)
    codes = torch.zeros(1, 3, dtype=torch.long)
    with pytest.raises(MidgetError, match=f"music must be \\(batch, steps, {b.gpt.token_dim}\\)"):
        b.gpt(m, codes, codes)


def test_cli_trains_a_gpt_with_beat_inputs_and_the_pll_tracker(tmp_path, capsys, one_torch_thread):
    """`midget train gpt --beat-input --beat-tracker pll`: the bundle records both, loads,
    and generates; an unknown tracker is refused by name."""
    import warnings

    from midget.bundle import load_bundle
    from app.cli import main

    cache = tmp_path / "cache"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "vqvae", "--preset", "tiny", "--data", "synthetic:6x8", "--out",
                     str(tmp_path / "vq"), "--steps", "2", "--batch", "2", "--no-progress",
                     "--cache", str(cache)]) == 0
        assert main(["train", "gpt", "--vqvae", str(tmp_path / "vq"), "--data", "synthetic:6x8",
                     "--out", str(tmp_path / "gpt"), "--steps", "2", "--batch", "2", "--no-progress",
                     "--cache", str(cache), "--beat-input", "--beat-tracker", "pll"]) == 0
    b = load_bundle(tmp_path / "gpt" / "bundle")
    assert b.cfg.gpt.beat_dim == BEAT_INPUTS and b.cfg.features.beat_tracker == "pll"
    audio, sr = click_track(100, 3.0, 44100)[0], 44100
    assert np.isfinite(generate(b, audio, sr, options=GenerationOptions(seed=0)).joints).all()
    with pytest.raises(MidgetError, match="--beat-tracker must be one of grid, pll, learned, got 'metronome'"):
        G.train_gpt(tmp_path / "vq", "synthetic:6x8", tmp_path / "x", steps=1, cache_dir=cache,
                    progress=False, beat_tracker="metronome")


def test_step_bench_takes_the_beat_clock_step_by_step(one_torch_thread):
    """The step benchmark of a GPT with beat inputs pays for the session's beat clock: its
    inputs over a click-free noise stream are what `beat_inputs` gives for those frames."""
    import dataclasses

    from midget.bench import StepBench

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, gpt=dataclasses.replace(cfg.gpt, beat_dim=BEAT_INPUTS))
    b = StepBench(cfg, seed=0)
    p = b.new_pipeline(2)
    step = b.cached(2)
    with torch.inference_mode():
        for _ in range(6):
            b.step(p, step, b.audio_block())
    assert p.chunks == 6 and p.clock.frames == 6 * CODE_FRAMES


def test_bench_gpt_times_a_rigged_decoder_with_beat_inputs(capsys, one_torch_thread):
    from midget.bench import bench_gpt

    [row] = bench_gpt(presets=("tiny",), steps=4, recompute_steps=2, threads=1, pose="rotations",
                      beat_input=True)
    assert (row["pose"], row["beat_input"]) == ("rotations", True) and row["cache_p50"] > 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "music extractor + beat clock + GPT step" in head and "(rotations + forward kinematics)" in head
