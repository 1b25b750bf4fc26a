"""`midget train STAGE`: train the models. One subparser per stage (vqvae, then gpt).

Every stage shares --preset, --data, --out, --steps, --batch, --device, --resume and
--cache; multi-GPU or multi-process training is the same command under ``torchrun``.
"""

from __future__ import annotations

import argparse

from midget.config import PRESETS


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=list(PRESETS), default="small", help="model size (default: small)")
    p.add_argument("--data", required=True, metavar="SOURCE",
                   help="synthetic (built-in corpus, generated into the cache once; "
                        "synthetic:COUNTxSECONDS sets its size), aistpp:PATH, or an AIST++-layout DIR")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory (checkpoints, metrics, model)")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (default: the preset's)")
    p.add_argument("--batch", type=int, default=None,
                   help="windows per step, over all processes (default: the preset's)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in RUN_DIR")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="cache for the synthetic corpus (default: $MIDGET_CACHE or ~/.cache/midget)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(sub) -> None:
    p = sub.add_parser("train", help="train the models (vqvae, then gpt)",
                       description="Train one stage of the model. Multi-GPU: "
                       "torchrun --nproc_per_node N -m app.cli train STAGE ...")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)

    vq = stages.add_parser("vqvae", help="stage 1: the motion VQ-VAE (upper/lower codebooks)",
                           description="Train the motion VQ-VAE on 240-frame windows (the preset's window).")
    _common(vq)
    vq.add_argument("--no-augment", action="store_true", help="no mirror/rotation augmentation")
    vq.set_defaults(func=run_vqvae)


def _check(args) -> None:
    from midget.errors import MidgetError

    for name in ("steps", "batch"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise MidgetError(f"--{name} must be at least 1, got {value}")


def run_vqvae(args) -> int:
    from midget.train.vqvae import train_vqvae

    _check(args)
    result = train_vqvae(args.preset, args.data, args.out, steps=args.steps, batch=args.batch,
                         device=args.device, resume=args.resume, cache_dir=args.cache,
                         augment=not args.no_augment, seed=args.seed, progress=not args.no_progress)
    if "mpjpe_mm" in result:
        print(f"step {result['step']}: val MPJPE {result['mpjpe_mm']:.1f} mm "
              f"(world {result['mpjpe_world_mm']:.1f} mm); model {result['weights']}")
    return 0
