"""`midget convert IN OUT`: motion files between .pkl (AIST++), .bvh and .npz."""

from midget.export import FORMATS, load_motion, save_motion


def register(sub) -> None:
    p = sub.add_parser(
        "convert", help="convert motion between .pkl (AIST++), .bvh and .npz",
        description="Convert a motion file; formats are chosen by extension "
        f"({', '.join(FORMATS)}). BVH output is the SMPL-24 skeleton with rotations from IK; "
        "BVH input with other skeletons (CMU/Daz names) is retargeted onto SMPL-24. "
        ".pkl output is the AIST++ layout at 60 fps.")
    p.add_argument("input", help="motion file to read")
    p.add_argument("output", help="motion file to write")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.fps is not None and args.fps <= 0:
        from midget.errors import MidgetError
        raise MidgetError(f"--fps must be positive, got {args.fps}")
    motion = load_motion(args.input)
    out = save_motion(args.output, motion, fps=args.fps)
    m = load_motion(out)
    print(f"wrote {out}: {m.frames} frames at {m.fps:g} fps ({m.seconds:.2f} s)")
    return 0
