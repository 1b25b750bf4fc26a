"""The figures of docs/retime.md: energy, toe sliding and beat alignment of a re-timed corpus
against its sources and the synthetic corpus.

    .venv/bin/python docs/tools/retime_figures.py --retimed corpora/retime \
        --sources corpora/dwm corpora/cmu-salsa --synthetic corpora/synth-300x20 [more synthetic corpora]

For every dance of each corpus (joints by FK of its SMPL parameters, 60 fps): the energy
statistics of midget/metrics/energy.py (mean joint speed, share of 1 s steps whose pose moves
more than 10 cm RMS, 4 s-window pose spread), jitter and toe sliding (midget/metrics/physical.py: the
mean of the dances', and pooled over every toe step on the floor), per style for the re-timed
and the synthetic corpora; for the re-timed corpus also BA against its song's beats at the true
time and moved by half a beat (chance), BA split into song beats at segment boundaries and
inside segments, the warps (knots and middles) and the playback speeds (with the dips), the joins, and the toe sliding of the source frames it
plays. Prints a JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from midget.beats import beat_align_by_shift, clip_to_motion, load_beats_json, motion_beats  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402
from midget.data.genres import style_of  # noqa: E402
from midget.metrics.energy import energy_scores  # noqa: E402
from midget.metrics.physical import TOES, foot_contact, foot_sliding, jitter  # noqa: E402


def toe_steps(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T-1, 2) toes on the floor, (T-1, 2) their horizontal speed m/s (as `foot_sliding`)."""
    on = foot_contact(joints)
    toes = joints[:, TOES][..., [0, 2]]
    return on, np.linalg.norm(toes[1:] - toes[:-1], axis=-1) * 60


def played_source_slide(root: Path, sources: list[Path]) -> float:
    """Toe sliding of the source frames the re-timed dances play (each segment's source frames,
    as often as they are played): the sources' own sliding on the same motion."""
    where = {n: ds for ds in (AISTDataset(s) for s in sources) for n in ds.names("all")}
    steps, total, count = {}, 0.0, 0
    for f in sorted((root / "beats").glob("*.json")):
        for s in json.loads(f.read_text())["retime"]["segments"]:
            name = s["source"]
            if name not in steps:
                steps[name] = toe_steps(where[name].load(name).joints)
            on, speed = steps[name]
            a, b = s["source_frames"]
            total += float(speed[a:b][on[a:b]].sum())
            count += int(on[a:b].sum())
    return round(total / count, 4)


def corpus_figures(root: Path, with_ba: bool = False, by_style: bool = False) -> dict:
    ds = AISTDataset(root)
    rows, slide, ba0, ba_half, warp, speeds, joins, dips = [], [], [], [], [], [], [], 0
    kinds = {"boundary": [], "inner": []}
    pooled = [0.0, 0]
    for name in ds.names("all"):
        seq = ds.load(name)
        j = seq.joints
        rows.append({**energy_scores(j), "style": style_of(name), "jitter": jitter(j)})
        s = foot_sliding(j).speed
        if s is not None:
            slide.append(s)
        on, speed = toe_steps(j)
        pooled[0] += float(speed[on].sum())
        pooled[1] += int(on.sum())
        if with_ba and seq.beats_path is not None:
            beats = clip_to_motion(load_beats_json(seq.beats_path), len(j))
            half = int(round(np.median(np.diff(beats)) / 2))
            ba = beat_align_by_shift(beats, j, [0, half, -half])
            ba0.append(ba[0])
            ba_half.append(ba[1:].mean())
            segs = json.loads(seq.beats_path.read_text())["retime"]["segments"]
            starts = np.array([s["frames"][0] for s in segs])
            m = motion_beats(j)
            for b in beats:                      # a segment boundary, or a beat inside a segment
                near = np.exp(-np.min(np.abs(m - b)) ** 2 / 18.0) if len(m) else 0.0
                kinds["boundary" if np.min(np.abs(starts - b)) <= 0.5 else "inner"].append(near)
            for s in segs:
                warp += s.get("warp_range", s["speed_range"])   # knots and middle (older corpora: with dips)
                speeds += s["speed_range"]
                dips += len(s["dips"])
                if "join" in s:
                    joins.append(s["join"])
    mean = lambda k: round(float(np.nanmean([r[k] for r in rows])), 4)  # noqa: E731
    out = {"dances": len(rows), "joint_speed": mean("joint_speed"),
           "pose_change": mean("pose_change"), "pose_spread": mean("pose_spread"),
           "toe_slide": round(float(np.mean(slide)), 4) if slide else None,
           "jitter": mean("jitter"), "toe_slide_pooled": round(pooled[0] / pooled[1], 4) if pooled[1] else None}
    if by_style:
        out["by_style"] = {st: [round(float(np.nanmean([r[k] for r in rows if r["style"] == st])), 4)
                                for k in ("joint_speed", "pose_change", "pose_spread")]
                           for st in sorted({r["style"] for r in rows})}
    if with_ba:
        out.update(ba=round(float(np.mean(ba0)), 4), ba_half_beat_shift=round(float(np.mean(ba_half)), 4),
                   ba_p10=round(float(np.percentile(ba0, 10)), 4),
                   ba_by_beat={k: [len(v), round(float(np.mean(v)), 4)] for k, v in kinds.items()},
                   warp_min_max=[round(min(warp), 4), round(max(warp), 4)],
                   speed_p1_p99=[round(float(x), 4) for x in np.percentile(speeds, [1, 99])],
                   speed_min_max=[round(min(speeds), 4), round(max(speeds), 4)], dips=dips,
                   joins=len(joins), joins_out_of_bound=sum(1 for x in joins if x.get("out_of_bound")),
                   join_pose_p50_p90_max=[round(float(x), 4) for x in
                                          np.percentile([x["pose"] for x in joins], [50, 90, 100])],
                   join_velocity_p50_p90_max=[round(float(x), 4) for x in
                                              np.percentile([x["velocity"] for x in joins], [50, 90, 100])])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--retimed", required=True)
    ap.add_argument("--sources", nargs="+", required=True)
    ap.add_argument("--synthetic", nargs="+", required=True, help="synthetic corpora (per style as well)")
    args = ap.parse_args(argv)
    res = {"retimed": corpus_figures(Path(args.retimed), with_ba=True, by_style=True)}
    res["retimed"]["toe_slide_of_the_source_frames_played"] = played_source_slide(
        Path(args.retimed), [Path(s) for s in args.sources])
    for s in args.sources:
        res[Path(s).name] = corpus_figures(Path(s))
    for s in args.synthetic:
        res[Path(s).name] = corpus_figures(Path(s), by_style=True)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
