"""`midget record SONG --out DIR`: a headless recorded session on a file source.

The live engine runs on the song (in virtual time, as fast as the CPU allows, or at
real-time pace with --realtime) with the recorder attached, exactly as `midget live
--record` records a show, minus the window. Stopping (the song ends, Ctrl-C, SIGTERM,
or a read error in the song) finalises the session, the manifest saying why it ended
early; a second signal exits at once, and a killed run is rebuilt by `midget recover DIR`.
"""

from __future__ import annotations

import sys
import time

from app.commands.generate import add_avatar_args, add_generation_args, check_generation_args, load_avatar_arg
from app.commands.live import parse_size
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser("record", help="record a session headless: a song through the live engine",
                       description="Run the live engine on a song file with the recorder attached and "
                       "write a session directory (audio.wav, pose streams, manifest.json; then "
                       "session.npz, dancer_K.bvh and, with --video, session.mp4).")
    p.add_argument("song", help="audio file")
    p.add_argument("--out", required=True, metavar="DIR", help="session directory (new or empty)")
    p.add_argument("--realtime", action="store_true",
                   help="feed the song at real-time pace (as a live input) instead of virtual time")
    p.add_argument("--video", action="store_true", help="also render session.mp4 when the recording stops")
    p.add_argument("--size", default="1280x720", help="video size WxH (default 1280x720)")
    add_avatar_args(p, "--video draws the dancers as it")
    add_generation_args(p)
    p.set_defaults(func=run)


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run(args) -> int:
    from app.audio_input import open_source
    from app.engine import Engine
    from app.recorder import Recorder
    from midget.bundle import load_bundle

    options = check_generation_args(args)
    size = parse_size(args.size)
    avatar = load_avatar_arg(args)
    if avatar is not None and not args.video:
        raise MidgetError("--avatar is for --video (the recording itself is the dance, on no avatar)")
    bundle = load_bundle(args.bundle, device=args.device, precision=options.precision)
    source = open_source(args.song, playback=False, blocksize=512)
    engine = Engine(bundle, source, options)
    settings = {"input": args.song, "realtime": args.realtime, "command": "record"}
    rec = Recorder(args.out, engine, settings=settings, say=_say, realtime=args.realtime,
                   video=args.video, video_size=size, avatar=avatar).start()
    print(f"recording {args.song} ({source.duration:.1f} s) to {args.out}", flush=True)
    note = "interrupted"
    try:
        if args.realtime:
            engine.start()
            while not ((source.finished or source.failed) and source.ring.available() == 0):
                time.sleep(0.05)
            if source.failed:
                raise MidgetError(source.failed)
        else:
            engine.run_virtual()
        note = ""
    except MidgetError as exc:
        note = f"stopped by an error: {exc}"
        raise
    finally:  # a signal or an error finalises what was recorded (a second signal exits at once)
        engine.stop()
        rec.stop(note)
        rec.wait()
    print(f"generated {engine.session.next_chunk} chunks ({engine.stats.dropped} skipped to keep up)",
          flush=True)
    if rec.error:
        return 1
    out = rec.outputs
    print(f"wrote {', '.join(out['outputs'])}: {out['frames']} frames ({out['seconds']:.1f} s)")
    return 0
