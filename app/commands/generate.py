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


def add_avatar_args(p, what: str) -> None:
    """--avatar FILE (a .vrm/.glb/.gltf humanoid avatar: `what` it does) and --bone-map JSON."""
    p.add_argument("--avatar", default=None, metavar="FILE",
                   help=f"a humanoid avatar (.vrm, .glb or .gltf, skinned): {what} (docs/avatar.md)")
    p.add_argument("--bone-map", default=None, metavar="JSON",
                   help='with --avatar, for a plain glTF whose node names follow no built-in naming '
                        '(Unreal-style, Mixamo, Unity): {"hips": "node name", "leftUpperArm": ...}')


def load_avatar_arg(args):
    """The avatar --avatar names (midget.avatar.Avatar), or None; bad files are one line."""
    if args.avatar is None:
        if args.bone_map is not None:
            raise MidgetError("--bone-map is for --avatar FILE")
        return None
    from midget.avatar import load_avatar
    return load_avatar(args.avatar, args.bone_map)


OUTPUTS = (".npz", ".bvh", ".pkl", ".glb")


def register(sub) -> None:
    p = sub.add_parser("generate", help="generate a dance for a song file",
                       description="Generate a dance for a song (wav/flac/ogg/mp3) and write it as "
                       ".npz (joints, codes), .bvh (SMPL skeleton), .pkl (AIST++ layout) or .glb (a glTF "
                       "animation, on SMPL's skeleton or with --avatar on that avatar's). With several "
                       "dancers, .bvh/.pkl/.glb outputs get one file per dancer (OUT_0.bvh, OUT_1.bvh, ...).")
    p.add_argument("song", help="audio file")
    p.add_argument("-o", "--output", required=True, help="OUT.npz, OUT.bvh, OUT.pkl or OUT.glb")
    p.add_argument("--tpose", action="store_true",
                   help="a .bvh's rest pose is the exact humanoid T-pose (arms out along x, legs straight "
                        "down) instead of SMPL's, the rotations relative to it: for T-pose rigs")
    add_avatar_args(p, "a .glb output animates that avatar's own skeleton (its file, its mesh)")
    add_generation_args(p)
    p.set_defaults(func=run)


def check_output(out: Path, args) -> None:
    """The motion output's format against --tpose / --avatar, and its directory."""
    ext = out.suffix.lower()
    if ext not in OUTPUTS:
        raise MidgetError(f"{out}: unknown motion format {out.suffix or '(none)'!r}; use {', '.join(OUTPUTS)}")
    if getattr(args, "tpose", False) and ext != ".bvh":
        raise MidgetError(f"{out}: --tpose is for a .bvh output")
    if getattr(args, "avatar", None) and ext != ".glb":
        raise MidgetError(f"{out}: --avatar is for a .glb output")
    if not out.parent.is_dir():
        raise MidgetError(f"{out.parent}: output directory does not exist")


def write_motion(out: Path, motion, dancers: int, tpose: bool = False, avatar=None) -> list:
    """The motion at `out` (one file per dancer for .bvh, .pkl and .glb); the paths written."""
    from midget.export import save_motion

    if dancers == 1 or out.suffix.lower() == ".npz":
        return [save_motion(out, motion, tpose=tpose, avatar=avatar)]
    return [save_motion(out.with_name(f"{out.stem}_{k}{out.suffix}"), motion.dancer(k), tpose=tpose, avatar=avatar)
            for k in range(dancers)]


def run(args) -> int:
    from midget.bundle import load_bundle
    from midget.generate import generate

    options = check_generation_args(args)
    out = Path(args.output)
    check_output(out, args)
    avatar = load_avatar_arg(args)
    bundle = load_bundle(args.bundle, device=args.device, precision=options.precision)
    motion = generate(bundle, args.song, options=options)
    paths = write_motion(out, motion, options.dancers, args.tpose, avatar)
    on = f", on {avatar.name}'s skeleton" if avatar is not None else ""
    for p in paths:
        print(f"wrote {p}: {motion.frames} frames at 60 fps ({motion.seconds:.1f} s), bundle {bundle.name}{on}")
    return 0
