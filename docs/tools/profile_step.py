"""Where one live step's time goes: each part's median and, inside it, torch's operators.

    .venv/bin/python docs/tools/profile_step.py [--preset paper] [--precision fp32|int8]
        [--threads 1|2] [--steps 60]

The step is `midget bench gpt`'s (midget/bench.py StepBench: features for 8 frames, the music
extractor, the KV-cached GPT step, the decode of the beat-guided draws), one dancer, random
weights. Prints the parts' medians in ms, then each part's six costliest operators (self CPU
time a step, from torch.profiler over 20 more steps). The README's "Where a `paper` step's time
goes" table comes from this script.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile, record_function

from midget.bench import StepBench, model_variant

PARTS = ("features", "music", "gpt", "decode")


def _marked(name: str, fn):
    def run(*args, **kwargs):
        with record_function("part:" + name):
            return fn(*args, **kwargs)
    return run


def _operators(prof, steps: int) -> dict[str, dict[str, float]]:
    """Self CPU ms a step of each operator under each part's marker."""
    cost: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))

    def walk(event, part):
        if event.name.startswith("part:"):
            part = event.name[5:]
        elif part:
            cost[part][event.name.replace("aten::", "")] += event.self_cpu_time_total / 1e3 / steps
        for child in event.cpu_children:
            walk(child, part)

    for event in prof.events():
        if event.cpu_parent is None:
            walk(event, None)
    return cost


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--precision", default="fp32", choices=("fp32", "int8"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bench = StepBench(model_variant(args.preset), precision=args.precision)
    pipe, step = bench.new_pipeline(1), bench.cached(1)
    for _ in range(20):                                   # the caches and the ring fill first
        bench.step(pipe, step, bench.audio_block())
    times = defaultdict(list)
    for _ in range(args.steps):
        for part, seconds in bench.step(pipe, step, bench.audio_block()).items():
            times[part].append(seconds * 1e3)
    print(f"{args.preset} {args.precision}, {args.threads} thread(s), one dancer: p50 "
          + ", ".join(f"{p} {np.median(times[p]):.2f}" for p in (*PARTS, "total"))
          + f" ms; whole step p99 {np.percentile(times['total'], 99):.2f} ms")

    bench.features = _marked("features", bench.features)
    bench.music.step = _marked("music", bench.music.step)
    bench.decode = _marked("decode", bench.decode)
    gpt_step = _marked("gpt", step)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(20):
            bench.step(pipe, gpt_step, bench.audio_block())
    cost = _operators(prof, 20)
    for part in PARTS:
        top = sorted(cost[part].items(), key=lambda kv: -kv[1])[:6]
        print(f"  {part}: " + ", ".join(f"{name} {ms:.2f}" for name, ms in top))


if __name__ == "__main__":
    main()
