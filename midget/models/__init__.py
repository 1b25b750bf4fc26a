"""The models: VQ-VAE (vqvae.py, quantizer.py, stream_decoder.py), music extractor (music.py),
cross-conditional GPT (gpt.py), the no-VQ-VAE ablation (pose_regressor.py)."""

from __future__ import annotations

import torch


def compile_fixed(fn):
    """torch.compile a fixed-shape streaming step into one graph (compiled on its first call;
    `Bundle.compile_step` refuses int8, whose layers do not compile)."""
    return torch.compile(fn, fullgraph=True, dynamic=False)
