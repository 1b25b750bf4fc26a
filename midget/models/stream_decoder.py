"""The VQ-VAE's decoders of every half as one streaming computation (the live step).

A live step turns one code pair into 8 frames. Half by half through `Decoder`, that is
about 17 small convolutions a half (the `small` preset), each several tensor operations
on a few frames, so on a CPU the step costs per operation, not per multiply. Here the
halves run side by side: layer i of both decoders is one batched matrix product
(`torch.baddbmm` over a leading half axis H) on time-major tensors (H, B, n, C), whose
rows are a convolution's taps concatenated along channels:

    taps[h, b, t] = [x[h, b, t] | x[h, b, t + d] | ... | x[h, b, t + (k-1) d]]   (k C values)
    y[h, b, t]    = taps[h, b, t] @ W[h] + bias[h]                              (C_out values)

with W[h] the layer's Conv1d weight (C_out, C, k) laid out as (k C, C_out). The halves'
decoders have the same layers (width, depth, dilations); only the last one's outputs
differ (45 and 27 values; 90 and 57 for a "rotations" model, `midget.models.vqvae`), so
its weights are zero-padded to the larger and the outputs cut back. With one codebook (whole body) H is 1.

`StackedDecoder.of(vq)` builds the weights from the model's decoders, and builds them
again when a decoder parameter has changed since (moved, loaded, trained). With
`vq.stream_int8` set (Bundle int8 precision, CPU) each layer of each half is instead an
int8-weight linear layer (torch's dynamic quantization, one scale per output channel), a
quarter of the bytes a step reads, at the cost of one call per half. With `vq.stream_compile`
set (`MotionVQVAE.compile_step`) the step is compiled by torch.compile (fixed shapes: one
graph per batch size; not with int8). A state
(`start`) holds, per convolution, the last inputs its left padding needs: zeros at the
start, exactly like the offline padding, so stepping code after code equals
`Decoder.forward` over the whole sequence within float rounding (tests/test_vqvae.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from midget.models import FixedStep
from midget.models.int8 import quantize_int8


@dataclass
class _Layer:
    weight: torch.Tensor   # (H, k C_in, C_out)
    bias: torch.Tensor     # (H, 1, C_out)
    kernel: int
    dilation: int
    pad: int               # d (k - 1): the inputs held from the previous step
    c_in: int
    int8: list | None = None   # per half, an int8 linear layer (k C_in -> C_out), when quantized


def _int8_linears(weight: torch.Tensor, bias: torch.Tensor) -> list:
    """(H, k C_in, C_out) weights, (H, 1, C_out) biases -> H int8 dynamic linear layers."""
    halves = torch.nn.ModuleList()
    for w, b in zip(weight, bias):
        lin = torch.nn.Linear(w.shape[0], w.shape[1])
        with torch.no_grad():
            lin.weight.copy_(w.T)
            lin.bias.copy_(b[0])
        halves.append(lin)
    quantize_int8(halves)
    return list(halves)


def _layers(decoder):
    """The decoder's convolutions in the order `Decoder.forward` applies them."""
    yield decoder.conv_in
    for stage in decoder.stages:
        for block in stage["res"].blocks:
            yield block.conv
            yield block.proj
        yield stage["up"]
    yield decoder.conv_out


def _params_key(decoders, int8: bool = False, compiled: bool = False) -> tuple:
    return (int8, compiled,
            *((p.data_ptr(), p._version, p.dtype, p.device) for d in decoders for p in d.parameters()))


class StackedDecoder:
    """Every half's streaming decoder in one; see the module docstring."""

    def __init__(self, decoders: list, int8: bool = False, compiled: bool = False):
        self.key = _params_key(decoders, int8, compiled)
        self.compiled = compiled
        self.outs = [d.conv_out.out_channels for d in decoders]   # 45, 27 (or 72)
        self.depth = len(decoders[0].stages[0]["res"].blocks)
        self.stages = len(decoders[0].stages)
        self.layers = []
        for convs in zip(*(_layers(d) for d in decoders)):
            c_out = max(c.out_channels for c in convs)
            k, dil = convs[0].kernel_size[0], convs[0].dilation[0]
            w = torch.stack([F.pad(c.weight.detach().permute(2, 1, 0).reshape(k * c.in_channels, -1),
                                   (0, c_out - c.out_channels)) for c in convs])     # (H, k C_in, C_out)
            b = torch.stack([F.pad(c.bias.detach(), (0, c_out - c.out_channels)) for c in convs])
            self.layers.append(_Layer(w.contiguous(), b[:, None].contiguous(), k, dil,
                                      dil * (k - 1), convs[0].in_channels,
                                      _int8_linears(w, b[:, None]) if int8 else None))
        if compiled:
            self.step = FixedStep(self.step)

    @classmethod
    def of(cls, vq) -> "StackedDecoder":
        """The stacked decoder of `vq` (cached on it while its decoders' weights stay the same)."""
        decoders = [h.decoder for h in vq.halves]
        cached = getattr(vq, "_stacked_decoder", None)
        if cached is None or cached.key != _params_key(decoders, vq.stream_int8, vq.stream_compile):
            cached = cls(decoders, vq.stream_int8, vq.stream_compile)
            vq._stacked_decoder = cached
        return cached

    def start(self, batch: int) -> list:
        """A fresh state for `batch` streams: each layer's held inputs, zeros."""
        return [None if L.pad == 0 else L.weight.new_zeros(len(self.outs), batch, L.pad, L.c_in)
                for L in self.layers]

    def _conv(self, held: list, i: int, x: torch.Tensor) -> torch.Tensor:
        L = self.layers[i]
        if L.pad:
            x = torch.cat([held[i], x], 2)                                # (H, B, pad + n, C)
            held[i] = x[:, :, x.shape[2] - L.pad:]
            if self.compiled:             # one graph: the held inputs keep start()'s layout
                held[i] = held[i].clone(memory_format=torch.contiguous_format)
        H, B, n = x.shape[0], x.shape[1], x.shape[2] - L.pad
        taps = x if L.kernel == 1 else torch.cat(
            [x[:, :, j * L.dilation: j * L.dilation + n] for j in range(L.kernel)], -1)  # (H, B, n, k C)
        if L.int8:
            return torch.stack([lin(taps[h].reshape(B * n, -1)) for h, lin in enumerate(L.int8)]).view(H, B, n, -1)
        return torch.baddbmm(L.bias, taps.reshape(H, B * n, -1), L.weight).view(H, B, n, -1)

    def step(self, held: list, q: torch.Tensor) -> list[torch.Tensor]:
        """Code vectors q (H, B, 1, D) -> each half's 8 new frames [(B, 8, 45), (B, 8, 27)]."""
        h, i = self._conv(held, 0, q), 1                                  # (H, B, 1, W)
        for _ in range(self.stages):
            for _ in range(self.depth):                                   # residual blocks
                r = self._conv(held, i, F.relu(h))
                h = h + self._conv(held, i + 1, F.relu(r))
                i += 2
            h = self._conv(held, i, h.repeat_interleave(2, dim=2))        # (H, B, 2 n, W)
            i += 1
        y = self._conv(held, i, h)                                        # (H, B, 8, max C_out)
        return [y[k, :, :, :c] for k, c in enumerate(self.outs)]
