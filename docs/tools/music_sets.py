"""The real music the learned beat activation is trained and scored on: Debian's game
soundtracks, split into train / tune / held-out (docs/beat-clock.md, "The learned clock").

    apt-get install singularity-music hyperrogue-music nexuiz-music warzone2100-music \
        wesnoth-1.16-music ufoai-music fretsonfire-songs-muldjord fretsonfire-songs-sectoid \
        planetblupi-music-ogg asc-music colobot-common-sounds drascula-music
    python docs/tools/music_sets.py --out cache/music          # writes cache/music/sets.json

Two packages keep their tracks in a zip (a Quake-style .pk3): those are unpacked under
--out. Every track of at least MIN_SECONDS that libsndfile reads is listed with its
group (the package) and its split:

- tune: singularity and hyperrogue (the 30 game tracks of the tables before; the
  decoder's settings were chosen on these);
- heldout: nexuiz (electronic), fretsonfire (rock and metal), every eighth track of
  ufoai and wesnoth from the second on (orchestral): never looked at while choosing
  anything;
- train: warzone2100, colobot, planetblupi, drascula, asc and the even tracks of ufoai
  and wesnoth: the offline reference beats of these are the training targets of the
  activation, beside the synthetic corpus's exact beats (the other odd tracks of ufoai
  and wesnoth are not used).

The dev set of the goals is tune + heldout. Nothing here is needed by the tests.
"""

from __future__ import annotations

import argparse
import json
import zipfile
from pathlib import Path

import soundfile as sf

MIN_SECONDS = 40.0
AUDIO = (".ogg", ".opus", ".mp3", ".flac", ".wav")
SOURCES = (   # (group, directory or pk3, split)
    ("singularity", "/usr/share/games/singularity/music", "tune"),
    ("hyperrogue", "/usr/share/hyperrogue/music", "tune"),
    ("nexuiz", "/usr/share/games/nexuiz/data/music.pk3", "heldout"),
    ("fretsonfire", "/usr/share/games/fretsonfire/data/songs", "heldout"),
    ("ufoai", "/usr/share/games/ufoai/base/0music.pk3", "mixed"),
    ("wesnoth", "/usr/share/games/wesnoth/1.16/data/core/music", "mixed"),
    ("warzone2100", "/usr/share/games/warzone2100/music/albums", "train"),
    ("colobot", "/usr/share/games/colobot/music", "train"),
    ("planetblupi", "/usr/share/planetblupi/music", "train"),
    ("drascula", "/usr/share/scummvm/drascula/audio", "train"),
    ("asc", "/usr/share/games/asc/music", "train"),
)


def files_of(group: str, where: Path, out: Path) -> list[Path]:
    if where.suffix == ".pk3":
        dest = out / group
        with zipfile.ZipFile(where) as z:
            for info in z.infolist():
                if info.filename.lower().endswith(AUDIO) and not (dest / info.filename).is_file():
                    z.extract(info, dest)
        where = dest
    files = sorted(p for p in where.rglob("*") if p.suffix.lower() in AUDIO)
    if group == "fretsonfire":            # a song's backing track (drums, bass, vocals), not its guitar
        files = [p for p in files if p.name == "song.ogg"]
    if group == "warzone2100":            # the original soundtrack's .ogg doubles of the .opus tracks
        files = [p for p in files if p.suffix == ".opus" or "original" not in str(p)]
    return files


def name_of(group: str, path: Path) -> str:
    return path.parent.name if group == "fretsonfire" else path.stem


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="cache/music", help="where pk3 tracks are unpacked and sets.json written")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tracks = []
    for group, where, split in SOURCES:
        if not Path(where).exists():
            print(f"{group}: {where} missing (install its package)")
            continue
        kept = []
        for p in files_of(group, Path(where), out):
            try:
                info = sf.info(str(p))
                frames = sf.SoundFile(str(p)).seek(0, sf.SEEK_END)
            except Exception as exc:  # noqa: BLE001 (a file libsndfile cannot read is left out)
                print(f"{group}: {p.name}: unreadable ({exc})")
                continue
            if frames != info.frames:
                print(f"{group}: {p.name}: truncated, left out")
                continue
            if info.duration >= MIN_SECONDS:
                kept.append(p)
        for i, p in enumerate(kept):
            # "mixed": the even tracks train, every eighth from the second is held out, the rest unused
            s = split if split != "mixed" else "train" if i % 2 == 0 else "heldout" if i % 8 == 1 else "unused"
            tracks.append({"name": f"{group}/{name_of(group, p)}", "group": group, "path": str(p.resolve()),
                           "split": s})
        print(f"{group:12s} {len(kept):3d} tracks")
    (out / "sets.json").write_text(json.dumps({"tracks": tracks}, indent=1))
    for s in ("train", "tune", "heldout", "unused"):
        print(f"{s}: {sum(t['split'] == s for t in tracks)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
