"""`evaluate`: the literature's table (FID_k, FID_g, Div_k, Div_g, BA, BC) for a set of
dances against a real reference set, computed as the published numbers were (facts.md §4),
and beside it the physical checks of `midget.metrics.physical` (PFC, bone-length CV, foot
sliding, ground penetration, jitter).

- Features: each sequence is cut to its first 1200 frames, then the position of joint 0
  at frame 0 is subtracted from every frame (once); kinetic (72) and geometric (32)
  features are taken from that.
- Scores: both feature sets are normalised with the reference set's mean and std; FID
  against the reference set; diversity within the evaluated set.
- BA / BC use the full length of each sequence and the music beats of its song; the set
  value is the mean over sequences with a defined score.
- Physical checks use the full length of each sequence; each set value is the mean over
  sequences (foot sliding over the sequences whose toes touch the floor at all).

A "Ground Truth" row (the real dances of the evaluated split, scored the same way against
the same reference) gives the numbers a model is read against.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from midget import beats as bt
from midget.data.genres import style_of
from midget.errors import MidgetError
from midget.metrics import energy as en
from midget.metrics import fid as fd
from midget.metrics import physical as ph
from midget.metrics.geometric import geometric_features
from midget.metrics.kinetic import kinetic_features
from midget.metrics.prepare import prepare_joints

CUT_FRAMES = 1200
COLUMNS = (("fid_k", "FID_k"), ("fid_g", "FID_g"), ("div_k", "Div_k"), ("div_g", "Div_g"),
           ("ba", "BA"), ("bc", "BC"))
# (field, header, scale, digits): the physical table, each a mean over sequences
PHYSICAL_COLUMNS = (("pfc_5s", "PFC", 1, 3), ("pfc", "PFC_all", 1, 3),
                    ("bone_cv_median", "CV_med%", 100, 2), ("bone_cv_worst", "CV_max%", 100, 2),
                    ("foot_slide", "Slide", 1, 3), ("contact_share", "Floor%", 100, 1),
                    ("penetration_mean", "Pen_mm", 1000, 2), ("penetration_max", "Pmax_mm", 1000, 1),
                    ("jitter", "Jitter", 1, 0))
PHYSICAL_KEYS = tuple(key for key, *_ in PHYSICAL_COLUMNS)
ENERGY_COLUMNS = (("joint_speed", "Speed", 1, 3), ("pose_change", "Change%", 100, 1),
                  ("pose_spread", "Spread", 1, 3), ("dance_distance", "Between", 1, 3),
                  ("style_agreement", "Style%", 100, 1))
ENERGY_LEGEND = ("Speed: mean joint speed (m/s); Change%: 1 s steps in which the heading-aligned, "
                 "root-relative pose moves > 10 cm RMS; Spread: RMS distance of the pose from its mean in "
                 "4 s windows (m); Between: mean distance between the dances' pose and speed signatures; "
                 "Style%: dances whose nearest real dance (kinetic features, itself left out) has their "
                 "song's style (midget/metrics/energy.py)")
PHYSICAL_LEGEND = ("PFC: EDGE's Physical Foot Contact (x10000) averaged over 5 s clips, PFC_all over "
                   "whole dances; CV: bone-length coefficient of variation, median / worst of the 23 "
                   "bones (%); Slide: toe speed on the floor (m/s); Floor%: toe frames on the floor; "
                   "Pen: lowest joint below y = 0, mean / max (mm); Jitter: mean third difference (m/s^3)")


def motion_features(joints: np.ndarray, energy: str = "faithful") -> tuple[np.ndarray, np.ndarray]:
    """(kinetic (72,), geometric (32,)) of joints (T, 24, 3), y-up, 60 fps, as evaluated:
    first 1200 frames, joint 0 of frame 0 moved to the origin."""
    j = np.asarray(joints, dtype=np.float64)[:CUT_FRAMES]
    j = j - j[0:1, 0:1, :]
    return kinetic_features(j, energy=energy), geometric_features(j)


@dataclass
class Scores:
    """One row of the table; None where a score is undefined (see notes)."""
    n: int
    fid_k: float | None = None
    fid_g: float | None = None
    div_k: float | None = None
    div_g: float | None = None
    ba: float | None = None
    bc: float | None = None
    n_beat_scored: int = 0
    pfc: float | None = None               # physical checks (midget.metrics.physical), means
    pfc_5s: float | None = None
    bone_cv_median: float | None = None
    bone_cv_worst: float | None = None
    foot_slide: float | None = None
    contact_share: float | None = None
    penetration_mean: float | None = None
    penetration_max: float | None = None
    jitter: float | None = None
    joint_speed: float | None = None       # the dance's energy (midget.metrics.energy), means
    pose_change: float | None = None
    pose_spread: float | None = None
    dance_distance: float | None = None    # between the set's dances (one value for the set)
    style_agreement: float | None = None   # share whose nearest real dance has its song's style
    extra: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


@dataclass
class EvalReport:
    rows: dict                       # label -> Scores, "Ground Truth" first when present
    per_sequence: list               # dicts: row, name, frames, ba, bc, beat counts, physical checks
    n_reference: int
    settings: dict

    def table(self) -> str:
        return format_table(self.rows)

    def physical_table(self) -> str:
        return format_physical_table(self.rows)

    def energy_table(self) -> str:
        return format_energy_table(self.rows)

    def to_json(self) -> dict:
        return _finite({"rows": {k: asdict(v) for k, v in self.rows.items()},
                        "per_sequence": self.per_sequence, "n_reference": self.n_reference,
                        "settings": self.settings})

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=2)


def _finite(obj):
    """JSON-safe copy: NaN/Inf floats -> None, numpy scalars -> Python numbers."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _named(items, prefix: str) -> dict:
    if isinstance(items, dict):
        return dict(items)
    return {f"{prefix}{i:03d}": v for i, v in enumerate(items)}


def _as_frames(beats) -> np.ndarray | None:
    """Music beats as frame indices: bool flags (T,) or frame numbers; None stays None."""
    if beats is None:
        return None
    arr = np.asarray(beats)
    if arr.dtype == bool:
        return bt.beat_frames_from_flags(arr)
    return bt.beat_frames(arr, "frames")


def _fid_or_note(real: np.ndarray, gen: np.ndarray, kind: str, scores: Scores) -> float | None:
    """FID of gen against real (both normalised), or None with a note when it is not
    meaningful (too few samples, features constant over the real set)."""
    label = f"FID_{kind}"
    if len(real) < 2 or len(gen) < 2:
        scores.notes.append(f"{label} n/a: needs at least 2 sequences in each set")
        return None
    real_n, gen_n = fd.normalize(real, gen)
    bad = fd.constant_features(real, gen)
    if bad:
        keep = np.setdiff1d(np.arange(real.shape[1]), bad)
        scores.notes.append(
            f"{label} and Div_{kind} n/a: feature(s) {', '.join(map(str, bad))} are constant over the "
            f"reference set but vary here, so their normalised values are ~1e10; both over the "
            f"other {len(keep)} features are in extra")
        scores.extra[f"fid_{kind}_without_constant"] = fd.fid(gen_n[:, keep], real_n[:, keep])
        scores.extra[f"div_{kind}_without_constant"] = fd.diversity(gen_n[:, keep])
        return None
    return fd.fid(gen_n, real_n)


def _div_or_none(real: np.ndarray, gen: np.ndarray) -> float | None:
    """Div of gen in the real set's normalisation; None where a feature constant over the
    real set varies in gen (its ~1e10 values would be the whole distance: `_fid_or_note`)."""
    return None if fd.constant_features(real, gen) else fd.diversity(fd.normalize(real, gen)[1])


def add_physical(s: Scores, physical: list) -> None:
    """Set the row's physical fields to the means of per-sequence `physical_scores` dicts."""
    for key in PHYSICAL_KEYS:
        values = [p[key] for p in physical if p[key] is not None]
        setattr(s, key, float(np.mean(values)) if values else None)
    touching = sum(p["foot_slide"] is not None for p in physical)
    if touching < len(physical):
        s.notes.append(f"Slide over {touching} of {len(physical)} sequences (the others never "
                       f"have a toe on the floor)")


def score_set(feats_k: np.ndarray, feats_g: np.ndarray, real_k: np.ndarray,
              real_g: np.ndarray, ba: list, bc: list, physical: list | None = None) -> Scores:
    """One table row from the set's features, the reference features, per-sequence BA/BC
    and per-sequence physical checks (`midget.metrics.physical.physical_scores`)."""
    s = Scores(n=len(feats_k))
    s.fid_k = _fid_or_note(real_k, feats_k, "k", s)
    s.fid_g = _fid_or_note(real_g, feats_g, "g", s)
    if len(feats_k) >= 2:
        s.div_k = _div_or_none(real_k, feats_k)
        s.div_g = _div_or_none(real_g, feats_g)
    else:
        s.notes.append("Div n/a: needs at least 2 sequences")
    ba_ok = [v for v in ba if v is not None and math.isfinite(v)]
    bc_ok = [v for v in bc if v is not None and math.isfinite(v)]
    s.n_beat_scored = len(ba_ok)
    s.ba = float(np.mean(ba_ok)) if ba_ok else None
    s.bc = float(np.mean(bc_ok)) if bc_ok else None
    if len(ba_ok) < len(ba):
        s.notes.append(f"BA over {len(ba_ok)} of {len(ba)} sequences (the others have no music beats)")
    if physical:
        add_physical(s, physical)
    return s


def _beat_scores(joints: np.ndarray, music: np.ndarray | None) -> dict:
    motion = bt.motion_beats(joints)
    out = {"frames": int(len(joints)), "motion_beats": int(len(motion)),
           "music_beats": None, "ba": None, "bc": None}
    if music is not None:
        music = bt.clip_to_motion(music, len(joints))
        out.update(music_beats=int(len(music)), ba=bt.beat_align_score(music, motion),
                   bc=bt.beat_consistency(music, motion))
    return out


def _score_row(label: str, motions: dict, beats: dict, real_k, real_g, energy, per_seq,
               floor=0.0, real_names: list | None = None) -> Scores:
    feats = [motion_features(j, energy) for j in motions.values()]
    fk = np.stack([f[0] for f in feats])                       # (N, 72)
    fg = np.stack([f[1] for f in feats])                       # (N, 32)
    ba, bc, physical, energies = [], [], [], []
    for name, joints in motions.items():
        r = _beat_scores(joints, _as_frames(beats.get(name)))
        phys = ph.physical_scores(joints, floor)
        e = en.energy_scores(joints)
        per_seq.append({"row": label, "name": name, **r, **phys, **e})
        ba.append(r["ba"])
        bc.append(r["bc"])
        physical.append(phys)
        energies.append(e)
    s = score_set(fk, fg, real_k, real_g, ba, bc, physical)
    add_energy(s, list(motions.values()), energies)
    s.style_agreement, s.extra["styles"] = _style_agreement(list(motions), fk, real_k, real_names)
    return s


def add_energy(s: Scores, motions: list, energies: list) -> None:
    """Set the row's energy fields: the means of per-sequence `energy_scores`, and the distance
    between the set's dances."""
    for key in ("joint_speed", "pose_change", "pose_spread"):
        values = [e[key] for e in energies if math.isfinite(e[key])]
        setattr(s, key, float(np.mean(values)) if values else None)
    s.dance_distance = en.distance_between_dances(motions) if len(motions) >= 2 else None


def _styles(names) -> list | None:
    """The style of each name's genre code, or None when a name carries none."""
    try:
        return [style_of(n) for n in names]
    except MidgetError:
        return None


def _style_agreement(names: list, fk: np.ndarray, real_k: np.ndarray, real_names: list | None):
    """(share, table) of `energy.style_agreement` with each dance's own real dance left out of
    the neighbours; (None, None) where the names carry no styles or the real set has one."""
    gen_styles = _styles(names)
    real_styles = _styles(real_names) if real_names else None
    if gen_styles is None or real_styles is None or len(set(real_styles)) < 2:
        return None, None
    index = {n: i for i, n in enumerate(real_names)}
    r = en.style_agreement(fk, gen_styles, real_k, real_styles, exclude=[index.get(n, -1) for n in names])
    return r["agreement"], r["table"]


def evaluate(generated, real, music_beats=None, ground_truth=None, ground_truth_beats=None,
             energy: str = "faithful", fps: float = 60, up: str = "y",
             label: str = "Generated", floor=0.0) -> EvalReport:
    """Score `generated` dances against the `real` reference set.

    generated, real, ground_truth: lists of joints (T, 24, 3) or dicts name -> joints, at
    `fps` with up axis `up` (converted to the 60 fps y-up convention first).
    music_beats / ground_truth_beats: per sequence (list aligned with the motions, or dict
    by name) beat frame numbers at 60 fps or per-frame bool flags; None (or a missing
    entry) leaves BA/BC of that sequence undefined. Beat times in seconds go through
    `midget.beats.beat_frames` first.
    energy: "faithful" (reference energy expenditure, comparable with published numbers)
    or "corrected".
    floor: the floor height of the physical checks (metres, y-up; default 0, where the
    project's data stand), or "auto" (per sequence, `midget.metrics.physical.floor_of`).
    """
    def prep(items, prefix):
        return {n: prepare_joints(j, fps, up, n) for n, j in _named(items, prefix).items()}

    gen = prep(generated, "generated_")
    ref = prep(real, "real_")
    if not gen:
        raise ValueError("no generated sequences to evaluate")
    if not ref:
        raise ValueError("no real sequences to compare with")
    ref_feats = [motion_features(j, energy) for j in ref.values()]
    real_k = np.stack([f[0] for f in ref_feats])               # (R, 72)
    real_g = np.stack([f[1] for f in ref_feats])               # (R, 32)
    rows, per_seq = {}, []
    if ground_truth is not None:
        gt = prep(ground_truth, "ground_truth_")
        gt_beats = _named(ground_truth_beats, "ground_truth_") if ground_truth_beats is not None else {}
        rows["Ground Truth"] = _score_row("Ground Truth", gt, gt_beats, real_k, real_g, energy, per_seq,
                                            floor, list(ref))
    gen_beats = _named(music_beats, "generated_") if music_beats is not None else {}
    rows[label] = _score_row(label, gen, gen_beats, real_k, real_g, energy, per_seq, floor, list(ref))
    settings = {"energy": energy, "cut_frames": CUT_FRAMES, "fps": 60, "up": "y",
                "input_fps": fps, "input_up": up, "speed_sigma": bt.SPEED_SIGMA,
                "beat_sigma": bt.BEAT_SIGMA, "floor": floor, "contact_height": ph.CONTACT_HEIGHT,
                "contact_vspeed": ph.CONTACT_VSPEED, "pfc_clip_seconds": ph.PFC_CLIP_SECONDS}
    return EvalReport(rows=rows, per_sequence=per_seq, n_reference=len(ref), settings=settings)


def _cell(value, digits: int) -> str:
    if value is None:
        return "n/a"
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def _grid(rows: dict, headers: list, cells: dict) -> list:
    width = max(12, *(len(k) for k in rows)) + 2
    col = max(9, 2 + max(len(c) for row in cells.values() for c in row))  # a wide value keeps a gap
    head = "Method".ljust(width) + "".join(f"{h:>{col}}" for h in headers)
    lines = [head, "-" * len(head)]
    for label, row in cells.items():
        lines.append(label.ljust(width) + "".join(f"{c:>{col}}" for c in row))
    return lines


def format_table(rows: dict) -> str:
    """The rows in the layout of the paper's Table 1, with footnotes for undefined cells."""
    cells = {label: [_cell(getattr(s, key), 4 if key in ("ba", "bc") else 2) for key, _ in COLUMNS]
             for label, s in rows.items()}
    lines = _grid(rows, [h for _, h in COLUMNS], cells)
    for label, s in rows.items():
        for note in s.notes:
            lines.append(f"  {label}: {note}")
    return "\n".join(lines)


def _scaled_table(rows: dict, columns, legend: str) -> str:
    def cell(value, scale, digits):
        return _cell(None if value is None else value * scale, digits)

    cells = {label: [cell(getattr(s, key), scale, digits) for key, _, scale, digits in columns]
             for label, s in rows.items()}
    return "\n".join(_grid(rows, [h for _, h, *_ in columns], cells) + [legend])


def format_physical_table(rows: dict) -> str:
    """The physical checks of the same rows (scaled as `PHYSICAL_COLUMNS` says), with a legend."""
    return _scaled_table(rows, PHYSICAL_COLUMNS, PHYSICAL_LEGEND)


def format_energy_table(rows: dict) -> str:
    """The dance's energy in the same rows (`ENERGY_COLUMNS`), with a legend."""
    return _scaled_table(rows, ENERGY_COLUMNS, ENERGY_LEGEND)
