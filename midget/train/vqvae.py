"""Stage 1: train the motion VQ-VAE. build -> loop -> validate -> checkpoint.

`train_vqvae` is what ``midget train vqvae`` calls. A run directory holds::

    metrics.jsonl                 training lines (loss terms, codebook usage and
                                  perplexity, speed) and validation lines (MPJPE)
    checkpoints/step_NNNNNNN/     resumable checkpoints (see midget.train.loop)
    vqvae.safetensors, vqvae.json the trained model (weights with the normalisation
                                  statistics; the ModelConfig) for the next stages

Validation MPJPE (mm) on the val split, over non-overlapping windows: ``mpjpe_mm`` on
root-relative joints, ``mpjpe_world_mm`` on world joints with the decoded root
trajectory integrated from the window's true start.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel

from midget.bundle import build_vqvae
from midget.config import AblationConfig, ModelConfig, TrainConfig, load_config, preset
from midget.data import windows as W
from midget.errors import MidgetError
from midget.models.vqvae import MotionVQVAE
from midget.train import loop as L


@dataclass
class Run:
    """Everything `build` sets up for the loop."""
    cfg: ModelConfig
    train_cfg: TrainConfig
    rt: L.Runtime
    out: Path
    model: MotionVQVAE
    step_model: torch.nn.Module      # the DDP wrapper under torchrun, else the model
    optimizer: torch.optim.Optimizer
    train: W.MotionWindows
    val: W.MotionWindows
    generator: torch.Generator
    settings: dict
    step: int = 0


# ----------------------------------------------------------------------------- build

def build(preset_name: str, data: str, out, steps: int | None = None, batch: int | None = None,
          device: str = "cpu", resume: bool = False, cache_dir=None, augment: bool = True,
          seed: int | None = None, ablation: AblationConfig | None = None, compile_model: bool = False,
          pose: str | None = None, contact_weight: float | None = None,
          encoder_lookahead: bool | None = None, timing_weight: float | None = None,
          root_weight: float | None = None) -> Run:
    cfg = preset(preset_name)
    tc = L.dataclass_replace(cfg.vqvae_train, steps=steps, batch=batch, seed=seed)
    vc = L.dataclass_replace(cfg.vqvae, pose=pose, w_contact=contact_weight, encoder_lookahead=encoder_lookahead,
                             w_timing=timing_weight, w_root=root_weight)
    cfg = L.dataclass_replace(cfg, vqvae=vc, vqvae_train=tc, ablation=ablation)
    if not cfg.ablation.vqvae:
        raise MidgetError("ablation vqvae=False: there is no VQ-VAE to train (stage 2 runs without one)")
    rt = L.setup_runtime(device)
    out = Path(out)
    ckpt = L.check_run_start(out, resume, tc.batch, rt)

    root = L.resolve_data(data, preset_name, cache_dir, seed=tc.seed, rt=rt)
    train = W.load_split(root, "train", tc.window, tc.stride, rotations=vc.pose == "rotations")
    val = W.load_split(root, "val", tc.window, tc.window)
    settings = {"data": str(root), "augment": augment, "world_size": rt.world_size}

    torch.manual_seed(tc.seed)  # same initial weights on every rank
    model = build_vqvae(cfg)
    model.set_normalisation(train.stats(augmented=augment))
    train.to(rt.device)  # on a GPU the batches are cut there (no host work between steps)
    model.to(rt.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr, betas=tc.betas)
    generator = torch.Generator().manual_seed(tc.seed * 1000 + rt.rank)
    torch.manual_seed(tc.seed * 1000 + rt.rank + 1)
    run = Run(cfg, tc, rt, out, model, model, optimizer, train, val, generator, settings)
    if ckpt is not None:
        L.resume_run(run, ckpt, "vqvae_train")
    if rt.distributed:
        run.step_model = DistributedDataParallel(
            model, device_ids=[rt.local_rank] if rt.device.type == "cuda" else None,
            broadcast_buffers=False)  # the codebook keeps itself in sync (quantizer.py)
    run.step_model = L.maybe_compile(run.step_model, compile_model)
    return run




# ----------------------------------------------------------------------------- validate

@torch.no_grad()
def validate(model: MotionVQVAE, windows: W.MotionWindows, device: torch.device, batch: int = 32) -> dict:
    """MPJPE (mm) of reconstructions over every validation window, and codebook coverage."""
    was_training = model.training
    model.eval()
    err_rel = err_world = frames = 0.0
    used = [set() for _ in model.halves]
    for raw in windows.batches(batch):
        raw = raw.to(device)  # (B, W, 24, 3)
        gt = W.raw_to_joints(raw)  # (B, W, 24, 3), root integrated from 0
        x = model.normalisation.apply(W.raw_to_features(raw))
        cu, cd = model.encode(x)
        pred = model.features_to_joints(model.decode(cu, cd))
        err_world += (pred - gt).norm(dim=-1).mean(-1).sum().item()
        err_rel += (W.root_relative(pred) - W.root_relative(gt)).norm(dim=-1)[..., 1:].mean(-1).sum().item()
        frames += gt.shape[0] * gt.shape[1]
        for seen, codes in zip(used, (cu, cd)):
            seen.update(codes.unique().tolist())
    model.train(was_training)
    k = model.cfg.n_codes
    names = ("codes_used_up", "codes_used_down") if model.two_codebooks else ("codes_used",)
    return {"mpjpe_mm": 1000 * err_rel / frames, "mpjpe_world_mm": 1000 * err_world / frames,
            **{name: 100 * len(seen) / k for name, seen in zip(names, used)}}


# ----------------------------------------------------------------------------- loop

def train_step(run: Run) -> dict:
    """One optimiser step on one batch; returns the (rank-local) loss terms."""
    per_rank = run.train_cfg.batch // run.rt.world_size
    x, rot = run.train.sample_with_rotations(per_rank, run.generator, run.model.normalisation,
                                             run.settings["augment"])  # (B, W, 72), (B, W, 24, 3, 3) or None
    x = x.to(run.rt.device)
    with run.rt.autocast():
        out = run.step_model(x)
        loss, parts = run.model.loss(out, x, None if rot is None else rot.to(run.rt.device))
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    run.optimizer.step()
    return {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}




def export(run: Run) -> Path:
    """The trained model for later stages: vqvae.safetensors + vqvae.json."""
    path = run.out / "vqvae.safetensors"
    if run.rt.is_main:
        L.save_weights(run.model, path)
        (run.out / "vqvae.json").write_text(json.dumps(run.cfg.to_dict(), indent=2, sort_keys=True))
    run.rt.barrier()
    return path


def loop(run: Run, progress: bool = True, log_every: int = 10, time_limit: float | None = None) -> dict:
    tc, rt = run.train_cfg, run.rt
    logger, bar, rate, deadline = L.loop_parts(run, f"vqvae {run.cfg.preset}", progress, time_limit)
    last_val: dict = {}
    run.model.train()
    while run.step < tc.steps:
        terms = train_step(run)
        run.step += 1
        stats = [half.quantizer.stats() for half in run.model.halves]
        usage = sum(s["usage"] for s in stats) / len(stats)
        last = run.step == tc.steps or deadline.passed()
        bar.update(1)
        bar.set_postfix(loss=f"{terms['loss']:.4f}", usage=f"{usage:.0f}%", refresh=False)
        if run.step % log_every == 0 or last:
            names = ("up", "down") if len(stats) == 2 else ("body",)
            codebooks = {f"{kind}_{name}": s[kind] for kind in ("usage", "perplexity")
                         for name, s in zip(names, stats)}
            logger.log(step=run.step, split="train", **terms, **codebooks,
                       **rate.read(run.step), lr=run.optimizer.param_groups[0]["lr"])
        last_val = L.validate_and_checkpoint(
            run, last, last_val, lambda: validate(run.model, run.val, rt.device),
            lambda v: f"step {run.step}: val MPJPE {v['mpjpe_mm']:.1f} mm (world {v['mpjpe_world_mm']:.1f} mm), "
                      f"usage {usage:.0f}%",
            logger, bar, rate)
        if last:
            break
    bar.close()
    return last_val


def train_vqvae(preset_name: str, data: str, out, steps: int | None = None, batch: int | None = None,
                device: str = "cpu", resume: bool = False, cache_dir=None, augment: bool = True,
                seed: int | None = None, progress: bool = True,
                ablation: AblationConfig | None = None, compile_model: bool = False,
                pose: str | None = None, contact_weight: float | None = None,
                encoder_lookahead: bool | None = None, timing_weight: float | None = None,
                time_limit: float | None = None, root_weight: float | None = None) -> dict:
    """Train (or resume) a VQ-VAE run; returns the last validation metrics and paths.
    `time_limit` (minutes of the loop) makes the step it ends at the last (`L.Deadline`).
    `ablation` (default: all switches on) is stored in vqvae.json for stage 2; `pose` and
    `contact_weight` set the preset's ``vqvae.pose`` and ``vqvae.w_contact``, `encoder_lookahead`
    its ``vqvae.encoder_lookahead``, `timing_weight` its ``vqvae.w_timing``, `root_weight` its
    ``vqvae.w_root``."""
    run = build(preset_name, data, out, steps, batch, device, resume, cache_dir, augment, seed, ablation,
                compile_model, pose, contact_weight, encoder_lookahead, timing_weight, root_weight)
    try:
        metrics = loop(run, progress, time_limit=time_limit)
        weights = export(run)
    finally:
        L.teardown_runtime(run.rt)
    return {"step": run.step, "steps": run.train_cfg.steps, "weights": str(weights), **metrics, "model": run.model}


def load_vqvae(run_dir, device: str | torch.device = "cpu") -> MotionVQVAE:
    """The trained model of a run directory (vqvae.json + vqvae.safetensors), in eval mode."""
    run_dir = Path(run_dir)
    cfg_path = run_dir / "vqvae.json"
    if not cfg_path.is_file():
        raise MidgetError(f"{cfg_path}: no such file (is {run_dir} a finished VQ-VAE run?)")
    try:
        saved = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as exc:
        raise MidgetError(f"{cfg_path}: not valid JSON ({exc.msg})") from None
    cfg = load_config(ModelConfig, saved, str(cfg_path))
    model = build_vqvae(cfg)
    L.load_weights(model, run_dir / "vqvae.safetensors")
    return model.to(device).eval()
