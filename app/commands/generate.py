"""`midget generate SONG -o OUT`: a dance for a song file, offline (the streaming path)."""

from __future__ import annotations

from pathlib import Path

from midget.device import add_device_arg
from midget.errors import MidgetError


def add_beat_guide_arg(p) -> None:
    from midget.config import BEAT_GUIDE
    p.add_argument("--beat-guide", type=int, default=None, metavar="K",
                   help=f"draw K code pairs a step and keep the one whose motion slows down on the "
                        f"beats and moves between them (default: the model's own, {BEAT_GUIDE} unless "
                        f"its bundle says otherwise; 0 or 1: plain sampling; no effect at temperature 0)")
    p.add_argument("--no-foot-lock", dest="foot_lock", action="store_false",
                   help="show the decoder's raw motion: no pinning of planted feet (midget/footlock.py)")
    from midget.smoothing import SMOOTH
    p.add_argument("--smooth", type=float, default=SMOOTH, metavar="S",
                   help=f"causal smoothing of the shown motion, 0 to below 1: each frame keeps a share S "
                        f"of the last one (rotations on the skeleton; delays the motion by S/(1-S) "
                        f"frames; midget/smoothing.py; default {SMOOTH:g}; 0: off)")


def check_beat_guide(args) -> None:
    if args.beat_guide is not None and not 0 <= args.beat_guide <= 256:
        raise MidgetError(f"--beat-guide must be 0 to 256, got {args.beat_guide}")
    if not 0 <= args.smooth < 1:
        raise MidgetError(f"--smooth must be at least 0 and below 1, got {args.smooth:g}")


def add_generation_args(p) -> None:
    """Options shared by generate, render and live."""
    p.add_argument("--bundle", default="default", help="model: a shipped name or a bundle directory (default: default)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the first dancer (dancer k uses seed + k)")
    p.add_argument("--temperature", type=float, default=1.0, help="sampling temperature (0 = greedy)")
    p.add_argument("--top-k", type=int, default=None, help="sample only among the k most likely codes")
    p.add_argument("--dancers", type=int, default=1, help="number of dancers (one batched model call)")
    add_beat_guide_arg(p)
    p.add_argument("--style", default=None, metavar="NAME|auto",
                   help="dance style, for a model trained with --styles: one of its style names, or auto "
                        "(the default there): picked from the music's tempo and meter as it plays "
                        "(docs/style.md); a model without styles refuses a name")
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads for the model (default 1: a generation step is small, and the "
                        "other cores stay free for audio, drawing and encoding)")
    add_device_arg(p)
    p.add_argument("--precision", choices=("fp32", "bf16", "fp16", "int8"), default="fp32",
                   help="GPT arithmetic (default fp32; bf16 halves its memory traffic, fp16 needs "
                        "CUDA; int8, CPU only, gives the GPT and the music extractor int8 weights; "
                        "`midget bench precision` measures how often the codes change)")


def check_generation_args(args) -> None:
    """Validate the shared options, apply --threads and resolve --device (a torch.device after)."""
    if args.seed < 0:
        raise MidgetError(f"--seed must be 0 or more, got {args.seed}")
    if args.temperature < 0:
        raise MidgetError(f"--temperature must be 0 or more, got {args.temperature}")
    if args.top_k is not None and args.top_k < 1:
        raise MidgetError(f"--top-k must be at least 1, got {args.top_k}")
    check_beat_guide(args)
    if args.style is not None and not args.style.strip():
        raise MidgetError("--style: expected a style name or auto, got an empty string")
    if not 1 <= args.dancers <= 64:
        raise MidgetError(f"--dancers must be 1 to 64, got {args.dancers}")
    if args.threads < 1:
        raise MidgetError(f"--threads must be at least 1, got {args.threads}")
    import torch

    from midget.device import resolve_device
    torch.set_num_threads(args.threads)
    args.device = resolve_device(args.device)


def check_style_arg(args, bundle) -> None:
    """--style against the loaded bundle: a name it does not know is refused, with the names it knows."""
    from midget.style import check_style
    check_style(args.style, tuple(bundle.cfg.gpt.styles))


def register(sub) -> None:
    p = sub.add_parser("generate", help="generate a dance for a song file",
                       description="Generate a dance for a song (wav/flac/ogg/mp3) and write it as "
                       ".npz (joints, codes), .bvh (SMPL skeleton) or .pkl (AIST++ layout). With several "
                       "dancers, .bvh/.pkl outputs get one file per dancer (OUT_0.bvh, OUT_1.bvh, ...).")
    p.add_argument("song", help="audio file")
    p.add_argument("-o", "--output", required=True, help="OUT.npz, OUT.bvh or OUT.pkl")
    add_generation_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from midget.bundle import load_bundle
    from midget.export import save_motion
    from midget.generate import generate

    check_generation_args(args)
    out = Path(args.output)
    if out.suffix.lower() not in (".npz", ".bvh", ".pkl"):
        raise MidgetError(f"{out}: unknown motion format {out.suffix or '(none)'!r}; use .npz, .bvh or .pkl")
    if not out.parent.is_dir():
        raise MidgetError(f"{out.parent}: output directory does not exist")
    bundle = load_bundle(args.bundle, device=args.device, precision=args.precision)
    check_style_arg(args, bundle)
    motion = generate(bundle, args.song, seed=args.seed, temperature=args.temperature,
                      top_k=args.top_k, dancers=args.dancers, beat_guide=args.beat_guide,
                      foot_lock=args.foot_lock, style=args.style, smooth=args.smooth)
    if args.dancers == 1 or out.suffix.lower() == ".npz":
        paths = [save_motion(out, motion)]
    else:
        paths = [save_motion(out.with_name(f"{out.stem}_{k}{out.suffix}"), motion.dancer(k))
                 for k in range(args.dancers)]
    for p in paths:
        print(f"wrote {p}: {motion.frames} frames at 60 fps ({motion.seconds:.1f} s), bundle {bundle.name}")
    return 0
