"""`midget convert IN OUT`: motion files between .pkl (AIST++), .bvh, .npz and .glb."""

from pathlib import Path

from app.commands.generate import add_avatar_args, check_output, load_avatar_arg
from midget.export import FORMATS, load_motion, save_motion


def register(sub) -> None:
    p = sub.add_parser(
        "convert", help="convert motion between .pkl (AIST++), .bvh, .npz and .glb",
        description="Convert a motion file (or a recording's directory: its session.npz); formats are "
        f"chosen by extension ({', '.join(FORMATS)}). BVH output is the SMPL-24 skeleton (the motion's "
        "own rotations, else IK); BVH input with other skeletons (CMU/Daz names) is retargeted onto "
        "SMPL-24. .pkl output is the AIST++ layout at 60 fps. .glb output is a glTF animation on "
        "SMPL's skeleton, or with --avatar on that avatar's.")
    p.add_argument("input", help="motion file (or a recording's directory) to read")
    p.add_argument("output", help="motion file to write")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
    p.add_argument("--tpose", action="store_true",
                   help="a .bvh's rest pose is the exact humanoid T-pose, the rotations relative to it")
    add_avatar_args(p, "a .glb output animates that avatar's own skeleton")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.fps is not None and args.fps <= 0:
        from midget.errors import MidgetError
        raise MidgetError(f"--fps must be positive, got {args.fps}")
    check_output(Path(args.output), args)
    avatar = load_avatar_arg(args)
    motion = load_motion(args.input)
    out = save_motion(args.output, motion, fps=args.fps, tpose=args.tpose, avatar=avatar)
    if avatar is not None:
        print(f"wrote {out}: {motion.frames} frames at {motion.fps:g} fps ({motion.seconds:.2f} s) on "
              f"{avatar.name}'s skeleton")
        return 0
    m = load_motion(out)
    print(f"wrote {out}: {m.frames} frames at {m.fps:g} fps ({m.seconds:.2f} s)")
    return 0
