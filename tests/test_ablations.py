"""The ablation switches (docs/ablations.md): each builds, trains a few tiny steps and
generates; with every switch off the models are exactly the released ones and old configs
load; the variant components keep the streaming == offline property; the report writer."""

import dataclasses
import hashlib
import json
import types

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from midget import ablate as A
from midget.audio.signals import click_track
from midget.bundle import build_models, load_bundle, save_bundle
from midget.config import AblationConfig, ModelConfig, load_config, preset
from midget.errors import MidgetError
from midget.generate import DanceSession, chunks_to_motion, generate
from midget.models.gpt import CrossCondGPT
from midget.models.music import MusicStack
from midget.models.pose_regressor import DOWN_CHUNK, UP_CHUNK, ChunkPoses, PoseRegressionGPT
from midget.models.vqvae import MotionVQVAE
from midget.train import gpt as G
from midget.train.vqvae import train_vqvae
from midget.options import GenerationOptions

DATA = "synthetic:8x4"


def cfg_with(name="tiny", in_dim=20, **ablation) -> ModelConfig:
    """A preset with a fixed music feature width and the given ablation switches, sized as
    stage 2 sizes it (`stage2_config`)."""
    cfg = dataclasses.replace(preset(name), ablation=AblationConfig(**ablation))
    music = dataclasses.replace(cfg.music, in_dim=in_dim)
    gpt = dataclasses.replace(cfg.gpt, n_codes_down=cfg.gpt.n_codes_down if cfg.ablation.two_codebooks else 0,
                              music_dim=music.width if cfg.ablation.extractor else 8 * in_dim)
    return dataclasses.replace(cfg, music=music, gpt=gpt)


def layout_digest(model: torch.nn.Module) -> tuple[int, str]:
    sd = model.state_dict()
    text = ";".join(f"{k}:{tuple(v.shape)}" for k, v in sd.items())
    return len(sd), hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- switches off

# (tensor count, digest of names and shapes in order) of the models before the switches
# existed, for music features of width 20.
RELEASED_LAYOUT = {
    "tiny": [(98, "36f8db6ec11d9727"), (22, "87917a66d60b7cc9"), (32, "5ec4abfc067867cf")],
    "small": [(146, "53ca9653f2157cd7"), (34, "924e4e7ed695d295"), (80, "738136a47cc9ec8b")],
}


@pytest.mark.parametrize("name", ["tiny", "small"])
def test_switches_off_build_exactly_the_released_tensors(name):
    parts = build_models(cfg_with(name))
    assert [layout_digest(m) for m in parts] == RELEASED_LAYOUT[name]
    vq, music, gpt = parts
    assert type(vq) is MotionVQVAE and vq.two_codebooks and type(gpt) is CrossCondGPT
    assert gpt.tok_down.weight.shape == (gpt.cfg.n_codes_down + 1, gpt.cfg.n_embd)


def test_a_config_saved_before_the_switches_loads_with_every_switch_on(tmp_path):
    old = ModelConfig().to_dict()
    del old["ablation"]
    for stage in ("vqvae_train", "gpt_train"):
        del old[stage]["single_step"]
    assert load_config(ModelConfig, old) == ModelConfig()
    # a bundle whose bundle.json has no ablation fields generates exactly as before
    from conftest import tiny_bundle

    d = save_bundle(tiny_bundle(), tmp_path / "b")
    audio, _ = click_track(120, 2.0, 44100)
    before = generate(load_bundle(d), audio, 44100, options=GenerationOptions(seed=1))
    meta = json.loads((d / "bundle.json").read_text())
    del meta["config"]["ablation"]
    for stage in ("vqvae_train", "gpt_train"):
        del meta["config"][stage]["single_step"]
    (d / "bundle.json").write_text(json.dumps(meta))
    after = generate(load_bundle(d), audio, 44100, options=GenerationOptions(seed=1))
    np.testing.assert_array_equal(before.joints, after.joints)
    np.testing.assert_array_equal(before.codes_down, after.codes_down)


def test_bad_switch_combinations_are_one_line_errors():
    with pytest.raises(MidgetError, match="two_codebooks=False needs the VQ-VAE"):
        AblationConfig(vqvae=False, two_codebooks=False)
    bad = dataclasses.replace(cfg_with(two_codebooks=False), gpt=cfg_with().gpt)
    with pytest.raises(MidgetError, match="gpt.n_codes_down: 32 does not fit ablation.two_codebooks=False"):
        build_models(bad)
    bad = dataclasses.replace(cfg_with(extractor=False), gpt=cfg_with().gpt)
    with pytest.raises(MidgetError, match=r"gpt.music_dim: 32, but the music part \(MusicStack\) gives 160"):
        build_models(bad)
    with pytest.raises(MidgetError, match="unknown variant 'no_gpt'; available: no_vqvae"):
        A.select(["no_gpt"])


# ----------------------------------------------------------------------------- components

def test_music_stack_tokens_are_the_chunks_frames_side_by_side_offline_and_streaming():
    m = MusicStack(cfg_with(extractor=False).music)
    feats = torch.arange(2 * 16 * 20, dtype=torch.float32).view(2, 16, 20)
    tokens = m(feats)                                                    # (2, 2, 160)
    assert tokens.shape == (2, 2, 160) and m.out_dim == 160
    assert torch.equal(tokens[1, 1, 20:40], feats[1, 9])                 # chunk 1, its second frame
    state = m.init_state(2)
    assert torch.equal(torch.stack([m.step(state, feats[:, i:i + 8]) for i in (0, 8)], 1), tokens)


def test_whole_body_vqvae_has_one_codebook_and_streams_like_its_full_decode():
    torch.manual_seed(0)
    vq = MotionVQVAE(preset("tiny").vqvae, two_codebooks=False)
    with torch.no_grad():
        vq.train()(torch.randn(8, 64, 72))
    vq.eval()
    assert vq.body.quantizer.codebook.shape == (32, 32) and not hasattr(vq, "down")
    codes, none = vq.encode(torch.randn(2, 64, 72))
    assert codes.shape == (2, 8) and none is None
    full = vq.decode_joints(codes, None)                                  # (2, 64, 24, 3)
    state = vq.decoder_state(2)
    steps = torch.cat([vq.decode_step(state, codes[:, t], None)[0] for t in range(8)], 1)
    torch.testing.assert_close(steps, full, rtol=1e-5, atol=1e-5)


def _cache_matches_forward(g, music, up, down):
    full_up, full_down = g(music, up, down)
    cache = g.init_cache(music.shape[0])
    outs = [g.step(cache, music[:, t], up[:, t], None if down is None else down[:, t])
            for t in range(music.shape[1])]
    torch.testing.assert_close(torch.stack([o[0] for o in outs], 1), full_up, rtol=1e-4, atol=1e-5)
    if down is not None:
        torch.testing.assert_close(torch.stack([o[1] for o in outs], 1), full_down, rtol=1e-4, atol=1e-5)
    return full_up, full_down


def test_one_stream_gpt_cache_equals_full_forward_after_the_window_slid():
    torch.manual_seed(0)
    g = CrossCondGPT(cfg_with(two_codebooks=False).gpt).eval()
    assert g.tokens_per_step == 2 and not hasattr(g, "tok_down") and not hasattr(g, "head_down")
    gen = torch.Generator().manual_seed(1)
    T = 3 * g.cfg.context                                                # the window slides twice
    music = torch.randn(2, T, g.cfg.music_dim, generator=gen)
    up = torch.randint(0, g.cfg.n_codes_up, (2, T), generator=gen)
    logits_up, logits_down = _cache_matches_forward(g, music, up, None)
    assert logits_up.shape == (2, T, 32) and logits_down is None
    with pytest.raises(MidgetError, match="refused by a one-stream"):
        g(music, up, up)


def test_pose_regression_gpt_and_chunk_poses_stream_like_the_offline_pass():
    torch.manual_seed(0)
    cfg = cfg_with(vqvae=False)
    poses, _, g = build_models(cfg)
    assert type(poses) is ChunkPoses and type(g) is PoseRegressionGPT
    g.eval()
    x = torch.randn(2, 48, 72)
    up, down = poses.encode(x)                                           # (2, 6, 360), (2, 6, 216)
    assert up.shape == (2, 6, UP_CHUNK) and down.shape == (2, 6, DOWN_CHUNK)
    assert torch.equal(poses.decode(up, down), x)
    assert torch.equal(up[1, 2].view(8, 45), x[1, 16:24, :45])
    music = torch.randn(2, 6, cfg.gpt.music_dim)
    pred_up, pred_down = _cache_matches_forward(g, music, up, down)
    assert pred_up.shape == up.shape and pred_down.shape == down.shape
    # streaming decode of the chunks = the joints of the whole sequence
    state = poses.decoder_state(2)
    steps = torch.cat([poses.decode_step(state, up[:, t], down[:, t])[0] for t in range(6)], 1)
    torch.testing.assert_close(steps, poses.features_to_joints(x), rtol=1e-5, atol=1e-5)


def test_single_step_loss_is_the_last_codes_cross_entropy_alone():
    from conftest import tiny_bundle

    b = tiny_bundle()
    model = G.MusicToDance(b.cfg)
    tc = dataclasses.replace(b.cfg.gpt_train, single_step=True, beat_align_weight=0.0)
    run = types.SimpleNamespace(vqvae=b.vqvae, train_cfg=tc, step_model=model)
    g = torch.Generator().manual_seed(0)
    raw = torch.randn(2, 64, 24, 3, generator=g) * 0.1
    feats = torch.randn(2, 64, model.feat_mean.numel(), generator=g)
    loss, parts = G.batch_loss(run, raw, feats, torch.zeros(2, 64))
    from midget.data import windows as W

    up, down = b.vqvae.encode(b.vqvae.normalisation.apply(W.raw_to_features(raw)))
    lu, ld, ut, dt = model(feats, up, down)
    expect = F.cross_entropy(lu[:, -1], ut[:, -1]) + F.cross_entropy(ld[:, -1], dt[:, -1])
    torch.testing.assert_close(loss, expect)
    probs = torch.softmax(torch.randn(2, 4, 5, generator=g), -1)
    mixed = G.teacher_then_last(probs, torch.tensor([[1, 2, 3, 4], [0, 0, 0, 0]]))
    assert torch.equal(mixed[0, :3].argmax(-1), torch.tensor([1, 2, 3])) and torch.equal(mixed[:, 3], probs[:, 3])


# ----------------------------------------------------------------------------- every variant trains

@pytest.fixture(scope="module")
def stage1(tmp_path_factory):
    root = tmp_path_factory.mktemp("ablate")
    cache = root / "cache"
    for name, two in (("two", True), ("whole", False)):
        train_vqvae("tiny", DATA, root / name, steps=2, cache_dir=cache, progress=False,
                    ablation=AblationConfig(two_codebooks=two))
    return root, cache


@pytest.mark.slow
@pytest.mark.parametrize("variant", [v.name for v in A.VARIANTS])
def test_every_variant_trains_a_few_steps_and_generates(stage1, variant):
    root, cache = stage1
    v = A.BY_NAME[variant]
    vq = None if v.stage1 is None else root / ("two" if v.ablation.two_codebooks else "whole")
    r = G.train_gpt(vq, DATA, root / variant, steps=2, cache_dir=cache, progress=False,
                    beat_weight=v.beat_weight, single_step=v.single_step or None, ablation=v.ablation,
                    preset_name="tiny" if vq is None else None)
    b = load_bundle(r["bundle"])
    assert b.cfg.ablation == v.ablation and b.cfg.gpt_train.single_step == v.single_step
    audio, _ = click_track(120, 2.0, 44100)
    m = generate(b, audio, 44100, options=GenerationOptions(seed=0))
    assert m.joints.shape == (120, 24, 3) and np.isfinite(m.joints).all()
    session, chunks, i = DanceSession(b, GenerationOptions(seed=0)), [], 0                 # streamed in odd blocks
    for n in np.random.default_rng(0).integers(1, 7000, size=40):
        chunks += session.push(audio[i:i + n], 44100)
        i += n
    chunks += session.push(audio[i:], 44100) + session.flush()
    np.testing.assert_array_equal(chunks_to_motion(chunks, frames=m.frames).joints, m.joints)
    codes_up_expected = v.ablation.vqvae
    assert ((m.codes_up >= 0).all() if codes_up_expected else (m.codes_up == -1).all())
    assert ((m.codes_down >= 0).all() if v.ablation.two_codebooks and v.ablation.vqvae
            else (m.codes_down == -1).all())
    train_line = [json.loads(line) for line in (root / variant / "metrics.jsonl").read_text().splitlines()][0]
    assert ("beat_align" in train_line) == (v.beat_weight != 0.0)
    assert ("ce_down" in train_line) == (v.ablation.vqvae and v.ablation.two_codebooks)
    assert ("rec" in train_line) == (not v.ablation.vqvae)


def test_stage2_refuses_a_vqvae_of_the_other_kind(stage1):
    root, cache = stage1
    with pytest.raises(MidgetError, match="trained with ablation.two_codebooks=False, this run asks for True"):
        G.train_gpt(root / "whole", DATA, root / "x", steps=1, cache_dir=cache, progress=False,
                    ablation=AblationConfig())
    with pytest.raises(MidgetError, match="no VQ-VAE to train"):
        train_vqvae("tiny", DATA, root / "y", steps=1, cache_dir=cache, ablation=AblationConfig(vqvae=False))


# ----------------------------------------------------------------------------- ablate and its report

def _run(variant, la, fk, fg, ba, bc, vq_s=None, gpt_s=12.3):
    v = A.BY_NAME[variant]
    return {"variant": variant, "label": v.label, "lookahead": la, "fid_k": fk, "fid_g": fg, "ba": ba,
            "bc": bc, "vqvae_s": vq_s, "gpt_s": gpt_s, "notes": []}


def test_report_table_from_fixed_numbers():
    runs = [_run("midget", 1, 28.514, 8.871, 0.25449, 0.21151, 40.2, 100.6),
            _run("no_vqvae", 1, 120.45, 41.24, 0.259, 0.2),
            _run("no_extractor", 1, None, 11.42, 0.243, 0.203, 40.2, 99.4),
            _run("midget", 0, 1.0, 2.0, 0.3, 0.4, 40.2, 98.0)]
    gt = {"fid_k": 17.1, "fid_g": 10.6, "ba": 0.2374, "bc": 0.2083}
    assert A.markdown_table(runs, 1, gt) == "\n".join([
        "| Method | FID_k ↓ | FID_g ↓ | BA ↑ | BC ↑ | VQ-VAE (s) | GPT (s) |",
        "|---|---:|---:|---:|---:|---:|---:|",
        "| Ground Truth | 17.10 | 10.60 | 0.2374 | 0.2083 | – | – |",
        "| w/o VQ-VAE | 120.45 | 41.24 | 0.2590 | 0.2000 | – | 12 |",
        "| w/o Extractor | n/a | 11.42 | 0.2430 | 0.2030 | 40 | 99 |",
        "| MIDGET | 28.51 | 8.87 | 0.2545 | 0.2115 | 40 | 101 |"])
    results = {"settings": {"preset": "tiny", "data": "synthetic:8x4", "split": "test", "device": "cpu",
                            "vqvae_steps": 3, "steps": None, "batch": None, "seed": 0},
               "n_test": 2, "runs": [dict(r, ground_truth=gt) for r in runs]}
    md = A.report_markdown(results)
    assert "## lookahead_codes = 0" in md and "## lookahead_codes = 1" in md
    assert "| Single Generated | 29.34 | 9.84 | 0.288 | 0.209 |" in md    # the paper's table
    assert "budget: vqvae_steps 3, steps preset, batch preset, seed 0" in md


@pytest.mark.slow
def test_ablate_writes_the_report_and_resumes_without_retraining(stage1, tmp_path, capsys):
    from app.cli import main

    out = tmp_path / "ab"
    args = ["ablate", "--preset", "tiny", "--data", DATA, "--out", str(out), "--vqvae-steps", "2",
            "--steps", "2", "--lookahead", "1", "--cache", str(stage1[1]), "--no-progress"]
    assert main([*args, "--variants", "midget"]) == 0
    stamps = {p: (out / p).stat().st_mtime_ns for p in ("vqvae-two_codebooks/vqvae.safetensors",
                                                        "midget-la1/bundle/model.safetensors")}
    capsys.readouterr()
    assert main([*args, "--variants", "midget,no_beat_loss"]) == 0       # one more variant
    assert "midget-la1: done, skipped" in capsys.readouterr().out
    assert all((out / p).stat().st_mtime_ns == t for p, t in stamps.items())  # nothing retrained
    results = json.loads((out / "results.json").read_text())
    assert [(r["variant"], r["lookahead"]) for r in results["runs"]] == [("no_beat_loss", 1), ("midget", 1)]
    assert all(0 <= r["ba"] <= 1 and r["vqvae_s"] > 0 and r["gpt_s"] > 0 for r in results["runs"])
    assert (out / "report.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "report.md").read_text()
    assert "| MIDGET |" in md and "| w/o L_BA |" in md and "| Ground Truth |" in md
    assert main([*args, "--steps", "3"]) == 2                                  # another budget, same dir
    assert "holds an ablation with steps = 2, this run has 3" in capsys.readouterr().err
