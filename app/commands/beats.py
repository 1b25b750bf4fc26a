"""`midget beats [FILE_OR_DIR ...] --reference beats.json`: the causal beat flags of each
beat tracker scored against offline reference beats, per track and on average.

`--transitions` scores them through non-stationary cases built from the reference's steady
tracks instead (midget/audio/transitions.py: a crossfade between songs 20-30 % apart in tempo,
a tempo ramp, a 16-bar breakdown without drums, silence then music): the time to re-lock
(F >= 0.8 over the next 8 s), the beats lost and the octave slips. `--dance BUNDLE` also runs
the live engine (virtual time) over every case and reports its faults and how fast the pose
moves through the transition (the dance must not stall)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from midget.errors import MidgetError


def register(sub) -> None:
    p = sub.add_parser(
        "beats", help="score the frontend's causal beat flags against reference beats",
        description="Run the causal music frontend with each beat tracker over audio files and "
        "score its beat flags against offline reference beats (a JSON as "
        "docs/tools/reference_beats.py writes it): F-measure within +-WINDOW after the first "
        "SKIP seconds, tempo (from the inter-beat intervals) against the reference's, octave "
        "errors. With no FILE_OR_DIR every track of the reference is scored.")
    p.add_argument("paths", nargs="*", metavar="FILE_OR_DIR",
                   help="audio files, or directories holding them, listed in the reference")
    p.add_argument("--reference", required=True, help="JSON of reference beats per track")
    p.add_argument("--trackers", default="grid,pll,learned", metavar="LIST",
                   help="FeatureConfig.beat_tracker values to score (default grid,pll,learned)")
    p.add_argument("--window", type=float, default=70.0, help="match window, +- ms (default 70)")
    p.add_argument("--skip", type=float, default=8.0, help="seconds not scored at the start (default 8)")
    p.add_argument("--tol", type=float, default=4.0, help="tempo tolerance, percent (default 4)")
    p.add_argument("--json", metavar="OUT", help="also write every track's scores to this JSON file")
    p.add_argument("--transitions", action="store_true",
                   help="score constructed transitions (crossfade, tempo ramp, breakdown, silence then "
                        "music) built from the reference's steady tracks instead of the tracks themselves")
    p.add_argument("--cases", type=int, default=4, metavar="N", help="with --transitions: cases of each kind (default 4)")
    p.add_argument("--dance", default=None, metavar="BUNDLE",
                   help="with --transitions: also run the live engine with this model over each case")
    p.add_argument("--dance-tracker", default=None, metavar="NAME",
                   help="with --dance: the model's frontend with this beat tracker instead of its own (a what-if)")
    p.set_defaults(func=run)


def select_tracks(reference: list[dict], paths: list[str], ref_name: str) -> list[dict]:
    """The reference tracks named by `paths` (files, or directories holding them); all
    of them when `paths` is empty."""
    if not paths:
        return reference
    by_path = {Path(t["path"]).resolve(): t for t in reference}
    chosen: dict[Path, dict] = {}
    for given in paths:
        p = Path(given).resolve()
        if p.is_dir():
            inside = [t for q, t in by_path.items() if p in q.parents]
            if not inside:
                raise MidgetError(f"{given}: no track of {ref_name} lies in this directory")
            chosen.update((Path(t["path"]).resolve(), t) for t in inside)
        elif p in by_path:
            chosen[p] = by_path[p]
        elif p.exists():
            raise MidgetError(f"{given}: not in the reference {ref_name}")
        else:
            raise MidgetError(f"{given}: no such file or directory")
    return [t for t in reference if Path(t["path"]).resolve() in chosen]


def _trackers(spec: str) -> dict:
    from midget.audio.features import BEAT_TRACKERS
    from midget.config import FeatureConfig

    names = [n.strip() for n in spec.split(",") if n.strip()]
    bad = [n for n in names if n not in BEAT_TRACKERS]
    if bad or not names:
        raise MidgetError(f"--trackers: unknown tracker {bad[0] if bad else '(none)'!r}; "
                          f"known: {', '.join(BEAT_TRACKERS)}")
    return {n: FeatureConfig(beat_tracker=n) for n in names}


def run(args) -> int:
    from midget.audio.beateval import OCTAVE, evaluate_file, load_reference, summarise

    if not args.window > 0 or args.skip < 0 or not args.tol > 0:
        raise MidgetError("--window and --tol must be positive and --skip not negative")
    trackers = _trackers(args.trackers)
    tracks = select_tracks(load_reference(args.reference), args.paths, args.reference)
    if args.transitions:
        return run_transitions(args, trackers, tracks)
    if args.dance:
        raise MidgetError("--dance needs --transitions")
    print(f"beat flags against {args.reference}: F within +-{args.window:g} ms after {args.skip:g} s; "
          f"tempo from the inter-beat intervals, within {args.tol:g}% counts as ok")
    print(f"{'track':24s} {'group':10s} {'ref BPM':>7s}  " +
          "  ".join(f"{n + ' F':>8s} {'BPM':>6s} {'ratio':>5s} {'':5s} {'ms':>4s}" for n in trackers))
    rows, skipped = [], []
    for t in tracks:
        try:
            s = evaluate_file(t["path"], t["beats"], trackers, args.window / 1000.0, args.skip, args.tol / 100.0,
                              t.get("seconds"))
        except MidgetError as exc:           # an unreadable file: named, and the others still scored
            print(f"{t['name'][:24]:24s} {t['group'][:10]:10s} skipped: {exc}", flush=True)
            skipped.append({"name": t["name"], "path": t["path"], "error": str(exc)})
            continue
        ref_bpm = next(iter(s.values()))["ref_bpm"]
        print(f"{t['name'][:24]:24s} {t['group'][:10]:10s} {ref_bpm:7.1f}  " +
              "  ".join(f"{r['f']:8.3f} {r['bpm']:6.1f} {r['ratio']:5.2f} {r['tempo']:5s} {r['offset_ms']:+4.0f}"
                        for r in s.values()),
              flush=True)
        rows.append({"name": t["name"], "group": t["group"], "path": t["path"], "scores": s})
    summary = _print_summary(rows, trackers, OCTAVE, summarise)
    if skipped:
        print(f"{len(skipped)} track(s) skipped (unreadable): " + ", ".join(t["name"] for t in skipped))
    if args.json:
        out = {"reference": args.reference, "tracks": rows, "skipped": skipped, "summary": summary}
        try:
            Path(args.json).write_text(json.dumps(_plain(out), indent=1, allow_nan=False))
        except OSError as exc:
            raise MidgetError(f"{args.json}: cannot write ({exc.strerror or exc})") from None
    return 1 if skipped else 0


def _plain(obj):
    """`obj` with NaN floats (no matches, no offset) as null: strict JSON."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_plain(v) for v in obj]
    return None if isinstance(obj, float) and obj != obj else obj


def _print_summary(rows, trackers, octave, summarise) -> dict:
    groups = sorted({r["group"] for r in rows})
    summary = {}
    print(f"\n{'means':24s} {'tracks':>6s}  " + "  ".join(f"{n + ' F':>8s} {'P':>5s} {'R':>5s} {'tempo ok':>8s} "
                                                       f"{'octave':>6s}" for n in trackers))
    for g in [*groups, "all"]:
        sel = [r for r in rows if g == "all" or r["group"] == g]
        summary[g] = {n: summarise([r["scores"][n] for r in sel]) for n in trackers}
        print(f"{g[:24]:24s} {len(sel):6d}  " + "  ".join(
            f"{m['f']:8.3f} {m['precision']:5.2f} {m['recall']:5.2f} {m['tempo_ok']:8.0%} {m['octave']:6d}"
            for m in summary[g].values()))
    print(f"(ms: median flag - reference beat of the matches; octave: tempo {' or '.join(octave)} the reference's)")
    return summary


# ---------------------------------------------------------------- --transitions

SPEED_WINDOW_S = 1.0      # the pose's speed is averaged over windows this long
STALL_SPEED = 0.05        # m/s: a window below this mean joint speed counts as a stall


def pose_speed(joints, fps: float = 60.0) -> np.ndarray:
    """Mean joint speed (m/s) of (T, 24, 3) joints over consecutive SPEED_WINDOW_S windows."""
    v = np.linalg.norm(np.diff(joints, axis=0), axis=-1).mean(-1) * fps          # (T - 1,)
    n = int(SPEED_WINDOW_S * fps)
    k = len(v) // n
    return v[:k * n].reshape(k, n).mean(1)


def dance_through(bundle, case, tracker: str | None = None) -> dict:
    """The live engine (virtual time) over a case: its faults and the pose's speed, overall
    and in the windows from 4 s before the transition to 8 s after it."""
    import dataclasses

    from app.audio_input import ArraySource
    from app.engine import Engine

    if tracker is not None:
        bundle.cfg = dataclasses.replace(bundle.cfg, features=dataclasses.replace(bundle.cfg.features,
                                                                                 beat_tracker=tracker))
    chunks = []
    engine = Engine(bundle, ArraySource(case.audio, case.sr), on_chunk=lambda c, _s: chunks.extend(c))
    engine.run_virtual()
    joints = np.concatenate([c.joints[0] for c in sorted(chunks, key=lambda c: c.index)])   # (T, 24, 3)
    speed = pose_speed(joints)
    lo, hi = int(max(case.t0 - case.before_s - 4.0, 0)), int(case.t0 + 8.0)
    near = speed[lo:hi]
    s = engine.stats
    return {"steps": s.steps, "dropped": s.dropped, "errors": s.errors, "bad_chunks": s.bad_chunks,
            "speed": float(speed.mean()), "speed_min_near": float(near.min()) if len(near) else 0.0,
            "speed_near": float(near.mean()) if len(near) else 0.0,
            "stalls": int((speed < STALL_SPEED).sum())}


def run_transitions(args, trackers: dict, tracks: list[dict]) -> int:
    from midget.audio.beateval import flag_times, transition_scores
    from midget.audio.features import BEAT_FLAG, MusicFrontend, column
    from midget.audio.io import load_audio
    from midget.audio.transitions import build, pick_cases

    if args.cases < 1:
        raise MidgetError(f"--cases must be at least 1, got {args.cases}")
    chosen = pick_cases(tracks, args.cases)
    if not chosen:
        raise MidgetError(f"{args.reference}: no steady track to build a transition on "
                          "(80 s of beats, intervals within 5 %)")
    bundle = None
    if args.dance:
        from midget.bundle import load_bundle
        bundle = load_bundle(args.dance)
    sr = 44100
    audio = {}
    print(f"transitions built from {args.reference}: re-lock = seconds after the transition until F >= 0.8 "
          f"over the next 8 s (+-{args.window:g} ms); lost = reference beats unmatched until then; "
          f"octave = 4 s windows at x2 or x1/2")
    print(f"{'case':20s} {'tracks':44s} " + "  ".join(f"{n + ' relock':>13s} {'lost':>4s} {'oct':>3s}" for n in trackers)
          + ("   dance: steps faults speed m/s (near, min near) stalls" if bundle else ""))
    rows = []
    for kind, tr in chosen:
        for t in tr:
            if t["name"] not in audio:
                x, file_sr = load_audio(t["path"], sr=sr)
                audio[t["name"]] = x
        case = build(kind, tr, audio, sr)
        scores = {}
        for name, cfg in trackers.items():
            flags = MusicFrontend(cfg).extract(case.audio, case.sr)[:, column(cfg, BEAT_FLAG)]
            scores[name] = transition_scores(flag_times(flags, cfg.fps), case.beats, case.t0, case.before_s,
                                             window=args.window / 1000.0, tol=args.tol / 100.0)
        row = {"kind": kind, "name": case.name, "t0": case.t0, "note": case.note, "scores": scores}
        line = f"{kind:20s} {case.name[:44]:44s} " + "  ".join(
            f"{'never' if s['relock_s'] is None else format(s['relock_s'], '.2f') + ' s':>13s} {s['lost']:4d} "
            f"{s['octave']:3d}" for s in scores.values())
        if bundle is not None:
            row["dance"] = d = dance_through(bundle, case, args.dance_tracker)
            line += (f"   {d['steps']:5d} {d['dropped'] + d['errors'] + d['bad_chunks']:6d} {d['speed']:.2f} "
                     f"({d['speed_near']:.2f}, {d['speed_min_near']:.2f}) {d['stalls']:3d}")
        print(line, flush=True)
        rows.append(row)
    summary = {}
    print(f"\n{'means':65s} " + "  ".join(f"{n + ' relock':>13s} {'lost':>4s} {'oct':>3s}" for n in trackers))
    for kind in [*dict.fromkeys(r["kind"] for r in rows), "all"]:
        sel = [r for r in rows if kind == "all" or r["kind"] == kind]
        summary[kind] = {}
        cells = []
        for n in trackers:
            rel = [r["scores"][n]["relock_s"] for r in sel]
            ok = [x for x in rel if x is not None]
            summary[kind][n] = {"cases": len(sel), "relocked": len(ok), "relock_s_mean": float(np.mean(ok)) if ok else None,
                                "relock_s_max": float(np.max(ok)) if ok else None,
                                "within_4s": int(sum(x <= 4.0 for x in ok)),
                                "lost": float(np.mean([r["scores"][n]["lost"] for r in sel])),
                                "octave": int(sum(r["scores"][n]["octave"] for r in sel))}
            m = summary[kind][n]
            cells.append(f"{m['within_4s']:>5d}/{len(sel)} <= 4 s {m['lost']:4.1f} {m['octave']:3d}")
        print(f"{kind:65s} " + "  ".join(cells))
    if args.json:
        out = {"reference": args.reference, "cases": rows, "summary": summary}
        try:
            Path(args.json).write_text(json.dumps(_plain(out), indent=1, allow_nan=False))
        except OSError as exc:
            raise MidgetError(f"{args.json}: cannot write ({exc.strerror or exc})") from None
    return 0
