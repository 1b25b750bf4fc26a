"""`midget train STAGE`: train the models. One subparser per stage (vqvae, then gpt).

Every stage shares --preset, --data, --out, --steps, --batch, --device, --resume and
--cache; multi-GPU or multi-process training is the same command under ``torchrun``.
"""

from __future__ import annotations

import argparse

from midget.config import PRESETS
from midget.device import add_device_arg


def _common(p: argparse.ArgumentParser, preset: bool = True) -> None:
    if preset:
        p.add_argument("--preset", choices=list(PRESETS), default="small", help="model size (default: small)")
    p.add_argument("--data", required=True, metavar="SOURCE",
                   help="synthetic (built-in corpus, generated into the cache once; "
                        "synthetic:COUNTxSECONDS sets its size), aistpp:PATH, or an AIST++-layout DIR")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory (checkpoints, metrics, model)")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (default: the preset's)")
    p.add_argument("--batch", type=int, default=None,
                   help="windows per step, over all processes (default: the preset's)")
    add_device_arg(p)
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in RUN_DIR")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="cache for the synthetic corpus (default: $MIDGET_CACHE or ~/.cache/midget)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the training step (worth it on a GPU for long runs; the first "
                        "steps are slow while it compiles)")


def register(sub) -> None:
    p = sub.add_parser("train", help="train the models (vqvae, then gpt)",
                       description="Train one stage of the model. Multi-GPU: "
                       "torchrun --nproc_per_node N -m app.cli train STAGE ...")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)

    vq = stages.add_parser("vqvae", help="stage 1: the motion VQ-VAE (upper/lower codebooks)",
                           description="Train the motion VQ-VAE on 240-frame windows (the preset's window).")
    _common(vq)
    vq.add_argument("--no-augment", action="store_true", help="no mirror/rotation augmentation")
    _time_limit(vq)
    _stage1(vq)
    vq.set_defaults(func=run_vqvae)

    gpt = stages.add_parser("gpt", help="stage 2: music extractor + cross-conditional GPT (beat-align loss)",
                            description="Train the music extractor and the GPT over a frozen stage-1 VQ-VAE; "
                            "writes RUN_DIR/bundle, a complete model for generate, render and live. "
                            "The preset comes from the VQ-VAE run, and the motion is mirrored/rotated exactly when "
                            "stage 1 trained that way.")
    _common(gpt, preset=False)
    gpt.add_argument("--vqvae", required=True, metavar="RUN_DIR", help="a finished `train vqvae` run directory")
    gpt.add_argument("--init", default=None, metavar="BUNDLE",
                     help="fine-tune: start from this bundle's extractor and GPT (a name or a path; the same "
                     "model over the --vqvae run's VQ-VAE), e.g. on `midget data distill`'s corpus")
    _time_limit(gpt)
    _stage2(gpt)
    gpt.set_defaults(func=run_gpt)

    both = stages.add_parser("all", help="both stages: vqvae into OUT/vqvae, then gpt into OUT/gpt",
                             description="Train stage 1 then stage 2; the model ends up in OUT/gpt/bundle.")
    _common(both)
    both.add_argument("--vqvae-steps", type=int, default=None, help="stage-1 steps (default: the preset's)")
    both.add_argument("--no-augment", action="store_true", help="no mirror/rotation augmentation")
    _stage1(both)
    _stage2(both)
    both.set_defaults(func=run_all)


def _time_limit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                   help="stop after MIN minutes of training steps: the step it ends at is validated, "
                        "checkpointed and exported like a last one, and --resume continues (e.g. a run "
                        "sized to a lent machine)")


def _stage1(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pose", choices=("joints", "rotations"), default=None,
                   help="what the decoder emits: joints (free positions, the default) or rotations "
                        "(root + joint rotations on SMPL's skeleton, bones of constant length)")
    p.add_argument("--contact-weight", type=float, default=None, metavar="W",
                   help="weight of the foot-contact loss (speed of the feet the data plants; default 0)")
    p.add_argument("--timing-weight", type=float, default=None, metavar="W",
                   help="weight of the timing term: the decoded motion's pauses against the real "
                        "ones' (dance-beat probability, docs/beat-model.md; default 0)")
    p.add_argument("--root-weight", type=float, default=None, metavar="W",
                   help="weight of an L1 term on the root's x/z velocity alone: the dancer's travel "
                        "over the floor, which the codes otherwise leave out (docs/variety.md; default 0)")
    p.add_argument("--encoder-lookahead", action="store_true", default=None,
                   help="the encoder also sees the frames after each chunk (it only makes training "
                        "targets and seeds; the decoder stays causal, so live is unchanged)")


def _stage2(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lookahead", type=int, choices=(0, 1), default=0,
                   help="0: code t hears music up to chunk t-1 (live default); 1: its own chunk (the paper)")
    p.add_argument("--beat-weight", type=float, default=None,
                   help="weight of the beat-align loss (default: the preset's; 0 turns it off)")
    p.add_argument("--code-noise", type=float, default=None, metavar="P",
                   help="chance that a history code is replaced by a random one in training, so the "
                        "model has to take the beat from the music (default: the preset's)")
    p.add_argument("--self-feed", type=float, default=None, metavar="P",
                   help="chance that a history code is the model's own draw for that chunk (from a first, "
                        "gradient-free pass over the window), so it learns to go on from its own samples as "
                        "it must when it generates (default: the preset's, 0)")
    p.add_argument("--beat-input", action="store_true",
                   help="the GPT also reads the causal beat clock's prediction for each chunk (where "
                        "the beats fall in its 8 frames, and the beat phase): docs/beat-clock.md")
    p.add_argument("--beat-tracker", choices=("grid", "pll", "learned"), default=None,
                   help="the frontend's beat tracker for this model (default: the VQ-VAE run's, grid)")
    p.add_argument("--styles", action="store_true",
                   help="learn a style embedding per style of the corpus (each sequence's from the genre "
                        "code of its name), so generation takes --style NAME|auto: docs/style.md")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes that analyse the corpus's music before training, where its feature "
                        "cache lacks it (default 1)")


def _check(args) -> None:
    from midget.errors import MidgetError

    for name in ("steps", "batch", "vqvae_steps", "workers"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise MidgetError(f"--{name} must be at least 1, got {value}")
    if getattr(args, "beat_weight", None) is not None and args.beat_weight < 0:
        raise MidgetError(f"--beat-weight must be 0 or more, got {args.beat_weight}")
    if getattr(args, "contact_weight", None) is not None and args.contact_weight < 0:
        raise MidgetError(f"--contact-weight must be 0 or more, got {args.contact_weight}")
    for flag in ("timing_weight", "root_weight"):
        w = getattr(args, flag, None)
        if w is not None and not w >= 0:
            raise MidgetError(f"--{flag.replace('_', '-')} must be 0 or more, got {w}")
    if getattr(args, "time_limit", None) is not None and not args.time_limit > 0:
        raise MidgetError(f"--time-limit must be more than 0 minutes, got {args.time_limit:g}")
    for flag in ("code_noise", "self_feed"):
        p = getattr(args, flag, None)
        if p is not None and not 0 <= p < 1:
            raise MidgetError(f"--{flag.replace('_', '-')} must be in [0, 1), got {p}")


def run_vqvae(args) -> int:
    from midget.train.vqvae import train_vqvae

    _check(args)
    result = train_vqvae(args.preset, args.data, args.out, steps=args.steps, batch=args.batch,
                         device=args.device, resume=args.resume, cache_dir=args.cache,
                         augment=not args.no_augment, seed=args.seed, progress=not args.no_progress,
                         compile_model=args.compile, pose=args.pose, contact_weight=args.contact_weight,
                         encoder_lookahead=args.encoder_lookahead, timing_weight=args.timing_weight,
                         time_limit=args.time_limit, root_weight=args.root_weight)
    if "mpjpe_mm" in result:
        print(f"step {result['step']}: val MPJPE {result['mpjpe_mm']:.1f} mm "
              f"(world {result['mpjpe_world_mm']:.1f} mm); model {result['weights']}")
    _say_stopped(result)
    return 0


def run_gpt(args) -> int:
    from midget.train.gpt import train_gpt

    _check(args)
    r = train_gpt(args.vqvae, args.data, args.out, lookahead=args.lookahead, steps=args.steps,
                  batch=args.batch, device=args.device, resume=args.resume, cache_dir=args.cache,
                  seed=args.seed, beat_weight=args.beat_weight, code_noise=args.code_noise,
                  progress=not args.no_progress, compile_model=args.compile,
                  beat_input=args.beat_input, beat_tracker=args.beat_tracker, styles=args.styles,
                  init=args.init, time_limit=args.time_limit, workers=args.workers, self_feed=args.self_feed)
    ba = f", BA {r['ba']:.3f}" if "ba" in r else ""
    print(f"step {r['step']}: val CE {r.get('ce_up', float('nan')):.3f}/{r.get('ce_down', float('nan')):.3f}{ba}; "
          f"bundle {r['bundle']}")
    _say_stopped(r)
    return 0


def _say_stopped(result: dict) -> None:
    from midget.train.loop import stop_message

    message = stop_message(result["step"], result["steps"])
    if message:
        print(message)


def run_all(args) -> int:
    from pathlib import Path

    from midget.train.gpt import train_gpt
    from midget.train.vqvae import train_vqvae

    _check(args)
    out = Path(args.out)
    vq_dir = out / "vqvae"
    if not (args.resume and (vq_dir / "vqvae.json").is_file()):
        r = train_vqvae(args.preset, args.data, vq_dir, steps=args.vqvae_steps, batch=args.batch,
                        device=args.device, resume=args.resume and (vq_dir / "checkpoints").is_dir(),
                        cache_dir=args.cache, augment=not args.no_augment, seed=args.seed,
                        progress=not args.no_progress, compile_model=args.compile, pose=args.pose,
                        contact_weight=args.contact_weight, encoder_lookahead=args.encoder_lookahead,
                        timing_weight=args.timing_weight, root_weight=args.root_weight)
        print(f"stage 1: val MPJPE {r.get('mpjpe_mm', float('nan')):.1f} mm")
    gpt_dir = out / "gpt"
    r = train_gpt(vq_dir, args.data, gpt_dir, lookahead=args.lookahead, steps=args.steps, batch=args.batch,
                  device=args.device, resume=args.resume and (gpt_dir / "checkpoints").is_dir(),
                  cache_dir=args.cache, seed=args.seed, beat_weight=args.beat_weight,
                  code_noise=args.code_noise, progress=not args.no_progress, compile_model=args.compile,
                  beat_input=args.beat_input, beat_tracker=args.beat_tracker, styles=args.styles,
                  workers=args.workers, self_feed=args.self_feed)
    ba = f", BA {r['ba']:.3f}" if "ba" in r else ""
    print(f"stage 2: val CE {r.get('ce_up', float('nan')):.3f}/{r.get('ce_down', float('nan')):.3f}{ba}; "
          f"bundle {r['bundle']}")
    return 0
