import dataclasses

import pytest
import torch
from safetensors.torch import load_file, save_file

from midget.config import preset
from midget.data import windows as W
from midget.errors import MidgetError
from midget.models.quantizer import EMACodebook, kmeans_plus_plus, perplexity
from midget.models.vqvae import MotionVQVAE
from midget.train.loop import load_weights, save_weights


def tiny_cfg(**changes):
    return dataclasses.replace(preset("tiny").vqvae, **changes)


def seeded_model(cfg=None, seed=0) -> MotionVQVAE:
    """A tiny model whose codebooks were seeded by one training forward on random input."""
    torch.manual_seed(seed)
    vq = MotionVQVAE(cfg or tiny_cfg())
    vq.train()
    vq(torch.randn(4, 64, 72))
    return vq.eval()


# ----------------------------------------------------------------------------- codebook

def test_ema_update_known_answer():
    q = EMACodebook(n_codes=2, dim=2, decay=0.5, dead_code_threshold=0.01)
    q.codebook.copy_(torch.tensor([[0.0, 0.0], [10.0, 10.0]]))
    q.cluster_size.fill_(1.0)
    q.embed_sum.copy_(q.codebook)
    q.initialised.fill_(True)
    q.train()
    x = torch.tensor([[[1.0, 1.0], [1.0, 1.0], [9.0, 9.0]]])  # (1, 3, 2)
    out, idx, commit = q(x)
    assert idx.tolist() == [[0, 0, 1]]
    # quantised values are the codes before the update; straight-through keeps x's gradient path
    assert torch.equal(out, torch.tensor([[[0.0, 0.0], [0.0, 0.0], [10.0, 10.0]]]))
    assert commit.item() == pytest.approx(1.0)  # every element is 1 away from its code
    # counts (2, 1), sums ((2, 2), (9, 9)): cluster = (1.5, 1.0), embed_sum = ((1, 1), (9.5, 9.5))
    torch.testing.assert_close(q.cluster_size, torch.tensor([1.5, 1.0]))
    torch.testing.assert_close(q.embed_sum, torch.tensor([[1.0, 1.0], [9.5, 9.5]]))
    torch.testing.assert_close(q.codebook, torch.tensor([[2 / 3, 2 / 3], [9.5, 9.5]]), atol=1e-4, rtol=0)
    # eval mode leaves the codebook alone
    q.eval()
    before = q.codebook.clone()
    q(torch.randn(1, 5, 2))
    assert torch.equal(q.codebook, before)


def test_dead_codes_restart_from_batch_vectors_with_both_accumulators_reset():
    torch.manual_seed(0)
    q = EMACodebook(n_codes=4, dim=3, decay=0.9, dead_code_threshold=1.0)
    q.codebook.copy_(torch.tensor([[0.0, 0, 0], [5, 5, 5], [-5, 5, 5], [5, -5, 5]]))
    q.cluster_size.fill_(1.0)
    q.embed_sum.copy_(q.codebook)
    q.initialised.fill_(True)
    q.train()
    x = 0.01 * torch.randn(1, 16, 3)  # every vector goes to code 0
    q(x)
    rows = x[0]
    for k in (1, 2, 3):  # 0.9 * 1 + 0.1 * 0 < 1: restarted onto a batch vector
        assert ((rows - q.codebook[k]).abs().amax(-1) == 0).any()
        assert q.cluster_size[k].item() == 1.0
        torch.testing.assert_close(q.embed_sum[k], q.codebook[k])
    assert q.cluster_size[0].item() == pytest.approx(0.9 + 0.1 * 16)
    assert q.stats()["usage"] == 25.0 and q.stats()["perplexity"] == pytest.approx(1.0)


def test_kmeans_plus_plus_seeds_one_code_per_cluster():
    torch.manual_seed(1)
    centres = torch.tensor([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0], [100.0, 100.0]])
    x = (centres[:, None] + 0.01 * torch.randn(4, 50, 2)).reshape(200, 2)
    seeds = kmeans_plus_plus(x, 4)
    assert all(((x - s).abs().amax(-1) == 0).any() for s in seeds)  # batch vectors
    nearest = torch.cdist(seeds, centres).argmin(-1)
    assert sorted(nearest.tolist()) == [0, 1, 2, 3]


def test_first_training_batch_seeds_the_codebook_once():
    q = EMACodebook(n_codes=8, dim=4, decay=0.99, dead_code_threshold=1.0)
    assert not bool(q.initialised) and q.codebook.abs().sum() == 0
    x = torch.randn(2, 10, 4)
    q.eval()
    q(x)  # inference never seeds
    assert not bool(q.initialised)
    q.train()
    torch.manual_seed(0)
    seeds = kmeans_plus_plus(x.reshape(-1, 4), 8)
    torch.manual_seed(0)
    q._seed(x.reshape(-1, 4))
    assert bool(q.initialised) and torch.equal(q.codebook, seeds)
    torch.testing.assert_close(q.embed_sum, seeds * 1.0)
    assert perplexity(torch.tensor([5.0, 5.0, 0.0, 0.0])) == pytest.approx(2.0)


# ----------------------------------------------------------------------------- model

def test_shapes_and_names():
    vq = seeded_model()
    x = torch.randn(2, 64, 72)
    cu, cd = vq.encode(x)
    assert cu.shape == cd.shape == (2, 8) and cu.dtype == torch.int64
    assert vq.decode(cu, cd).shape == (2, 64, 72)
    assert vq.up.quantizer.codebook.shape == (32, 32) and vq.down.quantizer.codebook.shape == (32, 32)
    joints = torch.randn(3, 64, 24, 3)
    ju, jd = vq.encode_joints(joints)
    assert vq.decode_joints(ju, jd).shape == (3, 64, 24, 3)
    assert vq.encode_joints(joints[0])[0].shape == (8,)
    with pytest.raises(MidgetError, match="70 frames: the VQ-VAE needs a multiple of 8"):
        vq.encode(torch.randn(1, 70, 72))
    with pytest.raises(MidgetError, match="vqvae.rec_loss: expected 'l1' or 'l2', got 'huber'"):
        MotionVQVAE(tiny_cfg(rec_loss="huber"))
    with pytest.raises(MidgetError, match="vqvae.stages: 2 stride-2 stages give 4 frames a code"):
        MotionVQVAE(tiny_cfg(stages=2))


def test_causal_decoder_and_encoder_do_not_look_ahead():
    vq = seeded_model()
    g = torch.Generator().manual_seed(0)
    cu, cd = torch.randint(32, (2, 10), generator=g), torch.randint(32, (2, 10), generator=g)
    full = vq.decode(cu, cd)
    cu2, cd2 = cu.clone(), cd.clone()
    cu2[:, 6:], cd2[:, 6:] = (cu[:, 6:] + 1) % 32, (cd[:, 6:] + 1) % 32
    changed = vq.decode(cu2, cd2)
    assert torch.equal(full[:, :48], changed[:, :48])  # frames of codes 0..5
    assert not torch.equal(full[:, 48:], changed[:, 48:])
    x = torch.randn(1, 80, 72)
    x2 = x.clone()
    x2[:, 48:] += 1.0
    e, e2 = vq.up.encode_continuous(x[..., :45]), vq.up.encode_continuous(x2[..., :45])
    assert torch.equal(e[:, :6], e2[:, :6])  # code t sees frames <= 8t + 7
    assert not torch.equal(e[:, 6:], e2[:, 6:])
    # the non-causal variant does look ahead, and refuses to stream
    nc = seeded_model(tiny_cfg(causal=False))
    assert not torch.equal(nc.decode(cu, cd)[:, :48], nc.decode(cu2, cd2)[:, :48])
    with pytest.raises(MidgetError, match="vqvae.causal is false"):
        nc.decoder_state(1)


def test_encoder_lookahead_sees_later_frames_and_the_decoder_still_streams():
    """vqvae.encoder_lookahead: code 5 (frames 40-47) changes when frames 48 on change; the
    decoder is the causal one (codes 6.. leave frames 0-47 alone) and streams."""
    vq = seeded_model(tiny_cfg(encoder_lookahead=True))
    x = torch.randn(1, 80, 72)
    x2 = x.clone()
    x2[:, 48:] += 1.0
    e, e2 = vq.up.encode_continuous(x[..., :45]), vq.up.encode_continuous(x2[..., :45])
    assert not torch.equal(e[:, 5], e2[:, 5])
    assert torch.equal(e[:, 0], e2[:, 0])  # the receptive field is finite
    g = torch.Generator().manual_seed(0)
    cu, cd = torch.randint(32, (2, 10), generator=g), torch.randint(32, (2, 10), generator=g)
    cu2, cd2 = cu.clone(), cd.clone()
    cu2[:, 6:], cd2[:, 6:] = (cu[:, 6:] + 1) % 32, (cd[:, 6:] + 1) % 32
    assert torch.equal(vq.decode(cu, cd)[:, :48], vq.decode(cu2, cd2)[:, :48])
    vq.decoder_state(1)


@pytest.mark.parametrize("name", ["tiny", "small"])
def test_streaming_decode_equals_full_decode(name):
    """The streaming step (convolutions as matrix products over the taps) against the full
    causal decode (Conv1d), over each preset's dilations and widths."""
    vq = seeded_model(None if name == "tiny" else preset(name).vqvae)
    vq.feat_std.mul_(0.1)  # non-trivial normalisation
    vq.feat_mean.normal_(std=0.1, generator=torch.Generator().manual_seed(5))
    g = torch.Generator().manual_seed(1)
    k = vq.cfg.n_codes
    cu, cd = torch.randint(k, (3, 15), generator=g), torch.randint(k, (3, 15), generator=g)
    origin = torch.tensor([[0.0, 0.0], [1.5, -2.0], [-3.0, 0.25]])
    full = vq.decode_joints(cu, cd, origin)  # (3, 120, 24, 3)
    state = vq.decoder_state(3, origin)
    chunks = []
    for t in range(cu.shape[1]):
        frames, state = vq.decode_step(state, cu[:, t], cd[:, t])
        assert frames.shape == (3, 8, 24, 3)
        chunks.append(frames)
    streamed = torch.cat(chunks, 1)
    assert (streamed - full).abs().max().item() < 1e-5
    assert state.steps == 15


def test_streaming_decoder_follows_new_weights():
    """The stacked decoder is built once per model and rebuilt when a decoder weight changed."""
    vq, other = seeded_model(seed=0), seeded_model(seed=1)
    for m in (vq, other):  # residual projections start at zero: give them weights
        for p in m.parameters():
            p.data.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    codes = torch.tensor([[3, 7, 1]]), torch.tensor([[2, 2, 9]])
    def streamed(model):
        state = model.decoder_state(1)
        return torch.cat([model.decode_step(state, codes[0][:, t], codes[1][:, t])[0] for t in range(3)], 1)
    first = streamed(vq)
    assert vq.decoder_state(1).decoder is vq.decoder_state(1).decoder     # cached while unchanged
    vq.load_state_dict(other.state_dict())
    assert (streamed(vq) - other.decode_joints(*codes)).abs().max() < 1e-5
    assert (first - streamed(vq)).abs().max() > 1e-3


def test_decoded_root_is_the_integrated_velocity():
    vq = seeded_model()
    g = torch.Generator().manual_seed(2)
    cu, cd = torch.randint(32, (2, 4), generator=g), torch.randint(32, (2, 4), generator=g)
    origin = torch.tensor([[1.0, 2.0], [-1.0, 0.5]])
    raw = W.features_to_raw(vq.normalisation.invert(vq.decode(cu, cd)))  # (2, 32, 24, 3)
    joints = vq.decode_joints(cu, cd, origin)
    expect_xz = origin[:, None] + torch.cumsum(raw[:, :, 0, [0, 2]], 1)
    torch.testing.assert_close(joints[:, :, 0, [0, 2]], expect_xz)
    torch.testing.assert_close(joints[:, :, 0, 1], raw[:, :, 0, 1])  # height decoded directly
    torch.testing.assert_close(joints[:, :, 5] - joints[:, :, 0], raw[:, :, 5])  # root-relative


def test_decode_soft_is_top1_forward_with_gradients_into_the_probabilities():
    vq = seeded_model()
    g = torch.Generator().manual_seed(3)
    logits_up = torch.randn(2, 6, 32, generator=g, requires_grad=True)
    logits_down = torch.randn(2, 6, 32, generator=g, requires_grad=True)
    probs_up, probs_down = logits_up.softmax(-1), logits_down.softmax(-1)
    soft = vq.decode_soft(probs_up, probs_down)
    hard = vq.decode(probs_up.argmax(-1), probs_down.argmax(-1))
    torch.testing.assert_close(soft, hard, atol=1e-5, rtol=0)
    soft.square().mean().backward()
    assert logits_up.grad.abs().sum() > 0 and logits_down.grad.abs().sum() > 0


def test_state_dict_carries_codebooks_and_statistics_and_loads_strictly(tmp_path):
    vq = seeded_model()
    vq.feat_mean.fill_(0.5)
    keys = set(vq.state_dict())
    for half in ("up", "down"):
        for buf in ("codebook", "cluster_size", "embed_sum", "initialised"):
            assert f"{half}.quantizer.{buf}" in keys
    assert {"feat_mean", "feat_std"} <= keys
    path = tmp_path / "vq.safetensors"
    save_weights(vq, path)
    fresh = MotionVQVAE(tiny_cfg())
    assert not bool(fresh.up.quantizer.initialised)
    load_weights(fresh, path)
    assert bool(fresh.up.quantizer.initialised)
    for k, v in vq.state_dict().items():
        assert torch.equal(fresh.state_dict()[k], v), k
    # strict: a missing tensor and a wrong size are named
    tensors = load_file(str(path))
    del tensors["down.quantizer.embed_sum"]
    save_file(tensors, str(tmp_path / "missing.safetensors"))
    with pytest.raises(MidgetError, match="missing tensor 'down.quantizer.embed_sum'"):
        load_weights(fresh, tmp_path / "missing.safetensors")
    wider = MotionVQVAE(tiny_cfg(width=48))
    with pytest.raises(MidgetError, match=r"tensor 'up.encoder.conv_in.weight' has shape \(32, 45, 3\), "
                                          r"the model expects \(48, 45, 3\)"):
        load_weights(wider, path)


def test_reconstruction_loss_terms_known_answers():
    from midget.losses import reconstruction_loss

    target = torch.randn(2, 10, 3)
    t = torch.arange(10.0)[None, :, None]
    # a constant offset is a pure position error; a ramp adds a constant velocity error;
    # a parabola adds a constant acceleration error
    _, p = reconstruction_loss(target + 0.5, target, kind="l1")
    assert p["pos"].item() == pytest.approx(0.5) and p["vel"].item() == pytest.approx(0, abs=1e-6)
    _, p = reconstruction_loss(target + 0.1 * t, target, kind="l1")
    assert p["vel"].item() == pytest.approx(0.1, rel=1e-4) and p["acc"].item() == pytest.approx(0, abs=1e-5)
    total, p = reconstruction_loss(target + 0.1 * t * t, target, w_vel=2.0, w_acc=3.0, kind="l2")
    assert p["acc"].item() == pytest.approx(0.2 ** 2, rel=1e-4)
    assert total.item() == pytest.approx(p["pos"].item() + 2 * p["vel"].item() + 3 * p["acc"].item(), rel=1e-5)


def test_root_weight_adds_the_l1_of_the_root_velocity_slots_alone():
    """w_root: the loss grows by w_root times the L1 of the x/z velocity slots (features 45 and
    47), and an error only there is seen by that term at full size, by the 72-wide term at 2/72."""
    plain, rooted = seeded_model(), seeded_model(tiny_cfg(w_root=2.0))
    x = torch.randn(2, 64, 72, generator=torch.Generator().manual_seed(3))
    out = plain(x)
    out.recon = x.clone()
    out.recon[..., [45, 47]] += 0.3                                  # the travel wrong, all else right
    total0, p0 = plain.loss(out, x)
    total1, p1 = rooted.loss(out, x)
    assert "root" not in p0 and p1["root"].item() == pytest.approx(0.3, rel=1e-5)
    assert p0["pos"].item() == pytest.approx(0.3 * 2 / 72, rel=1e-4)
    assert (total1 - total0).item() == pytest.approx(2.0 * 0.3, rel=1e-4)
