"""`midget render SONG -o out.mp4`: generate a dance for a song and render it headless with the song;
`midget render MOTION --audio SONG -o out.mp4`: render a dance made earlier (.npz, .bvh, .pkl, .glb
or a recording's directory)."""

from __future__ import annotations

from pathlib import Path

from app.commands.generate import add_avatar_args, add_generation_args, check_generation_args, load_avatar_arg
from app.commands.live import parse_size
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser("render", help="render a dance for a song into a video (headless, EGL)",
                       description="Generate a dance for a song and render it offscreen into an H.264 "
                       "video with the song muxed in; or render a motion made earlier (.npz, .bvh, .pkl, "
                       ".glb on SMPL's skeleton, or a recording's directory), with --audio SONG to mux a "
                       "song (a recording's own audio by default); the generation options are then unused. "
                       "--bvh / --npz also write the motion (with several dancers, --bvh writes OUT_0.bvh, "
                       "OUT_1.bvh, ...). --avatar draws the dancers as a real avatar.")
    p.add_argument("song", metavar="SONG|MOTION", help="audio file, or a motion file or recording directory")
    p.add_argument("--audio", default=None, metavar="SONG",
                   help="with a motion input: the song to mux in (trimmed to the dance)")
    p.add_argument("-o", "--output", required=True, help="OUT.mp4 (or .mov, .mkv)")
    p.add_argument("--size", default="1280x720", help="video size WxH, both even (default 1280x720)")
    p.add_argument("--fps", type=float, default=60.0, help="video frame rate (default 60, the motion's rate)")
    p.add_argument("--bvh", default=None, metavar="PATH", help="also write the motion as BVH")
    p.add_argument("--npz", default=None, metavar="PATH", help="also write the motion as npz")
    p.add_argument("--preset", default="ultrafast", help="x264 speed preset (default ultrafast)")
    add_avatar_args(p, "the video draws the dancers as it")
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
    from midget.export import FORMATS, load_motion, save_motion
    from midget.motion import resample

    options = check_generation_args(args)
    out = Path(args.output)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise MidgetError(f"{out}: expected a video file name ending in {', '.join(VIDEO_SUFFIXES)}")
    size = check_size(parse_size(args.size), out)
    if not 0 < args.fps <= 240:
        raise MidgetError(f"--fps must be in (0, 240], got {args.fps}")
    bvh, npz = _check_extra(args.bvh, ".bvh"), _check_extra(args.npz, ".npz")
    src = Path(args.song)
    from_motion = src.is_dir() or src.suffix.lower() in FORMATS
    if args.audio is not None and not from_motion:
        raise MidgetError(f"--audio is for a motion input; {src} is the song itself")
    avatar = load_avatar_arg(args)
    t0 = time.perf_counter()
    if from_motion:
        motion, song, what = load_motion(src), _song_of(src, args.audio), f"motion {src.name}"
    else:
        from midget.bundle import load_bundle
        from midget.generate import generate
        bundle = load_bundle(args.bundle, device=args.device, precision=options.precision)
        motion, song, what = generate(bundle, args.song, options=options), args.song, f"bundle {bundle.name}"
    gen_s = time.perf_counter() - t0
    dancers = motion.joints.shape[0] if motion.joints.ndim == 4 else 1
    per_dancer = motion.joints if dancers > 1 else motion.joints[None]              # (N, T, 24, 3)
    rotations = (None if motion.rotations is None else
                 motion.rotations if dancers > 1 else motion.rotations[None])       # (N, T, 24, 3, 3)
    if npz is not None:
        with open(npz, "wb") as f:
            extra = {k: getattr(motion, k) for k in ("codes_up", "codes_down", "rotations")
                     if getattr(motion, k) is not None}
            np.savez(f, joints=motion.joints, fps=np.float64(motion.fps), **extra)
        print(f"wrote {npz}")
    if bvh is not None:
        for k in range(dancers):
            path = bvh if dancers == 1 else bvh.with_name(f"{bvh.stem}_{k}{bvh.suffix}")
            print(f"wrote {save_motion(path, motion.dancer(k) if dancers > 1 else motion)}")
    video = per_dancer
    if args.fps != motion.fps:
        step = motion.fps / args.fps
        if abs(step - round(step)) < 1e-9 and rotations is not None:   # whole frames: the model's own rotations
            video, rotations = per_dancer[:, ::round(step)], rotations[:, ::round(step)]
        else:                                                           # in between: joints, through IK
            video, rotations = np.stack([resample(j, motion.fps, args.fps) for j in per_dancer]), None
    res = render_video(video, args.output, audio_path=song, size=size, fps=args.fps,
                       preset=args.preset, rotations=rotations, avatar=avatar)
    total = gen_s + res["wall_s"]
    on = f" on {avatar.name}" if avatar is not None else ""
    print(f"wrote {res['path']}: {res['frames']} frames at {args.fps:g} fps ({res['duration']:.1f} s), "
          f"{what}{on}; {total / res['duration']:.2f} s of work per second of video "
          f"({'reading' if from_motion else 'generation'} {gen_s:.1f} s, rendering {res['wall_s']:.1f} s)")
    return 0


def _song_of(src: Path, audio: str | None) -> str | None:
    """The song muxed into a motion's video: --audio, else a recording's own audio.wav, else none."""
    if audio is not None:
        return audio
    own = src / "audio.wav"
    return str(own) if src.is_dir() and own.is_file() else None
