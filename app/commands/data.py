"""`midget data synth`: write the built-in synthetic corpus (AIST++ layout)."""

import time


def register(sub) -> None:
    p = sub.add_parser("data", help="datasets: generate the synthetic corpus",
                       description="Dataset tools.")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION")
    s = dsub.add_parser(
        "synth", help="generate paired synthetic music and dance (AIST++ layout)",
        description="Write a deterministic corpus of procedural music and choreography: "
        "motions/NAME.pkl, wavs/MUSIC.wav, beats/NAME.json (ground-truth beats, downbeats, "
        "sections), splits/crossmodal_{train,val,test}.txt. Two dancers dance each track; "
        "the same arguments give the same bytes, and rerunning on a finished corpus does nothing.")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--count", type=int, default=100, help="number of dances (default 100)")
    s.add_argument("--seconds", type=float, default=20.0, help="length of each dance (default 20)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--styles", nargs="+", default=None, metavar="STYLE",
                   help="music styles to use (default: all)")
    s.add_argument("--workers", type=int, default=1,
                   help="processes rendering tracks in parallel (default 1)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run_synth)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_synth(args) -> int:
    from midget.data.synthetic import STYLES, generate_corpus
    from midget.errors import MidgetError
    if args.styles:
        bad = [x for x in args.styles if x not in STYLES]
        if bad:
            raise MidgetError(f"--styles: unknown style {bad[0]!r}; available: {', '.join(STYLES)}")
    t = time.perf_counter()
    out = generate_corpus(args.out, args.count, args.seconds, args.seed, styles=args.styles,
                          progress=not args.quiet, workers=max(1, args.workers))
    print(f"wrote {out}: {args.count} dances of {args.seconds:g} s in {time.perf_counter() - t:.1f} s")
    return 0
