"""Pieces every training stage shares: runtime (device, AMP, DDP), data sources, RNG
state, checkpoints, the JSONL metrics log and the progress bar.

Runtime: ``--device auto|cpu|cuda``; launched by ``torchrun`` (WORLD_SIZE > 1) the process
joins a process group (NCCL on CUDA, gloo on CPU) and takes the GPU of its local rank.
AMP is bfloat16 autocast on CUDA and off on CPU.

Checkpoint directory (one per saved step, ``RUN_DIR/checkpoints/step_NNNNNNN``)::

    model.safetensors   the weights and buffers (never pickled)
    train_state.pt      optimiser state, step, RNG states of every rank (torch.save;
                        read back with torch.load(weights_only=True): nothing executes)
    config.json         the full ModelConfig and the run's settings

``RUN_DIR/checkpoints/latest`` names the newest one. A checkpoint is written to a
temporary directory and renamed, so an interrupted save never leaves a half checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file

from midget.bundle import load_state_strict
from midget.config import ModelConfig, load_config
from midget.data.mix import resolve_mix
from midget.device import resolve_device
from midget.errors import MidgetError


# ----------------------------------------------------------------------------- runtime

@dataclass
class Runtime:
    device: torch.device
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def autocast(self):
        """bfloat16 autocast on CUDA; nothing on CPU (bit-for-bit resumable)."""
        if self.device.type == "cuda":
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()


def setup_runtime(device: str = "cpu") -> Runtime:
    """The device (and process group, under torchrun) this process trains on."""
    device = resolve_device(device).type  # auto -> cuda or cpu; under torchrun LOCAL_RANK picks the GPU
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    if device == "cuda":
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        if local_world > 1:  # share the cores instead of oversubscribing them
            torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    return Runtime(dev, rank, world, local)


def teardown_runtime(rt: Runtime) -> None:
    if rt.distributed and dist.is_initialized():
        dist.destroy_process_group()


# ----------------------------------------------------------------------------- data sources

SYNTHETIC_DEFAULTS = {"tiny": (32, 8.0), "small": (240, 32.0), "paper": (600, 60.0)}


def default_cache_dir() -> Path:
    return Path(os.environ.get("MIDGET_CACHE", Path.home() / ".cache" / "midget"))


def resolve_data(spec: str, preset_name: str, cache_dir: Path | None = None, seed: int = 0,
                 rt: Runtime | None = None, progress: bool = True) -> Path:
    """`synthetic[:COUNTxSECONDS]`, `aistpp:PATH`, a directory or `mix:SPEC1=W1,SPEC2=W2`
    -> an AIST++-layout directory.

    The synthetic corpus is generated once into the cache directory (by rank 0 under
    DDP; the others wait) and reused afterwards. A mix (`midget.data.mix`) resolves each
    source and links them into one directory whose windows are sampled by the weights.
    """
    if spec.startswith("mix:"):
        return resolve_mix(spec, lambda s: resolve_data(s, preset_name, cache_dir, seed, rt, progress),
                           Path(cache_dir or default_cache_dir()), rt)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        count, seconds = SYNTHETIC_DEFAULTS.get(preset_name, SYNTHETIC_DEFAULTS["small"])
        if spec.startswith("synthetic:"):
            try:
                c, s = spec.split(":", 1)[1].lower().split("x")
                count, seconds = int(c), float(s)
            except ValueError:
                raise MidgetError(f"--data {spec}: expected synthetic:COUNTxSECONDS, e.g. synthetic:12x8") from None
        root = Path(cache_dir or default_cache_dir()) / f"synthetic-{count}x{seconds:g}s-seed{seed}"
        if rt is None or rt.is_main:
            if not (root / "splits" / "crossmodal_train.txt").is_file():
                try:  # optional: an installation may leave the generator out (the error says so)
                    from midget.data.synthetic import generate_corpus
                except ModuleNotFoundError as exc:
                    if exc.name != "midget.data.synthetic":
                        raise
                    raise MidgetError("--data synthetic: this installation has no synthetic corpus "
                                      "generator (midget.data.synthetic)") from None
                generate_corpus(root, count=count, seconds=seconds, seed=seed, progress=progress)
        if rt is not None:
            rt.barrier()
        return root
    path = Path(spec[len("aistpp:"):] if spec.startswith("aistpp:") else spec)
    if not path.is_dir():
        raise MidgetError(f"--data {spec}: no such directory")
    return path


# ----------------------------------------------------------------------------- RNG

def rng_state(generator: torch.Generator, rt: Runtime) -> dict:
    state = {"torch": torch.get_rng_state(), "data": generator.get_state()}
    if rt.device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(rt.device)
    return state


def set_rng_state(state: dict, generator: torch.Generator, rt: Runtime) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["data"])
    if "cuda" in state and rt.device.type == "cuda":
        torch.cuda.set_rng_state(state["cuda"], rt.device)


def gather_rng_states(state: dict, rt: Runtime) -> list[dict]:
    """Every rank's RNG state, on every rank (so rank 0 can save them all)."""
    if not rt.distributed:
        return [state]
    cpu = {k: v.cpu() for k, v in state.items()}
    out: list = [None] * rt.world_size
    dist.all_gather_object(out, cpu)
    return out


# ----------------------------------------------------------------------------- config checks

def first_difference(a, b, prefix: str = "") -> str | None:
    """Path of the first field where two (nested) config dicts differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            if key not in a or key not in b:
                return f"{prefix}{key}"
            diff = first_difference(a[key], b[key], f"{prefix}{key}.")
            if diff:
                return diff
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        a, b = list(a), list(b)
    return None if a == b else prefix.rstrip(".")


def _lookup(d: dict, path: str):
    for part in path.split("."):
        if not isinstance(d, dict) or part not in d:
            return "(missing)"
        d = d[part]
    return d


def check_same_config(saved: dict, current: dict, where: str) -> None:
    """MidgetError naming the first field where a checkpoint's config differs from the run's."""
    diff = first_difference(current, saved)  # in the run's (dataclass) field order
    if diff:
        raise MidgetError(f"{where}: checkpoint has {diff} = {_lookup(saved, diff)!r} but this run "
                          f"has {_lookup(current, diff)!r} (same --preset and settings are needed to resume)")


# ----------------------------------------------------------------------------- weights

def save_weights(model: torch.nn.Module, path: Path, metadata: dict | None = None) -> None:
    """State dict (parameters and buffers) -> safetensors, optional string metadata."""
    tensors = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(tensors, str(path), metadata=metadata)


def load_weights(model: torch.nn.Module, path: Path) -> None:
    """Strict safetensors load; a missing, unexpected or mis-shaped tensor is named."""
    path = Path(path)
    if not path.is_file():
        raise MidgetError(f"{path}: no such weights file")
    try:
        tensors = load_file(str(path))
    except Exception as exc:
        raise MidgetError(f"{path}: not a safetensors file ({type(exc).__name__})") from None
    load_state_strict(model, tensors, str(path))


# ----------------------------------------------------------------------------- checkpoints

def checkpoint_root(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def latest_checkpoint(run_dir: Path) -> Path | None:
    pointer = checkpoint_root(run_dir) / "latest"
    if not pointer.is_file():
        return None
    path = checkpoint_root(run_dir) / pointer.read_text().strip()
    return path if path.is_dir() else None


def save_checkpoint(run_dir: Path, step: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    config: dict, rng_states: list[dict], keep: int = 2) -> Path:
    """Write checkpoint `step` atomically, point `latest` at it, keep the newest `keep`."""
    root = checkpoint_root(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:07d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_weights(model, tmp / "model.safetensors")
    torch.save({"step": step, "optimizer": optimizer.state_dict(), "rng": rng_states}, tmp / "train_state.pt")
    (tmp / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True))
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    (root / "latest.tmp").write_text(name)
    (root / "latest.tmp").replace(root / "latest")
    for old in sorted(root.glob("step_*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def read_checkpoint_config(ckpt: Path) -> dict:
    path = Path(ckpt) / "config.json"
    if not path.is_file():
        raise MidgetError(f"{path}: checkpoint has no config.json")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise MidgetError(f"{path}: not valid JSON ({exc.msg})") from None


def load_checkpoint(ckpt: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                    device: torch.device) -> dict:
    """Load weights (strict) and, if given, the optimiser; returns the train state dict."""
    ckpt = Path(ckpt)
    load_weights(model, ckpt / "model.safetensors")
    path = ckpt / "train_state.pt"
    if not path.is_file():
        raise MidgetError(f"{path}: checkpoint has no training state")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise MidgetError(f"{path}: unreadable training state ({type(exc).__name__})") from None
    if optimizer is not None:
        optimizer.load_state_dict(state["optimizer"])
        for group in optimizer.state.values():  # optimiser tensors onto the model's device
            for k, v in group.items():
                if torch.is_tensor(v) and k != "step":
                    group[k] = v.to(device)
    return state


def check_run_start(out: Path, resume: bool, batch: int, rt: Runtime) -> Path | None:
    """The checkpoint to resume from (None for a fresh run), after the checks every stage
    makes: the batch splits over the processes, --resume has something to resume, and a
    fresh run does not overwrite one."""
    if batch % rt.world_size:
        raise MidgetError(f"--batch {batch}: not divisible by the {rt.world_size} processes")
    ckpt = latest_checkpoint(out)
    if resume and ckpt is None:
        raise MidgetError(f"--resume: no checkpoint in {checkpoint_root(out)}")
    if not resume and ckpt is not None:
        raise MidgetError(f"--out {out}: already holds checkpoints (add --resume to continue)")
    return ckpt


def resume_run(run, ckpt: Path, stage_train: str) -> None:
    """Continue `run` (a stage's Run: cfg, train_cfg, rt, model, optimizer, generator,
    settings, step) from checkpoint `ckpt`. The step budget (cfg.<stage_train>.steps) may
    grow; any other difference in config or settings fails naming the field."""
    saved = json.loads(json.dumps(read_checkpoint_config(ckpt)))
    if isinstance(saved.get("model"), dict):  # fields added since the checkpoint take their defaults
        model = load_config(ModelConfig, saved["model"], f"{Path(ckpt) / 'config.json'}: model")
        saved["model"] = json.loads(json.dumps(model.to_dict()))
    current = json.loads(json.dumps(config_dict(run.cfg, **run.settings)))
    saved["model"][stage_train]["steps"] = run.train_cfg.steps
    check_same_config(saved, current, str(Path(ckpt) / "config.json"))
    state = load_checkpoint(ckpt, run.model, run.optimizer, run.rt.device)
    run.step = int(state["step"])
    rngs = state["rng"]
    if len(rngs) != run.rt.world_size:
        raise MidgetError(f"{ckpt}: saved by {len(rngs)} processes, resumed with {run.rt.world_size}")
    set_rng_state(rngs[run.rt.rank], run.generator, run.rt)


def save_run(run) -> None:
    """Checkpoint a stage's Run at its current step (rank 0 writes; every rank's RNG kept)."""
    rng = gather_rng_states(rng_state(run.generator, run.rt), run.rt)
    if run.rt.is_main:
        save_checkpoint(run.out, run.step, run.model, run.optimizer, config_dict(run.cfg, **run.settings), rng)
    run.rt.barrier()


def config_dict(cfg: ModelConfig, **settings) -> dict:
    return {"model": cfg.to_dict(), **settings}


def loop_parts(run, desc: str, progress: bool, time_limit: float | None
               ) -> tuple[JsonlLogger, object, StepRate, Deadline]:
    """What a stage's loop starts with: its JSONL log (rank 0 writes), progress bar (`desc`),
    step rate and --time-limit deadline (both counted from now)."""
    tc, rt = run.train_cfg, run.rt
    logger = JsonlLogger(run.out / "metrics.jsonl", enabled=rt.is_main)
    bar = progress_bar(tc.steps, run.step, progress and rt.is_main, desc)
    return logger, bar, StepRate(run.step, tc.batch), Deadline(time_limit, rt)


def validate_and_checkpoint(run, last: bool, last_val: dict, validate, report, logger: JsonlLogger, bar,
                            rate: StepRate) -> dict:
    """The end of a training step, the same in both stages: at every ``val_every``-th step and
    the last, rank 0 validates (``validate()``, the stage's metrics), logs them as a "val" line
    and writes ``report(metrics)`` above the progress bar while the other ranks wait; at every
    ``ckpt_every``-th step and the last, the run is checkpointed (`save_run`). Neither counts
    toward the training rate. Returns the newest validation metrics (`last_val` if none now)."""
    tc, rt = run.train_cfg, run.rt
    if run.step % tc.val_every == 0 or last:
        if rt.is_main:
            last_val = validate()
            logger.log(step=run.step, split="val", **last_val)
            bar.write(report(last_val))
        rt.barrier()
        rate.pause(run.step)
    if run.step % tc.ckpt_every == 0 or last:
        save_run(run)
        rate.pause(run.step)
    return last_val


# ----------------------------------------------------------------------------- logging

class JsonlLogger:
    """One JSON object a line, appended (a resumed run continues the same file)."""

    def __init__(self, path: Path, enabled: bool = True):
        self.path, self.enabled = Path(path), enabled
        if enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def log(self, **record) -> None:
        if not self.enabled:
            return
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with self.path.open("a") as f:
            f.write(json.dumps({"time": round(time.time(), 3), **clean}) + "\n")


def maybe_compile(model: torch.nn.Module, enabled: bool) -> torch.nn.Module:
    """`torch.compile` the training step's model (``--compile``); the uncompiled module
    stays the one that is validated, checkpointed and exported (same parameters)."""
    if not enabled:
        return model
    try:
        return torch.compile(model)
    except RuntimeError as exc:  # e.g. an interpreter torch.compile does not support
        raise MidgetError(f"--compile: torch.compile is not available here ({exc})") from None


class StepRate:
    """Training speed for the log: ``steps_per_s`` since the loop started (validation and
    checkpoints included: the rate a run finishes at) and ``samples_per_s`` of the
    optimiser steps alone (windows over all processes, since the last log line, with
    validation and checkpoint time left out: the throughput of the training step)."""

    def __init__(self, step: int, batch: int):
        self.batch, self.s0, self.t0 = batch, step, time.perf_counter()
        self.s_mark, self.t_mark = step, self.t0

    def read(self, step: int) -> dict:
        now = time.perf_counter()
        out = {"steps_per_s": (step - self.s0) / max(now - self.t0, 1e-9),
               "samples_per_s": self.batch * (step - self.s_mark) / max(now - self.t_mark, 1e-9)}
        self.s_mark, self.t_mark = step, now
        return out

    def pause(self, step: int) -> None:
        """Time since the last read that was not training (validation, a checkpoint)."""
        self.s_mark, self.t_mark = step, time.perf_counter()


class Deadline:
    """``--time-limit MIN``: the wall-clock minutes a training loop may run from its start.
    The step at which they have passed becomes the run's last: it is validated, checkpointed
    and exported like a finished run's, and ``--resume`` (which may grow nothing but the
    step budget) continues from it. The decision is rank 0's clock, shared under DDP so
    every process stops at the same step."""

    def __init__(self, minutes: float | None, rt: Runtime):
        self.rt = rt
        self.end = None if minutes is None else time.monotonic() + 60.0 * minutes

    def passed(self) -> bool:
        if self.end is None:
            return False
        late = time.monotonic() >= self.end
        if self.rt.distributed:
            flag = torch.tensor([float(late)], device=self.rt.device)
            dist.broadcast(flag, 0)
            late = bool(flag.item())
        return late


def stop_message(step: int, steps: int) -> str:
    """What a run stopped by its --time-limit prints (empty for a finished one)."""
    if step >= steps:
        return ""
    return (f"time limit: stopped at step {step} of {steps} (checkpoint and model written; "
            "the same command with --resume continues)")


def progress_bar(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm  # slow to import; only the progress bar needs it

    return tqdm(total=total, initial=initial, disable=not enabled, desc=desc, unit="step",
                dynamic_ncols=True, smoothing=0.1)


def dataclass_replace(obj, **changes):
    """dataclasses.replace that ignores None values (unset CLI overrides)."""
    return dataclasses.replace(obj, **{k: v for k, v in changes.items() if v is not None})
