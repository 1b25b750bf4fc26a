"""`midget bench gpt`: the cost of one live generation step, with and without the KV cache.

One step is what the live engine does for every new 8-frame chunk (133.3 ms of audio):
the frontend turns 8 hops of audio into 8 feature frames, the music extractor steps once,
the GPT steps once (greedy codes), and the VQ-VAE decoder turns the code pair into 8
frames of joints; with beat guidance (`guide` K > 1, the session's default, see
midget/beatguide.py) it decodes K candidate pairs per dancer in one batch and keeps the
best-scored one, which is what the decode column then costs. The same step is timed two
ways, interleaved in one run so both see the same machine load:

- cache: `CrossCondGPT.step` on the KV cache (constant cost per step);
- recompute: the GPT re-run over the whole window of the last `context` steps and the
  last position's logits kept, as Bailando's sampler does.

All models have random weights (latency does not depend on training); the window is
filled before timing starts, so the numbers are the steady state of a long session.

A step reads every weight of the extractor, the GPT (all but its embedding tables, of which
it reads three rows) and the two decoders once, and at batch 1 does little arithmetic per
weight, so on a CPU the larger presets are bound by memory bandwidth: the table prints the
bytes of weights one step streams and that figure divided by this machine's measured read
bandwidth (`read_bandwidth`), a floor no implementation at this precision gets under.

On CUDA (`device`) the models run on the GPU and every part is timed up to a
`torch.cuda.synchronize`; the frontend stays on the CPU as in the live app. With
`dancers` B > 1 one step serves B dancers of one song, as `DanceSession` does: the music
is analysed once and the GPT and decoder run batched.
"""

from __future__ import annotations

import collections
import os
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from midget.audio.features import MusicFrontend
from midget.beatguide import BEAT_INPUTS, REACH, BeatClock, chunk_beat_input, guided_decode, near_beats
from midget.bundle import Bundle
from midget.models.int8 import Int8Linear
from midget.config import CODE_FRAMES, ModelConfig, preset
from midget.device import describe, synchronize
from midget.models.gpt import CrossCondGPT, count_parameters
from midget.models.music import MusicExtractor
from midget.models.stream_decoder import StackedDecoder
from midget.models.vqvae import MotionVQVAE
from midget.options import BEAT_GUIDE

BUDGET_MS = 1000.0 * CODE_FRAMES / 60.0   # one code step of audio: 133.3 ms


@dataclass
class _Pipeline:
    """One session's state through the four parts; `gpt_step` is cached or recomputed."""
    frontend: object
    music_state: list
    vq_state: object
    up: torch.Tensor
    down: torch.Tensor
    recent: np.ndarray      # (B, 3, 24, 3) the newest decoded frames (beat guidance scores from them)
    clock: BeatClock        # the beat clock (a GPT with beat inputs reads it every step)
    chunks: int = 0         # steps taken


class StepBench:
    """The models of one preset and the two ways of taking a step."""

    def __init__(self, cfg: ModelConfig, seed: int = 0, device: str | torch.device = "cpu",
                 guide: int = BEAT_GUIDE, precision: str = "fp32", compiled: bool = False):
        torch.manual_seed(seed)
        self.guide, self.precision, self.compiled = guide, precision, compiled
        self.near = near_beats(np.arange(CODE_FRAMES), np.array([3.0]))   # a beat inside every chunk
        self.cfg, self.device = cfg, torch.device(device)
        self.in_dim = MusicFrontend(cfg.features).dim
        self.vq = MotionVQVAE(cfg.vqvae).eval().to(self.device)
        self.music = MusicExtractor(replace(cfg.music, in_dim=self.in_dim)).eval().to(self.device)
        self.gpt = CrossCondGPT(cfg.gpt).eval().to(self.device)
        self.gpt_params = count_parameters(self.gpt)
        bundle = Bundle(cfg, self.vq, self.music, self.gpt, stats={}).set_precision(precision)
        if compiled:                                 # compiled while the ring fills, before timing
            bundle.compile_step()
        self.gpt_dtype = next(self.gpt.parameters()).dtype
        self.rng = np.random.default_rng(seed)
        self.hop = cfg.features.hop

    def new_pipeline(self, dancers: int = 1) -> _Pipeline:
        g, dev = self.gpt, self.device
        return _Pipeline(
            frontend=MusicFrontend(self.cfg.features),
            music_state=self.music.init_state(1, device=dev),
            vq_state=self.vq.decoder_state(dancers),
            up=torch.full((dancers,), g.start_up, device=dev),
            down=torch.full((dancers,), g.start_down, device=dev),
            recent=np.zeros((dancers, 3, 24, 3), np.float32), clock=BeatClock(self.cfg.features))

    def audio_block(self) -> np.ndarray:
        """8 hops of noisy audio at the internal rate (content does not change the cost)."""
        return (0.1 * self.rng.standard_normal(CODE_FRAMES * self.hop)).astype(np.float32)

    def features(self, p: _Pipeline, audio: np.ndarray) -> torch.Tensor:
        frames = p.frontend.push(audio, self.cfg.features.sample_rate)   # (8, D)
        return torch.from_numpy(frames)[None].to(self.device)            # (1, 8, D)

    def step(self, p: _Pipeline, gpt_step, audio: np.ndarray) -> dict[str, float]:
        """One full step; returns the seconds spent in each part."""
        dev = self.device
        t0 = time.perf_counter()
        feats = self.features(p, audio)
        synchronize(dev)
        t1 = time.perf_counter()
        m = self.music.step(p.music_state, feats)                        # (1, music_dim)
        p.chunks += 1            # music token p.chunks - 1 conditions chunk p.chunks - lookahead
        if self.gpt.cfg.beat_dim:  # the session's beat inputs for that chunk
            index = p.chunks - self.gpt.lookahead
            p.clock.note(feats[0].cpu().numpy())
            beat = chunk_beat_input(p.clock, index, self.gpt.lookahead)
            m = torch.cat([m, torch.as_tensor(beat, device=dev)[None].to(m.dtype)], 1)  # (1, token_dim)
            p.clock.forget(index * CODE_FRAMES - REACH)
        m = m.expand(p.up.shape[0], -1).to(self.gpt_dtype)              # (B, music_dim): one song
        synchronize(dev)
        t2 = time.perf_counter()
        logits_up, logits_down = gpt_step(m, p.up, p.down)
        p.up, p.down = logits_up.argmax(-1), logits_down.argmax(-1)      # (B,) greedy, as the paper
        synchronize(dev)
        t3 = time.perf_counter()
        self.decode(p)
        synchronize(dev)
        t4 = time.perf_counter()
        return {"features": t1 - t0, "music": t2 - t1, "gpt": t3 - t2, "decode": t4 - t3,
                "total": t4 - t0}

    def decode(self, p: _Pipeline) -> None:
        """The step's decode: the code pair, or with guidance K candidates a dancer and the choice."""
        if self.guide <= 1:
            p.recent = self.vq.decode_step(p.vq_state, p.up, p.down)[0][:, -3:].float().cpu().numpy()
            return
        k = self.guide                        # the greedy pair k times: content does not change the cost
        p.vq_state, joints, _ = guided_decode(self.vq, p.vq_state, p.up[:, None].expand(-1, k),
                                              p.down[:, None].expand(-1, k), p.recent, self.near)
        p.recent = joints[:, -3:]

    def cached(self, dancers: int = 1):
        cache = self.gpt.init_cache(dancers)
        return lambda m, u, d: self.gpt.step(cache, m, u, d)

    def recompute(self):
        """Bailando's way: forward over the last `context` steps, keep the newest logits."""
        window = collections.deque(maxlen=self.gpt.cfg.context)

        def gpt_step(m, u, d):
            window.append((m, u, d))
            music = torch.stack([w[0] for w in window], dim=1)           # (1, n, M)
            up = torch.stack([w[1] for w in window], dim=1)              # (1, n)
            down = torch.stack([w[2] for w in window], dim=1)
            lu, ld = self.gpt(music, up, down)
            return lu[:, -1], ld[:, -1]

        return gpt_step, window


def _weight_bytes(module: torch.nn.Module, skip: tuple[str, ...] = ()) -> int:
    """Bytes of a module's weights, int8-quantized linear layers (Bundle int8) included."""
    total = sum(p.numel() * p.element_size() for n, p in module.named_parameters() if not n.startswith(skip))
    for m in module.modules():
        if isinstance(m, Int8Linear):
            w, bias = m.weight(), m.bias()
            total += w.numel() * w.element_size() + (0 if bias is None else bias.numel() * bias.element_size())
    return total


def streamed_bytes(b: StepBench) -> int:
    """Bytes of weights one step reads: extractor, GPT without its embedding tables, decoders."""
    if b.vq.stream_int8:                        # the live decode step's own int8 layers
        decoder = sum(_weight_bytes(lin) for L in StackedDecoder.of(b.vq).layers for lin in L.int8)
    else:
        decoder = sum(_weight_bytes(h.decoder) for h in b.vq.halves)
    return _weight_bytes(b.music) + _weight_bytes(b.gpt, skip=("tok_",)) + decoder


def read_bandwidth(mib: int = 512, repeats: int = 3) -> float:
    """This machine's memory read bandwidth in bytes/s: the best of `repeats` sums over a
    buffer much larger than any cache (one pass reads every byte once)."""
    x = torch.ones(mib * 2**20 // 4)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        x.sum()
        best = min(best, time.perf_counter() - t0)
    return x.numel() * 4 / best


def _pct(xs: list[float], q: float) -> float:
    return 1000.0 * float(np.percentile(np.asarray(xs), q))


def model_variant(name: str, pose: str = "joints", beat_input: bool = False) -> ModelConfig:
    """A preset with the decoder's pose output (`vqvae.pose`) and the GPT's beat inputs set."""
    cfg = preset(name)
    return replace(cfg, vqvae=replace(cfg.vqvae, pose=pose),
                   gpt=replace(cfg.gpt, beat_dim=BEAT_INPUTS if beat_input else 0))


def bench_preset(name: str, steps: int = 200, recompute_steps: int = 40,
                 device: str | torch.device = "cpu", dancers: int = 1, guide: int = BEAT_GUIDE,
                 precision: str = "fp32", compiled: bool = False, pose: str = "joints",
                 beat_input: bool = False) -> dict:
    """Time `steps` cached steps and `recompute_steps` recomputed ones, interleaved."""
    b = StepBench(model_variant(name, pose, beat_input), device=device, guide=guide, precision=precision,
                  compiled=compiled)
    W = b.gpt.cfg.context
    with torch.inference_mode():
        pc, pr = b.new_pipeline(dancers), b.new_pipeline(dancers)
        cached = b.cached(dancers)
        recompute, window = b.recompute()
        for _ in range(W + 5):                     # fill the ring: steady state from here on
            b.step(pc, cached, b.audio_block())
        m = torch.zeros(dancers, b.gpt.token_dim, device=b.device, dtype=b.gpt_dtype)
        for _ in range(W - 1):                     # a full window for the recompute path
            window.append((m, pc.up, pc.down))
        for _ in range(3):
            b.step(pr, recompute, b.audio_block())
        times_c, times_r = collections.defaultdict(list), collections.defaultdict(list)
        for i in range(max(steps, recompute_steps)):
            audio = b.audio_block()
            if i < steps:
                for k, v in b.step(pc, cached, audio).items():
                    times_c[k].append(v)
            if i < recompute_steps:
                for k, v in b.step(pr, recompute, audio).items():
                    times_r[k].append(v)
    row = {"preset": name, "gpt_params": b.gpt_params, "context": W,
           "steps": steps, "recompute_steps": recompute_steps, "dancers": dancers, "guide": guide,
           "precision": precision, "compiled": compiled, "pose": pose, "beat_input": beat_input,
           "device": describe(b.device), "weights_mb": streamed_bytes(b) / 1e6}
    for part in ("features", "music", "gpt", "decode"):
        row[f"{part}_p50"] = _pct(times_c[part], 50)
    for tag, times in (("cache", times_c), ("recompute", times_r)):
        row[f"{tag}_p50"], row[f"{tag}_p99"] = _pct(times["total"], 50), _pct(times["total"], 99)
        row[f"{tag}_gpt_p50"] = _pct(times["gpt"], 50)
    row["speedup"] = row["recompute_p50"] / row["cache_p50"]
    row["gpt_speedup"] = row["recompute_gpt_p50"] / row["cache_gpt_p50"]
    row["rtf_p50"], row["rtf_p99"] = row["cache_p50"] / BUDGET_MS, row["cache_p99"] / BUDGET_MS
    return row


def format_table(rows: list[dict], threads: int, load: tuple[float, float],
                 bandwidth: float | None = None) -> str:
    device = rows[0]["device"] if rows else "cpu"
    guide = rows[0]["guide"] if rows else 0
    decode = f"decode of {guide} beat-guided candidates a dancer" if guide > 1 else "decode"
    precision = rows[0]["precision"] if rows else "fp32"
    compiled = " (GPT, extractor and decoder steps compiled)" if rows and rows[0]["compiled"] else ""
    if rows and rows[0].get("pose") == "rotations":
        decode += " (rotations + forward kinematics)"
    beat = " + beat clock" if rows and rows[0].get("beat_input") else ""
    head = (f"one step = features for 8 frames + music extractor{beat} + GPT step + {decode}; GPT {precision}"
            + (" (extractor int8 too)" if precision == "int8" else "") + compiled + "; "
            f"budget {BUDGET_MS:.1f} ms; models on {device}, torch threads {threads} on "
            f"{os.cpu_count()} CPUs (1-min load {load[0]:.1f} before, {load[1]:.1f} after); times in ms")
    cols = ["preset", "GPT params", "dancers", "cache p50", "cache p99", "recompute p50", "recompute p99",
            "speedup", "RTF p50", "RTF p99", "| feat", "music", "gpt", "decode"]
    lines = [head, "  ".join(f"{c:>13}" for c in cols)]
    for r in rows:
        vals = [r["preset"], f"{r['gpt_params'] / 1e6:.2f}M", str(r["dancers"]), *(f"{r[k]:.2f}" for k in (
            "cache_p50", "cache_p99", "recompute_p50", "recompute_p99")),
            f"{r['speedup']:.1f}x", f"{r['rtf_p50']:.3f}", f"{r['rtf_p99']:.3f}",
            *(f"{r[f'{p}_p50']:.2f}" for p in ("features", "music", "gpt", "decode"))]
        lines.append("  ".join(f"{v:>13}" for v in vals))
    lines.append("speedup = recompute p50 / cache p50 (whole step); GPT alone: " + ", ".join(
        f"{r['preset']} x{r['dancers']} {r['gpt_speedup']:.1f}x" for r in rows))
    lines.append("RTF = step time / budget (below 1 keeps up with the music); part columns are "
                 "cache-path p50")
    if bandwidth:
        lines.append(f"weights one step reads, against this machine's read bandwidth "
                     f"({bandwidth / 1e9:.1f} GB/s): " + ", ".join(
                         f"{r['preset']} {r['weights_mb']:.1f} MB = {r['weights_mb'] * 1e6 / bandwidth * 1e3:.2f} ms"
                         for r in rows if r["dancers"] == min(x["dancers"] for x in rows)))
    for name in dict.fromkeys(r["preset"] for r in rows):
        ok = [r["dancers"] for r in rows if r["preset"] == name and r["cache_p99"] <= BUDGET_MS]
        lines.append(f"dancers in real time ({name}): " + (
            f"{max(ok)} (the largest measured batch whose p99 step fits the budget)" if ok else
            "none of the measured batches fits the budget at p99"))
    return "\n".join(lines)


def bench_gpt(presets=("tiny", "small", "paper"), steps: int = 200, recompute_steps: int = 40,
              threads: int = 2, file=None, device: str | torch.device = "cpu",
              dancers=(1,), guide: int = BEAT_GUIDE, precision: str = "fp32",
              compiled: bool = False, pose: str = "joints", beat_input: bool = False) -> list[dict]:
    """Time one live step for each preset and batch of dancers; prints a table and returns its rows.
    `pose` "rotations": a rigged decoder; `beat_input`: a GPT that reads the beat clock."""
    file = file or sys.stdout
    before, load0 = torch.get_num_threads(), os.getloadavg()[0]
    torch.set_num_threads(threads)
    try:
        rows = [bench_preset(name, steps, recompute_steps, device, n, guide, precision, compiled, pose, beat_input)
                for name in presets for n in dancers]
        bandwidth = read_bandwidth() if torch.device(device).type == "cpu" else None
    finally:
        torch.set_num_threads(before)
    for r in rows:
        r["read_bandwidth"] = bandwidth
    print(format_table(rows, threads, (load0, os.getloadavg()[0]), bandwidth), file=file)
    return rows
