from midget.options import GenerationOptions
"""The CUDA path, on a real GPU (skipped without one; scripts/gpu_check.sh runs these).

Each test compares the GPU against a known answer: the banded full forward (cache), the
offline session (streaming), the CPU (same weights), or a finite, falling loss (training).
"""

import numpy as np
import pytest
import torch

from tests.conftest import tiny_bundle

pytestmark = [pytest.mark.cuda,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")]


@pytest.fixture(autouse=True)
def exact_matmuls():
    """TF32 would change fp32 products at 1e-3; these tests compare fp32 with fp32."""
    old = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old


@pytest.fixture(scope="module")
def song():
    from midget.data.synthetic import render_song
    return render_song("house", 8.0, seed=0)


@pytest.mark.parametrize("name", ["small", "paper"])
def test_cached_steps_equal_the_banded_forward_on_gpu(name):
    from midget.config import preset
    from midget.models.gpt import CrossCondGPT

    cfg = preset(name).gpt
    torch.manual_seed(0)
    g = CrossCondGPT(cfg).eval().cuda()
    T, B = cfg.context + 7, 4                       # past the window: the ring has wrapped
    music = torch.randn(B, T, cfg.music_dim, device="cuda")
    up = torch.randint(0, cfg.n_codes_up, (B, T), device="cuda")
    down = torch.randint(0, cfg.n_codes_down, (B, T), device="cuda")
    with torch.inference_mode():
        full_up, full_down = g(music, up, down)     # (B, T, K), banded mask over `context` steps
        cache = g.init_cache(B)
        for t in range(T):
            lu, ld = g.step(cache, music[:, t], up[:, t], down[:, t])
            torch.testing.assert_close(lu, full_up[:, t], atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(ld, full_down[:, t], atol=1e-4, rtol=1e-4)


def test_compiled_step_equals_the_eager_step_on_gpu():
    from midget.config import preset
    from midget.models.gpt import CrossCondGPT

    cfg = preset("small").gpt
    torch.manual_seed(0)
    g = CrossCondGPT(cfg).eval().cuda()
    T, B = 2 * cfg.context + 3, 4
    music = torch.randn(B, T, cfg.music_dim, device="cuda")
    up = torch.randint(0, cfg.n_codes_up, (B, T), device="cuda")
    down = torch.randint(0, cfg.n_codes_down, (B, T), device="cuda")
    with torch.inference_mode():
        eager = g.init_cache(B)
        want = [g.step(eager, music[:, t], up[:, t], down[:, t]) for t in range(T)]
        g.compile_step()
        cache = g.init_cache(B)
        for t in range(T):
            lu, ld = g.step(cache, music[:, t], up[:, t], down[:, t])
            torch.testing.assert_close(lu, want[t][0], atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(ld, want[t][1], atol=1e-4, rtol=1e-4)


def test_streaming_equals_offline_on_gpu(song):
    from midget.generate import DanceSession, chunks_to_motion, generate

    audio, sr = song
    bundle = tiny_bundle().to("cuda")
    offline = generate(bundle, audio, sr, options=GenerationOptions(seed=1, dancers=3))
    s = DanceSession(bundle, GenerationOptions(seed=1, dancers=3))
    rng = np.random.default_rng(0)
    chunks, i = [], 0
    while i < len(audio):
        n = int(rng.integers(1, 5000))
        chunks += s.push(audio[i:i + n], sr)
        i += n
    chunks += s.flush()
    streamed = chunks_to_motion(chunks, frames=offline.joints.shape[1], dancers=3)
    np.testing.assert_array_equal(streamed.codes_up, offline.codes_up)
    np.testing.assert_array_equal(streamed.codes_down, offline.codes_down)
    np.testing.assert_allclose(streamed.joints, offline.joints, atol=1e-5)


def test_gpu_chooses_the_cpus_codes(song):
    from midget.precision import code_agreement

    audio, sr = song
    r = code_agreement(tiny_bundle(), tiny_bundle().to("cuda"), audio, sr)
    print(f"\nCPU vs CUDA fp32, same history: {r['agree_up']:.1%} / {r['agree_down']:.1%} of "
          f"{r['steps']} steps; free-running identical: {r['free_identical']}")
    assert r["agree_up"] >= 0.95 and r["agree_down"] >= 0.95


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_half_precision_runs_on_gpu(song, precision):
    from midget.generate import generate
    from midget.precision import code_agreement

    audio, sr = song
    low = tiny_bundle().to("cuda").set_precision(precision)
    m = generate(low, audio, sr, options=GenerationOptions(seed=0, dancers=2))
    assert np.isfinite(m.joints).all()
    r = code_agreement(tiny_bundle().to("cuda"), low, audio, sr)
    print(f"\n{precision} vs fp32 on CUDA, same history: {r['agree_up']:.1%} / {r['agree_down']:.1%}")
    assert r["agree_up"] > 0.5 and r["agree_down"] > 0.5


def test_batched_dancers_on_gpu_match_single_dancer_greedy():
    from midget.config import preset
    from midget.bench import StepBench

    def codes(dancers):
        b = StepBench(preset("small"), seed=0, device="cuda")
        p, step = b.new_pipeline(dancers), b.cached(dancers)
        out = []
        with torch.inference_mode():
            for _ in range(40):
                b.step(p, step, b.audio_block())
                out.append(torch.stack([p.up, p.down], -1).cpu().numpy())
        return np.stack(out, 1)

    one, many = codes(1), codes(64)
    agree = (many == one).all(-1).mean()
    assert agree >= 0.95, agree       # batched GEMMs may round differently; nearly all equal


@pytest.mark.parametrize("compile_model", [False, True])
def test_both_stages_train_on_gpu(tmp_path, compile_model):
    from midget.train.gpt import train_gpt
    from midget.train.vqvae import train_vqvae

    vq = train_vqvae("tiny", "synthetic:8x4", tmp_path / "vq", steps=60, device="cuda",
                     cache_dir=tmp_path / "cache", progress=False, compile_model=compile_model)
    assert np.isfinite(vq["mpjpe_mm"]) and vq["mpjpe_mm"] < 200
    r = train_gpt(tmp_path / "vq", "synthetic:8x4", tmp_path / "gpt", steps=40, device="cuda",
                  cache_dir=tmp_path / "cache", progress=False, compile_model=compile_model)
    assert np.isfinite(r["ce_up"]) and r["ce_up"] < np.log(preset_codes())


def preset_codes() -> int:
    from midget.config import preset
    return preset("tiny").vqvae.n_codes
