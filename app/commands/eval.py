"""`midget eval`: FID_k, FID_g, Div_k, Div_g, BA and BC of generated dances against real
ones, printed in the layout of the paper's Table 1 with a Ground Truth row, then the
physical checks of the same rows (PFC, bone-length CV, foot sliding, ground penetration,
jitter), then the dance's energy (joint speed, how often and how far the pose changes, the
distance between the dances, the style each dance resembles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.commands.generate import add_dance_args, dance_options
from midget.device import add_device_arg
from midget.errors import MidgetError
from midget.metrics.kinetic import ENERGY_MODES
from midget.metrics.sources import SPLIT_CHOICES
from midget.options import GenerationOptions


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="score generated dances (FID_k, FID_g, Div_k, Div_g, BA, BC; PFC, bone CV, "
                     "foot sliding, penetration, jitter; speed, pose change, variety)",
        description="Score generated dances against real ones as the published AIST++ numbers "
        "were computed: features of the first 1200 frames (60 fps, y-up, joint 0 of frame 0 "
        "at the origin), normalised with the real reference set's statistics; BA/BC over the "
        "full length with sigma = 3 frames. A second table gives the physical checks over the full "
        "length: EDGE's PFC, bone-length CV, toe sliding on the floor (y = 0), ground penetration "
        "and jitter (docs/metrics.md); a third the dance's energy: joint speed, how often and how far "
        "the pose changes, the distance between the dances and whether each is closest to real dances "
        "of its song's style. With --real aistpp:PATH the reference set is every "
        "usable sequence of the dataset and the split's sequences form the Ground Truth row; "
        "with a directory, its files are both.")
    p.add_argument("--generated", required=True, metavar="DIR_OR_BUNDLE",
                   help="directory of motion files (.npz, .pkl, .bvh, .csv; matched to real "
                   "sequences by name), or a model bundle to generate from for each song")
    p.add_argument("--real", required=True, metavar="aistpp:PATH|DIR",
                   help="AIST++-layout dataset, or a directory of real motion files")
    p.add_argument("--split", default="test", choices=SPLIT_CHOICES,
                   help="the real sequences evaluated (aistpp only; testval = test + val, "
                   "the protocol of Bailando and MIDGET); default test")
    p.add_argument("--json", dest="json_out", metavar="OUT", help="also write the report as JSON")
    p.add_argument("--plot", dest="plot_dir", metavar="DIR",
                   help="write a beat-alignment PNG per generated dance with music beats")
    p.add_argument("--up", choices=("y", "z"), default="y",
                   help="up axis of .npz and .csv files (AIST++ .pkl and .bvh are y-up); default y")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate of .csv files (required for them; other files state theirs)")
    p.add_argument("--energy", choices=ENERGY_MODES, default="faithful",
                   help="energy expenditure as in the reference code (faithful, comparable with "
                   "published numbers) or with its precedence slip fixed (corrected)")
    p.add_argument("--baselines", action="store_true",
                   help="with a model bundle and aistpp: data, add rows for random codes through the "
                        "bundle's decoder and nearest-music retrieval of a training dance")
    add_device_arg(p)
    p.add_argument("--skip-beats", action="store_true",
                   help="do not look up music beats (BA and BC become n/a)")
    p.add_argument("--shifts", type=int, default=0, metavar="N",
                   help="also print each row's BA with the dances moved -N..+N frames against the "
                        "music: a dance that follows the beat peaks at 0, one that does not is flat")
    add_dance_args(p, EVAL_DANCE_FIELDS)
    p.set_defaults(func=run)


EVAL_DANCE_FIELDS = ("temperature", "top_k", "beat_guide", "foot_lock", "smooth", "style", "precision")
# what --generated BUNDLE's dances take; each song's dance has seed k, the k-th of the split


def _progress(desc: str):
    from tqdm import tqdm

    return lambda items: tqdm(items, desc=desc, unit="seq", leave=False)


def _is_bundle(path: Path) -> bool:
    return path.is_dir() and (path / "bundle.json").is_file()


def _shipped_name(spec: str, path: Path) -> bool:
    """A shipped bundle's bare name (``default``) that a directory here without motion files
    happens to share (e.g. a run directory called default): the name wins."""
    from midget.bundle import available
    from midget.metrics.sources import MOTION_EXTS

    return (spec in available() and path.is_dir()
            and not any(p.suffix.lower() in MOTION_EXTS for p in path.iterdir()))


def _names_bundle(spec: str) -> bool:
    """--generated names a model bundle (directory or shipped name), not a directory of motions."""
    path = Path(spec)
    return _is_bundle(path) or not path.exists() or _shipped_name(spec, path)


def generate_from_bundle(spec: str, real, device="cpu", options: GenerationOptions | None = None) -> dict:
    """Generate a dance for the song of every sequence of the evaluated split with the
    model bundle `spec` (a bundle directory or name), seed k for the k-th sequence
    (`dances_for_split`); returns name -> joints (60 fps, y-up)."""
    try:
        from midget.bundle import load_bundle
        from midget.generate import dances_for_split
    except ImportError as exc:
        what = "generating from a bundle" if Path(spec).exists() else \
            "no such directory of motions; as a bundle name, generating"
        raise MidgetError(f"{spec}: {what} needs midget.bundle and midget.generate ({exc})") from None

    options = options or GenerationOptions()
    bundle = load_bundle(spec, device=device, precision=options.precision)
    return dances_for_split(bundle, real, options, _progress("generating"), label=spec)


def _generated(args, real, from_bundle: bool, options: GenerationOptions) -> dict:
    from midget.metrics.sources import load_motion_dir

    path = Path(args.generated)
    if from_bundle:
        return generate_from_bundle(args.generated, real, args.device, options)
    if not path.is_dir():
        raise MidgetError(f"{path}: expected a directory of motion files or a model bundle")
    return load_motion_dir(path, args.up, args.fps)


def _plots(generated: dict, beats: dict, out_dir: Path) -> int:
    from midget.metrics.plot import plot_beat_alignment

    if not out_dir.is_dir():
        try:
            out_dir.mkdir(parents=True)
        except OSError as exc:
            raise MidgetError(f"{out_dir}: cannot create ({exc.strerror})") from None
    for name, joints in generated.items():
        plot_beat_alignment(joints, beats.get(name), out_dir / f"{name}.png", title=name)
    return len(generated)


def baseline_rows(spec: str, real, generated: dict, device="cpu") -> dict:
    """label -> dances of the baselines (midget.metrics.baselines) for the evaluated songs."""
    from midget.bundle import load_bundle
    from midget.data.aistpp import AISTDataset
    from midget.metrics import baselines as B
    from midget.train.loop import default_cache_dir

    bundle = load_bundle(spec, device=device)
    lengths = {n: len(j) for n, j in generated.items()}
    train_names = [n for n in AISTDataset(real.root).names("train") if n in real.reference]
    if not train_names:
        raise MidgetError(f"{real.root}: no training sequences for the retrieval baseline")
    songs = {n: real.music_file(n) for n in generated}
    retrieved, _ = B.retrieval_dances(songs, lengths, {n: real.reference[n] for n in train_names},
                                      {n: real.music_file(n) for n in train_names},
                                      bundle.cfg.features, default_cache_dir() / "features")
    return {"Random codes": B.random_code_dances(bundle, lengths),
            "Retrieval (nearest music)": retrieved}


def shift_table(rows: dict, real, n: int) -> str:
    """Mean BA per row with the dances moved by -n..n frames (every n/6-th shift)."""
    from midget.beats import beat_align_by_shift
    from midget.metrics.sources import generated_beats

    if n < 1:
        raise MidgetError(f"--shifts must be at least 1, got {n}")
    step = max(1, n // 6)
    shifts = list(range(-(n // step) * step, n + 1, step))
    width = max(len(k) for k in rows) + 2
    lines = [f"BA with the dances moved by s frames against the music beats (s > 0: later)",
             "s".ljust(width) + "".join(f"{s:>+7d}" for s in shifts)]
    for label, dances in rows.items():
        beats, _ = generated_beats(dances, real)
        scores = [beat_align_by_shift(beats[k], dances[k], shifts) for k in dances if k in beats]
        if not scores:
            continue
        mean = np.nanmean(np.stack(scores), axis=0)
        lines.append(label.ljust(width) + "".join(f"{v:7.3f}" for v in mean))
    return "\n".join(lines)


def run(args) -> int:
    from midget.metrics.sources import generated_beats, evaluate_against, open_real

    from midget.device import resolve_device

    args.device = resolve_device(args.device)
    options = dance_options(args)
    if args.shifts < 0:
        raise MidgetError(f"--shifts must be 0 (off) or more, got {args.shifts}")
    if args.fps is not None and args.fps <= 0:
        raise MidgetError(f"--fps must be positive, got {args.fps}")
    if args.baselines and not args.real.startswith("aistpp:"):
        raise MidgetError("--baselines needs --real aistpp:PATH (its train split is the retrieval pool)")
    from_bundle = _names_bundle(args.generated)
    if args.baselines and not from_bundle:
        raise MidgetError(f"{args.generated}: --baselines needs a model bundle (its decoder makes the random-code row)")
    if from_bundle:     # the bundle's own guidance, said in the table's footer
        from midget.bundle import read_info
        options = options.for_bundle(read_info(args.generated))
    real = open_real(args.real, args.split, args.up, args.fps, progress=_progress("real"))
    generated = _generated(args, real, from_bundle, options)
    label = f"Generated ({Path(args.generated).name})"
    report = evaluate_against(generated, real, energy=args.energy, with_beats=not args.skip_beats,
                              label=label)
    baselines = baseline_rows(args.generated, real, generated, args.device) if args.baselines else {}
    for row, dances in baselines.items():
        extra = evaluate_against(dances, real, energy=args.energy, with_beats=not args.skip_beats, label=row)
        report.rows[row] = extra.rows[row]
        report.per_sequence += [r for r in extra.per_sequence if r["row"] == row]
    print(report.table())
    print(report.physical_table())
    print(report.energy_table())
    if args.shifts:
        rows = {"Ground Truth": {n: real.reference[n] for n in real.split_names}, label: generated, **baselines}
        print(shift_table(rows, real, args.shifts))
    missing = report.settings["without_music"]
    split = args.split if args.real.startswith("aistpp:") else "every file"
    print(f"reference: {report.n_reference} real sequences from {args.real}; ground truth: "
          f"{report.settings['split_size']} ({split}); generated: {len(generated)}; "
          f"energy: {args.energy}" + (f"; {options.summary()}" if from_bundle else ""))
    if missing:
        print(f"no music beats for {len(missing)} generated: {', '.join(missing[:5])}"
              + (" ..." if len(missing) > 5 else ""))
    if args.json_out:
        out = Path(args.json_out)
        try:
            out.write_text(report.dumps() + "\n")
        except OSError as exc:
            raise MidgetError(f"{out}: cannot write ({exc.strerror})") from None
        print(f"wrote {out}")
    if args.plot_dir:
        beats = generated_beats(generated, real)[0] if not args.skip_beats else {}
        n = _plots(generated, beats, Path(args.plot_dir))
        print(f"wrote {n} beat-alignment figures to {args.plot_dir}")
    return 0
