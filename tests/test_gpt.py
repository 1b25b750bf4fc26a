"""The cross-conditional GPT: mask, window, rotary positions, KV cache == recompute, sizes."""

from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from midget.config import GPTConfig, preset
from midget.errors import MidgetError
from midget.models.gpt import CrossCondGPT, count_parameters


def make(**kw) -> CrossCondGPT:
    """A tiny GPT with weights large enough that attention is far from uniform."""
    torch.manual_seed(0)
    g = CrossCondGPT(replace(preset("tiny").gpt, **kw)).eval()
    with torch.no_grad():
        for p in g.parameters():
            if p.dim() >= 2:
                p.normal_(0.0, 1.5 / p.shape[-1] ** 0.5)
    return g


def inputs(g: CrossCondGPT, B: int, T: int, seed: int = 1):
    gen = torch.Generator().manual_seed(seed)
    music = torch.randn(B, T, g.cfg.music_dim, generator=gen)
    up = torch.randint(0, g.cfg.n_codes_up, (B, T), generator=gen)
    down = torch.randint(0, g.cfg.n_codes_down, (B, T), generator=gen)
    up[:, 0], down[:, 0] = g.start_up, g.start_down
    return music, up, down


def run_cache(g, music, up, down):
    cache = g.init_cache(music.shape[0])
    outs = [g.step(cache, music[:, t], up[:, t], down[:, t]) for t in range(music.shape[1])]
    return torch.stack([o[0] for o in outs], 1), torch.stack([o[1] for o in outs], 1), cache


def test_cached_steps_equal_the_full_forward_after_the_window_slid_many_times():
    g = make()
    W = g.cfg.context
    music, up, down = inputs(g, 2, 6 * W + 3)                 # the ring wraps 6 times
    with torch.no_grad():
        full_up, full_down = g(music, up, down)
    step_up, step_down = run_cache(g, music, up, down)[:2]
    assert full_up.abs().max() > 1.0                           # non-trivial logits
    torch.testing.assert_close(step_up, full_up, rtol=0, atol=1e-4)
    torch.testing.assert_close(step_down, full_down, rtol=0, atol=1e-4)


def test_a_session_millions_of_steps_in_rotates_as_exactly_as_step_zero():
    """Keys are stored rotated at their own step's phase: only step differences reach the
    scores, and phases come from the integer step in float64, so the count does not drift."""
    g = make()
    music, up, down = inputs(g, 2, 3 * g.cfg.context)
    with torch.no_grad():
        full_up, full_down = g(music, up, down)
    cache = g.init_cache(2)
    cache.start = 10_000_000                                    # about 15 days at 7.5 steps/s
    outs = [g.step(cache, music[:, t], up[:, t], down[:, t]) for t in range(music.shape[1])]
    torch.testing.assert_close(torch.stack([o[0] for o in outs], 1), full_up, rtol=0, atol=1e-4)
    torch.testing.assert_close(torch.stack([o[1] for o in outs], 1), full_down, rtol=0, atol=1e-4)


@pytest.mark.slow
def test_compiled_step_equals_the_eager_step_through_the_ring():
    g, h = make(), make()
    h.compile_step()
    W = g.cfg.context
    music, up, down = inputs(g, 2, 3 * W + 2)                 # filling, full, wrapped twice
    eager_up, eager_down, _ = run_cache(g, music, up, down)
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    with torch._dynamo.config.patch(error_on_recompile=True):  # one graph serves every step
        comp_up, comp_down, cache = run_cache(h, music, up, down)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == 1
    assert cache.n == 3 * W + 2
    torch.testing.assert_close(comp_up, eager_up, rtol=0, atol=1e-5)
    torch.testing.assert_close(comp_down, eager_down, rtol=0, atol=1e-5)


def test_cache_equals_recompute_over_the_window_until_it_slides():
    g = make()
    W = g.cfg.context
    music, up, down = inputs(g, 1, W)
    step_up, _, _ = run_cache(g, music, up, down)
    with torch.no_grad():
        for t in range(W):                                      # window = steps 0..t
            lu, _ = g(music[:, :t + 1], up[:, :t + 1], down[:, :t + 1])
            torch.testing.assert_close(step_up[:, t], lu[:, -1], rtol=0, atol=1e-4)


def test_one_layer_cache_equals_window_recompute_forever_deeper_ones_do_not():
    """With one layer the receptive field is the window, so the sliding cache equals a
    recompute over the last W steps; with two, older window tokens had seen further back."""
    for layers, same in ((1, True), (2, False)):
        g = make(n_layer_base=layers, n_layer_head=0)
        W = g.cfg.context
        music, up, down = inputs(g, 1, 3 * W)
        step_up, _, _ = run_cache(g, music, up, down)
        t = 3 * W - 1
        with torch.no_grad():
            lu, _ = g(music[:, t - W + 1:], up[:, t - W + 1:], down[:, t - W + 1:])
        diff = (step_up[:, t] - lu[:, -1]).abs().max().item()
        assert (diff < 1e-4) == same, (layers, diff)


def test_mask_is_block_causal_and_cross_conditional():
    g = make()
    music, up, down = inputs(g, 1, 6)
    with torch.no_grad():
        base_up, base_down = g(music, up, down)
        s = 3
        for which in ("music", "up", "down"):
            m2, u2, d2 = music.clone(), up.clone(), down.clone()
            if which == "music":
                m2[:, s] += 1.0
            elif which == "up":
                u2[:, s] = (u2[:, s] + 1) % g.cfg.n_codes_up
            else:
                d2[:, s] = (d2[:, s] + 1) % g.cfg.n_codes_down
            lu, ld = g(m2, u2, d2)
            assert torch.equal(lu[:, :s], base_up[:, :s]) and torch.equal(ld[:, :s], base_down[:, :s])
            # step s's logits of both heads see all three streams of step s
            assert (lu[:, s] - base_up[:, s]).abs().max() > 1e-3, which
            assert (ld[:, s] - base_down[:, s]).abs().max() > 1e-3, which


def test_receptive_field_is_layers_times_window_minus_one():
    g = make()                                                  # tiny: 2 layers, W = 8
    L, W = g.cfg.n_layer_base + g.cfg.n_layer_head, g.cfg.context
    T = L * (W - 1) + 4
    t = T - 1
    music, up, down = inputs(g, 1, T)
    with torch.no_grad():
        base = g(music, up, down)[0][:, t]
        for s, changes in ((t - L * (W - 1), True), (t - L * (W - 1) - 1, False)):
            m2 = music.clone()
            m2[:, s] += 1.0
            diff = (g(m2, up, down)[0][:, t] - base).abs().max().item()
            assert (diff > 1e-4) == changes, (s, diff)
            if not changes:
                assert diff == 0.0


@pytest.mark.parametrize("lookahead", [0, 1])
def test_teacher_forcing_alignment(lookahead):
    g = make(lookahead_codes=lookahead)
    N = 6
    music = torch.arange(N, dtype=torch.float32)[None, :, None].expand(1, N, g.cfg.music_dim)
    up = torch.arange(N)[None] + 10
    down = torch.arange(N)[None] + 20
    m_in, u_in, d_in, u_tgt, d_tgt = g.teacher_forcing(music, up, down)
    # target chunk j = 1..N-1: music of chunk j - 1 + lookahead, codes of chunk j - 1
    assert m_in[0, :, 0].tolist() == [j - 1 + lookahead for j in range(1, N)]
    assert u_in.tolist() == [[10 + j - 1 for j in range(1, N)]] and u_tgt.tolist() == [[11, 12, 13, 14, 15]]
    assert d_in.tolist() == [[20 + j - 1 for j in range(1, N)]] and d_tgt.tolist() == [[21, 22, 23, 24, 25]]
    _, u_in, d_in, _, _ = g.teacher_forcing(music, up, down, start=True)
    assert u_in[0, 0] == g.start_up and d_in[0, 0] == g.start_down and u_in[0, 1] == 11


def test_cache_buffers_are_preallocated_and_never_grow():
    g = make()
    W = g.cfg.context
    cache = g.init_cache(2)
    ptrs = [t.data_ptr() for t in cache.k + cache.v]
    music, up, down = inputs(g, 2, 4 * W)
    for t in range(4 * W):
        g.step(cache, music[:, t], up[:, t], down[:, t])
    assert cache.n == 4 * W
    assert [t.data_ptr() for t in cache.k + cache.v] == ptrs
    assert all(t.shape == (2, g.cfg.n_head, 3 * W, g.head_dim) for t in cache.k + cache.v)


def _train_music_to_codes(lookahead: int, steps: int = 100):
    """Teacher-force codes that are a function of their own chunk's music token."""
    torch.manual_seed(0)
    g = CrossCondGPT(replace(preset("tiny").gpt, lookahead_codes=lookahead))
    K, M = g.cfg.n_codes_up, g.cfg.music_dim
    table = torch.randn(K, M)

    def batch(n):
        codes = torch.randint(0, K, (n, 9))                     # i.i.d. codes, music = table[code]
        return g.teacher_forcing(table[codes], codes, (codes + 1) % K)

    opt = torch.optim.Adam(g.parameters(), lr=3e-3)
    for _ in range(steps):
        m_in, u_in, d_in, u_tgt, d_tgt = batch(16)
        lu, ld = g(m_in, u_in, d_in)
        loss = F.cross_entropy(lu.flatten(0, 1), u_tgt.flatten()) + \
            F.cross_entropy(ld.flatten(0, 1), d_tgt.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
    g.eval()
    m_in, u_in, d_in, u_tgt, d_tgt = batch(32)
    with torch.no_grad():
        lu, ld = g(m_in, u_in, d_in)
    return (lu.argmax(-1) == u_tgt).float().mean(), (ld.argmax(-1) == d_tgt).float().mean()


def test_tiny_learns_from_its_chunks_music_only_with_lookahead_one():
    """lookahead 1: chunk t's music is an input, so its codes are learnt in seconds;
    lookahead 0: that music is not visible at step t and i.i.d. codes stay at chance."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)                                    # tiny ops: threads only add waits
    try:
        acc_up, acc_down = _train_music_to_codes(1)
        assert acc_up > 0.9 and acc_down > 0.9
        acc_up, acc_down = _train_music_to_codes(0)
        assert acc_up < 0.2 and acc_down < 0.2                  # chance is 1/32
    finally:
        torch.set_num_threads(threads)


def test_paper_size():
    cfg = preset("paper").gpt
    assert (cfg.n_layer_base, cfg.n_layer_head, cfg.n_head, cfg.n_embd, cfg.context) == (6, 6, 12, 768, 30)
    with torch.device("meta"):
        g = CrossCondGPT(cfg)
    assert 84e6 < count_parameters(g) < 89e6


def test_bad_config_and_inputs_are_one_line_errors():
    with pytest.raises(MidgetError, match="lookahead_codes"):
        CrossCondGPT(GPTConfig(lookahead_codes=2))
    with pytest.raises(MidgetError, match="heads"):
        CrossCondGPT(GPTConfig(n_embd=100, n_head=12))
    g = make()
    music, up, down = inputs(g, 1, 4)
    with pytest.raises(MidgetError, match="music must be"):
        g(music[..., :-1], up, down)
    bad = up.clone()
    bad[0, 1] = g.start_up + 1
    with pytest.raises(MidgetError, match="upper codes"):
        g(music, bad, down)


def test_bench_prints_the_weights_a_step_streams_and_their_memory_floor(capsys):
    from midget.bench import bench_gpt
    [row] = bench_gpt(presets=("tiny",), steps=4, recompute_steps=2, threads=1)
    cfg = preset("tiny")
    C, K = cfg.gpt.n_embd, cfg.vqvae.n_codes
    gpt = CrossCondGPT(replace(cfg.gpt, n_codes_up=K, n_codes_down=K))
    from midget.audio.features import MusicFrontend
    from midget.models.music import MusicExtractor
    from midget.models.vqvae import MotionVQVAE
    music = MusicExtractor(replace(cfg.music, in_dim=MusicFrontend(cfg.features).dim))
    vq = MotionVQVAE(cfg.vqvae)
    decoders = count_parameters(vq.up.decoder) + count_parameters(vq.down.decoder)
    # every fp32 weight once, but of the two embedding tables (K codes + START, C wide) only rows
    expected = 4 * (count_parameters(music) + count_parameters(gpt) - 2 * (K + 1) * C + decoders)
    assert row["weights_mb"] * 1e6 == pytest.approx(expected)
    assert row["read_bandwidth"] > 1e8
    out = capsys.readouterr().out
    floor = expected / row["read_bandwidth"] * 1e3
    assert f"tiny {expected / 1e6:.1f} MB = {floor:.2f} ms" in out
    # int8: one byte a weight, but the biases, LayerNorms, codebooks and 3 embedding rows stay fp32
    [q] = bench_gpt(presets=("tiny",), steps=4, recompute_steps=2, threads=1, precision="int8")
    assert q["gpt_params"] == row["gpt_params"] and "GPT int8" in capsys.readouterr().out
    assert 0.25 * row["weights_mb"] < q["weights_mb"] < 0.35 * row["weights_mb"]


@pytest.mark.parametrize("threads", [1, 2])
def test_a_steps_large_linear_goes_another_way_to_the_same_product(threads):
    from midget.models.gpt import STEP_MIN_WEIGHTS, STEP_ROWS, step_linear

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        layer = nn.Linear(768, 768)                        # 589,824 weights: over STEP_MIN_WEIGHTS
        assert layer.weight.numel() >= STEP_MIN_WEIGHTS
        x = torch.randn(1, STEP_ROWS, 768)                 # one dancer's step: 3 tokens
        with torch.no_grad():
            torch.testing.assert_close(step_linear(layer, x), layer(x), rtol=0, atol=1e-5)
            layer.weight.mul_(2.0)                         # the copy follows a weight changed in place
            torch.testing.assert_close(step_linear(layer, x), layer(x), rtol=0, atol=2e-5)
            two = torch.randn(2, STEP_ROWS, 768)           # two dancers: nn.Linear's own path, bit for bit
            assert torch.equal(step_linear(layer, two), layer(two))
            small = nn.Linear(192, 768)                    # a small GPT's weights: its own path too
            assert torch.equal(step_linear(small, x[..., :192]), small(x[..., :192]))
    finally:
        torch.set_num_threads(before)
