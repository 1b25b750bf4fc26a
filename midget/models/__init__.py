"""The models: VQ-VAE (vqvae.py, quantizer.py, stream_decoder.py), music extractor (music.py),
cross-conditional GPT (gpt.py), the no-VQ-VAE ablation (pose_regressor.py)."""

from __future__ import annotations

import torch

from midget.errors import MidgetError


def compile_fixed(fn, module: torch.nn.Module, what: str):
    """torch.compile a fixed-shape streaming step of `module` into one graph (compiled on its
    first call). torch's int8 layers (dynamic quantization) do not compile: refused."""
    if any(type(m).__module__.startswith("torch.ao.nn.quantized") for m in module.modules()):
        raise MidgetError(f"compile: the {what} has int8 layers, which torch.compile does not take "
                          "(use fp32, bf16 or fp16)")
    return torch.compile(fn, fullgraph=True, dynamic=False)
