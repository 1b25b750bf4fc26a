"""`midget live`: the preview window dancing to the microphone, a line input or a file."""

from __future__ import annotations

from app.commands.generate import add_avatar_args, add_generation_args, check_generation_args, load_avatar_arg
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser(
        "live", help="open the live preview: a dancer on the beat of the input",
        description="Listen to an input and dance to it in a window. Keys: space pause, n new dancer "
        "seed, r record on / off, + / - temperature, ] / [ add / remove a dancer, b next model, y next style, "
        "t tap tempo, , / . beat earlier / later, j / k halve / double the tempo, l lock the tempo, 0 beat clock "
        "back to the tracker, c camera, f fullscreen, h help, q or Esc quit; mouse drag orbits, wheel zooms.")
    p.add_argument("--input", default="mic", metavar="SOURCE",
                   help="mic (default input device), mic:NAME (device whose name contains NAME), "
                        "synthetic[:STYLE] (a built-in test song, looped), or an audio FILE (played "
                        "to the default output while it is fed in)")
    p.add_argument("--no-playback", action="store_true", help="with a FILE input: feed it in real time without playing it")
    p.add_argument("--list-devices", action="store_true", help="list audio devices and exit")
    p.add_argument("--latency", default="low", help="audio device latency: low, high or seconds (default low)")
    p.add_argument("--blocksize", type=int, default=256, help="audio block size in samples (default 256)")
    p.add_argument("--fullscreen", action="store_true", help="start fullscreen")
    p.add_argument("--size", default="1280x720", help="window size WxH (default 1280x720)")
    p.add_argument("--background", default=None, help="background colour #RRGGBB or r,g,b (0-1)")
    p.add_argument("--colors", default=None, help="dancer colours, comma-separated #RRGGBB list")
    p.add_argument("--vmc", nargs="?", const="127.0.0.1:39539", default=None, metavar="HOST:PORT",
                   help="stream the pose to avatar software over VMC (default 127.0.0.1:39539)")
    p.add_argument("--vmc-rest", choices=("tpose", "avatar", "smpl"), default=None,
                   help="what VMC rotations are relative to: the exact humanoid T-pose (the default without "
                        "--avatar), the --avatar's bind pose (the default with it: that avatar's bones along "
                        "the dancer's, its size), or SMPL's rest (a receiver whose avatar is SMPL's skeleton)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="record from the start (r toggles recording); sessions go under DIR "
                        "(default for r: ./recordings)")
    p.add_argument("--osc", default=None, metavar="HOST:PORT",
                   help="send joint positions and beat/BPM as plain OSC (TouchDesigner, Resolume)")
    p.add_argument("--clock-osc", default=None, metavar="[HOST:]PORT",
                   help="listen for an external beat clock over OSC (messages ending in /bpm or /tempo "
                        "set the tempo, /beat a beat; /tap, /nudge, /halve, /double, /lock, /reset do "
                        "what the keys do): app/clock_osc.py")
    p.add_argument("--compile", action="store_true",
                   help="compile the model's steps with torch.compile before the show (about a "
                        "minute; fp32, bf16 or fp16): a faster step for the starting number of "
                        "dancers; a number added or removed in the show runs uncompiled steps "
                        "(a compile then would stop the dance for half a minute)")
    p.add_argument("--fps", type=float, default=60.0,
                   help="frame rate cap of the preview (default 60; the display's refresh rate if lower): "
                        "the window sleeps to each frame's deadline")
    p.add_argument("--no-window-process", dest="window_process", action="store_false",
                   help="draw the preview in the show's own process (by default a process of its own "
                        "draws it at a lower CPU priority, so drawing never holds up the dance)")
    p.add_argument("--gl-threads", type=int, default=None, metavar="N",
                   help="rasteriser threads of Mesa's llvmpipe (LP_NUM_THREADS) for the preview window "
                        "process (default: Mesa's)")
    add_avatar_args(p, "the preview draws the dancers as it, and VMC sends its pose (--vmc-rest)")
    add_generation_args(p)
    p.set_defaults(func=run)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise MidgetError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise MidgetError(f"--size {text!r}: width and height must be 16 to 8192")
    return w, h


def palette_from_args(args):
    from app.renderer import Palette, parse_color  # here: moderngl loads only for the show

    palette = Palette()
    if args.background:
        palette.background = parse_color(args.background)
    if args.colors:
        palette.dancers = tuple(parse_color(c) for c in args.colors.split(","))
    return palette


def run(args) -> int:
    from app.audio_input import list_devices

    if args.list_devices:
        print(list_devices())
        return 0
    dance = check_generation_args(args)
    from midget.bundle import check_precision
    check_precision(dance.precision, args.device, compile=args.compile)
    latency = args.latency if args.latency in ("low", "high") else _seconds(args.latency)
    w, h = parse_size(args.size)
    if not args.fps > 0:
        raise MidgetError(f"--fps must be positive, got {args.fps}")
    if args.gl_threads is not None and args.gl_threads < 0:
        raise MidgetError(f"--gl-threads must be 0 or more, got {args.gl_threads}")
    if args.vmc:
        from app.vmc import parse_address
        parse_address(args.vmc, 39539)
    if args.osc:
        from app.vmc import parse_address
        parse_address(args.osc, 7000)
    if args.clock_osc:
        from app.clock_osc import parse_listen
        parse_listen(args.clock_osc)
    avatar = load_avatar_arg(args)      # a bad file is one line now, not in the window's process
    if args.vmc_rest == "avatar" and avatar is None:
        raise MidgetError("--vmc-rest avatar needs --avatar FILE")
    from app.live import LiveApp, LiveOptions

    opts = LiveOptions(input=args.input, bundle=args.bundle, dance=dance, playback=not args.no_playback,
                       blocksize=args.blocksize, latency=latency, fullscreen=args.fullscreen,
                       width=w, height=h, vmc=args.vmc, osc=args.osc, clock_osc=args.clock_osc,
                       palette=palette_from_args(args),
                       record=args.record, device=args.device, compile=args.compile, fps=args.fps,
                       window_process=args.window_process, gl_threads=args.gl_threads,
                       avatar=args.avatar, bone_map=args.bone_map, vmc_rest=args.vmc_rest)
    return LiveApp(opts).run()


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise MidgetError(f"--latency {text!r}: expected low, high or seconds") from None
    if v <= 0:
        raise MidgetError(f"--latency must be positive, got {v}")
    return v
