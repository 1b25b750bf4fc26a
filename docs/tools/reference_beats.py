"""Offline reference beats for `midget beats`: librosa's whole-track beat tracker.

This script is for evaluation only and runs in its own environment, not the project's
(librosa is no dependency of midget):

    python3 -m venv .venv-tools && .venv-tools/bin/pip install librosa
    .venv-tools/bin/python docs/tools/reference_beats.py -o beats.json FILE_OR_DIR ...
    .venv-tools/bin/python docs/tools/reference_beats.py --sets cache/music/sets.json \
        --seconds 180 -o heldout.json heldout          # a split of docs/tools/music_sets.py

Every audio file given (directories are searched recursively) is decoded with
soundfile (the libsndfile the project reads audio with), averaged to mono, resampled
to 22050 Hz and beat-tracked offline by `librosa.beat.beat_track` (dynamic
programming over the whole track's onset envelope: it sees the future, which the
live frontend cannot). The JSON written is

    {"tracker": "librosa X.Y beat_track", "tracks": [
        {"name": ..., "group": ..., "path": absolute path, "seconds": ...,
         "tempo": librosa's global BPM, "beats": [beat times in s, ...]}, ...]}

`group` is the dance style for the ballroom folders DANCE_<letter>_<n> (C cha-cha,
R rumba, T tango, W waltz) and `--group` (default: the parent folder's name) otherwise.

librosa's tempo estimate weighs the tempi by a log-normal prior around `start_bpm`
(120 by default), and a tempo and its double score much alike; with 120 it takes 6 of
the 30 slow waltzes at twice their tempo, against the dancers' steps (one a beat, about
86 a minute in every waltz: docs/tools/dwm_steps.py). For the ballroom folders the
prior is therefore uniform over the octave [T / sqrt 2, T sqrt 2) around the style's
competition tempo T (WDSF/DanceSport: cha-cha 30-32 bars a minute, rumba 25-27, tango
31-33 in 4/4 counting, slow waltz 28-30 in 3/4): the style fixes the metrical level,
the track's own onsets the tempo within it and the beats; `--plain` keeps librosa's
default prior for every file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import librosa
import numpy as np
import scipy.stats
import soundfile as sf

AUDIO = {".wav", ".flac", ".ogg", ".oga", ".mp3", ".aif", ".aiff"}
STYLES = {"C": "cha-cha", "R": "rumba", "T": "tango", "W": "waltz"}
STYLE_BPM = {"cha-cha": 124.0, "rumba": 104.0, "tango": 128.0, "waltz": 87.0}   # beats a minute
SR = 22050


def audio_files(paths):
    for p in map(Path, paths):
        if p.is_dir():
            yield from sorted(f for f in p.rglob("*") if f.suffix.lower() in AUDIO)
        elif p.is_file():
            yield p
        else:
            sys.exit(f"reference_beats: {p}: no such file or directory")


def name_and_group(path: Path, group: str | None) -> tuple[str, str, bool]:
    """(name, group, whether it is a ballroom folder)."""
    parts = path.parent.name.split("_")
    if len(parts) == 3 and parts[0] == "DANCE" and parts[1] in STYLES:
        return path.parent.name, STYLES[parts[1]], True
    return path.stem, group or path.parent.name, False


def track(path: Path, group: str | None, plain: bool, seconds: float | None = None,
          name: str | None = None) -> dict:
    info = sf.info(str(path))
    frames = -1 if seconds is None else int(round(seconds * info.samplerate))
    y, sr = sf.read(str(path), frames=frames, dtype="float32", always_2d=True)
    y = librosa.resample(y.mean(axis=1), orig_sr=sr, target_sr=SR, res_type="soxr_hq")
    auto_name, group, ballroom = name_and_group(path, group)
    name = name or auto_name
    prior, octave = None, None
    if ballroom and not plain:
        octave = (STYLE_BPM[group] / np.sqrt(2.0), STYLE_BPM[group] * np.sqrt(2.0))
        prior = scipy.stats.uniform(loc=octave[0], scale=octave[1] - octave[0])
    tempo, beats = librosa.beat.beat_track(y=y, sr=SR, units="time", prior=prior)
    return {"name": name, "group": group, "path": str(path.resolve()), "seconds": len(y) / SR,
            "prior_bpm": None if octave is None else [round(b, 1) for b in octave],
            "tempo": float(np.atleast_1d(tempo)[0]),
            "beats": [round(float(b), 4) for b in beats]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="offline reference beats (librosa) for midget beats")
    ap.add_argument("paths", nargs="+", help="audio files or directories")
    ap.add_argument("-o", "--output", required=True, help="the JSON to write")
    ap.add_argument("--group", help="group of the files outside ballroom folders (default: the parent folder)")
    ap.add_argument("--plain", action="store_true", help="librosa's default tempo prior for every file")
    ap.add_argument("--seconds", type=float, default=None,
                    help="track only the first SECONDS of each file (the excerpt `midget beats --seconds` scores)")
    ap.add_argument("--sets", default=None, metavar="SETS_JSON",
                    help="take the files, names and groups from docs/tools/music_sets.py's sets.json "
                         "(the paths then name the splits to take, e.g. train tune heldout)")
    args = ap.parse_args(argv)
    if args.sets:
        listed = json.loads(Path(args.sets).read_text())["tracks"]
        jobs = [(Path(t["path"]), t["group"], t["name"]) for t in listed if t["split"] in args.paths]
    else:
        jobs = [(p, args.group, None) for p in audio_files(args.paths)]
    tracks = []
    for path, group, name in jobs:
        t = track(path, group, args.plain, args.seconds, name)
        if args.sets:
            t["split"] = next(x["split"] for x in listed if x["name"] == name)
        print(f"{t['group']:12s} {t['name']:28s} {t['seconds']:6.1f} s  {t['tempo']:6.1f} BPM  "
              f"{len(t['beats'])} beats", flush=True)
        tracks.append(t)
    out = {"tracker": f"librosa {librosa.__version__} beat_track", "tracks": tracks}
    Path(args.output).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
