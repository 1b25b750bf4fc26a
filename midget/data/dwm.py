"""Dance with Melody (Tang, Jia, Mao, ACM MM 2018) imported as an AIST++-layout corpus.

The source layout is one folder per dance, ``DANCE_S_n`` (S = C cha-cha, R rumba, T tango,
W waltz)::

    DANCE_S_n/skeletons.json   {"length": T, "center": [T][3], "skeletons": [T][23][3]}
                               23 markers relative to the root path `center`, cm, y up, 25 fps
    DANCE_S_n/config.json      {"start_position": a, "end_position": b}: song frames at 25 fps
    DANCE_S_n/audio.mp3        the song (absent for a few dances: motion only)

Motion frame i plays at (a + i) / 25 s of audio.mp3. `import_dwm(src, out)` writes::

    OUT/motions/NAME.pkl       smpl_poses (T, 72), smpl_trans (T, 3): SMPL-24, 60 fps, feet on y = 0
    OUT/wavs/MUSIC.wav         the song cut to the dance, mono 16-bit, 30720 Hz (paired dances only)
    OUT/splits/crossmodal_{train,val,test}.txt, ignore_list.txt   paired dances, by whole dance
    OUT/splits/motion_only.txt the dances without audio (in motions/, in no crossmodal split)
    OUT/manifest.json          source, citation, splits, per-dance timing, scale, fit figures

Markers to SMPL-24 (`joint_targets`, evidence in docs/dwm.md): the files are mirrored
against the right-handed frame of this project (z is negated on reading). Markers 3-11
are then the dancer's left arm and leg, 12-20 the right; 0 and 1 sit on the left and
right of the head, 2 on the lower back. Hips, knees, ankles, shoulders, elbows and wrists
are markers; the pelvis is placed from the hips (`realmotion.place_pelvis`); spine2,
spine3, neck and collars hang from a thorax frame (shoulders and lower-back marker) with
SMPL's rest offsets; each foot joint hangs from a foot frame (heel, toe, ankle) levelled by
the dance's own standing foot pitch; the hands continue the forearm (straight wrists). The
targets then go through `realmotion.retarget_positions` (SMPL height, 60 fps, IK + FK with
SMPL's bones, planted feet on the floor).

Names: ``g{GENRE}_sFM_cAll_d00_m{GENRE}{n:02d}_ch{n:02d}`` with GENRE DC, DR, DT, DW for
cha-cha, rumba, tango and waltz, e.g. ``gDW_sFM_cAll_d00_mDW05_ch05`` and ``wavs/mDW05.wav``.
A style with a single paired dance (tango here) is cut in time into a training part (the
first 70 %) and a test part, ``mDT05p1`` and ``mDT05p2``, so every style is in both.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import stft

from midget import beats as bt
from midget import skeleton as sk
from midget.audio.io import load_audio
from midget.data import realmotion as RM
from midget.data.aistpp import AISTDataset, write_splits
from midget.data.synth.corpus import progress_bar, write_wav
from midget.errors import MidgetError
from midget.export import save_motion
from midget.motion import Motion

VERSION = 1
SOURCE_FPS = 25.0
FPS = 60.0
SAMPLE_RATE = 30720
STYLES = {"C": "cha-cha", "R": "rumba", "T": "tango", "W": "waltz"}
GENRES = {"C": "DC", "R": "DR", "T": "DT", "W": "DW"}
# fixed splits of the paired dances (style letter, number); every other paired dance trains
TEST = {("C", 4), ("R", 5), ("W", 10), ("W", 20), ("W", 30)}
VAL = {("R", 9), ("W", 5), ("W", 25)}
SINGLE_TRAIN_FRACTION = 0.7          # a style's only paired dance: this much trains, the rest tests
SOURCE = ("Dance with Melody (mhy12345/Music-to-Dance-Motion-Synthesis): ballroom dances captured "
          "with their music, 23 markers at 25 fps")
CITATION = ("Tang, Jia, Mao, \"Dance with Melody: An LSTM-autoencoder Approach to Music-oriented Dance "
            "Synthesis\", ACM MM 2018; Tang, Mao, Jia, \"AniDance: Real-Time Dance Motion Synthesize to "
            "the Song\", ACM MM 2018")
LICENCE = "no licence file; the authors ask that work using the data cite: " + CITATION
_FOLDER = re.compile(r"^DANCE_([CRTW])_(\d+)$")
_SUBDIRS = ("motions", "wavs", "splits")

# what each marker sits on (after the mirror of `to_project_frame`)
MARKERS = ("head left", "head right", "lower back",
           "left shoulder", "left elbow", "left forearm", "left wrist",
           "left hip", "left knee", "left ankle", "left heel", "left toe",
           "right shoulder", "right elbow", "right forearm", "right wrist",
           "right hip", "right knee", "right ankle", "right heel", "right toe",
           "right hand", "left hand")
# SMPL joints that are markers: SMPL index -> marker index
DIRECT = {1: 7, 2: 16, 3: 2, 4: 8, 5: 17, 7: 9, 8: 18, 16: 3, 17: 12, 18: 4, 19: 13, 20: 6, 21: 15}
HEAD = (0, 1)                        # SMPL head: their midpoint
FEET = {10: (7, 9, 10, 11), 11: (8, 18, 19, 20)}   # SMPL foot: (SMPL ankle, ankle, heel, toe markers)
HANDS = {22: (18, 20), 23: (19, 21)}               # SMPL hand: (SMPL elbow, SMPL wrist)
NUM_MARKERS = 23

_REST = sk.rest_pose()


# ----------------------------------------------------------------------------- reading

@dataclass
class DanceFolder:
    """One DANCE_S_n folder as read: markers in the project's frame (metres, right-handed)."""
    path: Path
    style: str                      # C, R, T, W
    number: int
    markers: np.ndarray             # (T, 23, 3) float64 world positions, metres
    start: int                      # song frame (25 fps) of motion frame 0
    end: int                        # config's end_position
    audio: Path | None

    @property
    def name(self) -> str:
        return self.path.name


def to_project_frame(markers_cm: np.ndarray, center_cm: np.ndarray) -> np.ndarray:
    """Source markers (T, 23, 3) relative to `center` (T, 3), cm, mirrored -> metres in the
    project's right-handed y-up frame (z negated)."""
    world = (np.asarray(markers_cm, np.float64) + np.asarray(center_cm, np.float64)[:, None]) / 100.0
    world[..., 2] *= -1.0
    return world


def from_project_frame(world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `to_project_frame`, with the marker mean as the centre: (markers, center) in cm."""
    w = np.array(world_m, dtype=np.float64) * 100.0
    w[..., 2] *= -1.0
    center = w.mean(axis=1)
    return w - center[:, None], center


def _read_json(path: Path):
    if not path.is_file():
        raise MidgetError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise MidgetError(f"{path}: not a readable JSON file ({type(exc).__name__})") from None


def _read_skeletons(path: Path) -> np.ndarray:
    data = _read_json(path)
    if not isinstance(data, dict) or not {"length", "center", "skeletons"} <= set(data):
        raise MidgetError(f"{path}: expected {{\"length\", \"center\", \"skeletons\"}}")
    try:
        markers = np.asarray(data["skeletons"], dtype=np.float64)
        center = np.asarray(data["center"], dtype=np.float64)
    except (TypeError, ValueError):
        raise MidgetError(f"{path}: skeletons and center must be arrays of numbers") from None
    n = data["length"]
    if markers.ndim != 3 or markers.shape[1:] != (NUM_MARKERS, 3):
        raise MidgetError(f"{path}: skeletons has shape {markers.shape}, expected (T, {NUM_MARKERS}, 3)")
    if center.shape != (len(markers), 3):
        raise MidgetError(f"{path}: center has shape {center.shape}, expected ({len(markers)}, 3)")
    if not isinstance(n, int) or n != len(markers):
        raise MidgetError(f"{path}: length {n!r} but {len(markers)} frames of skeletons")
    if len(markers) < 2:
        raise MidgetError(f"{path}: {len(markers)} frames; a dance needs at least 2")
    if not (np.isfinite(markers).all() and np.isfinite(center).all()):
        raise MidgetError(f"{path}: NaN or infinite marker positions")
    return to_project_frame(markers, center)


def _read_config(path: Path, frames: int) -> tuple[int, int]:
    data = _read_json(path)
    if not isinstance(data, dict) or not {"start_position", "end_position"} <= set(data):
        raise MidgetError(f"{path}: expected {{\"start_position\", \"end_position\"}}")
    start, end = data["start_position"], data["end_position"]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (start, end)) or start < 0:
        raise MidgetError(f"{path}: start_position and end_position must be whole song frames >= 0")
    if end - start < frames:
        raise MidgetError(f"{path}: the song span {start}-{end} is shorter than the {frames} motion frames")
    return start, end


def read_folder(folder) -> DanceFolder:
    """Read one DANCE_S_n folder; errors name the file and the problem."""
    folder = Path(folder)
    m = _FOLDER.match(folder.name)
    if not m:
        raise MidgetError(f"{folder}: expected a folder named DANCE_S_n (S one of {', '.join(STYLES)})")
    markers = _read_skeletons(folder / "skeletons.json")
    start, end = _read_config(folder / "config.json", len(markers))
    audio = folder / "audio.mp3"
    return DanceFolder(folder, m.group(1), int(m.group(2)), markers, start, end,
                       audio if audio.is_file() else None)


def list_folders(src) -> list[Path]:
    """The DANCE_S_n folders of a Dance with Melody directory, in style and number order."""
    src = Path(src)
    if not src.is_dir():
        raise MidgetError(f"{src}: no such directory")
    found = [p for p in src.iterdir() if p.is_dir() and _FOLDER.match(p.name)]
    if not found:
        raise MidgetError(f"{src}: no DANCE_S_n folders (the Dance with Melody layout)")
    key = lambda p: (_FOLDER.match(p.name).group(1), int(_FOLDER.match(p.name).group(2)))
    return sorted(found, key=key)


# ----------------------------------------------------------------------------- markers -> SMPL joints

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(x_from: np.ndarray, x_to: np.ndarray, y_from: np.ndarray, y_to: np.ndarray) -> np.ndarray:
    """(..., 3, 3) right-handed frames, columns x, y, z: x along x_to - x_from, y the part of
    y_to - y_from orthogonal to x."""
    x = _unit(x_to - x_from)
    y = y_to - y_from
    y = _unit(y - (y * x).sum(-1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], -1)


def _thorax(left_sh, right_sh, back):
    return _frame(right_sh, left_sh, back, (left_sh + right_sh) / 2)


_THORAX_REST = _thorax(_REST[16], _REST[17], _REST[3])
_SHOULDER_MID_REST = (_REST[16] + _REST[17]) / 2 - _REST[9]           # from spine3


def torso_scale(markers: np.ndarray) -> np.ndarray:
    """Per-axis size of the dancer's thorax against SMPL's in the thorax frame: (across, up, up),
    from the median shoulder width and lower-back-to-shoulders distance."""
    width = np.median(np.linalg.norm(markers[:, 3] - markers[:, 12], axis=-1))
    height = np.median(np.linalg.norm((markers[:, 3] + markers[:, 12]) / 2 - markers[:, 2], axis=-1))
    rest_w = np.linalg.norm(_REST[16] - _REST[17])
    rest_h = np.linalg.norm((_REST[16] + _REST[17]) / 2 - _REST[3])
    return np.array([width / rest_w, height / rest_h, height / rest_h])


def foot_pitch(markers: np.ndarray, heel: int, toe: int, fps: float = SOURCE_FPS) -> float:
    """The dance's standing pitch of a heel-toe line, radians (heel above toe > 0): the median
    over the frames where heel and toe are both still (slower than realmotion.CONTACT_SPEED),
    else over all frames. Shoes with heels tilt the line; levelling by it puts SMPL's foot flat."""
    h, t = markers[:, heel], markers[:, toe]
    d = t - h
    pitch = np.arcsin(np.clip(-d[:, 1] / np.linalg.norm(d, axis=-1), -1, 1))
    speed = lambda p: np.linalg.norm(np.gradient(p, axis=0), axis=-1) * fps
    still = (speed(h) < RM.CONTACT_SPEED) & (speed(t) < RM.CONTACT_SPEED)
    return float(np.median(pitch[still] if still.any() else pitch))


def _foot_frame(ankle, heel, toe, pitch: float) -> np.ndarray:
    """(T, 3, 3) foot frames (columns: across, up, forward) from the heel-toe line and the
    ankle above it, turned up by `pitch` so that a standing foot is level."""
    f0 = _unit(toe - heel)
    n0 = ankle - heel
    n0 = _unit(n0 - (n0 * f0).sum(-1, keepdims=True) * f0)
    c, s = np.cos(pitch), np.sin(pitch)
    f, n = c * f0 + s * n0, c * n0 - s * f0
    return np.stack([np.cross(n, f), n, f], -1)


def joint_targets(markers: np.ndarray, pitch: dict | None = None) -> np.ndarray:
    """SMPL-24 joint positions (T, 24, 3) from the 23 markers (T, 23, 3) (project frame, metres).

    Bone directions are what the IK keeps; lengths come from SMPL later. `pitch` gives each
    foot's standing heel-toe pitch {10: rad, 11: rad} (default: measured, `foot_pitch`)."""
    mk = np.asarray(markers, dtype=np.float64)
    j = np.zeros((len(mk), 24, 3))
    for joint, marker in DIRECT.items():
        j[:, joint] = mk[:, marker]
    j[:, 15] = mk[:, HEAD].mean(axis=1)
    rot = _thorax(mk[:, 3], mk[:, 12], mk[:, 2]) @ _THORAX_REST.T          # (T, 3, 3)
    size = torso_scale(mk)
    hang = lambda offset: (rot @ (size * offset))                           # rest offset, posed
    j[:, 9] = (mk[:, 3] + mk[:, 12]) / 2 - hang(_SHOULDER_MID_REST)
    j[:, 6] = j[:, 9] - hang(sk.OFFSETS[9])
    for child in (12, 13, 14):                                              # neck, collars
        j[:, child] = j[:, 9] + hang(sk.OFFSETS[child])
    for foot, (ankle, a, h, t) in FEET.items():
        p = foot_pitch(mk, h, t) if pitch is None else pitch[foot]
        j[:, foot] = mk[:, a] + _foot_frame(mk[:, a], mk[:, h], mk[:, t], p) @ sk.OFFSETS[foot]
    j = RM.place_pelvis(j)
    for hand, (elbow, wrist) in HANDS.items():
        j[:, hand] = j[:, wrist] + _forearm_rotation(j, elbow, wrist) @ sk.OFFSETS[hand]
    return j


def _forearm_rotation(j: np.ndarray, elbow: int, wrist: int) -> np.ndarray:
    """World rotation (T, 3, 3) of the elbow as the IK solves it (its chain from the root),
    so that a hand placed with it gets an identity wrist: a straight wrist."""
    rot, _ = sk.ik_np(j)
    world = rot[:, 0]
    chain = []
    k = elbow
    while k > 0:
        chain.append(k)
        k = sk.PARENTS[k]
    for k in reversed(chain):
        world = world @ rot[:, k]
    return world


# ----------------------------------------------------------------------------- the corpus

def sequence_name(style: str, number: int, part: str = "") -> str:
    g = GENRES[style]
    return f"g{g}_sFM_cAll_d00_m{g}{number:02d}{part}_ch{number:02d}"


def music_name(style: str, number: int, part: str = "") -> str:
    return f"m{GENRES[style]}{number:02d}{part}"


def plan_pieces(folders: list[DanceFolder]) -> list[dict]:
    """What each folder becomes: one or two pieces (frames [a, b) of its motion), with split."""
    paired = {}
    for f in folders:
        if f.audio is not None:
            paired.setdefault(f.style, []).append(f.number)
    out = []
    for f in folders:
        n = len(f.markers)
        if f.audio is None:
            out.append({"folder": f, "part": "", "frames": (0, n), "split": "motion_only"})
        elif len(paired[f.style]) == 1:
            cut = int(round(n * SINGLE_TRAIN_FRACTION))
            out.append({"folder": f, "part": "p1", "frames": (0, cut), "split": "train"})
            out.append({"folder": f, "part": "p2", "frames": (cut, n), "split": "test"})
        else:
            key = (f.style, f.number)
            split = "test" if key in TEST else "val" if key in VAL else "train"
            out.append({"folder": f, "part": "", "frames": (0, n), "split": split})
    return out


def cut_song(audio_path: Path, first_frame: float, frames: int) -> np.ndarray:
    """The song's samples under motion frames [first_frame, first_frame + frames) at 25 fps, mono
    at SAMPLE_RATE; MidgetError naming the file if the song ends before the dance."""
    audio, sr = load_audio(audio_path, sr=SAMPLE_RATE)
    a = int(round(first_frame / SOURCE_FPS * sr))
    b = a + int(round(frames / SOURCE_FPS * sr))
    if b > len(audio):
        raise MidgetError(f"{audio_path}: {len(audio) / sr:.2f} s of audio, but the dance runs to {b / sr:.2f} s")
    return audio[a:b]


def _write_piece(piece: dict, retargeted, out: Path, song: np.ndarray | None) -> dict:
    f: DanceFolder = piece["folder"]
    a, b = piece["frames"]
    name = sequence_name(f.style, f.number, piece["part"])
    r = retargeted
    to_60 = lambda k: len(r.joints) if k == len(f.markers) else int(round(k * FPS / SOURCE_FPS))
    t0, t1 = to_60(a), to_60(b)
    joints = r.joints[t0:t1]
    save_motion(out / "motions" / f"{name}.pkl", Motion(joints=joints, fps=FPS))
    row = {"name": name, "folder": f.name, "style": STYLES[f.style], "split": piece["split"],
           "source_frames": [a, b], "frames": len(joints), "seconds": round(len(joints) / FPS, 3)}
    if song is not None:
        mid = music_name(f.style, f.number, piece["part"])
        start = f.start + t0 * SOURCE_FPS / FPS
        clip = cut_song(f.audio, start, len(joints) * SOURCE_FPS / FPS)
        write_wav(out / "wavs" / f"{mid}.wav", clip, SAMPLE_RATE)
        row.update(music=mid, audio_start_s=round(start / SOURCE_FPS, 4))
    return row


def _fit_row(f: DanceFolder, r) -> dict:
    err = r.errors_mm()
    return {"folder": f.name, "style": STYLES[f.style], "source_frames": len(f.markers),
            "start_position": f.start, "end_position": f.end,
            "span_minus_frames": f.end - f.start - len(f.markers), "audio": f.audio is not None,
            "scale": round(r.scale, 5), "floor_shift_m": round(r.floor_shift, 5),
            "retarget_error_mm": {"mean": round(float(err.mean()), 2), "max": round(float(err.max()), 2)}}


def import_dwm(src_dir, out_dir, progress: bool = True) -> dict:
    """Import every DANCE_S_n folder of `src_dir` into an AIST++-layout corpus at `out_dir`
    (see the module docstring). Returns the manifest plus the output path and timing."""
    t0 = time.perf_counter()
    src, out = Path(src_dir), Path(out_dir)
    paths = list_folders(src)
    RM.prepare_corpus_dir(out, __name__, "Dance with Melody", _SUBDIRS)
    bar = progress_bar(len(paths), progress, "import dwm", "dance")
    folders, rows, fits = [], [], []
    try:
        for p in paths:
            folders.append(read_folder(p))
        by_folder = {}
        for piece in plan_pieces(folders):
            f = piece["folder"]
            if f.name not in by_folder:
                by_folder[f.name] = RM.retarget_positions(joint_targets(f.markers), SOURCE_FPS, FPS)
                fits.append(_fit_row(f, by_folder[f.name]))
                bar.update(1)
            rows.append(_write_piece(piece, by_folder[f.name], out, f.audio))
    finally:
        bar.close()
    splits = {s: [r["name"] for r in rows if r["split"] == s] for s in ("train", "val", "test", "motion_only")}
    write_splits(out, {s: splits[s] for s in ("train", "val", "test")})
    (out / "splits" / "motion_only.txt").write_text("".join(n + "\n" for n in splits["motion_only"]))
    manifest = {"generator": __name__, "version": VERSION, "source": SOURCE, "licence": LICENCE,
                "fps": FPS, "source_fps": SOURCE_FPS, "sample_rate": SAMPLE_RATE,
                "frame": "markers mirrored into the right-handed y-up frame (z negated), metres",
                "markers": dict(enumerate(MARKERS)), "splits": splits,
                "minutes": {s: round(sum(r["seconds"] for r in rows if r["style"] == s) / 60, 2) for s in STYLES.values()},
                "folders": fits, "sequences": rows, "complete": True}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return {**manifest, "out": str(out), "seconds_taken": round(time.perf_counter() - t0, 2)}


# ----------------------------------------------------------------------------- pairing check

SHIFTS = tuple(range(-60, 61, 3))      # frames at 60 fps: -1..+1 s
WINDOW_S = 8.0


def onset_envelope(audio: np.ndarray, sr: int, fps: float = FPS) -> np.ndarray:
    """Offline onset strength at `fps`: half-wave rectified rise of the log power spectrum,
    summed over bins below 5 kHz (an estimate independent of the music frontend)."""
    hop = sr / fps
    nper = 2048
    _, _, z = stft(audio, fs=sr, nperseg=nper, noverlap=nper - int(round(hop)), boundary=None, padded=False)
    freqs = np.fft.rfftfreq(nper, 1 / sr)
    logp = np.log1p(1e3 * np.abs(z[freqs < 5000]) ** 2)
    flux = np.maximum(np.diff(logp, axis=1), 0).sum(0)
    env = np.concatenate([[0.0], flux])
    env = env - np.convolve(env, np.ones(31) / 31, mode="same")      # local mean removed
    lead = nper / 2 / hop                                              # frame t centres on t*hop + nper/2
    return np.interp(np.arange(int(len(audio) / hop)), np.arange(len(env)) + lead, np.maximum(env, 0))


def offline_beats(env: np.ndarray, fps: float = FPS, bpm_range=(60.0, 200.0), tightness: float = 100.0) -> np.ndarray:
    """Beat frames from an onset envelope: the tempo from its autocorrelation (log-normal
    weighted around 120 BPM), then the beat sequence by dynamic programming (Ellis 2007)."""
    e = (env - env.mean()) / (env.std() + 1e-12)
    ac = np.correlate(e, e, mode="full")[len(e) - 1:]
    lags = np.arange(int(fps * 60 / bpm_range[1]), int(fps * 60 / bpm_range[0]) + 1)
    weight = np.exp(-0.5 * (np.log2(60 * fps / lags / 120.0)) ** 2)
    period = lags[np.argmax(ac[lags] * weight)]
    score, back = e.copy(), np.full(len(e), -1)
    window = np.arange(-2 * period, -period // 2)
    for t in range(len(e)):
        prev = t + window
        prev = prev[prev >= 0]
        if len(prev):
            cost = score[prev] - tightness * np.log(-(prev - t) / period) ** 2
            k = int(np.argmax(cost))
            score[t] += cost[k]
            back[t] = prev[k]
    t = int(np.argmax(score[-period:])) + len(e) - period
    beats = []
    while t >= 0:
        beats.append(t)
        t = back[t]
    return np.array(beats[::-1], dtype=np.int64)


def motion_pulse(joints: np.ndarray) -> np.ndarray:
    """The dance's beat signal (T,): minus the smoothed mean joint speed the motion beats are
    read from, standardised (a speed minimum is a peak)."""
    s = -bt.smoothed_speed(joints)
    s = np.concatenate([s, s[-1:]])
    return (s - s.mean()) / (s.std() + 1e-12)


def best_lag(pulse: np.ndarray, env: np.ndarray, max_lag: int) -> tuple[int, float]:
    """The lag (frames, > 0: the dance late) maximising the correlation of the two signals."""
    e = (env - env.mean()) / (env.std() + 1e-12)
    n = min(len(pulse), len(e))
    corr = []
    for lag in range(-max_lag, max_lag + 1):
        a = pulse[max(lag, 0):n + min(lag, 0)]
        b = e[max(-lag, 0):n - max(lag, 0)]
        corr.append(float(np.mean(a * b)))
    k = int(np.argmax(corr))
    return k - max_lag, corr[k]


def check_sequence(joints: np.ndarray, wav: Path, shifts=SHIFTS) -> dict:
    """BA under shifts against the frontend's beats and against offline beats, and the lag of
    best correlation between the dance's pulse and the music's onsets, whole and per window."""
    audio, sr = load_audio(wav)
    env = onset_envelope(audio, sr)
    offline = offline_beats(env)
    frontend = bt.beats_from_audio(wav)
    curve = lambda b: bt.beat_align_by_shift(b, joints, shifts)
    pulse = motion_pulse(joints)
    win = int(WINDOW_S * FPS)
    lags = [best_lag(pulse[a:a + win], env[a:a + win], 45)[0] for a in range(0, len(joints) - win + 1, win)]
    period = float(np.median(np.diff(offline))) if len(offline) > 1 else float("nan")
    return {"ba_frontend": curve(frontend).tolist(), "ba_offline": curve(offline).tolist(),
            "music_bpm": round(60 * FPS / period, 1), "lag_frames": best_lag(pulse, env, 60)[0],
            "window_lags_frames": lags}


def check_pairing(corpus, shifts=SHIFTS, progress: bool = True) -> dict:
    """`check_sequence` for every paired sequence of an imported corpus, grouped by style."""
    corpus = Path(corpus)
    manifest = _read_json(corpus / "manifest.json")
    if not isinstance(manifest, dict) or manifest.get("generator") != __name__:
        raise MidgetError(f"{corpus / 'manifest.json'}: not a Dance with Melody corpus")
    ds = AISTDataset(corpus)
    rows = [r for r in manifest["sequences"] if r.get("music")]
    bar = progress_bar(len(rows), progress, "check pairing", "seq")
    out = {"shifts": list(shifts), "sequences": {}}
    try:
        for r in rows:
            seq = ds.load(r["name"], require_music=True)
            out["sequences"][r["name"]] = {"style": r["style"], "folder": r["folder"],
                                           **check_sequence(seq.joints, seq.music_path, shifts)}
            bar.update(1)
    finally:
        bar.close()
    styles = {}
    for name, s in out["sequences"].items():
        styles.setdefault(s["style"], []).append(s)
    out["styles"] = {st: {k: np.mean([s[k] for s in ss], axis=0).tolist() for k in ("ba_frontend", "ba_offline")}
                     for st, ss in styles.items()}
    return out
