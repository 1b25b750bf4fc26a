"""The dance's energy, and how different the dances of different songs are.

FID and diversity say how far generated dances are from real ones; these say what a
watcher sees: how fast the body moves, how often its pose changes, how far it travels
within a few seconds, and whether two songs get two dances. Every function takes joints
(T, 24, 3) float, metres, y-up, 60 fps (`midget.metrics.prepare`).

- `joint_speed`: mean over frame steps t and joints j of ‖p[t+1, j] - p[t, j]‖ · 60 (m/s),
  in the world frame (a dancer travelling across the floor moves every joint).
- `dance_pose`: the root-relative, heading-aligned pose: every joint minus joint 0 (the
  pelvis), turned about the vertical so that the hips' left-right axis (joint 1 - joint 2 on
  the floor plane) points along +x. A turn of the whole body is not a change of pose; a bend of
  the knees or a raised arm is.
- `pose_change_share`: the share of 1 s steps (frames 0 -> 60, 60 -> 120, ...) in which that
  pose moves by more than 10 cm RMS over the joints, sqrt(mean_j ‖P[t+60, j] - P[t, j]‖²).
- `pose_spread`: over consecutive 4 s windows, the RMS distance of the window's poses from
  their mean, sqrt(mean over frames and joints of ‖P[t, j] - mean_t P[t, j]‖²), averaged over
  the windows (m): how far the pose travels within a phrase.
- `dance_signature` / `distance_between_dances`: a dance summarised by its mean pose (72
  values, m) and its mean speed per joint (24 values, m/s, root-relative pose); the mean
  Euclidean distance between the signatures of every pair of dances of a set. Dances that all
  stand in the same pose and move the same joints as fast are close, whatever their songs.
- `style_agreement`: each generated dance's nearest real dance by kinetic features
  (normalised with the real set's statistics, as FID_k is), its style against the style of the
  generated dance's song: a dance closer to the real dances of its own style than to others'.
"""

from __future__ import annotations

import numpy as np

from midget.errors import MidgetError

FPS = 60
STEP_FRAMES = FPS            # pose_change_share: 1 s steps
MOVE_RMS = 0.10              # m: a pose that moved more than this in a step changed
WINDOW_FRAMES = 4 * FPS      # pose_spread: 4 s windows
L_HIP, R_HIP = 1, 2


def _check(joints, min_frames: int = 2) -> np.ndarray:
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (24, 3) or len(j) < min_frames:
        raise MidgetError(f"energy: expected joints (T >= {min_frames}, 24, 3), got {j.shape}")
    return j


def joint_speed(joints) -> float:
    j = _check(joints)
    return float(np.linalg.norm(np.diff(j, axis=0), axis=-1).mean() * FPS)


def dance_pose(joints) -> np.ndarray:
    """(T, 24, 3) root-relative, heading-aligned pose (module docstring)."""
    j = _check(joints, 1)
    rel = j - j[:, :1]                                                   # (T, 24, 3)
    side = rel[:, L_HIP] - rel[:, R_HIP]                                 # (T, 3)
    angle = np.arctan2(side[:, 2], side[:, 0])                           # (T,) the hips' axis from +x
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x, z = rel[..., 0], rel[..., 2]
    # turn by -angle about y: the hips' axis onto +x
    return np.stack([c * x + s * z, rel[..., 1], -s * x + c * z], -1)   # (T, 24, 3)


def pose_change_share(joints, step: int = STEP_FRAMES, threshold: float = MOVE_RMS) -> float:
    p = dance_pose(_check(joints, step + 1))[::step]                     # (S, 24, 3)
    rms = np.sqrt((np.linalg.norm(np.diff(p, axis=0), axis=-1) ** 2).mean(-1))   # (S - 1,)
    return float((rms > threshold).mean())


def pose_spread(joints, window: int = WINDOW_FRAMES) -> float:
    p = dance_pose(_check(joints, window))
    n = len(p) // window
    w = p[: n * window].reshape(n, window, 24, 3)                        # (n, W, 24, 3)
    dev = w - w.mean(1, keepdims=True)
    return float(np.sqrt((dev ** 2).sum(-1).mean((1, 2))).mean())


def dance_signature(joints) -> np.ndarray:
    """(96,) the dance's mean pose (72, m) and mean speed per joint of that pose (24, m/s)."""
    p = dance_pose(_check(joints))
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1).mean(0) * FPS    # (24,)
    return np.concatenate([p.mean(0).ravel(), speed])


def distance_between_dances(dances) -> float:
    """Mean pairwise Euclidean distance of the dances' signatures (at least two dances)."""
    sig = np.stack([dance_signature(j) for j in dances])                 # (N, 96)
    if len(sig) < 2:
        raise MidgetError("distance between dances: needs at least two dances")
    d = np.linalg.norm(sig[:, None] - sig[None], axis=-1)                # (N, N)
    return float(d[np.triu_indices(len(sig), 1)].mean())


def energy_scores(joints) -> dict:
    """One dance's joint speed, pose change share and pose spread (where it is long enough)."""
    j = _check(joints)
    return {"joint_speed": joint_speed(j),
            "pose_change": pose_change_share(j) if len(j) > STEP_FRAMES else float("nan"),
            "pose_spread": pose_spread(j) if len(j) >= WINDOW_FRAMES else float("nan")}


def style_agreement(gen_feats: np.ndarray, gen_styles, real_feats: np.ndarray, real_styles,
                    exclude=None) -> dict:
    """Nearest-neighbour style of each generated dance (kinetic features, normalised with the
    real set's mean and std) against its song's style; `exclude[i]`, where given and >= 0, is
    a real dance generated dance i may not take as its neighbour (itself, for the real dances
    scored against their own set). Returns the share that agree and the table
    style -> {assigned style: count}."""
    gen, real = np.asarray(gen_feats, np.float64), np.asarray(real_feats, np.float64)
    if len(real) == 0 or len(gen) == 0:
        raise MidgetError("style agreement: needs generated and real dances")
    mean, std = real.mean(0), real.std(0) + 1e-8
    g, r = (gen - mean) / std, (real - mean) / std
    dist = np.linalg.norm(g[:, None] - r[None], axis=-1)                 # (G, R)
    if exclude is not None:
        rows = [i for i, e in enumerate(exclude) if e is not None and e >= 0]
        dist[rows, [exclude[i] for i in rows]] = np.inf
    nearest = dist.argmin(1)                                             # (G,)
    assigned = [real_styles[i] for i in nearest]
    table: dict[str, dict[str, int]] = {}
    for want, got in zip(gen_styles, assigned):
        row = table.setdefault(want, {})
        row[got] = row.get(got, 0) + 1
    agree = float(np.mean([w == a for w, a in zip(gen_styles, assigned)]))
    return {"agreement": agree, "table": table}
