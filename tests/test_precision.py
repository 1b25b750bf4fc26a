"""GPT precision: fp32 is the reference bit for bit; bf16 and int8 run and their agreement is
measured; int8's decode step stays within its quantisation error of fp32's."""

import numpy as np
import pytest
import torch

from midget.bundle import load_bundle
from midget.data.synthetic import render_song
from midget.errors import MidgetError
from midget.generate import generate
from midget.precision import code_agreement
from midget.options import GenerationOptions
from tests.conftest import tiny_bundle


@pytest.fixture(scope="module")
def song():
    audio, sr = render_song("house", 6.0, seed=0)
    return audio, sr


def test_same_precision_agrees_everywhere(song):
    audio, sr = song
    r = code_agreement(tiny_bundle(), tiny_bundle(), audio, sr)
    assert r["steps"] >= 40                      # 6 s = 45 chunks, one seed
    assert r["agree_up"] == r["agree_down"] == 1.0
    assert r["free_identical"] and r["free_first_difference"] is None


def test_bf16_runs_and_reports_its_agreement(song):
    audio, sr = song
    ref, low = tiny_bundle(), tiny_bundle().set_precision("bf16")
    assert low.precision == "bf16" and next(low.gpt.parameters()).dtype == torch.bfloat16
    assert low.music.parameters().__next__().dtype == torch.float32   # only the GPT changes
    r = code_agreement(ref, low, audio, sr)
    assert 0.0 <= r["agree_up"] <= 1.0 and 0.0 <= r["agree_down"] <= 1.0
    # random weights give near-flat logits, the hardest case; most decisions still hold
    assert r["agree_up"] > 0.5 and r["agree_down"] > 0.5
    m = generate(low, audio, sr, options=GenerationOptions(temperature=0.0))
    assert np.isfinite(m.joints).all() and m.joints.dtype == np.float32


def test_int8_quantizes_gpt_extractor_and_the_live_decoder(song):
    from torch.ao.nn.quantized.dynamic import Linear as QLinear

    from midget.models.stream_decoder import StackedDecoder

    audio, sr = song
    ref, low = tiny_bundle(), tiny_bundle().set_precision("int8")
    assert low.precision == "int8" and low.set_precision("int8") is low
    for part in (low.gpt, low.music):
        assert not any(type(m) is torch.nn.Linear for m in part.modules())
        assert any(isinstance(m, QLinear) for m in part.modules())
    assert all(L.int8 for L in StackedDecoder.of(low.vqvae).layers)
    # the decode step of the shipped model (trained weights: poses that differ): the same
    # codes through its fp32 and int8 layers, within int8's error
    vq32, vq8 = load_bundle("default").vqvae, load_bundle("default", precision="int8").vqvae
    codes = torch.randint(0, vq32.cfg.n_codes, (2, 24), generator=torch.Generator().manual_seed(0))
    a, b = vq32.decoder_state(1), vq8.decoder_state(1)
    fa = torch.cat([vq32.decode_step(a, u[None], d[None])[0] for u, d in codes.T], 1)
    fb = torch.cat([vq8.decode_step(b, u[None], d[None])[0] for u, d in codes.T], 1)
    rel = lambda j: j - j[:, :, :1]
    err = (rel(fa) - rel(fb)).norm(dim=-1).mean()
    spread = (rel(fa) - rel(fa).mean(1, keepdim=True)).norm(dim=-1).mean()
    print(f"\nint8 decode: {1000 * err:.2f} mm from fp32 (the poses spread {1000 * spread:.1f} mm)")
    assert 0 < err < 0.05 * spread
    r = code_agreement(ref, low, audio, sr)
    print(f"int8 vs fp32, same history: {r['agree_up']:.1%} / {r['agree_down']:.1%}")
    assert r["agree_up"] > 0.5 and r["agree_down"] > 0.5
    m = generate(low, audio, sr)
    assert np.isfinite(m.joints).all()
    with pytest.raises(MidgetError, match="a bundle in int8 cannot become bf16"):
        low.set_precision("bf16")


def test_bad_precision_is_refused():
    with pytest.raises(MidgetError, match="expected fp32, bf16, fp16"):
        tiny_bundle().set_precision("int4")
    if not torch.cuda.is_available():
        with pytest.raises(MidgetError, match="fp16 needs a CUDA device"):
            tiny_bundle().set_precision("fp16")


def test_compile_and_int8_refuse_each_other():
    with pytest.raises(MidgetError, match="int8 layers do not compile"):
        tiny_bundle().set_precision("int8").compile_step()
    compiled = tiny_bundle().compile_step()          # compiles lazily: nothing built yet
    assert compiled.gpt.compiled and not tiny_bundle().gpt.compiled
    with pytest.raises(MidgetError, match="steps are compiled already"):
        compiled.set_precision("int8")
