"""Real dance re-timed onto synthetic songs: a motion graph of beat-length segments (docs/retime.md).

`retime_corpus(sources, out, songs, seconds)` cuts real dances (corpora written by `midget data
import-dwm` / `import-bvh`, or their raw folders, imported first) at their own motion beats, links
the beats into a motion graph, and for every synthetic song walks the graph so that segment
boundaries (motion beats) land on the song's beats. It writes an AIST++-layout corpus::

    OUT/motions/NAME.pkl   smpl_poses (T, 72), smpl_trans (T, 3): 60 fps, SMPL bones (FK of rotations)
    OUT/wavs/MUSIC.wav     the synthetic song (`midget.data.synth.music`, the render `data synth` uses)
    OUT/beats/NAME.json    the song's exact beats in the synthetic corpus's layout, plus "retime":
                           the segments (source name, source frames, song beats, warp) and joins
    OUT/splits/crossmodal_{train,val,test}.txt, ignore_list.txt   by song
    OUT/manifest.json      arguments, sources, held-out names, the corpus's figures
    OUT/sources/...        raw sources imported here (a corpus given as a source is read in place)

Method (Kim, Park, Shin 2003; ChoreoMaster 2021), on the project's skeleton:

1. **Beats and nodes.** A source dance's motion beats are BA's (`midget.beats.motion_beats`: minima
   of the smoothed mean joint speed), its own step rhythm at its own tempo. Every beat is a node.
   A segment runs from one node to one of the next `max_intervals` nodes of the same dance.
2. **Join costs.** At each node: the pose (joints relative to the root's floor point, turned so the
   hips' axis is +x) and the velocity (central difference, the same frame). Two nodes are
   neighbours when pose RMS <= `max_pose` and velocity RMS <= `max_velocity` (the velocities as
   played: divided by each side's warp); cost = pose / `pose_scale` + velocity / `velocity_scale`.
3. **The walk.** The song's beat grid (its beats, one before frame 0 and past the end) is filled
   segment by segment: from the node the last segment ended on, either play on in the same dance
   or jump to a neighbour, with a segment that covers 1 to `max_song_beats` song beats at a
   playback speed (source over output duration) within 1 ± `max_warp`. So a dance at half or
   double (or 3/2) the song's tempo is played with two intervals a beat or one interval over two
   beats. The speed is the same on both sides of a segment boundary for `knot_frames`, so the
   motion beat there stays on the song's beat; a song beat inside a segment with no motion beat
   of the source near it gets an accent: a brief slow-down (`dip_frames` wide, `dip_depth` deep,
   no net shift), which makes a motion beat there.
   Each choice is drawn (softmax at `temperature`) from its cost: the join, the warp, song beats
   a segment leaves without a motion beat, reuse of source beats in the same walk, leaving the
   floor's circle (`floor_radius`) and a source style the song's style does not prefer
   (`STYLE_SOURCES`). A dead end undoes the last choices (`max_backtracks`), then restarts; a walk
   with no way on within the bounds joins to the nearest pose anywhere, its join marked
   "out_of_bound" in the beats file. The stream of draws is (seed, song, dancer): a song is the same whatever
   else is built, so a resumed build equals a straight one.
4. **Joins on the skeleton.** A jumped-to segment is turned about the vertical and shifted so its
   root starts where the last one's is, facing the same way (root continuous); over its first
   `blend_frames` frames the last segment's own continuation is crossfaded into it (local
   rotations along the shortest arc, root linearly, smoothstep weight: position and velocity
   continuous). Joints are FK of the rotations on SMPL's offsets (bones exact).
5. **Planted feet.** The foot lock (`midget.footlock.FootLock`, steps off) runs over the dance,
   and its legs are taken around every join (from `blend_frames`/2 before to `foot_after` frames
   after the crossfade, smoothstep ramps), so a foot planted in the last segment stays where it
   is while the next one takes over; away from joins the capture's legs are kept as they are.

Held out: a source corpus's test split (and val, unless `include_val`) never gives a segment.
This module is in the "training and studies" room: it uses the foot lock and the metrics.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from midget import skeleton as sk
from midget.beats import beat_align_score, clip_to_motion, motion_beats
from midget.data.aistpp import AISTDataset, write_splits
from midget.data.tempomap import kinematic_beats
from midget.data.genres import style_of
from midget.data.synth import music
from midget.data.synth.corpus import progress_bar, write_wav
from midget.errors import MidgetError
from midget.footlock import FootLock
from midget.metrics.physical import bone_length_cv, foot_sliding, jitter

GENERATOR = "midget.retime"
VERSION = 1
FPS = 60
STREAM = 0x7E71           # the songs' and walks' random streams: (seed, STREAM, song[, dancer])
SITUATION = "RT"          # names: g{code}_sRT_cAll_d{dancer}_m{code}R{song}_ch{dancer}
L_HIP, R_HIP = 1, 2
LEG_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11)
_SUBDIRS = ("motions", "wavs", "beats")
DIP_RISE = 2 * np.exp(-1.5)    # psi's largest rise, the factor of a dip's fastest speed (Segment.dip)

# The source styles each song style draws from (weight 1 preferred, lower costs more, absent:
# never). A 3/4 song gets waltz; latin gets the latin dances; the others take every style.
LATIN = {"salsa": 1.0, "cha-cha": 1.0, "rumba": 1.0, "tango": 0.7}
STYLE_SOURCES = {"waltz": {"waltz": 1.0}, "latin": LATIN}


@dataclass(frozen=True)
class RetimeConfig:
    max_warp: float = 0.15          # a segment's duration is played at 1 ± this of its own
    max_intervals: int = 4          # motion-beat intervals a segment may span
    max_song_beats: int = 4         # song beats a segment may cover
    min_prominence: float = 0.02    # m/s: a motion beat shallower than this is no node (`node_beats`)
    max_pose: float = 0.10          # m RMS over joints: the largest pose gap a join may have
    max_velocity: float = 0.50      # m/s RMS over joints: the largest velocity gap (as played)
    pose_scale: float = 0.04        # join cost = pose / pose_scale + velocity / velocity_scale
    velocity_scale: float = 0.20
    jump_cost: float = 1.0          # a join costs this more than playing on
    warp_weight: float = 1.0        # cost of a warp at the limit
    beat_weight: float = 10.0       # cost of a song beat left with no motion beat near it
    reuse_cost: float = 2.0         # cost of playing a source beat this walk played already
    floor_radius: float = 2.0       # m: the root's end point beyond this costs 3 a metre
    style_weight: float = 3.0       # cost of a source style at weight 0.5 (x 2 (1 - weight))
    temperature: float = 0.5
    neighbours: int = 32            # candidates of a node for a join (nearest by cost)
    blend_frames: int = 45          # a join's crossfade: its segment's first song beat, at most this
    knot_frames: float = 12.0       # output frames each side of a knot played at the knot's speed
    step_weight: float = 1.0        # cost of an 8 % change of speed from one segment to the next
    dip_frames: float = 5.0         # a song beat inside a segment with no motion beat near it gets an
    dip_depth: float = 0.5          # accent this wide (output frames): the playback speed falls to
                                    # (1 - depth) of the segment's there and rises to (1 + 0.446 depth)
                                    # each side, no net shift; the segment's warp stays within max_warp
    dip_tolerance: float = 4.0      # frames: a motion beat this near a song beat needs no dip
    foot_after: int = 36            # the foot lock's legs are kept this long after a crossfade
    self_gap: int = 30              # frames: a node's neighbours in its own dance are further away
    max_backtracks: int = 200       # a walk at a dead end undoes its last choices (this often in all),
    max_restarts: int = 10          # then starts again elsewhere, this often at most


def yaw_of(root_rot: np.ndarray) -> np.ndarray:
    """Heading (...,) of root rotations (..., 3, 3): the angle about +y of the hips' axis (the
    rotation's x column on the floor), as `midget.metrics.energy.dance_pose` aligns a pose."""
    return np.arctan2(-root_rot[..., 2, 0], root_rot[..., 0, 0])


def turn_y(v: np.ndarray, angle) -> np.ndarray:
    """Vectors (..., 3) turned about +y by angle (broadcast over the leading axes)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x + s * z, y, -s * x + c * z], -1)


def smoothstep(x) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# ----------------------------------------------------------------------------- sources

@dataclass
class SourceDance:
    """One source dance: local rotations as sign-continuous quaternions, root, joints, beats."""
    name: str
    style: str
    quats: np.ndarray        # (T, 24, 4) local rotations (w, x, y, z)
    root: np.ndarray         # (T, 3) m
    joints: np.ndarray       # (T, 24, 3) FK of the two
    beats: np.ndarray        # (M,) int motion beat frames (BA's)
    strength: np.ndarray     # (M,) their prominence on the smoothed speed curve, m/s
    yaw: np.ndarray          # (T,) heading
    nodes: np.ndarray | None = None   # (N,) the beats that are graph nodes (`build_graph`)

    @staticmethod
    def from_smpl(name: str, style: str, poses: np.ndarray, trans: np.ndarray) -> "SourceDance":
        aa = np.asarray(poses, np.float64).reshape(len(poses), 24, 3)
        rot = sk.axis_angle_to_matrix_np(aa)                                  # (T, 24, 3, 3)
        q = sk.matrix_to_quat_np(rot)                                               # (T, 24, 4)
        flip = np.cumsum(((q[1:] * q[:-1]).sum(-1) < 0).astype(np.int64), axis=0) % 2   # (T-1, 24)
        q[1:] = np.where(flip[..., None] == 1, -q[1:], q[1:])
        root = np.asarray(trans, np.float64)
        joints = sk.fk_np(rot, root)
        beats, strength = kinematic_beats(joints)
        return SourceDance(name=name, style=style, quats=q, root=root, joints=joints, beats=beats,
                           strength=strength * FPS, yaw=yaw_of(rot[:, 0]))

    def __len__(self) -> int:
        return len(self.root)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotations (F, 24, 4) and root (F, 3) at fractional frames t (F,) (clamped to the dance)."""
        t = np.clip(np.asarray(t, np.float64), 0.0, len(self) - 1.0)
        i = np.minimum(np.floor(t).astype(np.int64), len(self) - 2)
        a = (t - i)[:, None]
        q = sk.slerp_quat_np(self.quats[i], self.quats[i + 1], np.broadcast_to(a, (len(t), 24)))
        return q, self.root[i] * (1 - a) + self.root[i + 1] * a


def pose_features(joints: np.ndarray, yaw: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose (N, 24, 3) (joints less the root's floor point, turned to heading 0) and the
    velocity (N, 24, 3) m/s (central difference, the same turn) at `frames` of a dance."""
    j = joints
    f = np.asarray(frames)
    floor_point = j[f, :1] * np.array([1.0, 0.0, 1.0])
    pose = turn_y(j[f] - floor_point, -yaw[f][:, None])
    vel = turn_y((j[f + 1] - j[f - 1]) * (FPS / 2), -yaw[f][:, None])
    return pose, vel


def rms(x: np.ndarray) -> np.ndarray:
    """RMS over joints of vectors (..., 24, 3)."""
    return np.sqrt((x ** 2).sum(-1).mean(-1))


@dataclass
class Sources:
    dances: list[SourceDance]
    held_out: list[str]          # names of the sources' test (and val) splits: never segments
    info: list[dict]             # one row per source corpus


def _corpus_kind(path: Path) -> str:
    """What a SOURCE path holds: "corpus" (AIST++ layout with splits), "dwm" (DANCE_* folders)
    or "bvh" (*.bvh files)."""
    if (path / "motions").is_dir() and (path / "splits" / "crossmodal_train.txt").is_file():
        return "corpus"
    if any(p.is_dir() and re.match(r"^DANCE_[CRTW]_\d+$", p.name) for p in path.iterdir()):
        return "dwm"
    if any(path.glob("*.bvh")):
        return "bvh"
    raise MidgetError(f"{path}: neither a corpus (motions/, splits/), a Dance with Melody folder "
                      f"(DANCE_S_n) nor a directory of .bvh files")


def import_source(path: Path, work: Path, progress: bool = True) -> Path:
    """A SOURCE as a corpus directory: itself, or the raw folder imported under `work` by the
    project's importer (`midget.data.dwm.import_dwm`, `midget.data.realmotion.import_bvh_dir`);
    an import finished before is reused."""
    path = Path(path)
    if not path.is_dir():
        raise MidgetError(f"{path}: no such source directory")
    kind = _corpus_kind(path)
    if kind == "corpus":
        return path
    dest = work / f"{kind}-{path.resolve().name}"
    manifest = dest / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("complete"):
        return dest
    if kind == "dwm":
        from midget.data.dwm import import_dwm
        import_dwm(path, dest, progress=progress)
    else:
        from midget.data.realmotion import import_bvh_dir
        import_bvh_dir(path, dest, progress=progress)
    return dest


def load_sources(corpora: list[Path], include_val: bool = False) -> Sources:
    """The training dances of each corpus (its train split, motion_only.txt when it has one, and
    val with `include_val`); its test split (and val) are the held-out names."""
    dances, held, info = [], [], []
    for root in corpora:
        ds = AISTDataset(root)
        use = ds.names("train") + (ds.names("val") if include_val else [])
        only = root / "splits" / "motion_only.txt"
        if only.is_file():
            use += [n.strip() for n in only.read_text().splitlines() if n.strip()]
        out = ds.names("test") + ([] if include_val else ds.names("val"))
        overlap = sorted(set(use) & set(out))
        if overlap:
            raise MidgetError(f"{root}: {overlap[0]} is both in a held-out split and among the training dances")
        for name in sorted(use):
            s = ds.load(name)
            dances.append(SourceDance.from_smpl(name, style_of(name), s.poses, s.trans))
        held += out
        info.append({"path": str(root), "dances": len(use), "held_out": len(out),
                     "minutes": round(sum(len(d) for d in dances[-len(use):]) / FPS / 60, 2) if use else 0.0})
    if not dances:
        raise MidgetError("retime: the sources have no training dances")
    return Sources(dances=dances, held_out=sorted(held), info=info)


def fingerprint(sources: Sources) -> str:
    """A digest of the source dances (names and motion): a resumed build checks it."""
    h = hashlib.sha256()
    for d in sources.dances:
        h.update(d.name.encode())
        h.update(np.ascontiguousarray(d.quats, np.float64).tobytes())
        h.update(np.ascontiguousarray(d.root, np.float64).tobytes())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- the motion graph

@dataclass
class MotionGraph:
    dances: list[SourceDance]
    node_dance: np.ndarray       # (N,) dance index of each node
    node_beat: np.ndarray        # (N,) index into that dance's beats
    node_frame: np.ndarray       # (N,) source frame
    pose: np.ndarray             # (N, 24, 3)
    vel: np.ndarray              # (N, 24, 3) m/s at the source's own rate
    neighbours: np.ndarray       # (N, K) node indices, -1 where fewer; nearest by join cost first
    joinable: np.ndarray         # (N,) how many of them are within the bounds at the source's speed
    first_node: np.ndarray       # (D,) index of each dance's first node

    def node(self, dance: int, beat: int) -> int:
        return int(self.first_node[dance] + beat)


def build_graph(dances: list[SourceDance], cfg: RetimeConfig = RetimeConfig()) -> MotionGraph:
    """Nodes at every motion beat with a frame on each side; neighbours by join cost (unwarped),
    within 1.3 x the bounds (the walk checks the bounds with the warps it plays at)."""
    nd, nb, nf, poses, vels, first = [], [], [], [], [], []
    for di, d in enumerate(dances):
        keep = (d.beats >= 1) & (d.beats <= len(d) - 2) & (d.strength >= cfg.min_prominence)
        d.nodes = d.beats[keep]
        first.append(len(nd))
        if len(d.nodes) == 0:
            continue
        p, v = pose_features(d.joints, d.yaw, d.nodes)
        nd += [di] * len(d.nodes)
        nb += list(range(len(d.nodes)))
        nf += d.nodes.tolist()
        poses.append(p)
        vels.append(v)
    node_dance, node_frame = np.array(nd), np.array(nf)
    pose, vel = np.concatenate(poses), np.concatenate(vels)
    n, k = len(node_dance), cfg.neighbours
    flat_p, flat_v = pose.reshape(n, -1), vel.reshape(n, -1)
    neighbours = np.full((n, k), -1, np.int64)
    joinable = np.zeros(n, np.int64)
    for a in range(0, n, 512):                                           # blocks of rows
        b = min(n, a + 512)
        dp = np.sqrt(np.maximum(_sqdist(flat_p[a:b], flat_p), 0.0) / 24)   # (B, N)
        dv = np.sqrt(np.maximum(_sqdist(flat_v[a:b], flat_v), 0.0) / 24)
        cost = dp / cfg.pose_scale + dv / cfg.velocity_scale
        same = ((node_dance[a:b, None] == node_dance[None])
                & (np.abs(node_frame[a:b, None] - node_frame[None]) < cfg.self_gap))
        cost[same | (dp > 1.3 * cfg.max_pose) | (dv > 1.3 * cfg.max_velocity)] = np.inf
        order = np.argsort(cost, axis=1, kind="stable")[:, :k]
        ok = np.isfinite(np.take_along_axis(cost, order, 1))
        neighbours[a:b, :order.shape[1]] = np.where(ok, order, -1)        # fewer than k nodes: -1 after
        within = (dp <= cfg.max_pose) & (dv <= cfg.max_velocity) & ~same
        joinable[a:b] = np.minimum(within.sum(1), k)
    return MotionGraph(dances=dances, node_dance=node_dance, node_beat=np.array(nb), node_frame=node_frame,
                       pose=pose, vel=vel, neighbours=neighbours, joinable=joinable, first_node=np.array(first))


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T


# ----------------------------------------------------------------------------- the walk

@dataclass
class Segment:
    dance: int
    src: tuple[int, int]         # source frames (node to node)
    out: tuple[float, float]     # output frames (song beat to song beat)
    beats: tuple[int, int]       # grid indices covered
    yaw: float                   # the turn about +y placing the source on the floor
    shift: tuple[float, float]   # then the shift (x, z)
    join: dict | None            # None: played on from the last segment; else the join's gaps
    fade: float = 0.0            # a join's crossfade, output frames (to its first song beat)
    rate_in: float = 1.0         # playback speed (source frames per output frame) at the start knot
    rate_out: float = 1.0        # ... and at the end knot (the next segment's rate_in)
    dips: tuple = ()             # output frames of inner song beats with no motion beat near them

    def dip(self, cfg: "RetimeConfig") -> float:
        """The depth a of the segment's dips: the playback speed there falls to mid (1 - a) and
        rises to at most mid (1 + 0.446 a) each side (an accent on the song's beat: a brief
        slow-down with no net shift, so it does not count against the warp, `warp_range`)."""
        return float(cfg.dip_depth) if self.dips else 0.0

    def warp_range(self, cfg: "RetimeConfig") -> tuple[float, float]:
        """The slowest and fastest time scale of the segment: its knots and its middle."""
        v = [self.rate_in, self.rate_out, self.mid_rate(cfg)]
        return min(v), max(v)

    def speed_range(self, cfg: "RetimeConfig") -> tuple[float, float]:
        """The slowest and fastest playback speed of the segment (knots, middle, dips), sampled
        four times a frame."""
        t = np.linspace(self.out[0], self.out[1], int(4 * (self.out[1] - self.out[0])) + 2)
        v = np.diff(self.source_time(t, cfg)) / np.diff(t)
        return float(v.min()), float(v.max())

    @property
    def rate(self) -> float:
        """Mean playback speed: source duration over output duration."""
        return (self.src[1] - self.src[0]) / (self.out[1] - self.out[0])

    def knot_frames(self, cfg: "RetimeConfig") -> float:
        return min(cfg.knot_frames, (self.out[1] - self.out[0]) / 3)

    def mid_rate(self, cfg: "RetimeConfig", rate_in: float | None = None, rate_out: float | None = None) -> float:
        """The playback speed between the knot zones (`source_time`)."""
        r0 = self.rate_in if rate_in is None else rate_in
        r1 = self.rate_out if rate_out is None else rate_out
        tau = self.knot_frames(cfg)
        return (self.src[1] - self.src[0] - tau * (r0 + r1)) / (self.out[1] - self.out[0] - 2 * tau)

    def source_time(self, t: np.ndarray, cfg: "RetimeConfig") -> np.ndarray:
        """Source frames at output frames t: within `knot_frames` of each end the knot's speed
        (the same on both sides of a knot, so the motion beat there stays on it), the rest
        at the speed that fills the segment exactly."""
        u = np.asarray(t, np.float64) - self.out[0]
        dur, tau = self.out[1] - self.out[0], self.knot_frames(cfg)
        mid = self.mid_rate(cfg)
        s = np.where(u < tau, self.rate_in * u, self.rate_in * tau + mid * (u - tau))
        s = np.where(u > dur - tau, (self.src[1] - self.src[0]) - self.rate_out * (dur - u), s)
        a, w = self.dip(cfg), cfg.dip_frames
        for b in self.dips:             # speed mid (1 - a psi(x / w)), psi = (1 - x²) exp(-x² / 2): no net shift
            x = u - (b - self.out[0])
            s = s - mid * a * x * np.exp(-x ** 2 / (2 * w * w))
        return self.src[0] + s


def song_grid(beat_times: np.ndarray, n_frames: int) -> np.ndarray:
    """The song's beats in frames (fractional), with one beat before frame 0 and running past
    the last frame, so a walk over it covers the whole dance."""
    g = np.asarray(beat_times, np.float64) * FPS
    while g[0] > 0:
        g = np.concatenate([[g[0] - (g[1] - g[0])], g])
    while g[-1] < n_frames:
        g = np.append(g, g[-1] + (g[-1] - g[-2]))
    last = int(np.searchsorted(g, n_frames))                 # first beat at or after the end
    return g[:last + 1]


def _place(d: SourceDance, frame: int, yaw: float, shift) -> np.ndarray:
    """World root (3,) of source frame `frame` under the turn and shift."""
    p = turn_y(d.root[frame], yaw)
    return p + np.array([shift[0], 0.0, shift[1]])


def turn_yaw(target: float, source: float) -> float:
    """The turn about +y taking heading `source` onto `target`, in (-pi, pi]."""
    return float(np.angle(np.exp(1j * (target - source))))


class Walker:
    """Walks the graph over a song's grid (module docstring, step 3)."""

    def __init__(self, graph: MotionGraph, cfg: RetimeConfig = RetimeConfig()):
        self.g, self.cfg = graph, cfg
        self.room = 0.0
        self.relaxed = False            # `_anywhere`'s last resort but one: twice as long segments
        self._memo: dict = {}           # `_options` of the walk's grid
        self._grid = np.zeros(0)

    def affinity(self, song_style: str | None, source_style: str) -> float:
        table = STYLE_SOURCES.get(song_style or "")
        return 1.0 if table is None else table.get(source_style, 0.0)

    def in_bounds(self, rate: float) -> bool:
        return abs(rate - 1.0) <= self.cfg.max_warp + 1e-9

    def _has_exit(self, node: int) -> bool:
        """Whether a walk could go on from a node: a later node of its dance with frames to
        fade from after it, or two neighbours within the bounds (at the source's own speed)."""
        g = self.g
        d = g.dances[g.node_dance[node]]
        i = int(g.node_beat[node])
        return (i + 1 < len(d.nodes) and d.nodes[i + 1] + self.room < len(d) - 1) or bool(g.joinable[node] >= 2)

    def knot_rate(self, prev: Segment | None, seg: Segment) -> float | None:
        """The speed at the knot between two segments: the geometric mean of their mean speeds,
        moved as little as needed to keep every speed of both within bounds (None: impossible).
        The new segment's end speed is taken as its mean until the next one is chosen."""
        cfg = self.cfg
        lo, hi = 1.0 - cfg.max_warp, 1.0 + cfg.max_warp
        want = seg.rate if prev is None else float(np.sqrt(prev.rate * seg.rate))
        a, b = lo, hi
        # a segment's middle speed (L - tau (r0 + r1)) / (D - 2 tau) falls as a knot speed rises
        for sg, other, is_end in ((seg, seg.rate, False),) + (((prev, prev.rate_in, True),) if prev else ()):
            tau = sg.knot_frames(cfg)
            length, dur = sg.src[1] - sg.src[0], sg.out[1] - sg.out[0]
            a = max(a, (length - other * tau - hi * (dur - 2 * tau)) / tau)
            b = min(b, (length - other * tau - lo * (dur - 2 * tau)) / tau)
        if prev is None:
            a, b = max(a, lo), min(b, hi)
        if a > b + 1e-12:
            return None
        return float(np.clip(want, a, b))

    def _options(self, node: int, grid: np.ndarray, k: int) -> list[tuple[int, int, float, float]]:
        """Segments from a node: (end node index in its dance, song beats, mean speed, beat
        deficit): the song beats inside the segment without a motion beat of it near them
        (1 - exp(-d² / 18) each, BA's term). Remembered for the walk (its grid)."""
        key = (node, k, self.relaxed)
        if key in self._memo:
            return self._memo[key]
        cfg, g = self.cfg, self.g
        d = g.dances[g.node_dance[node]]
        i = int(g.node_beat[node])
        stretch = 2 if self.relaxed else 1
        j = np.arange(i + 1, min(i + stretch * cfg.max_intervals, len(d.nodes) - 1) + 1)
        j = j[d.nodes[j] + self.room < len(d) - 1]                   # frames left to fade from
        ms = np.arange(1, min(stretch * cfg.max_song_beats, len(grid) - 1 - k) + 1)
        dur = grid[k + ms] - grid[k]                                   # (M,)
        rate = (d.nodes[j] - d.nodes[i])[None, :] / dur[:, None]       # (M, S)
        out = []
        for mi, si in zip(*np.nonzero(np.abs(rate - 1.0) <= cfg.max_warp + 1e-9)):
            m, end, r = int(ms[mi]), int(j[si]), float(rate[mi, si])
            deficit = 0.0
            if m > 1:
                lo, hi = np.searchsorted(d.beats, [d.nodes[i] + 1, d.nodes[end]])
                at = grid[k] + (d.beats[lo:hi] - d.nodes[i]) / r
                for b in grid[k + 1:k + m]:
                    dist = np.min(np.abs(at - b)) if len(at) else np.inf
                    deficit += 1.0 - np.exp(-dist ** 2 / 18.0)
            out.append((end, m, r, deficit))
        self._memo[key] = out
        return out

    def walk(self, grid: np.ndarray, rng: np.random.Generator, song_style: str | None = None,
             start_radius: float = 0.5) -> list[Segment]:
        """Segments covering the grid; each segment's rate_in/rate_out are its knots' speeds."""
        cfg, g = self.cfg, self.g
        self.room = min(float(np.max(np.diff(grid))), cfg.blend_frames) * (1.0 + cfg.max_warp) + 2.0
        self._memo, self._grid = {}, grid
        startable = np.array([self.affinity(song_style, g.dances[d].style) for d in g.node_dance])
        if startable.sum() <= 0:
            raise MidgetError(f"retime: no source dance suits a {song_style} song")
        segments: list[Segment] = []
        pending: list[list] = []             # per segment: the candidates not yet tried
        backtracks = restarts = 0
        state0 = self._start(rng, startable, start_radius)
        node, yaw, shift, k = state0
        while k < len(grid) - 1:
            prev = segments[-1] if segments else None
            used = {(sg.dance, f) for sg in segments for f in range(sg.src[0], sg.src[1])}
            cand = self._candidates(node, k, grid, yaw, shift, prev, song_style, used)
            while not cand and restarts <= cfg.max_restarts:        # a dead end: undo the last choices
                backtracks += 1
                while pending and not pending[-1]:
                    pending.pop()
                    segments.pop()
                if pending and backtracks <= cfg.max_backtracks:
                    segments.pop()
                    cand = pending.pop()
                else:                                              # start again, elsewhere
                    restarts += 1
                    backtracks = 0
                    segments, pending = [], []
                    state0 = self._start(rng, startable, start_radius)
                    cand = self._candidates(state0[0], 0, grid, state0[1], state0[2], None, song_style, set())
                prev = segments[-1] if segments else None
                node, yaw, shift, k = self._state_after(prev, state0)
                used = {(sg.dance, f) for sg in segments for f in range(sg.src[0], sg.src[1])}
            if not cand:
                cand = self._anywhere(node, k, grid, yaw, shift, prev, song_style, used)
            costs = np.array([c for c, _ in cand])
            p = np.exp(-(costs - costs.min()) / cfg.temperature)
            pick = int(rng.choice(len(cand), p=p / p.sum()))
            seg = cand[pick][1]
            pending.append(cand[:pick] + cand[pick + 1:])
            if prev is not None:
                prev.rate_out = seg.rate_in
            segments.append(seg)
            node, yaw, shift, k = self._state_after(seg, state0)
        segments[-1].rate_out = segments[-1].rate
        return segments

    def _start(self, rng: np.random.Generator, weights: np.ndarray, radius: float) -> tuple:
        """A walk's start (node, yaw, shift, 0): a node drawn by weight, facing about +z (yaw
        within ±0.5 rad), its root within `radius` of the origin."""
        g = self.g
        for _ in range(1000):                        # a node with a segment to start the song on
            node = int(rng.choice(len(weights), p=weights / weights.sum()))
            if self._options(node, self._grid, 0):
                break
        d = g.dances[g.node_dance[node]]
        frame = g.node_frame[node]
        yaw = float(rng.uniform(-0.5, 0.5)) - float(d.yaw[frame])
        start = rng.uniform(-radius, radius, 2)
        p0 = turn_y(d.root[frame], yaw)
        return node, yaw, (float(start[0] - p0[0]), float(start[1] - p0[2])), 0

    def _state_after(self, seg: Segment | None, start) -> tuple:
        """(node, yaw, shift, grid index) where a segment ends (the walk's start for None)."""
        if seg is None:
            return start
        g = self.g
        node = g.node(seg.dance, int(np.searchsorted(g.dances[seg.dance].nodes, seg.src[1])))
        return node, seg.yaw, seg.shift, seg.beats[1]

    def _candidates(self, node: int, k: int, grid: np.ndarray, yaw: float, shift, prev: Segment | None,
                    song_style, used, bound: float = 1.0, targets=None, play_on: bool = True):
        """Every (cost, Segment) from `node` at grid index k: playing on, and joins to its
        neighbours (or to `targets`)."""
        cfg, g = self.cfg, self.g
        out = []
        a = g.dances[int(g.node_dance[node])]
        a_frame = int(g.node_frame[node])
        starts = [(node, False)] if play_on else []
        fade = min(grid[k + 1] - grid[k], cfg.blend_frames) if k + 1 < len(grid) else 0.0
        if prev is not None and a_frame + fade * (1.0 + cfg.max_warp) + 2 < len(a) - 1:
            starts += [(int(v), True) for v in (g.neighbours[node] if targets is None else targets) if v >= 0]
        for v, jump in starts:
            b_d = int(g.node_dance[v])
            b = g.dances[b_d]
            aff = self.affinity(song_style, b.style)
            if aff <= 0 and jump:
                continue
            b_frame = int(g.node_frame[v])
            opts = self._options(v, grid, k)
            if not opts:
                continue
            gap_p = float(rms(g.pose[v] - g.pose[node])) if jump else 0.0
            gap_v = rms(g.vel[v] - g.vel[node]) if jump else 0.0
            for j, m, rate, deficit in opts:
                if not self._has_exit(self.g.node(b_d, j)):
                    continue
                cost = 0.0
                seg = Segment(dance=b_d, src=(b_frame, int(b.nodes[j])), out=(float(grid[k]), float(grid[k + m])),
                              beats=(k, k + m), yaw=yaw, shift=shift, join=None, rate_in=rate, rate_out=rate,
                              dips=self._dips(b, b_frame, int(b.nodes[j]), grid[k:k + m + 1]))
                knot = self.knot_rate(prev, seg)
                if knot is None:
                    continue
                seg.rate_in = knot
                if prev is not None:
                    cost += cfg.step_weight * (np.log(rate / prev.rate) / 0.08) ** 2
                if jump:
                    dv = float(gap_v * knot)
                    if gap_p > bound * cfg.max_pose or dv > bound * cfg.max_velocity:
                        continue
                    seg.join = {"pose": round(gap_p, 5), "velocity": round(dv, 5), "from": a.name,
                                "from_frame": a_frame, "to": b.name, "to_frame": b_frame}
                    seg.fade = float(fade)
                    cost += cfg.jump_cost + gap_p / cfg.pose_scale + dv / cfg.velocity_scale
                    seg.yaw = turn_yaw(a.yaw[a_frame] + yaw, b.yaw[b_frame])
                    here, there = _place(a, a_frame, yaw, shift), turn_y(b.root[b_frame], seg.yaw)
                    seg.shift = (float(here[0] - there[0]), float(here[2] - there[2]))
                cost += cfg.warp_weight * (np.log(rate) / np.log(1 + cfg.max_warp)) ** 2
                cost += cfg.beat_weight * deficit
                cost += cfg.reuse_cost * float((b_d, b_frame) in used)
                cost += cfg.style_weight * 2.0 * (1.0 - aff)
                p_end = _place(b, seg.src[1], seg.yaw, seg.shift)
                cost += 3.0 * max(0.0, float(np.hypot(p_end[0], p_end[2])) - cfg.floor_radius)
                out.append((cost, seg))
        return out

    def _dips(self, d: SourceDance, f0: int, f1: int, beats: np.ndarray) -> tuple:
        """The inner song beats (output frames) of a segment from source frame f0 to f1 over
        `beats` (its song beats, ends included) that no source motion beat falls near."""
        if len(beats) <= 2:
            return ()
        inner = d.beats[(d.beats > f0) & (d.beats < f1)]
        at = beats[0] + (inner - f0) * (beats[-1] - beats[0]) / (f1 - f0)
        return tuple(float(b) for b in beats[1:-1]
                     if not len(at) or np.min(np.abs(at - b)) > self.cfg.dip_tolerance)

    def _anywhere(self, node, k, grid, yaw, shift, prev, song_style, used):
        """Joins to every node of the graph (the nearest poses first) when the node has no way
        on; beyond the bounds only if nothing is within them (marked out of bound)."""
        g = self.g
        dp = rms(g.pose - g.pose[node])                                   # (N,)
        same = (g.node_dance == g.node_dance[node]) & (np.abs(g.node_frame - g.node_frame[node]) < self.cfg.self_gap)
        order = np.argsort(np.where(same, np.inf, dp), kind="stable")[:16 * self.cfg.neighbours]
        for bound, relaxed in ((1.0, False), (1.0, True), (1.5, True), (3.0, True), (1e9, True)):
            self.relaxed = relaxed
            try:
                cand = self._candidates(node, k, grid, yaw, shift, prev, song_style, used, bound,
                                        targets=order, play_on=relaxed)
            finally:
                self.relaxed = False
            if cand:
                if bound > 1.0:
                    for _, s in cand:
                        if s.join is not None:
                            s.join["out_of_bound"] = True
                return cand
        raise MidgetError("retime: the walk found no way on (the sources are too short for the song's tempo)")


# ----------------------------------------------------------------------------- rendering

def render(graph: MotionGraph, segments: list[Segment], n_frames: int, cfg: RetimeConfig = RetimeConfig()
           ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Local rotations (T, 24, 3, 3), root (T, 3) of a walk, and the crossfade windows
    [start, end) of its joins (module docstring, step 4)."""
    quats = np.zeros((n_frames, 24, 4))
    root = np.zeros((n_frames, 3))
    windows = []
    prev = None
    for seg in segments:
        f0 = max(0, int(np.ceil(seg.out[0])))
        f1 = min(n_frames, int(np.ceil(seg.out[1])))
        if f1 > f0:
            f = np.arange(f0, f1, dtype=np.float64)
            q, r = _placed(graph.dances[seg.dance], seg.source_time(f, cfg), seg.yaw, seg.shift)
            if seg.join is not None and prev is not None:
                w = int(np.sum(f < seg.out[0] + seg.fade))
                fb = f[:w]
                qa, ra = _placed(graph.dances[prev.dance], prev.src[1] + (fb - seg.out[0]) * seg.rate_in,
                                 prev.yaw, prev.shift)
                # the last segment plays on for `delay` frames, the fade ends `delay` before the
                # next beat: no blending motion near either beat (their motion beats stay put)
                delay = min(cfg.knot_frames / 2, seg.fade / 4)
                s = smoothstep((fb - seg.out[0] - delay) / (seg.fade - 2 * delay))
                q[:w] = sk.slerp_quat_np(qa, q[:w], np.broadcast_to(s[:, None], (w, 24)))
                r[:w] = ra * (1 - s[:, None]) + r[:w] * s[:, None]
                windows.append((int(np.ceil(seg.out[0] + delay)), f0 + w))
            quats[f0:f1], root[f0:f1] = q, r
        prev = seg
    return sk.quat_to_matrix_np(quats), root, windows


def _placed(d: SourceDance, t: np.ndarray, yaw: float, shift) -> tuple[np.ndarray, np.ndarray]:
    """Source rotations and root at fractional frames t, turned by yaw about +y and shifted."""
    q, r = d.sample(t)
    q = q.copy()
    q[:, 0] = sk.quat_mul_np(sk.yaw_quat_np(np.full(len(t), yaw)), q[:, 0])
    r = turn_y(r, yaw) + np.array([shift[0], 0.0, shift[1]])
    return q, r


def fix_feet(rot: np.ndarray, root: np.ndarray, windows: list[tuple[int, int]], cfg: RetimeConfig = RetimeConfig()
             ) -> tuple[np.ndarray, np.ndarray]:
    """The foot lock's legs around each join (module docstring, step 5): (rotations, joints)."""
    joints = sk.fk_np(rot, root)
    if not windows:
        return rot, joints
    lock = FootLock(1, step_height=0.0)
    _, locked = lock(joints[None], rot[None])
    n = len(rot)
    weight = np.zeros(n)
    f = np.arange(n, dtype=np.float64)
    ramp = 9.0
    for a, b in windows:
        up = smoothstep((f - a) / ramp)
        down = 1.0 - smoothstep((f - (b + cfg.foot_after)) / ramp)
        weight = np.maximum(weight, np.minimum(up, down))
    use = weight > 0
    if not use.any():
        return rot, joints
    out = rot.copy()
    legs = list(LEG_JOINTS)
    qa = sk.matrix_to_quat_np(rot[use][:, legs])
    qb = sk.matrix_to_quat_np(locked[0][use][:, legs])
    out[np.ix_(use, legs)] = sk.quat_to_matrix_np(sk.slerp_quat_np(qa, qb, np.broadcast_to(weight[use][:, None], qa.shape[:2])))
    return out, sk.fk_np(out, root)


# ----------------------------------------------------------------------------- songs and the corpus

@dataclass
class Song:
    index: int
    style: str
    plan: music.TrackPlan
    audio: np.ndarray
    kicks: list[float]

    @property
    def code(self) -> str:
        return self.plan.style.code

    @property
    def music_id(self) -> str:
        return f"m{self.code}R{self.index:04d}"


def make_song(index: int, style: str, seconds: float, seed: int) -> Song:
    """Song `index`: the synthetic music engine's plan and render (as `midget data synth`), from
    its own stream (seed, STREAM, index)."""
    rng = np.random.default_rng([seed, STREAM, index])
    plan = music.plan_track(music.STYLE_SPECS[style], seconds, rng)
    audio, kicks = music.render_track(plan, rng)
    return Song(index=index, style=style, plan=plan, audio=audio, kicks=kicks)


def dance_name(song: Song, dancer: int) -> str:
    return f"g{song.code}_s{SITUATION}_cAll_d{dancer:02d}_{song.music_id}_ch{dancer:02d}"


def _r(x) -> list[float]:
    return [round(float(v), 6) for v in x]


def retime_dance(graph: MotionGraph, song: Song, dancer: int, seed: int, n_frames: int,
                 cfg: RetimeConfig = RetimeConfig()) -> dict:
    """One walk over a song: rotations, root, joints, its segments and its figures."""
    grid = song_grid(song.plan.beat_times, n_frames)
    rng = np.random.default_rng([seed, STREAM, song.index, dancer])
    segments = Walker(graph, cfg).walk(grid, rng, song.style)
    rot, root, windows = render(graph, segments, n_frames, cfg)
    rot, joints = fix_feet(rot, root, windows, cfg)
    music_beats = clip_to_motion(np.round(np.asarray(song.plan.beats_in_track()) * FPS).astype(np.int64), n_frames)
    slide = foot_sliding(joints)
    return {"rotations": rot, "root": root, "joints": joints, "segments": segments, "windows": windows,
            "ba": beat_align_score(music_beats, motion_beats(joints)), "slide": slide.speed,
            "contact": slide.contact_share, "jitter": jitter(joints), "bone_cv": float(bone_length_cv(joints).max())}


def _segment_rows(graph: MotionGraph, segments: list[Segment], n_frames: int, cfg: RetimeConfig) -> list[dict]:
    rows = []
    for s in segments:
        if s.out[1] <= 0 or s.out[0] >= n_frames:
            continue
        row = {"source": graph.dances[s.dance].name, "source_frames": list(s.src),
               "frames": [round(s.out[0], 3), round(s.out[1], 3)], "song_beats": list(s.beats),
               "speed": [round(s.rate_in, 5), round(s.mid_rate(cfg), 5), round(s.rate_out, 5)],
               "warp_range": [round(v, 5) for v in s.warp_range(cfg)],
               "speed_range": [round(v, 5) for v in s.speed_range(cfg)], "dips": [round(b, 3) for b in s.dips]}
        if s.join is not None:
            row["join"] = s.join
        rows.append(row)
    return rows


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _beats_meta(song: Song, dancer: int, rows: list[dict], figures: dict) -> dict:
    p = song.plan
    return {"beats": _r(p.beats_in_track()), "downbeats": _r(p.downbeats_in_track()), "kicks": _r(song.kicks),
            "sections": p.section_times(), "bpm": round(p.bpm, 4), "meter": p.meter, "swing": round(p.swing, 4),
            "tempo_drift": round(p.drift, 4), "phrase_bars": p.phrase_bars, "style": p.style.name,
            "music": song.music_id, "dancer": dancer, "fps": FPS, "sample_rate": music.SR, "seconds": p.seconds,
            "music_kind": "synthetic (midget.data.synth.music)",
            "retime": {"segments": rows, **figures}}


def song_split(index: int, seed: int) -> str:
    """Song `index`'s split: in every block of 10 songs one is test, one val (a permutation drawn
    from (seed, block)), so a song's split does not depend on how many songs there are."""
    block, pos = divmod(index, 10)
    order = np.random.default_rng([seed, STREAM, 0x5B, block]).permutation(10)
    return "test" if pos == order[0] else "val" if pos == order[1] else "train"


def parse_music(spec: str) -> tuple[int, float]:
    """``synthetic:N`` (32 s songs) or ``synthetic:NxS`` -> (N, S)."""
    m = re.fullmatch(r"synthetic:(\d+)(?:x(\d+(?:\.\d+)?))?", spec.strip().lower())
    if not m or int(m.group(1)) < 1:
        raise MidgetError(f"--music {spec}: expected synthetic:N or synthetic:NxSECONDS, e.g. synthetic:200x32")
    seconds = float(m.group(2)) if m.group(2) else 32.0
    if not 4.0 <= seconds <= 600.0:
        raise MidgetError(f"--music {spec}: songs must be 4-600 s long")
    return int(m.group(1)), seconds


def _prepare(out: Path, manifest: dict) -> None:
    """New or empty `out`, or an unfinished or finished build of the same arguments and sources."""
    mpath = out / "manifest.json"
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
        except ValueError:
            raise MidgetError(f"{mpath}: unreadable manifest; delete the directory to rebuild") from None
        if old.get("generator") != GENERATOR:
            raise MidgetError(f"{mpath}: not a re-timed corpus manifest; refusing to overwrite")
        for key in ("version", "args", "sources_digest"):
            if old.get(key) != manifest[key]:
                raise MidgetError(f"{mpath}: a re-timed corpus of other {key.replace('_', ' ')}; "
                                  f"choose another --out or delete it")
    elif out.exists() and any(p.name != "sources" for p in out.iterdir()):
        raise MidgetError(f"{out}: directory is not empty and holds no re-timed corpus; choose another --out")
    for sub in _SUBDIRS:
        (out / sub).mkdir(parents=True, exist_ok=True)


def _finished(out: Path, args: dict, songs: int, corpora: list[Path]) -> dict | None:
    """The manifest of a finished build in `out` of these arguments, songs and source paths, else None."""
    try:
        old = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    same = (old.get("generator") == GENERATOR and old.get("version") == VERSION and old.get("complete")
            and old.get("args") == args and old.get("songs") == songs
            and [i.get("path") for i in old.get("sources", [])] == [str(c) for c in corpora])
    return old if same else None


def retime_corpus(sources, out_dir, songs: int, seconds: float = 32.0, seed: int = 0, styles=None,
                  dancers: int = 1, include_val: bool = False, cfg: RetimeConfig = RetimeConfig(),
                  progress: bool = True) -> dict:
    """Write `songs` synthetic songs of `seconds` with `dancers` re-timed dances each to `out_dir`
    (module docstring). Resumable: songs whose files are all there are skipped. Returns the manifest."""
    out = Path(out_dir)
    styles = tuple(music.STYLES if not styles else styles)
    bad = [s for s in styles if s not in music.STYLE_SPECS]
    if bad:
        raise MidgetError(f"--styles: unknown style {bad[0]!r}; available: {', '.join(music.STYLES)}")
    if songs < 1 or dancers < 1:
        raise MidgetError("retime: needs at least one song and one dancer")
    for s in sources:
        if not Path(s).is_dir():
            raise MidgetError(f"{s}: no such source directory")
    out.mkdir(parents=True, exist_ok=True)
    corpora = [import_source(Path(s), out / "sources", progress) for s in sources]
    args = {"seconds": float(seconds), "seed": int(seed), "styles": list(styles), "dancers": int(dancers),
            "include_val": bool(include_val), "config": asdict(cfg)}
    done = _finished(out, args, songs, corpora)
    if done is not None:                            # a finished build of the same arguments: left as it is
        return {**done, "out": str(out), "unchanged": True}
    src = load_sources(corpora, include_val)
    manifest = {"generator": GENERATOR, "version": VERSION, "args": args, "sources_digest": fingerprint(src),
                "songs": int(songs), "sources": src.info, "held_out": src.held_out, "complete": False}
    _prepare(out, manifest)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    graph = build_graph(src.dances, cfg)
    n_frames = int(round(seconds * FPS))
    bar = progress_bar(songs, progress, "retime songs", "song")
    try:
        for index in range(songs):
            song_style = styles[index % len(styles)]
            code = music.STYLE_SPECS[song_style].code
            names = [f"g{code}_s{SITUATION}_cAll_d{k:02d}_m{code}R{index:04d}_ch{k:02d}" for k in range(1, dancers + 1)]
            if all((out / "beats" / f"{n}.json").is_file() for n in names):
                bar.update(1)
                continue
            song = make_song(index, song_style, seconds, seed)
            write_wav(out / "wavs" / f"{song.music_id}.wav", song.audio)
            for k, name in zip(range(1, dancers + 1), names):
                d = retime_dance(graph, song, k, seed, n_frames, cfg)
                aa = sk.matrix_to_axis_angle(sk._t(d["rotations"])).numpy().reshape(n_frames, 72)
                motion = {"smpl_poses": aa, "smpl_trans": d["root"], "smpl_scaling": np.array([1.0]), "smpl_loss": 0.0}
                _write_atomic(out / "motions" / f"{name}.pkl", pickle.dumps(motion, protocol=4))
                figures = {"ba": round(d["ba"], 5), "toe_slide": None if d["slide"] is None else round(d["slide"], 5),
                           "jitter": round(d["jitter"], 2), "bone_cv_max": d["bone_cv"]}
                meta = _beats_meta(song, k, _segment_rows(graph, d["segments"], n_frames, cfg), figures)
                _write_atomic(out / "beats" / f"{name}.json", (json.dumps(meta, sort_keys=True) + "\n").encode())
            bar.update(1)
    finally:
        bar.close()
    splits = {"train": [], "val": [], "test": []}
    for index in range(songs):
        code = music.STYLE_SPECS[styles[index % len(styles)]].code
        for k in range(1, dancers + 1):
            splits[song_split(index, seed)].append(f"g{code}_s{SITUATION}_cAll_d{k:02d}_m{code}R{index:04d}_ch{k:02d}")
    write_splits(out, splits)
    manifest.update(complete=True, summary=summarise(out, [n for s in splits.values() for n in s]))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return {**manifest, "out": str(out)}


def summarise(out: Path, names: list[str]) -> dict:
    """The corpus's figures from its beats files: hours, joins (per minute, gaps), warps (knots and
    middles) and playback speeds (with the dips), BA."""
    ba, slide, joins_p, joins_v, warps, speeds, frames, bone = [], [], [], [], [], [], 0, []
    for n in names:
        meta = json.loads((out / "beats" / f"{n}.json").read_text())
        rt = meta["retime"]
        ba.append(rt["ba"])
        if rt["toe_slide"] is not None:
            slide.append(rt["toe_slide"])
        bone.append(rt["bone_cv_max"])
        frames += int(round(meta["seconds"] * FPS))
        for s in rt["segments"]:
            warps += s["warp_range"]
            speeds += s["speed_range"]
            if "join" in s:
                joins_p.append(s["join"]["pose"])
                joins_v.append(s["join"]["velocity"])
    minutes = frames / FPS / 60
    pct = lambda x: [round(float(v), 4) for v in np.percentile(x, [50, 90, 99, 100])] if len(x) else []  # noqa: E731
    return {"dances": len(names), "hours": round(minutes / 60, 3), "joins": len(joins_p),
            "joins_per_minute": round(len(joins_p) / minutes, 2) if minutes else 0.0,
            "join_pose_m_p50_p90_p99_max": pct(joins_p), "join_velocity_ms_p50_p90_p99_max": pct(joins_v),
            "warp_min_max": [round(min(warps), 4), round(max(warps), 4)] if warps else [],
            "speed_min_max": [round(min(speeds), 4), round(max(speeds), 4)] if speeds else [],
            "ba_mean": round(float(np.mean(ba)), 4), "ba_min": round(float(np.min(ba)), 4),
            "toe_slide_mean": round(float(np.mean(slide)), 4) if slide else None,
            "bone_cv_max": float(np.max(bone))}
