"""int8 weights for a CPU step: torch's dynamic quantization of nn.Linear layers.

Each layer keeps int8 weights per output channel and quantizes its inputs per call, so a
step reads a quarter of the weight bytes (what bounds the larger presets on a CPU). Used by
`Bundle.set_precision("int8")` (the GPT and the music extractor) and by the VQ-VAE's
streaming decode step (models/stream_decoder.py).
"""

from __future__ import annotations

import warnings

import torch
from torch.ao.nn.quantized.dynamic import Linear as Int8Linear   # what quantize_int8 makes of nn.Linear
from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

__all__ = ["Int8Linear", "quantize_int8"]


def quantize_int8(*modules: torch.nn.Module) -> None:
    """Every nn.Linear of the modules, in place: int8 weights per output channel, inputs
    quantized per call."""
    with warnings.catch_warnings():      # torch.ao.quantization announces its move to torchao
        warnings.simplefilter("ignore")
        for m in modules:
            quantize_dynamic(m, {torch.nn.Linear: per_channel_dynamic_qconfig}, inplace=True)
