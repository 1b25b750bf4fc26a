import types

import numpy as np
import pytest
import torch

from conftest import tiny_bundle
from midget import losses
from midget.config import CODE_FRAMES
from midget.data import paired
from midget.data import windows as W
from midget.train import gpt as G
from midget.options import GenerationOptions


def test_beat_target_and_dance_beat_probability_known_answers():
    t = paired.beat_target(np.array([10]), 21)
    assert t[10] == 1.0 and t[12] == pytest.approx(np.exp(-0.5)) and t[0] < 1e-5
    # a joint that stops every 10 frames: beat probability peaks where it stops
    steps = np.ones(60)
    steps[::10] = 0.0
    x = np.concatenate([[0.0], np.cumsum(steps)])[:60]
    joints = torch.zeros(1, 60, 24, 3)
    joints[0, :, :, 0] = torch.as_tensor(x, dtype=torch.float32)[:, None]
    bd = losses.dance_beat_probability(joints)[0]
    # speed x[t+1] - x[t] is 0 at t = 0, 10, 20, ...; 1 elsewhere (relative speed 1 / 0.9)
    assert torch.allclose(bd[::10], torch.ones(6))
    assert torch.allclose(bd[1:10], torch.full((9,), float(np.exp(-(1 / 0.9) / losses.BEAT_SIGMA2))))


@pytest.mark.parametrize("pose", ["joints", "rotations"])
def test_beat_align_gradient_reaches_gpt_and_extractor_but_not_the_vqvae(pose):
    from test_rig import rig_bundle

    b = tiny_bundle() if pose == "joints" else rig_bundle()
    cfg = b.cfg
    model = G.MusicToDance(cfg)
    model.music.load_state_dict(b.music.state_dict())
    model.gpt.load_state_dict(b.gpt.state_dict())
    vq = b.vqvae.eval()
    for p in vq.parameters():
        p.requires_grad_(False)
    before = {k: v.clone() for k, v in vq.state_dict().items()}
    tc = cfg.gpt_train
    run = types.SimpleNamespace(vqvae=vq, train_cfg=tc, step_model=model)
    g = torch.Generator().manual_seed(0)
    raw = W.joints_to_raw(torch.randn(2, 64, 24, 3, generator=g).cumsum(1) * 0.01)
    feats = torch.randn(2, 64, model.feat_mean.numel(), generator=g)
    beats = torch.rand(2, 64, generator=g)
    with torch.no_grad():
        up, down = vq.encode(vq.normalisation.apply(W.raw_to_features(raw)))
    logits_up, logits_down, _, _ = model(feats, up, down)
    x = vq.decode_soft(logits_up.softmax(-1), logits_down.softmax(-1))
    ba = losses.beat_align_loss(vq.features_to_joints(x), beats[:, CODE_FRAMES:])
    ba.backward()
    music_grad = sum(p.grad.abs().sum() for p in model.music.parameters() if p.grad is not None)
    gpt_grad = sum(p.grad.abs().sum() for p in model.gpt.parameters() if p.grad is not None)
    assert music_grad > 0 and gpt_grad > 0
    assert all(p.grad is None for p in vq.parameters())
    # a full training step leaves every VQ-VAE tensor (weights, codebooks, EMA) unchanged
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    loss, parts = G.batch_loss(run, raw, feats, beats)
    assert "beat_align" in parts
    loss.backward()
    opt.step()
    for k, v in vq.state_dict().items():
        assert torch.equal(v, before[k]), k


@pytest.mark.slow
def test_stage2_resume_continues_bit_for_bit(tmp_path):
    from safetensors.torch import load_file

    from midget.bundle import load_bundle
    from midget.train.vqvae import train_vqvae

    cache = tmp_path / "cache"
    train_vqvae("tiny", "synthetic:12x8", tmp_path / "vq", steps=4, cache_dir=cache, progress=False)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "straight", steps=4, cache_dir=cache, progress=False)
    # a time limit ends the run at step 1 as a last step (validated, checkpointed, the bundle
    # written); resumed to 2 (a budget of its own), then to 4
    r = G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", steps=4, cache_dir=cache,
                    progress=False, time_limit=1e-9)
    assert (r["step"], r["steps"]) == (1, 4) and "ce_up" in r
    assert load_bundle(tmp_path / "resumed" / "bundle").info["steps"] == 1
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", steps=2, cache_dir=cache, resume=True,
                progress=False)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", steps=4, cache_dir=cache, resume=True,
                progress=False)
    a = load_file(str(tmp_path / "straight" / "bundle" / "model.safetensors"))
    b = load_file(str(tmp_path / "resumed" / "bundle" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(Exception, match="lookahead_codes"):
        G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", lookahead=1, steps=6,
                    cache_dir=cache, resume=True, progress=False)


def test_code_noise_replaces_the_given_fraction_of_history_codes():
    g = torch.manual_seed(0)
    codes = torch.randint(256, (64, 500), generator=g)
    assert torch.equal(G.corrupt(codes, 0.0, 256), codes)
    noisy = G.corrupt(codes, 0.3, 256)
    assert noisy.min() >= 0 and noisy.max() < 256
    changed = (noisy != codes).float().mean().item()
    assert changed == pytest.approx(0.3 * (1 - 1 / 256), abs=0.005)


def test_self_feed_puts_the_models_own_draws_into_the_history():
    """Logits certain of code 7 + t at step t: with p = 1 every history entry t >= 1 becomes the
    draw for its chunk, the code 7 + (t - 1); entry 0 (the real code before the window) stays; a
    fraction p of the entries changes otherwise."""
    codes = torch.zeros(3, 10, dtype=torch.int64)
    logits = torch.full((3, 10, 32), -1e9)
    logits[:, torch.arange(10), 7 + torch.arange(10)] = 0.0
    fed = G.feed_own(codes, logits, 1.0)
    assert torch.equal(fed[:, 0], codes[:, 0])
    assert torch.equal(fed[:, 1:], (7 + torch.arange(9)).expand(3, 9))
    assert torch.equal(G.feed_own(codes, logits, 0.0), codes)
    torch.manual_seed(0)
    big = torch.zeros(64, 500, dtype=torch.int64)
    draws = torch.zeros(64, 500, 4)
    draws[..., 3] = 50.0
    assert (G.feed_own(big, draws, 0.3)[:, 1:] == 3).float().mean().item() == pytest.approx(0.3, abs=0.01)


@pytest.mark.slow
def test_stage2_with_self_feed_trains_and_resumes_bit_for_bit(tmp_path):
    from safetensors.torch import load_file

    from midget.train.vqvae import train_vqvae

    cache = tmp_path / "cache"
    train_vqvae("tiny", "synthetic:12x8", tmp_path / "vq", steps=2, cache_dir=cache, progress=False)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "straight", steps=4, cache_dir=cache,
                progress=False, self_feed=0.5)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", steps=2, cache_dir=cache,
                progress=False, self_feed=0.5)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "resumed", steps=4, cache_dir=cache,
                resume=True, progress=False, self_feed=0.5)
    a = load_file(str(tmp_path / "straight" / "bundle" / "model.safetensors"))
    b = load_file(str(tmp_path / "resumed" / "bundle" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    G.train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "plain", steps=4, cache_dir=cache, progress=False)
    c = load_file(str(tmp_path / "plain" / "bundle" / "model.safetensors"))
    assert any(not torch.equal(a[k], c[k]) for k in a if k.startswith("gpt."))   # the feed changed training


def test_feature_cache_key_ignores_fields_at_their_old_default():
    import dataclasses
    import hashlib
    import json

    from midget.config import FeatureConfig
    cfg = FeatureConfig()
    old = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "beat_tracker"}
    assert paired.config_key(cfg) == hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:12]
    assert paired.config_key(FeatureConfig(beat_tracker="pll")) != paired.config_key(cfg)


@pytest.mark.slow
def test_music_analysis_in_processes_writes_the_caches_one_process_does(tmp_path):
    from midget.config import FeatureConfig
    from midget.data.synth.corpus import generate_corpus

    corpus = generate_corpus(tmp_path / "corpus", 6, 4.0, 0, progress=False)  # 3 songs, 2 dancers each
    cfg = FeatureConfig(beat_tracker="pll")
    assert paired.analyse_music(corpus, ("train", "val", "test"), cfg, tmp_path / "one") == 3
    assert paired.analyse_music(corpus, ("train", "val", "test"), cfg, tmp_path / "three", workers=3) == 3
    assert paired.analyse_music(corpus, ("train", "val", "test"), cfg, tmp_path / "three", workers=3) == 0
    one, three = sorted((tmp_path / "one").glob("*.npy")), sorted((tmp_path / "three").glob("*.npy"))
    assert [p.name for p in one] == [p.name for p in three] and len(one) == 3
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(one, three))


@pytest.mark.slow
def test_tiny_end_to_end_stage1_stage2_generate(tmp_path):
    """Both stages learn (against what an untrained model scores) and the bundle dances a
    held-out song of the corpus, with the session's beat guidance, nearer the beat than
    random codes through the same decoder (mean Beat Align Score over the held-out
    sequences: 4 songs, 2 dancers each with its own seed). Plain sampling's score is printed
    beside it, not asserted: at this size the GPT alone does not follow the beat (README,
    "The default model")."""
    import math

    from midget.audio.io import load_audio
    from midget.bundle import load_bundle
    from midget.data import aistpp
    from midget.data.synth.corpus import generate_corpus
    from midget.generate import generate
    from midget.metrics.baselines import random_code_dances
    from midget.beats import beat_align_score, clip_to_motion, load_beats_json, motion_beats
    from midget.train.vqvae import train_vqvae

    corpus = generate_corpus(tmp_path / "corpus", 40, 16.0, 0, progress=False)
    cache = tmp_path / "cache"
    vq = train_vqvae("tiny", str(corpus), tmp_path / "vq", steps=500, cache_dir=cache, progress=False)
    ds = aistpp.AISTDataset(corpus)
    # the best constant answer: every val frame's root-relative pose replaced by their mean
    rel = np.concatenate([j - j[:, :1] for j in (ds.load(n).joints for n in ds.names("val"))])
    mean_pose_mm = 1000 * np.linalg.norm(rel - rel.mean(0), axis=-1)[:, 1:].mean()
    assert vq["mpjpe_mm"] < 0.75 * mean_pose_mm, (vq["mpjpe_mm"], mean_pose_mm)
    r = G.train_gpt(tmp_path / "vq", str(corpus), tmp_path / "gpt", steps=200, cache_dir=cache, progress=False)
    k = math.log(32)                       # cross-entropy of a uniform guess over tiny's 32 codes
    assert r["ce_up"] < 0.7 * k and r["ce_down"] < 0.7 * k

    bundle = load_bundle(r["bundle"])
    ba = {"guided": [], "plain": [], "random": [], "real": []}
    for i, name in enumerate(ds.names("test") + ds.names("val")):
        seq = ds.load(name, require_music=True)
        audio, sr = load_audio(seq.music_path)
        motion = generate(bundle, audio, sr, options=GenerationOptions(seed=i))
        assert motion.frames == math.ceil(len(audio) / sr * 60) and np.isfinite(motion.joints).all()
        beats = clip_to_motion(load_beats_json(seq.beats_path), motion.frames)
        plain = generate(bundle, audio, sr, options=GenerationOptions(seed=i, beat_guide=0)).joints
        rnd = random_code_dances(bundle, {name: motion.frames})[name]
        for row, joints in (("guided", motion.joints), ("plain", plain), ("random", rnd),
                            ("real", seq.joints[:motion.frames])):
            ba[row].append(beat_align_score(beats, motion_beats(joints)))
    ba = {row: float(np.mean(v)) for row, v in ba.items()} | {"n": len(ba["real"])}
    print(f"tiny end to end: val MPJPE {vq['mpjpe_mm']:.1f} mm (mean pose {mean_pose_mm:.1f} mm), val CE "
          f"{r['ce_up']:.2f}/{r['ce_down']:.2f} (uniform {k:.2f}); BA over {ba['n']} held-out sequences: generated "
          f"{ba['guided']:.3f} (plain sampling {ba['plain']:.3f}), random codes {ba['random']:.3f}, "
          f"ground truth {ba['real']:.3f}")
    assert ba["guided"] > ba["random"]
