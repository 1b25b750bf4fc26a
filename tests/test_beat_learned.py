"""The learned beat clock (beat_tracker = "learned", midget/audio/beatlearn.py): its shipped
weights load strictly, numpy runs the trained net as torch does, the frontend streams it bit for
bit, click tracks come out at their tempo, and the online decoder's known answers."""

import json
import pickle
import shutil

import numpy as np
import pytest

from midget.audio.beatcontrol import BeatControl
from midget.audio.beatlearn import (WEIGHTS_DIR, ActivationConfig, BeatActivation, BeatHMM, DecoderConfig,
                                    LearnedBeat, agc_bands, load_activation, shipped_activation)
from midget.audio.bench import beat_flag_stats
from midget.audio.features import BEAT_FLAG, MusicFrontend, bpm_of, column
from midget.audio.signals import click_track, sine
from midget.config import FeatureConfig
from midget.errors import MidgetError

CFG = FeatureConfig(beat_tracker="learned")
FPS = CFG.fps


def impulses(period: float, frames: int, start: float = 5.0, level: float = 0.9) -> np.ndarray:
    a = np.full(frames, 0.01)
    a[np.round(np.arange(start, frames, period)).astype(int)] = level
    return a


# ------------------------------------------------------------------ the decoder

@pytest.mark.parametrize("period", [20, 30, 43])
def test_decoder_flags_a_periodic_activation_at_its_period(period):
    hmm = BeatHMM()
    out = [hmm.update(a) for a in impulses(period, 1200)]
    flags = np.flatnonzero([b for b, _, _ in out])
    late = flags[flags > 600]
    assert np.all(np.diff(late) == period)
    assert np.all((late - 5) % period == 0)                 # on the impulses
    assert out[-1][2] == pytest.approx(3600.0 / period, rel=0.01)


def test_decoder_keeps_the_beat_through_a_breakdown():
    a = impulses(30, 1800)
    a[600:1200] = 0.01                                      # ten seconds without onsets
    hmm = BeatHMM()
    flags = np.flatnonzero([hmm.update(x)[0] for x in a])
    inside = flags[(flags > 600) & (flags < 1200)]
    assert len(inside) >= 19 and np.all((inside - 5) % 30 == 0)   # the flywheel runs on, on the grid


def test_decoder_reseed_and_hold():
    hmm = BeatHMM()
    for x in impulses(30, 600):
        hmm.update(x)
    hmm.reseed(24.0, hmm.frame + 10)                        # a tapped 150 BPM, next beat in 10 frames
    hmm.hold(23.5, 24.5)
    flags = np.flatnonzero([hmm.update(0.01)[0] for _ in range(300)]) + hmm.frame - 299
    assert flags[0] == 609 and np.all(np.diff(flags) == 24)     # frame 599 + 10
    hmm.hold(None)
    with pytest.raises(MidgetError, match="no period"):
        hmm.hold(200.0, 210.0)


# ------------------------------------------------------------------ the weights

def test_shipped_weights_load_with_their_checksum(tmp_path):
    cfg, dec, tensors, info = shipped_activation()
    assert cfg == ActivationConfig(**json.loads((WEIGHTS_DIR / "activation.json").read_text())["config"])
    assert isinstance(dec, DecoderConfig) and "synthetic" in info
    d = tmp_path / "beat"
    shutil.copytree(WEIGHTS_DIR, d)
    w = d / "activation.safetensors"
    data = bytearray(w.read_bytes())
    data[-1] ^= 1
    w.write_bytes(bytes(data))
    with pytest.raises(MidgetError, match="checksum mismatch"):
        load_activation(d)
    w.write_bytes(pickle.dumps({"conv0.weight": 1}))         # never unpickled
    meta = json.loads((d / "activation.json").read_text())
    import hashlib
    meta["sha256"] = hashlib.sha256(w.read_bytes()).hexdigest()
    (d / "activation.json").write_text(json.dumps(meta))
    with pytest.raises(MidgetError, match="not a safetensors file"):
        load_activation(d)
    meta["config"]["width"] = 3
    (d / "activation.json").write_text(json.dumps(meta))
    with pytest.raises(MidgetError, match="unknown field 'width'"):
        load_activation(d)


def test_numpy_runtime_equals_the_torch_net_and_export_round_trips(tmp_path):
    torch = pytest.importorskip("torch")
    from midget.train.beatact import ActivationNet, ActivationTraining, export_activation, train_activation

    x, times = click_track(120, 6.0, 30720)
    mel = MusicFrontend(FeatureConfig()).extract(x, 30720)[:, :24]
    torch.manual_seed(0)
    net = train_activation([(mel, times)], [], training=ActivationTraining(steps=3, batch=2, crop_s=2.0))
    assert isinstance(net, ActivationNet) and len(net.losses) == 3
    export_activation(net, tmp_path / "beat", info={"test": True})
    cfg, _, tensors, info = load_activation(tmp_path / "beat")
    assert info == {"test": True}
    with torch.no_grad():
        ref = torch.sigmoid(net(torch.as_tensor(agc_bands(mel, cfg)[None])))[0].numpy()
    run = BeatActivation(cfg, tensors)
    out = np.array([run.step(m) for m in mel])
    assert np.abs(out - ref).max() < 1e-5


def test_wrong_band_count_is_one_line():
    with pytest.raises(MidgetError, match="n_mels = 16"):
        LearnedBeat(n_mels=16)


# ------------------------------------------------------------------ in the frontend

def test_streaming_equals_offline_bit_for_bit():
    rng = np.random.default_rng(3)
    x, _ = click_track(128, 12.0, 44100)
    x = x + 0.05 * sine(110.0, 12.0, 44100)
    offline = MusicFrontend(CFG).extract(x, 44100)
    fe = MusicFrontend(CFG)
    out, i = [], 0
    while i < len(x):
        n = int(rng.integers(1, 40)) if rng.random() < 0.3 else int(np.exp(rng.uniform(0, np.log(5 * 44100))))
        out.append(fe.push(x[i:i + n], 44100))
        i += n
    out.append(fe.flush())
    assert np.array_equal(offline, np.concatenate(out))


@pytest.mark.parametrize("bpm", [90, 120, 150])
def test_click_tracks_come_out_at_their_tempo(bpm):
    x, times = click_track(bpm, 20.0, 44100)
    F = MusicFrontend(CFG).extract(x, 44100)
    tempo = bpm_of(F[10 * 60:, column(CFG, "tempo")])
    assert np.all(np.abs(tempo - bpm) <= 2.0), (tempo.min(), tempo.max())
    stats = beat_flag_stats(F[:, column(CFG, BEAT_FLAG)], times, FPS, tol=2)
    assert stats["lock_s"] is not None and stats["lock_s"] < 6.0
    assert stats["recall"] >= 0.9 and stats["precision"] >= 0.9, stats


def test_taps_reseed_the_learned_clock():
    fe = MusicFrontend(CFG)
    fe.control = BeatControl(FPS)
    for i in range(4):
        fe.control.command("tap", (2.0 + 0.5 * i) * FPS)
    F = fe.extract(sine(220.0, 12.0, 30720, 0.1), 30720)
    f = np.flatnonzero(F[:, column(CFG, BEAT_FLAG)] > 0.5)
    f = f[f >= 4 * FPS]
    assert fe.control.source == "tapped" and len(f) >= 14
    assert np.all(np.abs(np.diff(f) - 30) <= 1) and np.all(np.abs((f + 15) % 30 - 15) <= 1)
