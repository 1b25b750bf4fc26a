"""Scoring the frontend's causal beat flags against reference beats (`midget beats`).

The references are offline beat times (s) per track, e.g. from a whole-track tracker
(docs/tools/reference_beats.py writes them with librosa; docs/beat-clock.md has the
numbers). Everything here is pure: beat lists in, scores out.

- `f_measure`: the usual beat-tracking F-measure. Beats before `skip` seconds (the
  trackers' start-up) are dropped from both lists; an estimated beat counts when it lies
  within +-`window` s of a reference beat, each reference beat matched at most once
  (on a line, matching in time order is a maximum matching); F = 2 P R / (P + R).
- `beat_tempo`: BPM from the intervals between consecutive beats after `skip` (the
  mean of those near their median).
- `tempo_class`: the ratio estimated / reference tempo named: "ok" within `tol`
  (relative), "x2" / "x1/2" (octave errors: double or half the tempo), "x3" / "x1/3"
  (the bar of a 3/4 piece, or its third), "x3/2" / "x2/3", else "other".
- `transition_scores`: re-lock time, beats lost and octave slips through a constructed
  transition (midget/audio/transitions.py, `midget beats --transitions`).
- `flag_times`: beat-flag frames to times. Frame t covers [t, t + 1) / fps and is
  flagged when the tracker places a beat inside it, so its time is (t + 1/2) / fps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from midget.audio.features import BEAT_FLAG, MusicFrontend, column
from midget.audio.io import load_audio
from midget.errors import MidgetError

WINDOW_S = 0.07       # +-70 ms
SKIP_S = 8.0          # beats before this are not scored
TEMPO_TOL = 0.04      # relative tempo tolerance
RATIOS = (("ok", 1.0), ("x2", 2.0), ("x1/2", 0.5), ("x3", 3.0), ("x1/3", 1.0 / 3.0),
          ("x3/2", 1.5), ("x2/3", 2.0 / 3.0))
OCTAVE = ("x2", "x1/2")


def flag_times(flags, fps: float) -> np.ndarray:
    """Times (s) of the flagged frames of a beat-flag column (T,)."""
    return (np.flatnonzero(np.asarray(flags) > 0.5) + 0.5) / float(fps)


def _after(times, skip: float) -> np.ndarray:
    t = np.sort(np.asarray(times, np.float64).ravel())
    return t[t >= skip]


def match_beats(est, ref, window: float = WINDOW_S) -> np.ndarray:
    """The signed offsets est - ref (s) of the estimated beats that pair one-to-one with
    reference beats within +-window (both lists sorted ascending); its length is the
    number of matches."""
    i = j = 0
    out = []
    while i < len(est) and j < len(ref):
        d = est[i] - ref[j]
        if abs(d) <= window:
            out.append(d)
            i, j = i + 1, j + 1
        elif d < 0:
            i += 1
        else:
            j += 1
    return np.asarray(out, np.float64)


def f_measure(est, ref, window: float = WINDOW_S, skip: float = SKIP_S) -> dict:
    """F-measure, precision and recall of estimated beat times against reference ones.

    Returns {"f", "precision", "recall", "matched", "est", "ref"} (the counts after
    `skip`) and "offset_ms", the median est - ref of the matches (NaN without any); an
    empty list on either side scores 0.
    """
    est, ref = _after(est, skip), _after(ref, skip)
    offsets = match_beats(est, ref, window)
    n = len(offsets)
    p = n / len(est) if len(est) else 0.0
    r = n / len(ref) if len(ref) else 0.0
    f = 2.0 * p * r / (p + r) if p + r > 0 else 0.0
    return {"f": f, "precision": p, "recall": r, "matched": n, "est": int(len(est)), "ref": int(len(ref)),
            "offset_ms": float(np.median(offsets)) * 1000.0 if n else float("nan")}


def beat_tempo(times, skip: float = SKIP_S) -> float:
    """BPM from the inter-beat intervals after `skip`: 60 / the mean of those within 10%
    of their median (the median picks the beat level, the mean undoes the rounding of
    beat times to frames); 0.0 with fewer than 2 beats."""
    t = _after(times, skip)
    if len(t) < 2:
        return 0.0
    ibi = np.diff(t)
    med = float(np.median(ibi))
    if not med > 0:
        return 0.0
    return 60.0 / float(ibi[np.abs(ibi - med) <= 0.1 * med].mean())


def tempo_class(est_bpm: float, ref_bpm: float, tol: float = TEMPO_TOL) -> str:
    """Name the ratio est_bpm / ref_bpm (see the module docstring); "none" when either
    tempo is missing."""
    if not (est_bpm > 0 and ref_bpm > 0):
        return "none"
    ratio = est_bpm / ref_bpm
    for name, k in RATIOS:
        if abs(ratio / k - 1.0) <= tol:
            return name
    return "other"


def window_f(est, ref, lo: float, hi: float, window: float = WINDOW_S) -> float:
    """F-measure of the beats in [lo, hi) only (no start-up skip); 0 with none on a side."""
    e, r = np.asarray(est, np.float64), np.asarray(ref, np.float64)
    return f_measure(e[(e >= lo) & (e < hi)], r[(r >= lo) & (r < hi)], window, skip=0.0)["f"]


def transition_scores(est, ref, t0: float, before_s: float = 0.0, span: float = 8.0, f_min: float = 0.8,
                      step: float = 0.25, window: float = WINDOW_S, tol: float = TEMPO_TOL) -> dict:
    """How beat flags (times, s) come through a transition at t0 (docs/beat-clock.md):

    - "relock_s": the first t - t0 >= 0 (in `step`s) with F >= f_min over [t, t + span); None
      when that never happens before the reference ends;
    - "lost": reference beats from t0 - before_s until the re-lock (the end, without one) that
      no flag matches;
    - "octave": 4 s windows from t0 - before_s on whose flag tempo is x2 or x1/2 the reference's;
    - "f_before" over the 16 s before the transition, "f_after" from the re-lock to the end.
    """
    est, ref = np.sort(np.asarray(est, np.float64)), np.sort(np.asarray(ref, np.float64))
    end = float(ref[-1]) if len(ref) else t0
    relock = None
    t = t0
    while t + span <= end + 1e-9:
        if window_f(est, ref, t, t + span, window) >= f_min:
            relock = t - t0
            break
        t += step
    stop = end if relock is None else t0 + relock
    lo = t0 - before_s
    r_in = ref[(ref >= lo) & (ref <= stop)]
    matched = len(match_beats(est[(est >= lo - window) & (est <= stop + window)], r_in, window))
    octave = 0
    w = lo
    while w + 4.0 <= end:
        e_w, r_w = est[(est >= w) & (est < w + 4.0)], ref[(ref >= w) & (ref < w + 4.0)]
        octave += tempo_class(beat_tempo(e_w, 0.0), beat_tempo(r_w, 0.0), tol) in OCTAVE
        w += 4.0
    return {"relock_s": relock, "lost": int(len(r_in) - matched), "octave": int(octave),
            "f_before": window_f(est, ref, lo - 16.0, lo, window),
            "f_after": window_f(est, ref, t0 + (relock or 0.0), end + 1.0, window) if relock is not None else 0.0}


def score_track(flags, fps: float, ref_beats, window: float = WINDOW_S, skip: float = SKIP_S,
                tol: float = TEMPO_TOL) -> dict:
    """Everything `midget beats` reports for one track and one tracker."""
    est = flag_times(flags, fps)
    s = f_measure(est, ref_beats, window, skip)
    bpm, ref_bpm = beat_tempo(est, skip), beat_tempo(ref_beats, skip)
    s.update(bpm=bpm, ref_bpm=ref_bpm, ratio=bpm / ref_bpm if ref_bpm > 0 else 0.0,
             tempo=tempo_class(bpm, ref_bpm, tol))
    return s


def summarise(rows: list[dict]) -> dict:
    """Means over scored tracks ({"f", "precision", "recall", ...} rows with a "tempo" class):
    mean F, P and R, the share of tracks with the tempo within tolerance, the count of
    octave errors, and the number of tracks."""
    if not rows:
        return {"tracks": 0, "f": 0.0, "precision": 0.0, "recall": 0.0, "tempo_ok": 0.0, "octave": 0}
    return {"tracks": len(rows),
            "f": float(np.mean([r["f"] for r in rows])),
            "precision": float(np.mean([r["precision"] for r in rows])),
            "recall": float(np.mean([r["recall"] for r in rows])),
            "tempo_ok": float(np.mean([r["tempo"] == "ok" for r in rows])),
            "octave": int(sum(r["tempo"] in OCTAVE for r in rows))}


def load_reference(path) -> list[dict]:
    """The tracks of a reference JSON ({"tracks": [{"name", "path", "beats", ...}]},
    as docs/tools/reference_beats.py writes it), each with "group" (default "")."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise MidgetError(f"{p}: cannot read the reference beats ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MidgetError(f"{p}: not a JSON file of reference beats ({exc})") from None
    tracks = data.get("tracks") if isinstance(data, dict) else None
    if not isinstance(tracks, list) or not tracks:
        raise MidgetError(f"{p}: no reference tracks (expected {{\"tracks\": [{{\"path\", \"beats\"}}, ...]}})")
    out = []
    for i, t in enumerate(tracks):
        try:
            beats = np.asarray(t["beats"], np.float64)
            entry = {"name": str(t.get("name") or Path(t["path"]).stem), "path": str(t["path"]),
                     "group": str(t.get("group", "")), "beats": beats,
                     "seconds": float(t["seconds"]) if t.get("seconds") is not None else None}
        except (KeyError, TypeError, ValueError):
            raise MidgetError(f"{p}: reference track {i} needs a \"path\" and a list of \"beats\" (s)") from None
        if beats.ndim != 1 or not np.all(np.isfinite(beats)):
            raise MidgetError(f"{p}: reference track {i} ({entry['name']}): beats must be a list of finite times")
        out.append(entry)
    return out


def evaluate_file(path, ref_beats, trackers: dict, window: float = WINDOW_S, skip: float = SKIP_S,
                  tol: float = TEMPO_TOL, seconds: float | None = None) -> dict:
    """Run the frontend with each FeatureConfig of `trackers` ({name: cfg}) over an audio
    file (its first `seconds` when given: a reference made on an excerpt) and score its beat
    flags against `ref_beats`: {name: score_track(...)}."""
    audio, sr = load_audio(path)
    if seconds is not None and seconds * sr < len(audio) - 0.5 * sr:      # an excerpt, not rounding
        audio = audio[:int(round(seconds * sr))]
    out = {}
    for name, cfg in trackers.items():
        flags = MusicFrontend(cfg).extract(audio, sr)[:, column(cfg, BEAT_FLAG)]
        out[name] = score_track(flags, cfg.fps, ref_beats, window, skip, tol)
    return out
