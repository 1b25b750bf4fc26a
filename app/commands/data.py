"""`midget data synth`: write the built-in synthetic corpus (AIST++ layout);
`midget data import-bvh`: import real motion capture as a corpus with music on its tempo map;
`midget data import-dwm`: import Dance with Melody (real dance with its music) as a corpus;
`midget data distill`: a model's own beat-guided dances as a corpus to fine-tune its GPT on;
`midget data retime`: real dance re-timed onto synthetic songs of any tempo (docs/retime.md)."""

import time

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("data", help="datasets: generate the synthetic corpus, import motion capture",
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
    s.add_argument("--vigour", type=float, default=1.0, metavar="V",
                   help="the dancers with a person's energy: moves V times bigger, arm work more "
                   "(1-2; default 1: the built-in corpus, byte for byte; docs/synthetic-data.md)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run_synth)
    b = dsub.add_parser(
        "import-bvh", help="import real motion capture (BVH) with music on its tempo map",
        description="Retarget every SUBJECT_TRIAL.bvh of DIR onto SMPL-24 (SMPL bone lengths, "
        "feet on the floor, 60 fps) and write an AIST++-layout corpus: motions/NAME.pkl, "
        "wavs/MUSIC.wav (synthetic accompaniment played on the dancers' own kinematic beats, "
        "one per trial), beats/NAME.json, splits by whole trials (13-15 test, 11-12 val) and "
        "manifest.json with the retargeting error of every file.")
    b.add_argument("dir", metavar="DIR", help="directory of .bvh files named SUBJECT_TRIAL.bvh")
    b.add_argument("--out", required=True, help="output corpus directory (new, empty or an earlier import)")
    b.add_argument("--name-map", default="cmu", help="source joint names (default cmu: the CMU/Daz skeleton)")
    b.add_argument("--style", default="latin", help="music style of the accompaniment (default latin)")
    b.add_argument("--seed", type=int, default=0, help="random seed of the music (default 0)")
    b.add_argument("--preview", metavar="PNG", default=None,
                   help="also render the first file's middle frame, source beside result, to this PNG")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=run_import_bvh)
    w = dsub.add_parser(
        "import-dwm", help="import Dance with Melody (ballroom dance captured with its music)",
        description="Read every DANCE_S_n folder of PATH (skeletons.json: 23 markers at 25 fps; "
        "config.json: where the dance starts in the song; audio.mp3: the song) and write an "
        "AIST++-layout corpus: motions/NAME.pkl (the markers mapped to SMPL-24 joints, solved "
        "onto SMPL's skeleton, 60 fps, feet on the floor), wavs/MUSIC.wav (the song cut to the "
        "dance: motion frame i plays at (start_position + i) / 25 s), splits by whole dance with "
        "every style in train and test (a style with one dance is cut 70/30 in time), "
        "splits/motion_only.txt for dances without audio, and manifest.json. docs/dwm.md has "
        "the marker map and the check of the pairing.")
    w.add_argument("path", metavar="PATH", help="directory holding the DANCE_S_n folders")
    w.add_argument("--out", required=True, help="output corpus directory (new, empty or an earlier import)")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=run_import_dwm)
    d = dsub.add_parser(
        "distill", help="a model's own beat-guided dances, as a corpus to fine-tune its GPT on",
        description="For every train dance of SOURCE, the bundle dances to the same song with beat "
        "guidance (--draws draws a step, seed SEED + k for the k-th dance) and the decoder's own "
        "motion (no foot lock, no smoothing) is written as a dance of OUT, an AIST++-layout corpus "
        "whose train split is these dances (and SOURCE's own train dances unless --no-real) and whose "
        "val and test splits are SOURCE's. `midget train gpt --init BUNDLE --data OUT` then teaches "
        "the GPT what the guidance chose (docs/beat-model.md). Rerunning continues where it stopped.")
    d.add_argument("source", metavar="SOURCE",
                   help="the corpus, as `train --data` takes it: aistpp:PATH, an AIST++-layout DIR, or synthetic"
                   "[:COUNTxSECONDS] (the built-in corpus, generated into the cache once)")
    d.add_argument("--bundle", default="default", help="the model that dances (name or path; default: default)")
    d.add_argument("--out", required=True, help="output corpus directory")
    d.add_argument("--draws", type=int, default=None,
                   help="beat guidance's draws a step (default: the bundle's, at least 2)")
    d.add_argument("--seed", type=int, default=0,
                   help="seed of the first dance, and of a synthetic SOURCE as in `train` (default 0)")
    d.add_argument("--cache", default=None, metavar="DIR",
                   help="cache for a synthetic SOURCE (default: $MIDGET_CACHE or ~/.cache/midget)")
    d.add_argument("--no-real", action="store_true", help="train split: the guided dances only")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=run_distill)
    r = dsub.add_parser(
        "retime", help="real dance re-timed onto synthetic songs of every style (motion graph)",
        description="Cut real dances at their own motion beats into a motion graph of beat-length "
        "segments (joins scored by pose and velocity gaps), and for each synthetic song walk the "
        "graph so that segment boundaries land on the song's beats, each segment time-warped by at "
        "most --max-warp; joins are blended on SMPL's skeleton (bones exact, root continuous, the "
        "foot lock's legs around each join). Writes an AIST++-layout corpus: motions/NAME.pkl, "
        "wavs/MUSIC.wav, beats/NAME.json (the song's beats and the segments used), splits by song, "
        "manifest.json with the corpus's figures. A source corpus's test and val dances are held "
        "out: they give no segment. Rerunning continues an unfinished build; a finished one is "
        "left as it is. docs/retime.md has the method and the figures.")
    r.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="a corpus in the AIST++ layout with splits (e.g. from import-dwm / import-bvh), "
                   "or a raw Dance with Melody folder or directory of SUBJECT_TRIAL.bvh files "
                   "(imported into OUT/sources first)")
    r.add_argument("--music", required=True, metavar="synthetic:N[xSECONDS]",
                   help="the songs: N synthetic songs (the built-in music engine, styles in turn) of "
                   "SECONDS each (default 32)")
    r.add_argument("--out", required=True, help="output corpus directory (new, empty or an earlier build)")
    r.add_argument("--styles", nargs="+", default=None, metavar="STYLE",
                   help="music styles, used in turn (default: all seven)")
    r.add_argument("--dancers", type=int, default=1, help="re-timed dances per song (default 1)")
    r.add_argument("--seed", type=int, default=0, help="random seed of the songs and walks (default 0)")
    r.add_argument("--max-warp", type=float, default=None,
                   help="largest time warp of a segment, as a fraction (default 0.15: 0.85-1.15x)")
    r.add_argument("--include-val", action="store_true",
                   help="let the sources' val dances give segments too (their test dances never do)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run_retime)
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
                          progress=not args.quiet, workers=max(1, args.workers), vigour=args.vigour)
    vig = f" (vigour {args.vigour:g})" if args.vigour != 1.0 else ""
    print(f"wrote {out}: {args.count} dances of {args.seconds:g} s{vig} in {time.perf_counter() - t:.1f} s")
    return 0


def run_import_bvh(args) -> int:
    from midget.data.realmotion import get_name_map, import_bvh_dir

    get_name_map(args.name_map)
    if args.preview and not args.preview.lower().endswith(".png"):
        from midget.errors import MidgetError
        raise MidgetError(f"--preview {args.preview}: expected a .png file name")
    report = import_bvh_dir(args.dir, args.out, name_map=args.name_map, style=args.style, seed=args.seed,
                            progress=not args.quiet)
    for t in report["trials"]:
        hits = ", ".join(f"{v:.2f}" for v in t["beat_hit_rate_2f"].values())
        print(f"trial {t['trial']:02d}: {t['bpm']:.1f} BPM, motion beats within 2 frames of a music beat: {hits}")
    err = report["retarget_error_mm"]
    print(f"wrote {report['out']}: {len(report['sequences'])} sequences, {len(report['trials'])} trials; "
          f"retargeting error mean {err['mean']:.1f} mm, max {err['max']:.1f} mm; {report['seconds_taken']:.1f} s")
    if args.preview:
        first = report["sequences"][0]["file"]
        preview_png(f"{args.dir}/{first}", args.preview, args.name_map)
        print(f"wrote {args.preview}: {first}, source (left) and SMPL result (right)")
    return 0


def run_import_dwm(args) -> int:
    from midget.data.dwm import import_dwm

    report = import_dwm(args.path, args.out, progress=not args.quiet)
    splits = report["splits"]
    paired = sum(1 for f in report["folders"] if f["audio"])
    minutes = ", ".join(f"{s} {m:.1f}" for s, m in report["minutes"].items())
    print(f"wrote {report['out']}: {len(report['folders'])} dances ({paired} with audio), "
          f"{len(report['sequences'])} sequences: train {len(splits['train'])}, val {len(splits['val'])}, "
          f"test {len(splits['test'])}, motion only {len(splits['motion_only'])}; minutes: {minutes}; "
          f"{report['seconds_taken']:.1f} s")
    return 0


def run_distill(args) -> int:
    from midget.bundle import load_bundle
    from midget.options import GenerationOptions
    from midget.distill import distill_corpus
    from midget.errors import MidgetError
    from midget.train.loop import resolve_data

    if args.source.startswith("mix:"):
        raise MidgetError(f"{args.source}: distill reads one corpus, not a mix")
    bundle = load_bundle(args.bundle)
    draws = GenerationOptions(beat_guide=args.draws).for_bundle(bundle.info).beat_guide
    source = resolve_data(args.source, bundle.cfg.preset, args.cache, seed=args.seed)
    t = time.perf_counter()
    m = distill_corpus(bundle, source, args.out, draws, keep_real=not args.no_real, seed=args.seed,
                       progress=not args.quiet)
    print(f"wrote {args.out}: {len(m['guided'])} guided dances ({draws} draws a step) of {bundle.name}"
          f"{'' if args.no_real else ' beside the real train dances'}; {time.perf_counter() - t:.1f} s")
    return 0


def run_retime(args) -> int:
    from dataclasses import replace

    from midget.errors import MidgetError
    from midget.retime import RetimeConfig, parse_music, retime_corpus

    songs, seconds = parse_music(args.music)
    cfg = RetimeConfig()
    if args.max_warp is not None:
        if not 0.0 < args.max_warp < 0.5:
            raise MidgetError(f"--max-warp {args.max_warp:g}: expected a fraction between 0 and 0.5")
        cfg = replace(cfg, max_warp=float(args.max_warp))
    t = time.perf_counter()
    m = retime_corpus(args.sources, args.out, songs, seconds, seed=args.seed, styles=args.styles,
                      dancers=args.dancers, include_val=args.include_val, cfg=cfg, progress=not args.quiet)
    s = m["summary"]
    if m.get("unchanged"):
        print(f"{m['out']}: already built with these arguments and sources ({s['dances']} dances, "
              f"{s['hours']:.2f} h); left as it is")
        return 0
    pose, vel = s["join_pose_m_p50_p90_p99_max"], s["join_velocity_ms_p50_p90_p99_max"]
    print(f"wrote {m['out']}: {s['dances']} dances, {s['hours']:.2f} h from {sum(i['dances'] for i in m['sources'])} "
          f"source dances ({len(m['held_out'])} held out); {s['joins_per_minute']:.1f} joins a minute "
          f"(pose gap p90 {pose[1] if pose else 0:.3f} m, velocity gap p90 {vel[1] if vel else 0:.3f} m/s); "
          f"playback speed {s['speed_min_max'][0]:.3f}-{s['speed_min_max'][1]:.3f}; BA mean {s['ba_mean']:.3f}; "
          f"{time.perf_counter() - t:.1f} s")
    return 0


def preview_png(bvh_path, png_path, name_map: str = "cmu", frame: int | None = None,
                size: tuple[int, int] = (640, 400)) -> None:
    """Render one frame of a BVH file's source joints beside its SMPL retarget (headless)."""
    from PIL import Image

    from app.renderer import Camera, Palette, Renderer  # here: moderngl loads only for a preview
    from midget.data.realmotion import retarget_file
    from midget.errors import MidgetError

    r = retarget_file(bvh_path, name_map)
    k = len(r.joints) // 2 if frame is None else frame
    src, out = r.source[k], r.joints[k].astype(np.float64)
    across = out[1] - out[2]                                 # the result's hips, right to left
    yaw = np.arctan2(across[2], across[0])                   # turn the hips onto +x: facing the camera (+z)
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    poses = [(p - np.array([out[0, 0], 0.0, out[0, 2]])) @ turn.T for p in (src, out)]
    with Renderer.headless(*size, palette=Palette(floor_y=0.0), camera=Camera(), samples=4) as ren:
        ren.camera.frame_row(2, ren.palette.spacing, size[0] / size[1])
        ren.draw(poses, colors=[(0.55, 0.6, 0.7), (1.0, 0.55, 0.2)])
        rgb = ren.read_rgb()
    try:
        Image.fromarray(rgb).quantize(256).save(png_path, optimize=True)  # a palette keeps it small
    except OSError as exc:
        raise MidgetError(f"{png_path}: cannot write ({exc.strerror})") from None
