"""`midget soak --hours H [--accelerated]`: the live engine for hours on a synthetic source,
reporting step time, memory, drift against the audio clock and dropped chunks."""

from __future__ import annotations

import json

from app.commands.generate import dance_options
from midget.config import PRESETS
from midget.device import add_device_arg
from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser("soak", help="run the live engine for hours and report decay (memory, drift, step time)",
                       description="Feed a looped 30 s synthetic song at 48 kHz through the live engine for H hours "
                       "of audio, in real time or (--accelerated) in virtual time as fast as the CPU allows, "
                       "and print per interval: step time p50/p99/max, resident memory, timeline drift "
                       "against the audio clock (frames) and dropped chunks; then a summary.")
    p.add_argument("--hours", type=float, required=True, help="simulated duration in hours")
    p.add_argument("--accelerated", action="store_true",
                   help="virtual time: as fast as the CPU allows (default: real-time pace)")
    p.add_argument("--bundle", default=None,
                   help="model (default: the shipped default, else --preset with random weights)")
    p.add_argument("--preset", choices=list(PRESETS), default="small",
                   help="preset of the random-weight model used when no bundle is given (default small)")
    p.add_argument("--seed", type=int, default=0, help="song and sampling seed (default 0)")
    p.add_argument("--report-every", type=float, default=10.0, metavar="MIN",
                   help="simulated minutes between report lines (default 10)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_device_arg(p)
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="also write the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from app.soak import run_soak, summary

    if not 0 < args.hours <= 1000:
        raise MidgetError(f"--hours must be in (0, 1000], got {args.hours}")
    if not args.report_every > 0:
        raise MidgetError(f"--report-every must be positive, got {args.report_every}")
    seed = dance_options(args, seed=args.seed).seed      # the song's and the sampling's
    if args.threads < 1:
        raise MidgetError(f"--threads must be at least 1, got {args.threads}")
    import torch
    torch.set_num_threads(args.threads)
    print(f"soak: {args.hours:g} h of a looped 30 s synthetic song at 48 kHz, "
          f"{'accelerated (virtual time)' if args.accelerated else 'real time'}, "
          f"{args.threads} thread(s)", flush=True)
    from midget.device import resolve_device

    device = resolve_device(args.device)
    r = run_soak(args.hours, accelerated=args.accelerated, bundle=args.bundle, preset=args.preset, device=device,
                 seed=seed, report_every_s=args.report_every * 60.0,
                 say=lambda line: print(line, flush=True))
    print(summary(r))
    if args.json_out:
        try:
            with open(args.json_out, "w") as f:
                json.dump(r.to_dict(), f, indent=2)
        except OSError as exc:
            raise MidgetError(f"{args.json_out}: cannot write ({exc.strerror or exc})") from None
        print(f"wrote {args.json_out}")
    return 0
