"""`midget recover DIR`: rebuild a session's outputs from its streams (after a crash, or again)."""

from __future__ import annotations

from app.commands.live import parse_size


def register(sub) -> None:
    p = sub.add_parser("recover", help="rebuild a recorded session's outputs from what was written",
                       description="Cut a session directory's streams to their last whole record "
                       "(after a crash, a kill or a full disk), patch audio.wav and write session.npz "
                       "and dancer_K.bvh (and, with --video, session.mp4). Safe to run again.")
    p.add_argument("dir", help="session directory")
    p.add_argument("--video", action="store_true", help="also render session.mp4 with the recorded audio")
    p.add_argument("--size", default="1280x720", help="video size WxH (default 1280x720)")
    p.set_defaults(func=run)


def run(args) -> int:
    from app.recorder import build_outputs

    size = parse_size(args.size)
    res = build_outputs(args.dir, video=args.video, size=size, progress=True)
    print(f"recovered {args.dir}: {res['frames']} frames ({res['seconds']:.2f} s of dance, "
          f"{res['audio_seconds']:.2f} s of audio, {res['chunks']} chunks)")
    for p in res["outputs"]:
        print(f"wrote {p}")
    return 0
