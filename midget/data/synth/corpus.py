"""Write a synthetic corpus in the AIST++ layout.

    OUT/motions/NAME.pkl    smpl_poses (T, 72), smpl_trans (T, 3), smpl_scaling (1,), smpl_loss
    OUT/wavs/MUSIC.wav      16-bit mono at 30720 Hz, one per track
    OUT/beats/NAME.json     ground truth: beat, downbeat and kick times, sections, tempo, moves
    OUT/splits/crossmodal_{train,val,test}.txt, ignore_list.txt
    OUT/manifest.json       the arguments and the list of sequences

Names parse as AIST++ names: ``g{code}_sBM_cAll_d{dancer}_m{code}{track}_ch{choreo}``,
e.g. ``gHS_sBM_cAll_d03_mHS0007_ch01`` with music ``wavs/mHS0007.wav``. Several dancers
dance each track; the splits are by track (music id), so no test music is in training.
Every track and every dance has its own random stream drawn from (seed, track, dance),
so the same arguments give the same bytes.
"""

from __future__ import annotations

import json
import pickle
import shutil
import wave
from pathlib import Path

import numpy as np

from midget.data.aistpp import write_splits
from midget.data.parallel import run_each
from midget.data.synth import choreo, music
from midget.errors import MidgetError

VERSION = 2          # raised whenever the same arguments give other bytes (an old corpus is rewritten)
FPS = 60
N_DANCERS = 10
MAX_VIGOUR = 2.0      # `generate_corpus(vigour=...)`: the largest accepted (measured up to it: docs/synthetic-data.md)
_SUBDIRS = ("motions", "wavs", "beats", "splits")


def _names(count: int, seed: int, styles: tuple[str, ...], dancers_per_track: int) -> list[dict]:
    """The corpus table: one entry per sequence, grouped by track."""
    rng = np.random.default_rng([seed, 0xC0])
    n_tracks = -(-count // dancers_per_track)
    rows = []
    for track in range(n_tracks):
        style = styles[track % len(styles)]
        code = music.STYLE_SPECS[style].code
        k = min(dancers_per_track, count - track * dancers_per_track)
        dancers = rng.choice(N_DANCERS, size=k, replace=False) + 1
        for ch, d in enumerate(dancers, start=1):
            rows.append({"track": track, "style": style, "music": f"m{code}{track:04d}", "dancer": int(d),
                         "choreo": ch, "name": f"g{code}_sBM_cAll_d{int(d):02d}_m{code}{track:04d}_ch{ch:02d}"})
    return rows


def _splits(n_tracks: int, seed: int) -> dict[str, set[int]]:
    """80/10/10 by track; at least one val and one test track once there are three."""
    order = np.random.default_rng([seed, 0x5B]).permutation(n_tracks)
    n_eval = max(1, int(round(0.1 * n_tracks))) if n_tracks >= 3 else 0
    return {"test": set(order[:n_eval].tolist()), "val": set(order[n_eval:2 * n_eval].tolist()),
            "train": set(order[2 * n_eval:].tolist())}


def write_wav(path: Path, audio: np.ndarray, sr: int = music.SR):
    pcm = np.round(np.clip(audio, -1.0, 1.0) * 32767.0).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes(pcm.tobytes())


def _r(x) -> list[float]:
    return [round(float(v), 6) for v in x]


def _beats_json(plan: music.TrackPlan, kicks: list[float], row: dict, log: list[dict], dancer) -> dict:
    return {
        "beats": _r(plan.beats_in_track()), "downbeats": _r(plan.downbeats_in_track()), "kicks": _r(kicks),
        "sections": plan.section_times(), "bpm": round(plan.bpm, 4), "meter": plan.meter,
        "swing": round(plan.swing, 4), "tempo_drift": round(plan.drift, 4), "phrase_bars": plan.phrase_bars,
        "style": plan.style.name, "music": row["music"], "dancer": row["dancer"], "fps": FPS,
        "sample_rate": music.SR, "seconds": plan.seconds, "moves": log,
        "dancer_style": {"amp": round(dancer.amp, 4), "arm_amp": round(dancer.arm_amp, 4),
                         "stance": round(dancer.stance, 4), "down_on_beat": dancer.down_on_beat,
                         "lead": "left" if dancer.lead > 0 else "right"},
    }


def _check_args(count, seconds, styles) -> tuple[str, ...]:
    if int(count) != count or count < 1:
        raise MidgetError(f"--count must be a positive integer, got {count}")
    if not (4.0 <= float(seconds) <= 600.0):
        raise MidgetError(f"--seconds must be between 4 and 600, got {seconds}")
    styles = tuple(music.STYLES if not styles else styles)
    unknown = [s for s in styles if s not in music.STYLE_SPECS]
    if unknown:
        raise MidgetError(f"unknown style {unknown[0]!r}; available: {', '.join(music.STYLES)}")
    return styles


def _prepare(out: Path, manifest: dict) -> bool:
    """True if `out` already holds this corpus; otherwise clear our folders for a rewrite."""
    mpath = out / "manifest.json"
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
        except ValueError:
            raise MidgetError(f"{mpath}: unreadable manifest; delete the directory to regenerate") from None
        if old.get("generator") != manifest["generator"]:
            raise MidgetError(f"{mpath}: not a synthetic corpus manifest; refusing to overwrite")
        if old.get("complete") and all(old.get(k) == manifest[k] for k in ("version", "args")):
            return True
        for sub in _SUBDIRS:
            shutil.rmtree(out / sub, ignore_errors=True)
    elif out.exists() and any(out.iterdir()):
        raise MidgetError(f"{out}: directory is not empty and holds no synthetic corpus; choose another --out")
    return False


def _write_track(job) -> None:
    """Plan, render and dance one track; write its wav, pickles and beat files."""
    out, seed, seconds, track, group, vigour = job
    rng = np.random.default_rng([seed, track])
    plan = music.plan_track(music.STYLE_SPECS[group[0]["style"]], seconds, rng)
    audio, kicks = music.render_track(plan, rng)
    write_wav(out / "wavs" / f"{group[0]['music']}.wav", audio)
    n_frames = int(round(seconds * FPS))
    for r in group:
        d = choreo.vigorous(choreo.make_dancer(r["dancer"], seed), vigour)
        poses, root, log = choreo.dance(plan, d, np.random.default_rng([seed, track, 1000 + r["choreo"]]), n_frames)
        motion = {"smpl_poses": poses.astype(np.float64), "smpl_trans": root.astype(np.float64),
                  "smpl_scaling": np.array([1.0]), "smpl_loss": 0.0}
        (out / "motions" / f"{r['name']}.pkl").write_bytes(pickle.dumps(motion, protocol=4))
        meta = _beats_json(plan, kicks, r, log, d)
        (out / "beats" / f"{r['name']}.json").write_text(json.dumps(meta, sort_keys=True) + "\n")


def generate_corpus(out_dir, count: int, seconds: float, seed: int, styles=None, progress: bool = True,
                    dancers_per_track: int = 2, workers: int = 1, vigour: float = 1.0) -> Path:
    """Write `count` dances of `seconds` each (2 dancers a track by default) to `out_dir`.
    `vigour` > 1: the dancers with a person's energy (`choreo.vigorous`; opt-in: at 1 the
    corpus is the built-in one, byte for byte).

    Idempotent: a directory that already holds the corpus of these arguments is left as
    it is. `workers` > 1 renders tracks in that many processes (same bytes: every track
    has its own random stream). Returns `out_dir` as a Path.
    """
    styles = _check_args(count, seconds, styles)
    out = Path(out_dir)
    if not 1.0 <= float(vigour) <= MAX_VIGOUR:
        raise MidgetError(f"--vigour must be between 1 and {MAX_VIGOUR:g}, got {vigour:g}")
    args = {"count": int(count), "seconds": float(seconds), "seed": int(seed), "styles": list(styles),
            "dancers_per_track": int(dancers_per_track)}
    if vigour != 1.0:                      # the default corpus's manifest stays as it was
        args["vigour"] = float(vigour)
    manifest = {"generator": "midget.data.synthetic", "version": VERSION, "args": args, "complete": False}
    if _prepare(out, manifest):
        return out
    for sub in _SUBDIRS:
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")

    rows = _names(int(count), int(seed), styles, int(dancers_per_track))
    n_tracks = rows[-1]["track"] + 1
    by_track: dict[int, list[dict]] = {}
    for r in rows:
        by_track.setdefault(r["track"], []).append(r)
    jobs = [(out, int(seed), float(seconds), track, group, float(vigour)) for track, group in by_track.items()]
    bar = progress_bar(n_tracks, progress)
    run_each(_write_track, jobs, workers, bar)
    bar.close()

    split = _splits(n_tracks, int(seed))
    write_splits(out, {name: [r["name"] for r in rows if r["track"] in tracks] for name, tracks in split.items()})
    manifest.update(complete=True, sequences=[r["name"] for r in rows], tracks=n_tracks)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return out


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def progress_bar(total: int, enabled: bool, desc: str = "synth tracks", unit: str = "track"):
    """A tqdm bar, or an object with the same update/close that shows nothing."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm  # slow to import; only a shown bar needs it
    return tqdm(total=total, desc=desc, unit=unit)
