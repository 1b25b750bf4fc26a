"""`midget render SONG -o out.mp4`: generate a dance for a song and render it headless with the song."""

from __future__ import annotations

from pathlib import Path

from app.commands.generate import add_generation_args, check_generation_args
from app.commands.live import parse_size
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser("render", help="render a dance for a song into a video (headless, EGL)",
                       description="Generate a dance for a song and render it offscreen into an H.264 "
                       "video with the song muxed in. --bvh / --npz also write the motion (with several "
                       "dancers, --bvh writes OUT_0.bvh, OUT_1.bvh, ...).")
    p.add_argument("song", help="audio file")
    p.add_argument("-o", "--output", required=True, help="OUT.mp4 (or .mov, .mkv)")
    p.add_argument("--size", default="1280x720", help="video size WxH, both even (default 1280x720)")
    p.add_argument("--fps", type=float, default=60.0, help="video frame rate (default 60, the motion's rate)")
    p.add_argument("--bvh", default=None, metavar="PATH", help="also write the motion as BVH")
    p.add_argument("--npz", default=None, metavar="PATH", help="also write the motion as npz")
    p.add_argument("--preset", default="ultrafast", help="x264 speed preset (default ultrafast)")
    add_generation_args(p)
    p.set_defaults(func=run)


def _check_extra(path: str | None, ext: str) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() != ext:
        raise MidgetError(f"{p}: expected a file name ending in {ext}")
    if not p.parent.is_dir():
        raise MidgetError(f"{p.parent}: output directory does not exist")
    return p


def run(args) -> int:
    import time

    import numpy as np

    from app.video import VIDEO_SUFFIXES, check_size, render_video
    from midget.bundle import load_bundle
    from midget.export import save_motion
    from midget.generate import generate
    from midget.motion import resample

    options = check_generation_args(args)
    out = Path(args.output)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise MidgetError(f"{out}: expected a video file name ending in {', '.join(VIDEO_SUFFIXES)}")
    size = check_size(parse_size(args.size), out)
    if not 0 < args.fps <= 240:
        raise MidgetError(f"--fps must be in (0, 240], got {args.fps}")
    bvh, npz = _check_extra(args.bvh, ".bvh"), _check_extra(args.npz, ".npz")
    bundle = load_bundle(args.bundle, device=args.device, precision=options.precision)
    t0 = time.perf_counter()
    motion = generate(bundle, args.song, options=options)
    gen_s = time.perf_counter() - t0
    per_dancer = motion.joints if options.dancers > 1 else motion.joints[None]     # (N, T, 24, 3)
    if npz is not None:
        with open(npz, "wb") as f:
            rot = {} if motion.rotations is None else {"rotations": motion.rotations}
            np.savez(f, joints=motion.joints, fps=np.float64(motion.fps),
                     codes_up=motion.codes_up, codes_down=motion.codes_down, **rot)
        print(f"wrote {npz}")
    if bvh is not None:
        for k in range(options.dancers):
            path = bvh if options.dancers == 1 else bvh.with_name(f"{bvh.stem}_{k}{bvh.suffix}")
            print(f"wrote {save_motion(path, motion.dancer(k) if options.dancers > 1 else motion)}")
    video = per_dancer
    if args.fps != motion.fps:
        video = np.stack([resample(j, motion.fps, args.fps) for j in per_dancer])
    res = render_video(video, args.output, audio_path=args.song, size=size, fps=args.fps,
                       preset=args.preset)
    total = gen_s + res["wall_s"]
    print(f"wrote {res['path']}: {res['frames']} frames at {args.fps:g} fps ({res['duration']:.1f} s), "
          f"bundle {bundle.name}; {total / res['duration']:.2f} s of work per second of video "
          f"(generation {gen_s:.1f} s, rendering {res['wall_s']:.1f} s)")
    return 0
