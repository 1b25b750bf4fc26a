"""`midget bench train`: training throughput of both stages, through the real training loops.

Each stage runs `steps` optimiser steps of a preset on a small synthetic corpus (built into
the cache once) in a temporary run directory, and its JSONL log gives `samples_per_s`
(training windows a second, validation and checkpoints left out; see
`midget.train.loop.StepRate`). The first log interval is dropped (warm-up: allocator,
cuDNN autotuning, `torch.compile`), the rest are summarised by their median.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from midget.config import preset
from midget.train.gpt import train_gpt
from midget.train.vqvae import train_vqvae

DATA = "synthetic:16x12"   # 12 s: longer than the paper and small presets' stage-2 window (488 frames)


def _rates(run_dir: Path) -> list[float]:
    lines = [json.loads(s) for s in (run_dir / "metrics.jsonl").read_text().splitlines() if s.strip()]
    return [r["samples_per_s"] for r in lines if r.get("split") == "train" and "samples_per_s" in r]


def training_throughput(preset_name: str, device: str = "cpu", steps: int = 40,
                        compile_model: bool = False, data: str = DATA, cache_dir=None,
                        batch: int | None = None) -> dict:
    """samples/s of stage 1 and stage 2 of `preset_name` on `device` (module docstring)."""
    cfg = preset(preset_name)
    out: dict = {"preset": preset_name, "device": str(device), "steps": steps, "compile": compile_model}
    with tempfile.TemporaryDirectory(prefix="midget-bench-train-") as tmp:
        vq_dir, gpt_dir = Path(tmp) / "vqvae", Path(tmp) / "gpt"
        for stage, run_dir, fn in (
                ("vqvae", vq_dir, lambda: train_vqvae(preset_name, data, vq_dir, steps=steps, batch=batch,
                                                      device=device, cache_dir=cache_dir, progress=False,
                                                      compile_model=compile_model)),
                ("gpt", gpt_dir, lambda: train_gpt(vq_dir, data, gpt_dir, steps=steps, batch=batch,
                                                   device=device, cache_dir=cache_dir, progress=False,
                                                   compile_model=compile_model))):
            t0 = time.perf_counter()
            fn()
            rates = _rates(run_dir)
            steady = rates[1:] or rates
            out[stage] = {"samples_per_s": statistics.median(steady) if steady else None,
                          "first_interval_samples_per_s": rates[0] if rates else None,
                          "wall_s": time.perf_counter() - t0, "log_intervals": len(rates),
                          "batch": batch or getattr(cfg, f"{stage}_train").batch,
                          "window": getattr(cfg, f"{stage}_train").window}
    return out
