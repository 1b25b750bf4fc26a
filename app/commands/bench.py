"""`midget bench TARGET`: performance benchmarks, printed (never asserted in tests).

Each target is one entry of `TARGETS`: a name, a one-line description and a
function (args) -> int that runs the measurement and prints it. `all` runs
every target in order.
"""

from __future__ import annotations

import json

from app.commands.generate import add_avatar_args, add_dance_args, dance_options, load_avatar_arg
from midget.device import add_device_arg, cpu_times, steal_share
from midget.errors import MidgetError


def _frontend(args) -> int:
    from midget.audio.bench import frontend_benchmark

    from midget.audio.features import BEAT_TRACKERS
    from midget.config import FeatureConfig

    trackers = [t.strip() for t in args.beat_trackers.split(",") if t.strip()]
    bad = [t for t in trackers if t not in BEAT_TRACKERS]
    if bad or not trackers:
        raise MidgetError(f"--beat-trackers: unknown tracker {bad[0] if bad else '(none)'!r}; "
                          f"known: {', '.join(BEAT_TRACKERS)}")
    print(f"music frontend: {args.seconds:g} s of clicks at 120 BPM over tones, "
          "streamed in 10 ms blocks")
    for tracker, sr in [(t, sr) for t in trackers for sr in (44100, 48000)]:
        r = frontend_benchmark(seconds=args.seconds, sr=sr, cfg=FeatureConfig(beat_tracker=tracker))
        b = r["beat"]
        if args.json:
            print(json.dumps({"beat_tracker": tracker, **r}))
            continue
        print(f"  beat tracker {tracker}: input {sr} Hz -> 30720 Hz, D = {r['dim']}, {r['frames']} frames")
        print(f"    cost: {r['cpu_s_per_audio_s'] * 1000:.1f} ms CPU per second of audio = "
              f"{r['core_percent']:.2f}% of one core (target < 3%); "
              f"wall {r['wall_core_percent']:.2f}%")
        print(f"    push(): p50 {r['push_p50_us']:.0f} us, p99 {r['push_p99_us']:.0f} us, "
              f"max {r['push_max_us']:.0f} us (wall)")
        print(f"    tempo at the end {r['bpm_end']:.2f} BPM (true {r['bpm_true']:g}); "
              f"tracker locked after {b['lock_s']:.2f} s")
        print(f"    beat flags: recall {b['recall']:.1%}, precision {b['precision']:.1%} (+-2 frames); "
              f"mean delay {b['mean_delay_ms']:+.1f} ms (flag frame - beat frame, negative = early)")
        print(f"    live latency: beat flag available {r['beat_live_latency_ms']:+.1f} ms after the beat; "
              f"a frame is returned {r['frame_latency_ms']:.1f} ms after its last sample arrives "
              "(resampler + block size; the audio device buffer comes on top)")
    return 0


def _render(args) -> int:
    from app.render_bench import bench_render  # here: moderngl and Mesa load only for this benchmark

    print("renderer: headless EGL, 1280x720, a demo dance with HUD" + (", the skeleton then the avatar"
                                                                         if args.avatar else ""))
    bench_render(seconds=min(args.seconds, 5.0))
    avatar = load_avatar_arg(args)
    if avatar is not None:
        bench_render(seconds=min(args.seconds, 5.0), avatar=avatar)
    return 0


def _gpt(args) -> int:
    from midget.bench import bench_gpt

    from midget.options import BEAT_GUIDE
    guide = args.options.beat_guide
    bench_gpt(presets=args.presets, threads=args.threads, device=args.device, dancers=args.dancers,
              guide=BEAT_GUIDE if guide is None else guide, precision=args.options.precision,
              compiled=args.compile, pose=args.pose,
              beat_input=args.beat_input)
    return 0


def _precision(args) -> int:
    from midget.bundle import available, load_bundle
    from midget.data.synthetic import render_song
    from midget.device import describe
    from midget.precision import code_agreement

    import torch
    torch.set_num_threads(args.threads)
    spec = args.bundle or ("default" if "default" in available() else None)
    if spec is None:
        print("precision: skipped (no model bundle: give --bundle; random weights say nothing here)")
        return 0
    audio, sr = render_song("house", 30.0, seed=0)
    ref = load_bundle(spec, device=args.device)
    lows = ["bf16"] + (["fp16"] if args.device.type == "cuda" else ["int8"])
    print(f"GPT precision on {describe(args.device)}: greedy codes against fp32, bundle {spec}, "
          f"30 s synthetic house song (seed 0)")
    for precision in lows:
        r = code_agreement(ref, load_bundle(spec, device=args.device, precision=precision), audio, sr)
        if args.json:
            print(json.dumps({"precision": precision, **r}))
            continue
        free = "identical" if r["free_identical"] else f"parts at chunk {r['free_first_difference']}"
        print(f"  {precision}: same history -> same code in {r['agree_up']:.1%} (upper) / "
              f"{r['agree_down']:.1%} (lower) of {r['steps']} steps; free-running dance {free} of "
              f"{r['chunks']}; session time {r['session_s']['other']:.2f} s vs fp32 {r['session_s']['ref']:.2f} s")
    return 0


def _train(args) -> int:
    from midget.device import describe
    from midget.train.bench import DATA, training_throughput

    presets = [n for n in args.presets if n != "tiny"] or args.presets
    print(f"training throughput on {describe(args.device)}: {args.train_steps} steps a stage through "
          f"the training loop on {DATA}; windows a second (median of the log intervals after the "
          f"first){', torch.compile' if args.compile else ''}")
    for name in presets:
        r = training_throughput(name, args.device, args.train_steps, args.compile)
        if args.json:
            print(json.dumps(r))
            continue
        for stage in ("vqvae", "gpt"):
            s = r[stage]
            print(f"  {name} {stage}: {s['samples_per_s']:.1f} windows/s (batch {s['batch']} x "
                  f"{s['window']} frames; first interval {s['first_interval_samples_per_s']:.1f}); "
                  f"stage wall {s['wall_s']:.0f} s")
    return 0


def _live(args) -> int:
    import torch
    torch.set_num_threads(args.threads)
    if args.window:
        return _show(args)
    from app.bench_live import bench_live
    from midget.device import describe

    bundle, what = _live_bundle(args)
    options = args.options.for_bundle(bundle.info)
    if args.compile:
        from midget.generate import warm_up
        for n in args.dancers:
            warm_up(bundle.compile_step(), options.replace(dancers=n))
        what += ", steps compiled"
    print(f"live engine, no window: {_song(args)} fed in real time (256-sample blocks), "
          f"model {what} on {describe(args.device)}, lookahead {bundle.cfg.gpt.lookahead_codes}, "
          f"{args.threads} thread(s), {options.summary(', ')}")
    for n in args.dancers:
        r = bench_live(bundle, args.seconds, options=options.replace(dancers=n), path=args.input)
        if args.json:
            print(json.dumps(r))
            continue
        print(f"  {n} dancer(s): audio -> pose latency p50 {r['latency_ms_p50']:.1f} ms, p99 "
              f"{r['latency_ms_p99']:.1f} ms, max {r['latency_ms_max']:.1f} ms (target p99 <= 40 ms, plus the "
              f"device buffer)")
        print(f"    step: p50 {r['step_ms_p50']:.1f} ms, p99 {r['step_ms_p99']:.1f} ms; load {r['load']:.1%} of the "
              f"133 ms budget; {r['steps']} steps")
        print(f"    dropped chunks {r['dropped']}, ring overflows {r['ring_dropped']} samples; timeline trails the "
              f"audio clock by {r['trail_frames_p99']:.1f} frames (p99)")
    return 0


def _live_bundle(args):
    from app.bench_live import random_bundle
    from midget.bundle import available, load_bundle

    if args.bundle:
        return load_bundle(args.bundle, device=args.device), args.bundle
    if "default" in available():
        return load_bundle("default", device=args.device), "default"
    return random_bundle("small").to(args.device), "small preset, random weights"


def _song(args) -> str:
    return args.input if args.input else f"{args.seconds:g} s of a synthetic song (48 kHz)"


def _show(args) -> int:
    """`bench live --window`: the real show, window open, for each number of dancers."""
    from app.bench_live import bench_show, display, song_source
    from app.live import LiveOptions
    from midget.bundle import available, read_info

    spec = args.bundle or ("default" if "default" in available() else None)
    if spec is None:
        raise MidgetError("bench live --window needs a model: give --bundle (no shipped default found)")
    load_avatar_arg(args)               # a bad avatar file is one line before any window opens
    options = args.options.for_bundle(read_info(spec))
    where = "its own process" if args.window_process else "the show's process"
    where += (f", nice {args.window_nice}" if args.window_process else "") + (
        ", frames yield to steps" if args.yield_to_steps else ", frames drawn during steps")
    with display() as name:
        print(f"the show, window open (display {name}, drawn in {where}, cap {args.fps:g} fps, "
              f"LP_NUM_THREADS {args.gl_threads if args.gl_threads is not None else 'Mesa default'}): "
              f"{_song(args)} fed in real time, model {spec}{', steps compiled' if args.compile else ''}, "
              f"{args.threads} thread(s), {options.summary(', ')}, {args.seconds:g} s a row")
        looks = [None] + ([args.avatar] if args.avatar else [])      # the skeleton, then beside it the avatar
        for n in args.dancers:
            for avatar in looks:
                opts = LiveOptions(input=args.input or "", bundle=spec, dance=options.replace(dancers=n), playback=False,
                                   device=args.device,
                                   compile=args.compile,
                                   fps=args.fps, window_process=args.window_process,
                                   window_nice=args.window_nice, gl_threads=args.gl_threads,
                                   yield_to_steps=args.yield_to_steps, avatar=avatar, bone_map=args.bone_map)
                source = None if args.input else song_source(args.seconds)
                r = bench_show(opts, args.seconds, source=source)
                r["avatar"] = avatar
                if args.json:
                    print(json.dumps(r))
                    continue
                _print_show(r)
    return 0


def _print_show(r: dict) -> None:
    drawn = f", avatar {r['avatar']}" if r.get("avatar") else ""
    print(f"  {r['dancers']} dancer(s){drawn}, {r['seconds']:.0f} s: audio -> pose p50 {r['latency_ms_p50']:.1f} ms, "
          f"p99 {r['latency_ms_p99']:.1f} ms, max {r['latency_ms_max']:.1f} ms; step p50 {r['step_ms_p50']:.1f}, "
          f"p99 {r['step_ms_p99']:.1f} ms; load {r['load']:.1%}")
    print(f"    frames: {r['fps']:.1f} a second drawn ({r['frames']}), frame time p50 {r['frame_ms_p50']:.1f} ms, "
          f"p99 {r['frame_ms_p99']:.1f} ms, max {r['frame_ms_max']:.1f} ms")
    print(f"    late frames (a held pose: chunk late) {r['late_frames']}, longest hold {r['late_hold_ms']:.1f} ms; "
          f"dropped chunks {r['dropped']}, ring overflows {r['ring_dropped']} samples")
    print(f"    CPU: show process {r['cpu_show']:.0%} of a core, window process {r['cpu_window']:.0%}")


# name -> (description, function(args) -> int)
TARGETS = {
    "frontend": ("causal music frontend: cost per second of audio, beat flag latency", _frontend),
    "gpt": ("one generation step (features + extractor + GPT + decode), cache vs recompute, "
            "tiny/small/paper with random weights", _gpt),
    "live": ("the live engine in real time on a file source: latency, step time, load; with --window "
             "the real show with its preview window: also frames drawn, frame time and late frames", _live),
    "train": ("training throughput (windows/s) of both stages through the training loops "
              "(--presets, --train-steps, --compile)", _train),
    "precision": ("bf16 and int8 (fp16 on CUDA) GPT steps: agreement of greedy codes with fp32 on a "
                  "reference song", _precision),
    "render": ("preview frames per second at 1280x720, 1 and 4 dancers, headless", _render),
}


def register(sub) -> None:
    p = sub.add_parser(
        "bench", help="run performance benchmarks and print the numbers",
        description="Benchmarks: " + "; ".join(f"{k}: {v[0]}" for k, v in TARGETS.items()) +
        "; all: every target but train.")
    p.add_argument("target", choices=[*TARGETS, "all"], help="what to measure")
    p.add_argument("--seconds", type=float, default=60.0,
                   help="audio length for the frontend and live targets (default 60)")
    p.add_argument("--window", action="store_true",
                   help="live target: run the show with its preview window (a private Xvfb server when "
                        "there is no display)")
    p.add_argument("--input", default=None, metavar="FILE",
                   help="live target: the song to feed in real time (default: the synthetic house song)")
    p.add_argument("--fps", type=float, default=60.0, help="live --window: frame rate cap (default 60)")
    p.add_argument("--no-window-process", dest="window_process", action="store_false",
                   help="live --window: draw in the show's own process instead of a process of its own")
    p.add_argument("--no-yield-to-steps", dest="yield_to_steps", action="store_false",
                   help="live --window: draw frames while generation steps too (by default a frame that "
                        "would be drawn during a step waits for it)")
    p.add_argument("--window-nice", type=int, default=5, metavar="N",
                   help="live --window: lower the window process's CPU priority by N (os.nice; default 5)")
    p.add_argument("--gl-threads", type=int, default=None, metavar="N",
                   help="live --window: Mesa llvmpipe's rasteriser threads (LP_NUM_THREADS; default Mesa's)")
    p.add_argument("--beat-trackers", default="grid,pll,learned", metavar="LIST",
                   help="frontend target: the beat trackers to measure, side by side (default grid,pll,learned)")
    p.add_argument("--json", action="store_true", help="print raw results as JSON lines")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the gpt and live targets (default 1)")
    p.add_argument("--bundle", default=None,
                   help="model for the live and precision targets (default: the shipped default, "
                        "else the small preset with random weights)")
    p.add_argument("--presets", default="tiny,small,paper", metavar="LIST",
                   help="presets for the gpt target (default tiny,small,paper)")
    p.add_argument("--dancers", default="1", metavar="LIST",
                   help="batches of dancers for the gpt target, e.g. 1,64 (default 1); the table says "
                        "how many dancers a step serves within the budget; live target: one run each")
    add_dance_args(p, ("beat_guide", "foot_lock", "smooth", "precision"))
    add_avatar_args(p, "render and live --window targets: measured again with the dancers drawn as it, "
                       "beside the skeleton")
    p.add_argument("--pose", choices=("joints", "rotations"), default="joints",
                   help="gpt target: the decoder's output, free joints or rotations on SMPL's skeleton "
                        "with forward kinematics (docs/rig.md; default joints)")
    p.add_argument("--beat-input", action="store_true",
                   help="gpt target: a GPT that reads the beat clock every step (train gpt --beat-input)")
    p.add_argument("--train-steps", type=int, default=40,
                   help="optimiser steps a stage for the train target (default 40)")
    p.add_argument("--compile", action="store_true",
                   help="train target: torch.compile the training step; gpt and live targets: "
                        "compiled GPT, extractor and decoder steps (Bundle.compile_step; not with int8)")
    add_device_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from midget.config import PRESETS
    from midget.device import resolve_device

    if args.seconds <= 0:
        raise MidgetError(f"--seconds must be positive, got {args.seconds}")
    args.presets = [n.strip() for n in args.presets.split(",") if n.strip()]
    unknown = [n for n in args.presets if n not in PRESETS]
    if unknown or not args.presets:
        raise MidgetError(f"--presets: unknown preset {unknown[0] if unknown else '(none)'!r}; "
                          f"available: {', '.join(PRESETS)}")
    try:
        args.dancers = [int(n) for n in args.dancers.split(",") if n.strip()]
    except ValueError:
        raise MidgetError(f"--dancers: expected numbers like 1,64, got {args.dancers!r}") from None
    if not args.dancers or any(not 1 <= n <= 4096 for n in args.dancers):
        raise MidgetError(f"--dancers: each batch must be 1 to 4096, got {args.dancers}")
    if args.target == "live" and any(n > 64 for n in args.dancers):
        raise MidgetError(f"--dancers: the live target runs 1 to 64 dancers, got {args.dancers}")
    if not args.fps > 0:
        raise MidgetError(f"--fps must be positive, got {args.fps}")
    if args.gl_threads is not None and args.gl_threads < 0:
        raise MidgetError(f"--gl-threads must be 0 or more, got {args.gl_threads}")
    if args.train_steps < 20:
        raise MidgetError(f"--train-steps must be at least 20 (two log intervals), got {args.train_steps}")
    args.options = dance_options(args)     # the live and gpt targets' settings (one dancer count a run)
    args.device = resolve_device(args.device)
    from midget.bundle import check_precision
    check_precision(args.options.precision, args.device, compile=args.compile)
    names = [n for n in TARGETS if n != "train"] if args.target == "all" else [args.target]
    rc = 0
    for name in names:
        before = cpu_times()
        rc = max(rc, int(TARGETS[name][1](args) or 0))
        _print_steal(args, name, steal_share(before, cpu_times()))
    return rc


def _print_steal(args, name: str, share: float | None) -> None:
    """How much CPU time the hypervisor took while `name` ran (Linux virtual machines)."""
    if share is None:
        return
    if args.json:
        print(json.dumps({"target": name, "cpu_steal": share}))
        return
    print(f"  {name}: {share:.1%} of this machine's CPU time was taken by the hypervisor (steal) while it ran"
          + ("; the figures above are slowed by it" if share >= 0.02 else ""))
