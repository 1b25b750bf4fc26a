"""The learned music extractor: shapes, causality, streaming == offline, real convolutions."""

from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from midget.config import MusicConfig, preset
from midget.errors import MidgetError
from midget.models.music import Conv, MusicExtractor

D = 12


def make(causal=True, **kw) -> MusicExtractor:
    torch.manual_seed(0)
    cfg = replace(preset("tiny").music, in_dim=D, causal=causal, **kw)
    return MusicExtractor(cfg).eval()


def test_shapes_and_code_rate():
    m = make()
    out = m(torch.randn(3, 64, D))
    assert out.shape == (3, 8, m.cfg.width)   # 64 frames at 60 fps -> 8 code steps
    assert m.out_dim == preset("tiny").gpt.music_dim


@pytest.mark.parametrize("t", [0, 3, 6])
def test_causal_output_depends_on_its_chunk_and_the_past_only(t):
    m = make()
    x = torch.randn(2, 64, D)
    base = m(x)
    later = x.clone()
    later[:, 8 * (t + 1):] += torch.randn_like(later[:, 8 * (t + 1):])
    assert torch.equal(m(later)[:, :t + 1], base[:, :t + 1])     # future frames: no effect
    last = x.clone()
    last[:, 8 * t + 7] += 1.0                                    # the chunk's own last frame
    assert (m(last)[:, t] - base[:, t]).abs().max() > 1e-4


def test_streaming_steps_equal_offline_forward():
    m = make(width=24, depth=2)
    x = torch.randn(2, 8 * 20, D)
    offline = m(x)
    state = m.init_state(2)
    steps = torch.stack([m.step(state, x[:, 8 * i:8 * i + 8]) for i in range(20)], dim=1)
    torch.testing.assert_close(steps, offline, rtol=0, atol=1e-5)


@pytest.mark.parametrize("kernel,stride,dilation", [(3, 1, 1), (3, 2, 1), (3, 1, 3), (4, 2, 1), (3, 1, 9)])
def test_conv_is_the_left_padded_torch_convolution(kernel, stride, dilation):
    torch.manual_seed(1)
    conv = Conv(5, 7, kernel, stride, dilation, causal=True)
    x = torch.randn(2, 16, 5)
    weight = conv.lin.weight.view(7, kernel, 5).permute(0, 2, 1)  # (cout, cin, k)
    padded = F.pad(x.transpose(1, 2), (conv.left, 0))
    ref = F.conv1d(padded, weight, conv.lin.bias, stride=stride, dilation=dilation)
    y, held = conv(x)
    torch.testing.assert_close(y, ref.transpose(1, 2), rtol=0, atol=1e-5)
    assert y.shape[1] == 16 // stride
    history = torch.cat([torch.zeros(2, conv.left, 5), x], dim=1)  # zero padding, then x
    assert torch.equal(held, history[:, 16:])


def test_centred_extractor_looks_ahead_and_refuses_to_stream():
    m = make(causal=False)
    x = torch.randn(1, 64, D)
    base = m(x)
    nxt = x.clone()
    nxt[:, 8 * 3 + 8] += 1.0                                     # first frame of chunk 4
    assert (m(nxt)[:, 3] - base[:, 3]).abs().max() > 1e-5
    with pytest.raises(MidgetError, match="causal"):
        m.init_state(1)


def test_bad_inputs_are_one_line_errors():
    with pytest.raises(MidgetError, match="in_dim"):
        MusicExtractor(MusicConfig())
    with pytest.raises(MidgetError, match="stages"):
        MusicExtractor(MusicConfig(in_dim=4, stages=2))
    m = make()
    with pytest.raises(MidgetError, match=f"expected \\(batch, frames, {D}\\)"):
        m(torch.randn(1, 16, D + 1))
    with pytest.raises(MidgetError, match="multiple of 8"):
        m(torch.randn(1, 20, D))
    with pytest.raises(MidgetError, match="a step takes 8"):
        m.step(m.init_state(1), torch.randn(1, 16, D))
