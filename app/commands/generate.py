"""`midget generate SONG -o OUT`: a dance for a song file, offline (the streaming path)."""

from __future__ import annotations

from pathlib import Path

from midget.device import add_device_arg
from midget.errors import MidgetError


DANCE_FIELDS = ("seed", "temperature", "top_k", "dancers", "beat_guide", "foot_lock", "smooth", "style",
                "precision")   # the GenerationOptions a command may take as flags, in --help's order


def add_dance_args(p, fields=DANCE_FIELDS) -> None:
    """The dance's settings (midget.options.GenerationOptions) as flags, those of `fields`:
    --seed, --temperature, --top-k, --dancers, --beat-guide, --no-foot-lock, --smooth, --style,
    --precision; `dance_options(args)` makes them one GenerationOptions."""
    from midget.options import BEAT_GUIDE, MAX_BEAT_GUIDE, MAX_DANCERS, PRECISIONS, SMOOTH

    flags = {
        "seed": lambda: p.add_argument(
            "--seed", type=int, default=0, help="random seed of the first dancer (dancer k uses seed + k)"),
        "temperature": lambda: p.add_argument(
            "--temperature", type=float, default=1.0, help="sampling temperature (0 = greedy)"),
        "top_k": lambda: p.add_argument(
            "--top-k", type=int, default=None, help="sample only among the k most likely codes"),
        "dancers": lambda: p.add_argument(
            "--dancers", type=int, default=1,
            help=f"number of dancers, 1 to {MAX_DANCERS} (one batched model call)"),
        "beat_guide": lambda: p.add_argument(
            "--beat-guide", type=int, default=None, metavar="K",
            help=f"draw K code pairs a step and keep the one whose motion slows down on the beats and "
                 f"moves between them, K up to {MAX_BEAT_GUIDE} (default: the model's own, {BEAT_GUIDE} "
                 f"unless its bundle says otherwise; 0 or 1: plain sampling; no effect at temperature 0)"),
        "foot_lock": lambda: p.add_argument(
            "--no-foot-lock", dest="foot_lock", action="store_false",
            help="show the decoder's raw motion: no pinning of planted feet (midget/footlock.py)"),
        "smooth": lambda: p.add_argument(
            "--smooth", type=float, default=SMOOTH, metavar="S",
            help=f"causal smoothing of the shown motion, 0 to below 1: each frame keeps a share S of "
                 f"the last one (rotations on the skeleton; delays the motion by S/(1-S) frames; "
                 f"midget/smoothing.py; default {SMOOTH:g}; 0: off)"),
        "style": lambda: p.add_argument(
            "--style", default=None, metavar="NAME|auto",
            help="dance style, for a model trained with --styles: one of its style names, or auto (the "
                 "default there): picked from the music's tempo and meter as it plays (docs/style.md); "
                 "a model without styles refuses a name"),
        "precision": lambda: p.add_argument(
            "--precision", choices=PRECISIONS, default="fp32",
            help="GPT arithmetic (default fp32; bf16 halves its memory traffic, fp16 needs CUDA; int8, "
                 "CPU only, gives the GPT and the music extractor int8 weights; `midget bench precision` "
                 "measures how often the codes change)"),
    }
    for name in fields:
        flags[name]()
    p.set_defaults(dance_fields=tuple(fields))


def dance_options(args, **fixed):
    """The flags `add_dance_args` gave the parser, and `fixed`, as one GenerationOptions; a
    bad value is one line naming its flag."""
    from midget.options import GenerationOptions, OptionError

    given = {name: getattr(args, name) for name in getattr(args, "dance_fields", ())}
    try:
        return GenerationOptions(**{**given, **fixed})
    except OptionError as exc:
        raise MidgetError(f"--{exc.option.replace('_', '-')} {exc.problem}") from None


def add_generation_args(p) -> None:
    """Options shared by generate, render, record and live: the model, the dance's settings,
    threads and device."""
    p.add_argument("--bundle", default="default", help="model: a shipped name or a bundle directory (default: default)")
    add_dance_args(p)
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads for the model (default 1: a generation step is small, and the "
                        "other cores stay free for audio, drawing and encoding)")
    add_device_arg(p)


def check_generation_args(args):
    """Validate the shared options, apply --threads and resolve --device (a torch.device
    after); returns the dance's GenerationOptions."""
    options = dance_options(args)
    if args.threads < 1:
        raise MidgetError(f"--threads must be at least 1, got {args.threads}")
    import torch

    from midget.device import resolve_device
    torch.set_num_threads(args.threads)
    args.device = resolve_device(args.device)
    return options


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

    options = check_generation_args(args)
    out = Path(args.output)
    if out.suffix.lower() not in (".npz", ".bvh", ".pkl"):
        raise MidgetError(f"{out}: unknown motion format {out.suffix or '(none)'!r}; use .npz, .bvh or .pkl")
    if not out.parent.is_dir():
        raise MidgetError(f"{out.parent}: output directory does not exist")
    bundle = load_bundle(args.bundle, device=args.device, precision=options.precision)
    motion = generate(bundle, args.song, options=options)
    if options.dancers == 1 or out.suffix.lower() == ".npz":
        paths = [save_motion(out, motion)]
    else:
        paths = [save_motion(out.with_name(f"{out.stem}_{k}{out.suffix}"), motion.dancer(k))
                 for k in range(options.dancers)]
    for p in paths:
        print(f"wrote {p}: {motion.frames} frames at 60 fps ({motion.seconds:.1f} s), bundle {bundle.name}")
    return 0
