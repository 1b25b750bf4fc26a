"""Real motion capture (BVH) imported as an AIST++-layout corpus with music on its tempo map.

`import_bvh_dir(src_dir, out_dir, name_map="cmu")` reads every ``SUBJECT_TRIAL.bvh`` of a
directory (the CMU naming, e.g. ``60_01.bvh``), retargets it onto SMPL-24, renders music
for each trial on the dancers' own beats, and writes::

    OUT/motions/NAME.pkl    smpl_poses (T, 72), smpl_trans (T, 3), smpl_scaling [1], smpl_loss
    OUT/wavs/MUSIC.wav      one per trial (all dancers of a trial share it), 16-bit, 30720 Hz
    OUT/beats/NAME.json     the music's beats in the synthetic corpus's layout, plus the
                            dancer's kinematic beats and the tempo curve
    OUT/splits/crossmodal_{train,val,test}.txt, ignore_list.txt   by whole trials
    OUT/manifest.json       source, licence, splits, per-file retargeting error, per-trial tempo

Retargeting (`retarget`): the source joints named by the name map give SMPL-24 joint
positions; the whole clip is scaled so the source's standing height (pelvis to head plus
the mean leg, from median bone lengths) equals SMPL's, with the pelvis placed where SMPL
has it relative to the hips (and the scale taken again after that); positions are resampled to 60 fps; IK turns them into SMPL
local rotations (bone directions kept) and FK with SMPL's rest offsets gives joints with
exactly SMPL's bone lengths. Finally the clip is shifted vertically so its planted feet
touch y = 0: the floor is the median height of the lowest foot joint (ankles and toes)
over the frames where that joint stands still, so it is where the feet rest (where the
synthetic corpus puts them) and a few frames of marker noise through the floor do not
move it. The retargeting error is the distance between each scaled source joint and its
SMPL joint (mm), averaged (and maxed) over joints and frames.

Names keep trial and dancer: ``gSA_sFM_cAll_d{subject}_mSA{trial}_ch{trial}``, e.g.
``gSA_sFM_cAll_d60_mSA01_ch01`` (CMU subject 60, the lead, trial 1) with music
``wavs/mSA01.wav`` shared by ``gSA_sFM_cAll_d61_mSA01_ch01`` (subject 61, the follow).
Splits are by trial, so both dancers of a trial are on the same side: by default trials
13-15 are the test split, 11-12 validation, the rest training.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from midget import skeleton as sk
from midget.beats import load_beats_json
from midget.data import bvh as B
from midget.data.aistpp import write_splits
from midget.data.synth.corpus import progress_bar
from midget.data import tempomap as TM
from midget.data.synth import music
from midget.data.synth.corpus import write_wav
from midget.errors import MidgetError
from midget.export import save_motion
from midget.motion import Motion, resample

VERSION = 1
GENRE = "SA"                                   # salsa; the genre and music code of the names
# The CMU/Daz table of midget.data.bvh with the spine spread the way SMPL's is: SMPL's spine3
# (where the collars attach) sits between the Daz chest and neck, its spine2 near the chest.
# On the CMU salsa files this lowers the mean retargeting error from 68 to 61 mm.
CMU = {**B.CMU_DAZ, "spine2": "chest", "spine3": ("chest", "neck")}
NAME_MAPS = {"cmu": CMU}
ROLES = {60: "lead", 61: "follow"}             # the CMU salsa couple
SPLIT_TRIALS = {"test": (13, 14, 15), "val": (11, 12)}
CONTACT_SPEED = 0.2                            # m/s: a foot joint slower than this is planted
FLOOR_PERCENTILE = 5.0                         # the floor of a clip that never stands still
FOOT_JOINTS = (7, 8, 10, 11)                   # ankles and toes
SOURCE = "CMU Graphics Lab Motion Capture Database, http://mocap.cs.cmu.edu (BVH conversions)"
LICENCE = ("CMU mocap: free to use, may be included in products, not to be resold as data; "
           "the data was obtained from mocap.cs.cmu.edu, created with funding from NSF EIA-0196217")
_FILE = re.compile(r"^(\d+)_(\d+)$")
_SUBDIRS = ("motions", "wavs", "beats", "splits")

# chains whose summed bone lengths define the standing height used for scale normalisation
_SPINE = (3, 6, 9, 12, 15)                    # pelvis -> spine1 -> spine2 -> spine3 -> neck -> head
_LEGS = ((1, 4, 7), (2, 5, 8))                # pelvis -> hip -> knee -> ankle, left and right


def get_name_map(name: str) -> dict:
    """The SMPL joint -> source joint table called `name`."""
    if name not in NAME_MAPS:
        raise MidgetError(f"--name-map: unknown name map {name!r}; available: {', '.join(NAME_MAPS)}")
    return NAME_MAPS[name]


def sequence_name(subject: int, trial: int) -> str:
    return f"g{GENRE}_sFM_cAll_d{subject:02d}_m{GENRE}{trial:02d}_ch{trial:02d}"


def music_name(trial: int) -> str:
    return f"m{GENRE}{trial:02d}"


# ----------------------------------------------------------------------------- retargeting

def standing_height(joints: np.ndarray) -> float:
    """Pelvis-to-head chain plus the mean leg (median bone lengths over frames), metres.

    joints: (T, 24, 3) positions in SMPL order (bone lengths may vary over frames)."""
    def length(j: int) -> float:
        return float(np.median(np.linalg.norm(joints[:, j] - joints[:, sk.PARENTS[j]], axis=-1)))

    return sum(length(j) for j in _SPINE) + np.mean([sum(length(j) for j in leg) for leg in _LEGS])


SMPL_HEIGHT = standing_height(sk.rest_pose()[None])


def _hip_frame(left_hip: np.ndarray, right_hip: np.ndarray, spine: np.ndarray) -> np.ndarray:
    """(..., 3, 3) orthonormal frames (columns: across the hips, up the spine, forward)."""
    x = left_hip - right_hip
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = spine - (left_hip + right_hip) / 2
    y = y - (y * x).sum(-1, keepdims=True) * x
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], -1)


_REST = sk.OFFSETS
_PELVIS_FROM_HIPS = _hip_frame(_REST[1], _REST[2], _REST[3]).T @ -((_REST[1] + _REST[2]) / 2)


def place_pelvis(joints: np.ndarray) -> np.ndarray:
    """Move joint 0 to where SMPL's pelvis sits relative to the hips and spine.

    Skeletons disagree on the root: the CMU/Daz root is level with the thigh joints, while
    SMPL's pelvis is 8.6 cm above the midpoint of its hips. Placing SMPL's pelvis by the
    source root would hang the legs that much too low; placed by the hips, the legs start
    where the source's do. On a skeleton with SMPL's hip geometry this is the identity.
    joints: (T, 24, 3) in SMPL order, SMPL-sized (metres); returns a copy.
    """
    frame = _hip_frame(joints[:, 1], joints[:, 2], joints[:, 3])           # (T, 3, 3)
    out = np.array(joints, dtype=np.float64)
    out[:, 0] = (joints[:, 1] + joints[:, 2]) / 2 + frame @ _PELVIS_FROM_HIPS
    return out


def floor_height(joints: np.ndarray, fps: float = 60.0) -> float:
    """Height of the floor under a clip (T, 24, 3): where the lowest foot joint rests.

    Over the frames in which the lowest of the ankles and toes is still (slower than
    `CONTACT_SPEED`), the median height of that joint; a clip that never stands still
    falls back to a low percentile of the per-frame lowest foot height. Either way a few
    frames of marker noise through the floor do not move it.
    """
    feet = np.asarray(joints, dtype=np.float64)[:, FOOT_JOINTS]            # (T, 4, 3)
    lowest = feet[..., 1].argmin(axis=1)                                   # (T,)
    height = feet[np.arange(len(feet)), lowest, 1]                         # (T,)
    speed = np.linalg.norm(np.gradient(feet, axis=0), axis=-1) * fps if len(feet) > 1 else np.zeros(feet.shape[:2])
    still = speed[np.arange(len(feet)), lowest] < CONTACT_SPEED
    if still.any():
        return float(np.median(height[still]))
    return float(np.percentile(height, FLOOR_PERCENTILE))


@dataclass
class Retargeted:
    joints: np.ndarray          # (T, 24, 3) float32 SMPL joints at `fps`, feet on y = 0
    source: np.ndarray          # (T, 24, 3) float64 the scaled source joints, same shift
    fps: float
    scale: float                # source -> SMPL size
    floor_shift: float          # metres subtracted from y after scaling
    source_fps: float
    source_frames: int

    def errors_mm(self) -> np.ndarray:
        """(T, 24) distance between each scaled source joint and its SMPL joint, mm."""
        return 1000.0 * np.linalg.norm(self.joints.astype(np.float64) - self.source, axis=-1)


def retarget(bvh: B.BVH, table: dict, fps: float = 60.0) -> Retargeted:
    """A BVH onto SMPL-24 at `fps` (see the module docstring)."""
    src = B._source_positions(bvh, table)                  # (F, 24, 3) at the source rate
    return retarget_positions(src, bvh.fps, fps)


def retarget_positions(src: np.ndarray, source_fps: float, fps: float = 60.0) -> Retargeted:
    """Source joint positions (F, 24, 3) in SMPL order, any size, y-up, at `source_fps`,
    onto SMPL-24 at `fps`: scaled to SMPL's height, SMPL's pelvis, resampled, IK + FK with
    SMPL's bones, planted feet on y = 0 (the steps of `retarget` after the name mapping)."""
    src = np.asarray(src, dtype=np.float64)
    if not np.isfinite(src).all():
        raise MidgetError("NaN or infinite joint positions in the source motion")
    scale = SMPL_HEIGHT / standing_height(src)            # with the source's own root,
    src = place_pelvis(src * scale)                       # then SMPL-sized with SMPL's pelvis
    again = SMPL_HEIGHT / standing_height(src)
    scale *= again
    frames = len(src)
    src = resample(src * again, source_fps, fps)          # (T, 24, 3)
    rot, root = sk.ik_np(src)
    joints = sk.fk_np(rot, root)                          # SMPL bone lengths, source directions
    shift = floor_height(joints, fps)
    joints[..., 1] -= shift
    src[..., 1] -= shift
    return Retargeted(joints=joints.astype(np.float32), source=src, fps=float(fps), scale=float(scale),
                      floor_shift=float(shift), source_fps=float(source_fps), source_frames=frames)


def retarget_file(path, name_map: str = "cmu", fps: float = 60.0) -> Retargeted:
    """Read and retarget one BVH file; errors name the file."""
    table = get_name_map(name_map)
    bvh = B.read_bvh(path)
    try:
        return retarget(bvh, table, fps)
    except MidgetError as exc:
        raise MidgetError(f"{path}: {exc}") from None


# ----------------------------------------------------------------------------- the corpus

def _list_sources(src_dir: Path) -> list[tuple[Path, int, int]]:
    """(path, subject, trial) of every BVH in a directory, sorted."""
    if not src_dir.is_dir():
        raise MidgetError(f"{src_dir}: no such directory")
    files = sorted(src_dir.glob("*.bvh"))
    if not files:
        raise MidgetError(f"{src_dir}: no .bvh files")
    out = []
    for f in files:
        m = _FILE.match(f.stem)
        if not m:
            raise MidgetError(f"{f}: expected a CMU file name SUBJECT_TRIAL.bvh (e.g. 60_01.bvh)")
        out.append((f, int(m.group(1)), int(m.group(2))))
    return out


def prepare_corpus_dir(out: Path, generator: str, kind: str, subdirs=_SUBDIRS) -> None:
    """Make `out` ready for an importer: new or empty, or an earlier import by the same
    `generator` (its manifest's "generator"), whose folders are cleared; `kind` names the
    corpus in the error for another directory's manifest."""
    manifest = out / "manifest.json"
    if manifest.is_file():
        try:
            old = json.loads(manifest.read_text())
        except ValueError:
            old = {}
        if not isinstance(old, dict) or old.get("generator") != generator:
            raise MidgetError(f"{manifest}: not a {kind} corpus manifest; refusing to overwrite")
        for sub in subdirs:
            shutil.rmtree(out / sub, ignore_errors=True)
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise MidgetError(f"{out}: exists and is not an empty directory; choose another --out")
    try:
        for sub in subdirs:
            (out / sub).mkdir(parents=True, exist_ok=True)
        probe = out / ".write_probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise MidgetError(f"{out}: cannot write ({exc.strerror})") from None


def split_of(trial: int, split_trials: dict = SPLIT_TRIALS) -> str:
    for split, trials in split_trials.items():
        if trial in trials:
            return split
    return "train"


def _retarget_all(files, table_name: str, out: Path, fps: float, bar) -> tuple[list[dict], dict]:
    """Retarget and write every file; returns the per-file rows and joints by trial."""
    rows, by_trial = [], {}
    for path, subject, trial in files:
        r = retarget_file(path, table_name, fps)
        name = sequence_name(subject, trial)
        save_motion(out / "motions" / f"{name}.pkl", Motion(joints=r.joints, fps=fps))
        err = r.errors_mm()
        rows.append({"name": name, "file": path.name, "subject": subject, "trial": trial,
                     "role": ROLES.get(subject, "dancer"), "frames": len(r.joints),
                     "source_frames": r.source_frames, "source_fps": round(r.source_fps, 4),
                     "scale": round(r.scale, 5), "floor_shift_m": round(r.floor_shift, 5),
                     "retarget_error_mm": {"mean": round(float(err.mean()), 2), "max": round(float(err.max()), 2)},
                     "retarget_error_per_joint_mm": [round(float(e), 2) for e in err.mean(0)]})
        by_trial.setdefault(trial, []).append((rows[-1], r.joints))
        bar.update(1)
    return rows, by_trial


def _pair_trial(trial: int, dancers: list, out: Path, fps: float, style: str, seed: int) -> dict:
    """Tempo map of one trial's dancers, its accompaniment, the wav and the beats files."""
    try:
        tempo = TM.tempo_map_from_motion([j for _, j in dancers], fps)
        song = TM.accompaniment(tempo, style=style, seed=seed * 1000 + trial)
    except MidgetError as exc:
        raise MidgetError(f"trial {trial} ({', '.join(r['file'] for r, _ in dancers)}): {exc}") from None
    mid = music_name(trial)
    write_wav(out / "wavs" / f"{mid}.wav", song.audio, song.sample_rate)
    hits = {}
    for row, joints in dancers:
        meta = song.beats_json(tempo, mid, row["subject"])
        detected = TM.kinematic_beats(joints)[0]
        meta["motion_beats"] = [int(b) for b in detected]
        path = out / "beats" / f"{row['name']}.json"
        path.write_text(json.dumps(meta, sort_keys=True) + "\n")
        rate = TM.hit_rate(detected, load_beats_json(path))  # the music beats as a reader sees them
        row["beat_hit_rate_2f"] = round(rate, 4)
        hits[row["name"]] = rate
    return {"trial": trial, "music": mid, "bpm": round(tempo.bpm, 2),
            "bpm_range": [round(float(x), 2) for x in np.percentile(60 * fps / np.diff(tempo.beats), [5, 95])],
            "beats": len(song.plan.beats_in_track()), "motion_beats_on_grid": round(float(tempo.inlier.mean()), 4),
            "beat_hit_rate_2f": {n: round(v, 4) for n, v in hits.items()}}


def import_bvh_dir(src_dir, out_dir, name_map: str = "cmu", fps: float = 60.0, progress: bool = True,
                   style: str = "latin", seed: int = 0, split_trials: dict = SPLIT_TRIALS) -> dict:
    """Import every ``SUBJECT_TRIAL.bvh`` of `src_dir` into an AIST++-layout corpus at
    `out_dir` (see the module docstring). Returns the report: the manifest plus timing."""
    t0 = time.perf_counter()
    src, out = Path(src_dir), Path(out_dir)
    get_name_map(name_map)                                 # an unknown map fails before any work
    if fps != 60:
        raise MidgetError(f"fps {fps:g}: the AIST++ layout is 60 fps")
    files = _list_sources(src)
    if style not in music.STYLE_SPECS:
        raise MidgetError(f"--style: unknown music style {style!r}; available: {', '.join(music.STYLES)}")
    prepare_corpus_dir(out, __name__, "real-motion")
    trials = sorted({t for _, _, t in files})
    bar = progress_bar(len(files) + len(trials), progress, "import bvh", "step")
    try:
        rows, by_trial = _retarget_all(files, name_map, out, fps, bar)
        tempo = []
        for trial in trials:
            tempo.append(_pair_trial(trial, by_trial[trial], out, fps, style, seed))
            bar.update(1)
    finally:
        bar.close()
    splits = {s: [r["name"] for r in rows if split_of(r["trial"], split_trials) == s] for s in ("train", "val", "test")}
    write_splits(out, splits)
    frames = np.array([r["frames"] for r in rows], dtype=np.float64)
    means = np.array([r["retarget_error_mm"]["mean"] for r in rows])
    manifest = {
        "generator": __name__, "version": VERSION, "source": SOURCE, "licence": LICENCE,
        "music": TM.MUSIC_KIND, "music_style": style, "seed": seed, "name_map": name_map, "fps": fps,
        "floor": f"planted feet on y = 0 (median height of the lowest foot joint while slower than {CONTACT_SPEED:g} m/s)",
        "split_trials": {k: list(v) for k, v in split_trials.items()}, "splits": splits,
        "retarget_error_mm": {"mean": round(float((means * frames).sum() / frames.sum()), 2),
                              "max": max(r["retarget_error_mm"]["max"] for r in rows)},
        "sequences": rows, "trials": tempo, "complete": True,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return {**manifest, "out": str(out), "seconds_taken": round(time.perf_counter() - t0, 2)}


