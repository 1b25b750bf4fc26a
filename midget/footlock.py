"""FootLock: a causal clean-up of generated motion that keeps a planted foot where it landed.

The generated dancers' feet slide: the rigged model's toes stay within the floor band in
almost every frame and drift over it (docs/rig.md). `FootLock` runs after the decoder, one
emitted chunk at a time, sees only that chunk and the past (its state), and changes only the
legs (hip, knee, ankle, toe of each side):

1. Contact, per foot, from the generated motion itself, with hysteresis: a free foot plants
   when its toe joint (SMPL 10/11) is at most `enter_height` above the floor (y = `floor`),
   moves up or down at most `enter_vspeed` and horizontally at most `enter_speed` (the
   thresholds of `midget.metrics.physical` and `losses.foot_contact_labels`, 3 cm and
   0.3 m/s). A planted foot lets go when the raw toe rises above `exit_height`, when it
   moves fast (rises faster than `exit_vspeed` or moves horizontally faster than
   `exit_speed`) for `exit_frames` frames in a row (a one-frame jerk of the decoder is held
   through), when it has drifted more than `max_drift` from the pin or turned more than
   `max_turn` degrees from it, or when the leg cannot reach the pin (more than `reach_tol`
   beyond what the knee's hinge can reach). After a release a foot does not plant again
   until its blend-out is over, so contacts do not flicker.
2. While planted, the foot's pose at contact start is the target: the ankle's position and
   the foot's world orientation (so the toe is pinned too), lifted if the toe or ankle was
   below the floor. The pinned height then eases down until the toe is on the floor
   (`floor + clearance`), at most `settle_speed`.
3. Two-bone IK puts the ankle on the target: the knee turns about its hinge (the knee's own
   x axis, about which SMPL's knee flexes; for joints, the axis square to the leg and to the
   foot's direction: the knee bends over the toes) by the angle that gives the target's
   distance from the hip, solved exactly for that axis, on the flexed side unless the raw
   knee is hyperextended about it by more than `hyperextend_tol` radians; then the whole leg
   swings about the hip (the minimal rotation) onto the target. Near the leg's full reach the
   distance is approached softly (soft IK over the last `soft` metres; a target no farther
   from the hip than the raw ankle stays exact), so the knee does not snap straight. With rotations the
   hip, knee and ankle local rotations are replaced and the leg's joints are their forward
   kinematics on SMPL's skeleton, so bone lengths stay exact and
   `skeleton.fk(rot, root) == joints` (float32 rounding).
4. At release the correction (the ankle's offset and the foot's rotation, target against
   raw) fades out with a smoothstep over at least `release_frames` frames, longer for a
   large correction, so that the ankle and the toe move at most `release_speed` faster than
   the raw motion (zero extra speed at both ends): no pop.
5. No foot below the floor: whenever the target ankle or toe would be under
   `floor + clearance`, planted or not, the target is lifted and solved.
6. A free foot that travels over the floor steps. The decoder's feet relocate by gliding
   within the floor band (docs/rig.md); a foot moving on the floor is a sliding foot. So a
   free foot whose raw toe moves horizontally faster than `step_speed` travels (until it
   slows below half of that) and, while it travels, is raised to `step_height` above the
   floor (its raw height counts toward it), rising at most `step_rise` and coming down at
   most `step_fall` (m/s). When it slows enough to plant, it lands where it is, at the height
   it has, and the pin settles onto the floor as in 2. `step_height=0` turns steps off.

A foot the lock leaves alone (free, not blending, above the floor) is returned bit for bit;
the rest of the body always is.

With `rotations=None` (a `"joints"` model, whose bones stretch) the same targets are solved
on positions only: the thigh and shin vectors are rotated (each frame keeps its own thigh
and shin length), a planted foot keeps the foot vector (ankle to toe) of its first frame, so
the toe is pinned too, and the returned rotations are None. A lock serves one kind for its
life: a call of the other kind raises until `reset()`.

Usage, once per emitted chunk (state per dancer, N fixed until reset):

    lock = FootLock(dancers=n)
    joints, rotations = lock(chunk.joints, chunk.rotations)    # (N, 8, 24, 3), (N, 8, 24, 3, 3) | None
    lock.reset()                                               # a new dance (or reset(dancers=m))

The output is for showing, recording and streaming only; the model's own state (decoder,
beat guidance's last pose) keeps the raw motion. Every step is per frame, so the result does
not depend on how the frames are split into calls (8 at a time or a whole dance at once).
"""

from __future__ import annotations

import math

import numpy as np

from midget import skeleton as sk
from midget.errors import MidgetError
from midget.skeleton import (apply_np, axis_angle_to_matrix_np, cross_np, dot_np, rodrigues_np, swing_np,
                             unit_np)

HIPS, KNEES, ANKLES, TOES = (1, 2), (4, 5), (7, 8), (10, 11)      # (left, right)
UP = 1

_OFF_KNEE = sk.OFFSETS[list(KNEES)]          # (2, 3) hip -> knee at rest
_OFF_ANKLE = sk.OFFSETS[list(ANKLES)]        # knee -> ankle
_OFF_TOE = sk.OFFSETS[list(TOES)]            # ankle -> toe


# ----------------------------------------------------------------------------- scalar helpers (the state machine)

def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _unit3(v) -> list:
    n = max(math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), 1e-12)
    return [v[0] / n, v[1] / n, v[2] / n]


def _log9(g, p) -> list:
    """Axis-angle of G^T P for rotations given as 9 row-major floats each (angle < pi)."""
    d = [[g[r] * p[c] + g[3 + r] * p[3 + c] + g[6 + r] * p[6 + c] for c in range(3)] for r in range(3)]
    angle = math.acos(min(max((d[0][0] + d[1][1] + d[2][2] - 1.0) / 2.0, -1.0), 1.0))
    s = math.sin(angle)
    k = angle / (2.0 * s) if s > 1e-9 else 0.5
    return [(d[2][1] - d[1][2]) * k, (d[0][2] - d[2][0]) * k, (d[1][0] - d[0][1]) * k]


class _Foot:
    """One foot's contact state, plain floats."""

    def __init__(self, release_frames: int):
        self.planted = False
        self.pin_ankle = [0.0, 0.0, 0.0]          # the target ankle while planted
        self.pin_toe = [0.0, 0.0, 0.0]            # its toe (drift and settling are measured there)
        self.pin_foot: list = []                  # world foot rotation (9 floats, row-major);
                                                  # the foot vector (ankle to toe) for joints
        self.since_release = release_frames       # frames since the last release; blending out while < release_len
        self.release_len = release_frames         # the last blend-out's length in frames
        self.fast = 0                             # consecutive planted frames the raw toe moved fast
        self.lift = 0.0                           # the step's height added to a free foot (metres)
        self.travelling = False                   # a free foot moving fast over the floor
        self.offset = [0.0, 0.0, 0.0]             # ankle: target - raw at the release
        self.offset_aa = [0.0, 0.0, 0.0]          # foot: axis-angle of raw^T target at the release (the
                                                  # foot vector's target - raw for joints)


# ----------------------------------------------------------------------------- the lock

class FootLock:
    """Pins planted feet with two-bone leg IK, causally, chunk by chunk (module docstring).

    `dancers` is N of the (N, T, 24, 3) joints every call takes; thresholds are in metres,
    metres per second and degrees, at `fps` frames a second. `stats` counts the contacts and
    releases since the last reset, and the releases by cause; `planted` and `blend` (N, T, 2)
    are the last call's planted feet (left, right) and blend-out weights."""

    def __init__(self, dancers: int = 1, *, fps: float = 60.0, floor: float = 0.0, clearance: float = 0.0,
                 enter_height: float = 0.03, exit_height: float = 0.05,
                 enter_vspeed: float = 0.3, exit_vspeed: float = 0.5,
                 enter_speed: float = 0.5, exit_speed: float = 1.0, exit_frames: int = 2,
                 max_drift: float = 0.10, max_turn: float = 40.0, reach_tol: float = 0.01,
                 release_frames: int = 12, release_speed: float = 0.6, settle_speed: float = 0.1,
                 hyperextend_tol: float = 0.05, soft: float = 0.02,
                 step_height: float = 0.05, step_speed: float = 0.3, step_rise: float = 0.5,
                 step_fall: float = 0.3):
        if exit_frames < 1:
            raise MidgetError(f"FootLock: exit_frames must be at least 1, got {exit_frames}")
        if release_frames < 1:
            raise MidgetError(f"FootLock: release_frames must be at least 1, got {release_frames}")
        if step_height and (step_rise <= 0 or step_fall <= 0):
            raise MidgetError("FootLock: a step needs positive step_rise and step_fall")
        if exit_height < enter_height or exit_speed < enter_speed or exit_vspeed < enter_vspeed:
            raise MidgetError("FootLock: an exit threshold is below its enter threshold (no hysteresis)")
        self.fps = float(fps)
        self.floor, self.clearance = float(floor), float(clearance)
        self.enter_height, self.exit_height = float(enter_height), float(exit_height)
        self.enter_vspeed, self.exit_vspeed = float(enter_vspeed), float(exit_vspeed)
        self.enter_speed, self.exit_speed = float(enter_speed), float(exit_speed)
        self.exit_frames = int(exit_frames)
        self.max_drift, self.cos_turn = float(max_drift), float(np.cos(np.radians(max_turn)))
        self.reach_tol = float(reach_tol)
        self.release_frames = int(release_frames)
        self.release_speed = float(release_speed)
        self.settle = float(settle_speed) / self.fps
        self.hyperextend_tol = float(hyperextend_tol)
        self.soft = float(soft)
        self.step_height, self.step_speed = float(step_height), float(step_speed)
        self.step_rise, self.step_fall = float(step_rise) / self.fps, float(step_fall) / self.fps
        self.n = 0
        self.reset(dancers)

    def reset(self, dancers: int | None = None) -> None:
        """Forget the past (a new dance), optionally for another number of dancers."""
        if dancers is not None:
            if dancers < 1:
                raise MidgetError(f"FootLock: dancers must be at least 1, got {dancers}")
            self.n = int(dancers)
        self.kind: str | None = None                 # "rotations" or "joints", fixed by the first call
        self.prev_toe: np.ndarray | None = None      # (N, 2, 3) the last raw toes
        self.feet = [[_Foot(self.release_frames) for _ in range(2)] for _ in range(self.n)]   # [dancer][left, right]
        self.stats = {"contacts": 0, "releases": 0, "steps": 0, "lifted": 0, "fast": 0, "drifted": 0, "turned": 0, "unreachable": 0}
        self.planted: np.ndarray | None = None       # (N, T, 2) the last call's planted feet (left, right)
        self.blend: np.ndarray | None = None         # (N, T, 2) its blend-out weights (0: none)

    # ------------------------------------------------------------------ one chunk

    def __call__(self, joints: np.ndarray, rotations: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """joints (N, T, 24, 3) and local rotations (N, T, 24, 3, 3) or None, the next T frames
        -> the same with the legs locked (new arrays; the inputs are not changed)."""
        joints = np.asarray(joints)
        if joints.ndim != 4 or joints.shape[0] != self.n or joints.shape[2:] != (sk.NUM_JOINTS, 3):
            raise MidgetError(f"FootLock: joints have shape {joints.shape}, expected ({self.n}, T, 24, 3)")
        kind = "joints" if rotations is None else "rotations"
        if rotations is not None:
            rotations = np.asarray(rotations)
            if rotations.shape != joints.shape + (3,):
                raise MidgetError(f"FootLock: rotations have shape {rotations.shape}, expected {joints.shape + (3,)}")
        if self.kind is None:
            self.kind = kind
        elif kind != self.kind:
            raise MidgetError(f"FootLock: this lock has been given {self.kind}; "
                              f"a chunk {'without' if rotations is None else 'with'} rotations needs reset() first")
        if joints.shape[1] == 0:
            return joints, rotations
        J = joints.astype(np.float64)
        hip, knee, ankle, toe = (J[:, :, list(ix)] for ix in (HIPS, KNEES, ANKLES, TOES))   # (N, T, 2, 3)
        if rotations is not None:
            R = rotations.astype(np.float64)
            g0 = R[:, :, None, 0]                                          # (N, T, 1, 3, 3) the pelvis
            g_hip = g0 @ R[:, :, list(HIPS)]                              # world rotations (N, T, 2, 3, 3)
            g_knee = g_hip @ R[:, :, list(KNEES)]
            foot = g_knee @ R[:, :, list(ANKLES)]                         # the foot's world rotation
            hinge = g_knee[..., :, 0]                                     # the knee's x axis: flexion is +
            chain = (g0, g_hip, g_knee)
        else:
            # the knee's hinge: square to the leg (hip to ankle) and to where the foot points
            # (the knee bends over the toes), leaning on the pelvis's left-right axis for a foot
            # that points along the leg
            side = unit_np(J[:, :, 1] - J[:, :, 2])[:, :, None]
            hinge = unit_np(cross_np(unit_np(toe - ankle), unit_np(ankle - hip)) + 0.1 * side)
            foot = toe - ankle                                            # (N, T, 2, 3) foot vectors
            chain = None
        plan = self._plan(hip, knee, ankle, toe, foot, hinge)
        return self._solve(joints, rotations, hip, knee, ankle, foot, hinge, chain, plan)

    # ------------------------------------------------------------------ contact state, frame by frame

    def _plan(self, hip, knee, ankle, toe, foot, hinge):
        """The contact state machine, a frame at a time per foot, in plain Python on the few
        numbers it needs. Returns per frame and foot (N, T, 2, ...): planted, the pinned ankle
        and foot, the blend-out weight and the release's offsets."""
        n, t_len = toe.shape[:2]
        ground = self.floor + self.clearance
        rot = self.kind == "rotations"
        prev = np.concatenate([toe[:, :1] if self.prev_toe is None else self.prev_toe[:, None], toe[:, :-1]], 1)
        vel = (toe - prev) * self.fps
        hspeed = np.sqrt(vel[..., 0] ** 2 + vel[..., 2] ** 2)                    # (N, T, 2)
        height = toe[..., UP] - self.floor
        can_enter = (height <= self.enter_height) & (np.abs(vel[..., UP]) <= self.enter_vspeed) \
            & (hspeed <= self.enter_speed)
        lifted = height > self.exit_height
        fast = (vel[..., UP] > self.exit_vspeed) | (hspeed > self.exit_speed)
        # the farthest the knee's hinge can put the ankle from the hip, plus the tolerance, squared
        w, u = knee - hip, ankle - knee
        wm, um, ww, uu = dot_np(w, hinge), dot_np(u, hinge), dot_np(w, w), dot_np(u, u)
        rho = np.sqrt(np.maximum(ww - wm * wm, 0.0) * np.maximum(uu - um * um, 0.0))
        reach2 = (np.sqrt(np.maximum(2.0 * (rho + wm * um) + ww + uu, 0.0)) + self.reach_tol) ** 2
        toe_rel = apply_np(foot, _OFF_TOE) if rot else foot                        # ankle -> toe
        # a foot plants where it is, lifted onto the floor if it is below it
        lift = np.maximum(0.0, ground - np.minimum(ankle[..., UP], ankle[..., UP] + toe_rel[..., UP]))
        pin_at = ankle.copy()
        pin_at[..., UP] += lift
        can_enter, lifted, fast, reach2 = can_enter.tolist(), lifted.tolist(), fast.tolist(), reach2.tolist()
        toe_l, ankle_l, hip_l = toe.tolist(), ankle.tolist(), hip.tolist()
        pin_l, rel_l = pin_at.tolist(), toe_rel.tolist()
        foot_l = foot.reshape(n, t_len, 2, -1).tolist()

        zero3 = [0.0, 0.0, 0.0]
        rest = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] if rot else zero3
        planted = [[[False, False] for _ in range(t_len)] for _ in range(n)]
        pin_ankle = [[[zero3, zero3] for _ in range(t_len)] for _ in range(n)]
        pin_foot = [[[rest, rest] for _ in range(t_len)] for _ in range(n)]
        weight = [[[0.0, 0.0] for _ in range(t_len)] for _ in range(n)]
        offset = [[[zero3, zero3] for _ in range(t_len)] for _ in range(n)]
        offset_aa = [[[zero3, zero3] for _ in range(t_len)] for _ in range(n)]
        lift_out = [[[0.0, 0.0] for _ in range(t_len)] for _ in range(n)]
        hspeed_l, height_l = hspeed.tolist(), height.tolist()
        step_height, step_speed = self.step_height, self.step_speed
        step_rise, step_fall = self.step_rise, self.step_fall
        K, settle, drift2_max, cos_turn = self.release_frames, self.settle, self.max_drift ** 2, self.cos_turn
        exit_frames, step_max = self.exit_frames, self.release_speed / self.fps
        foot_len = np.linalg.norm(_OFF_TOE, axis=-1).tolist()
        stats = self.stats
        for i in range(n):
            for s in range(2):
                f = self.feet[i][s]
                for t in range(t_len):
                    if f.planted:
                        pa, pt = f.pin_ankle, f.pin_toe
                        above = pt[1] - ground
                        if above > 0.0:                                    # settle onto the floor
                            dy = min(above, settle)
                            pt[1] -= dy
                            pa[1] -= dy
                        g, h = foot_l[i][t][s], hip_l[i][t][s]
                        if rot:
                            cos = (sum(a * b for a, b in zip(f.pin_foot, g)) - 1.0) / 2.0
                        else:
                            cos = sum(a * b for a, b in zip(_unit3(f.pin_foot), _unit3(g)))
                        far = (pa[0] - h[0]) ** 2 + (pa[1] - h[1]) ** 2 + (pa[2] - h[2]) ** 2 > reach2[i][t][s]
                        x, _, z = toe_l[i][t][s]
                        f.fast = f.fast + 1 if fast[i][t][s] else 0
                        drifted = (pt[0] - x) ** 2 + (pt[2] - z) ** 2 > drift2_max
                        why = ("lifted" if lifted[i][t][s] else "fast" if f.fast >= exit_frames
                               else "unreachable" if far else "turned" if cos < cos_turn
                               else "drifted" if drifted else None)
                        if why is not None:
                            stats["releases"] += 1
                            stats[why] += 1
                            a = ankle_l[i][t][s]
                            f.offset = [pa[0] - a[0], pa[1] - a[1], pa[2] - a[2]]
                            if rot:
                                f.offset_aa = _log9(g, f.pin_foot)
                                toe_offset = math.sqrt(sum(v * v for v in f.offset_aa)) * foot_len[s]
                            else:
                                f.offset_aa = [p - q for p, q in zip(f.pin_foot, g)]
                                toe_offset = math.sqrt(sum(v * v for v in f.offset_aa))
                            # the blend-out's length: the ankle's and the toe's correction move at
                            # most `release_speed` (the smoothstep's peak rate is 1.5 / length)
                            bound = math.sqrt(sum(v * v for v in f.offset)) + toe_offset
                            f.release_len = max(K, math.ceil(1.5 * bound / step_max))
                            f.planted, f.since_release = False, 0
                    if not f.planted and f.since_release >= f.release_len and can_enter[i][t][s]:
                        stats["contacts"] += 1
                        pa, r, g = list(pin_l[i][t][s]), rel_l[i][t][s], foot_l[i][t][s]
                        pa[1] += f.lift                                # a step lands where it is, then settles
                        f.pin_ankle, f.pin_toe = pa, [pa[0] + r[0], pa[1] + r[1], pa[2] + r[2]]
                        f.pin_foot = list(g)
                        f.planted, f.fast, f.lift, f.travelling = True, 0, 0.0, False
                    if not f.planted and step_height:                  # a free foot that travels low steps
                        sp = hspeed_l[i][t][s]
                        if sp > step_speed:
                            stats["steps"] += not f.travelling
                            f.travelling = True
                        elif sp < 0.5 * step_speed:
                            f.travelling = False
                        need = max(0.0, step_height - height_l[i][t][s]) if f.travelling else 0.0
                        f.lift += min(max(need - f.lift, -step_fall), step_rise)
                        lift_out[i][t][s] = f.lift
                    if f.planted:
                        planted[i][t][s] = True
                        pin_ankle[i][t][s] = list(f.pin_ankle)
                        pin_foot[i][t][s] = f.pin_foot
                    elif f.since_release < f.release_len:
                        weight[i][t][s] = _smoothstep(1.0 - f.since_release / f.release_len)
                        offset[i][t][s], offset_aa[i][t][s] = f.offset, f.offset_aa
                        f.since_release += 1
        self.prev_toe = toe[:, -1].copy()
        shape = (n, t_len, 2) + ((3, 3) if rot else (3,))
        return (np.array(planted), np.array(pin_ankle), np.array(pin_foot).reshape(shape),
                np.array(weight), np.array(offset), np.array(offset_aa), np.array(lift_out))

    # ------------------------------------------------------------------ targets and IK, every frame at once

    def _solve(self, joints, rotations, hip, knee, ankle, foot, hinge, chain, plan):
        planted, pin_ankle, pin_foot, weight, offset, offset_aa, step = plan
        self.planted, self.blend = planted, weight
        rot = rotations is not None
        ground = self.floor + self.clearance
        blending = weight > 0.0
        # targets: the pin, or raw plus the fading release offset
        target = np.where(planted[..., None], pin_ankle, ankle + weight[..., None] * offset)   # (N, T, 2, 3)
        target[..., UP] += step                                   # a travelling foot's step (0 when planted)
        if rot:
            foot_t = np.where(planted[..., None, None], pin_foot, foot)
            if blending.any():
                foot_t = np.where(blending[..., None, None],
                                  foot @ axis_angle_to_matrix_np(weight[..., None] * offset_aa), foot_t)
            toe_rel = apply_np(foot_t, _OFF_TOE)
        else:
            foot_t = np.where(planted[..., None], pin_foot, foot + weight[..., None] * offset_aa)
            toe_rel = foot_t
        # never below the floor
        lift = np.maximum(0.0, ground - np.minimum(target[..., UP], target[..., UP] + toe_rel[..., UP]))
        target[..., UP] += lift
        active = planted | blending | (lift > 0.0) | (step > 0.0)                 # (N, T, 2)
        if not active.any():
            return joints, rotations
        sel = np.nonzero(active)
        a, b, c, m, d = hip[sel], knee[sel], ankle[sel], hinge[sel], target[sel] - hip[sel]   # (K, 3)
        foot_t = foot_t[sel]
        # knee: the hinge angle phi that puts the ankle at the target's distance from the hip,
        # |w + R(m, phi) u| = |d|, i.e. A cos phi + B sin phi = C
        w, u = b - a, c - b
        u_par = dot_np(u, m)[:, None] * m
        u_perp, mxu = u - u_par, cross_np(m, u)
        A, B = dot_np(w, u_perp), dot_np(w, mxu)
        ww, uu, wu = dot_np(w, w), dot_np(u, u), dot_np(w, u_par)
        rho = np.maximum(np.hypot(A, B), 1e-12)
        # soft IK: a target near the leg's full reach L is approached softly, so the knee does
        # not snap straight: exact up to L0 = max(L - soft, the raw ankle's distance), then
        # L0 + z (1 - exp(-(|d| - L0) / z)) with z = L - L0 (slope 1 at L0, never quite L)
        full = np.sqrt(np.maximum(ww + uu + 2.0 * (wu + rho), 0.0))
        dn = np.sqrt(dot_np(d, d))
        start = np.maximum(full - self.soft, np.sqrt(dot_np(c - a, c - a)))
        z = np.maximum(full - start, 1e-9)
        dn = np.where(dn > start, start - z * np.expm1(-np.maximum(dn - start, 0.0) / z), dn)
        C = (dn * dn - ww - uu) / 2.0 - wu
        psi = np.arctan2(B, A)                                   # the straightest knee about this axis
        alpha = np.arccos(np.clip(C / rho, -1.0, 1.0))
        phi = psi + np.where(psi > self.hyperextend_tol, -alpha, alpha)   # the raw knee's side
        cos, sin = np.cos(phi)[:, None], np.sin(phi)[:, None]
        u_new = u_par + cos * u_perp + sin * mxu
        r2 = swing_np(w + u_new, d)                                 # then the whole leg about the hip
        if rot:
            g0, g_hip, g_knee = (x[sel] if x.shape[2] == 2 else x[sel[0], sel[1], 0] for x in chain)
            side = sel[2]
            r1 = rodrigues_np(m, phi)
            g_hip_new = r2 @ g_hip
            g_knee_new = r2 @ (r1 @ g_knee)
            knee_new = a + apply_np(g_hip_new, _OFF_KNEE[side])
            ankle_new = knee_new + apply_np(g_knee_new, _OFF_ANKLE[side])
            toe_new = ankle_new + apply_np(foot_t, _OFF_TOE[side])
            out_r = rotations.copy()
            dancer, frame = sel[0], sel[1]
            out_r[dancer, frame, np.take(HIPS, side)] = np.swapaxes(g0, -1, -2) @ g_hip_new
            out_r[dancer, frame, np.take(KNEES, side)] = np.swapaxes(g_hip_new, -1, -2) @ g_knee_new
            out_r[dancer, frame, np.take(ANKLES, side)] = np.swapaxes(g_knee_new, -1, -2) @ foot_t
        else:
            knee_new = a + apply_np(r2, w)
            ankle_new = knee_new + apply_np(r2, u_new)
            toe_new = ankle_new + foot_t
            out_r = None
        out_j = joints.copy()
        dancer, frame, side = sel
        out_j[dancer, frame, np.take(KNEES, side)] = knee_new
        out_j[dancer, frame, np.take(ANKLES, side)] = ankle_new
        out_j[dancer, frame, np.take(TOES, side)] = toe_new
        return out_j, out_r
