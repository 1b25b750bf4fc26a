"""The dance's BA against a tapped or external beat clock, beside its BA on the synthetic test
songs with their known beats (docs/beat-clock.md, "VJ controls").

    .venv/bin/python docs/tools/clock_ba.py --synth corpora/synth600 --songs 15 [--real cache/refs/tune.json]

For each of the first N songs of the corpus's test split (one dancer, seed 0, the bundle's own
guidance):

- known: the plain session; BA against the song's exact beats (what `midget eval` reports);
- external: an external clock (BeatControl "bpm" at the song's median tempo, one "beat" on its
  first beat after 1 s), as `--clock-osc` gives it; BA against that clock's beat flags;
- tapped: four taps on the song's beats 2-5 with 10 ms of jitter (seeded), the tracker then
  following the music from that lock; BA against the resulting flags.

With --real, the same external clock on real tracks (their first 60 s, the reference's tempo
and first beat): BA against the clock's flags. The flags are the frontend's (the `beat` column
the session computed), so the BA is against exactly what the dance was given.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from midget.audio.beatcontrol import BeatControl  # noqa: E402
from midget.audio.features import BEAT_FLAG, column  # noqa: E402
from midget.audio.io import load_audio  # noqa: E402
from midget.beats import beat_align_score, beat_frames, clip_to_motion, motion_beats  # noqa: E402
from midget.bundle import load_bundle  # noqa: E402
from midget.generate import DanceSession, chunks_to_motion  # noqa: E402
from midget.options import GenerationOptions  # noqa: E402


def dance(bundle, audio, sr, commands=()):
    """(joints (T, 24, 3), beat flag frames) of one session over `audio` with clock commands
    [(seconds, kind, value)]."""
    session = DanceSession(bundle, GenerationOptions())
    control = BeatControl(bundle.cfg.features.fps)
    session.frontend.control = control
    for at, kind, value in commands:
        control.command(kind, at * bundle.cfg.features.fps, value)
    feats = []
    push, flush = session.frontend.push, session.frontend.flush
    session.frontend.push = lambda s, r: (lambda f: (feats.append(f), f)[1])(push(s, r))
    session.frontend.flush = lambda: (lambda f: (feats.append(f), f)[1])(flush())
    chunks = []
    block = 1 << 14
    for i in range(0, len(audio), block):
        chunks += session.push(audio[i:i + block], sr)
    chunks += session.flush()
    frames = int(np.ceil(len(audio) / sr * 60))
    joints = chunks_to_motion(chunks, frames=frames).joints
    F = np.concatenate(feats)
    flags = np.flatnonzero(F[:, column(bundle.cfg.features, BEAT_FLAG)] > 0.5)
    return joints, flags


def ba(music_frames, joints) -> float:
    return beat_align_score(clip_to_motion(np.asarray(music_frames), len(joints)), motion_beats(joints))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--synth", required=True)
    ap.add_argument("--songs", type=int, default=15)
    ap.add_argument("--bundle", default="default")
    ap.add_argument("--real", default=None, help="reference beats of real tracks (external clock on each)")
    ap.add_argument("--real-tracks", type=int, default=8)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    bundle = load_bundle(args.bundle)
    corpus = Path(args.synth)
    names = (corpus / "splits" / "crossmodal_test.txt").read_text().split()
    songs = []
    for n in names:
        m = n.split("_")[4]
        if m not in [s for s, _ in songs]:
            songs.append((m, n))
    rng = np.random.default_rng(0)
    rows = []
    for m, n in songs[:args.songs]:
        beats = np.asarray(json.loads((corpus / "beats" / f"{n}.json").read_text())["beats"])
        audio, sr = load_audio(corpus / "wavs" / f"{m}.wav")
        joints, _ = dance(bundle, audio, sr)
        known = ba(beat_frames(beats), joints)
        bpm = 60.0 / float(np.median(np.diff(beats)))
        first = float(beats[beats >= 1.0][0])
        joints, flags = dance(bundle, audio, sr, [(0.0, "bpm", bpm), (first, "beat", None)])
        external = ba(flags, joints)
        taps = beats[2:6] + rng.normal(0.0, 0.01, 4)
        joints, flags_t = dance(bundle, audio, sr, [(t, "tap", None) for t in taps])
        tapped = ba(flags_t, joints)
        rows.append({"song": m, "known": known, "external": external, "tapped": tapped, "bpm": bpm})
        print(f"{m}  {bpm:6.1f} BPM  BA known {known:.3f}  external {external:.3f}  tapped {tapped:.3f}", flush=True)
    real = []
    if args.real:
        for t in json.loads(Path(args.real).read_text())["tracks"][:args.real_tracks]:
            beats = np.asarray(t["beats"])
            audio, sr = load_audio(t["path"])
            audio = audio[:60 * sr]
            b = beats[(beats >= 8.0) & (beats < 60.0)]
            bpm = 60.0 / float(np.median(np.diff(b)))
            joints, flags = dance(bundle, audio, sr, [(0.0, "bpm", bpm), (float(b[0]), "beat", None)])
            real.append({"track": t["name"], "external": ba(flags, joints), "bpm": bpm})
            print(f"{t['name'][:30]:30s} {bpm:6.1f} BPM  BA external {real[-1]['external']:.3f}", flush=True)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("known", "external", "tapped")}
    print(f"means over {len(rows)} synthetic songs: known {mean['known']:.3f}  external {mean['external']:.3f}  "
          f"tapped {mean['tapped']:.3f}")
    if real:
        print(f"external clock on {len(real)} real tracks: {np.mean([r['external'] for r in real]):.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"synthetic": rows, "real": real, "means": mean}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
