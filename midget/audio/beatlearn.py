"""The learned causal beat clock: `beat_tracker = "learned"` (docs/beat-clock.md, "The learned clock").

Two parts, both causal and run hop by hop inside the frontend, so streaming equals offline
bit for bit (the same float operations on the same frames, whatever the audio's blocks):

1. `BeatActivation`, a small causal net over the frontend's own log-mel bands: the bands
   minus a slow running level (`agc_s`; the net sees the spectrum's shape and its changes,
   not the input's gain), a causal convolution (kernel 3) and residual blocks of dilated
   causal convolutions (kernel 3, dilations 2, 4, ..., 32: 127 frames, about 2 s, of
   context) with ReLU, and a linear read-out: the probability that a beat lies in this
   frame. It was trained (midget/train/beatact.py, docs/tools/train_beat_activation.py) on
   the synthetic corpus's exact beats and on real songs' offline reference beats (librosa's
   whole-track tracker, distilled into a causal net). Its weights ship in
   midget/weights/beat/ (activation.safetensors + activation.json, SHA-256 checked, loaded
   strictly, never unpickled); numpy runs it, torch only trains it.

2. `BeatHMM`, the online decoder: a hidden Markov model over (beat period p in frames,
   position in the beat 0..p-1), periods `period_range` (56-212 BPM at 60 fps), filtered
   forward one frame at a time. A state advances one position a frame; from the last
   position it moves to position 0 (the beat) of a period p' with probability
   exp(-tempo_lambda |p'/p - 1|) (normalised), so the tempo changes only at beats and only
   by little; a share `mix` of the probability goes each frame to a broad prior over all
   states (a tempo prior around `prior_bpm`, wide `prior_octaves`), from which a new song or
   a new tempo takes over within a few beats; with `prior_rate` > 0 every state is also
   weighed by the tempo prior to the power prior_rate each second, which settles a tempo
   and its double (or half) that the activation supports alike the way the offline
   reference's own tempo prior does. The beat states' likelihood against every
   other state's is the activation over its running mean (`level_s`), (a / mean) ** power
   within [ratio_min, ratio_max]: a beat where the net fires above its usual level counts
   for a tempo and phase, one where it stays below counts against (the half-beats of
   twice the tempo), and a breakdown without drums, where nothing stands out, favours no
   tempo and no phase, so the loop coasts on the last ones (a flywheel). A frame is flagged when the most probable time to the next beat
   (the filtered probability summed over the states that share it) is 0, or when it
   jumped past 0 since the last frame (the beat it expected is overdue), at least half a
   period after the last flag and once the prediction is `confidence` sure (the probability
   within 2 frames of that time); at a beat whose activation is below `coast` the tempo
   stays as it is (nothing heard, nothing to change it by); the period
   reported is the probability-weighted mean period near the most probable one, so the
   tempo is not rounded to whole frames.

The VJ controls (midget/audio/beatcontrol.py) reseed the filter at a tapped period and
phase (`reseed`) and hold the period inside a band (`hold`: an octave after halve /
double, one period for a tempo lock).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from midget.checksum import sha256
from midget.config import load_config
from midget.errors import MidgetError

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights" / "beat"
CONFIG_FILE, WEIGHTS_FILE = "activation.json", "activation.safetensors"
FORMAT = 1


@dataclass(frozen=True)
class ActivationConfig:
    """The learned activation's shape (stored beside its weights)."""
    n_mels: int = 24            # the frontend's log-mel bands it reads (FeatureConfig.n_mels)
    agc_s: float = 3.0          # time constant of the running level subtracted from the bands
    scale: float = 1.0          # the bands' deviation from that level is multiplied by this
    channels: int = 32          # channels of every causal convolution (kernel 3)
    dilations: tuple = (2, 4, 8, 16, 32)   # the residual blocks' dilations (the first conv's is 1)
    fps: float = 60.0

    def __post_init__(self):
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))


def tensor_names(cfg: ActivationConfig) -> tuple[str, ...]:
    names = ["conv0.weight", "conv0.bias"]
    for i in range(len(cfg.dilations)):
        names += [f"block{i}.weight", f"block{i}.bias"]
    return (*names, "out.weight", "out.bias")


@dataclass(frozen=True)
class DecoderConfig:
    """The online HMM's settings (docs/beat-clock.md has how they were chosen)."""
    period_min: int = 17        # frames: 212 BPM at 60 fps
    period_max: int = 64        # frames: 56 BPM
    tempo_lambda: float = 100.0
    level_s: float = 3.0        # time constant of the activation's running mean
    level_floor: float = 0.02   # activation and mean count as at least this (silence: no evidence either way)
    power: float = 1.0          # the beat state's likelihood ratio: (a / mean) ** power ...
    ratio_min: float = 0.05     # ... within [ratio_min, ratio_max]
    ratio_max: float = 20.0
    mix: float = 1e-4           # share of the probability sent each frame to the prior
    prior_bpm: float = 120.0
    prior_octaves: float = 0.7  # the tempo prior's width (standard deviation, in octaves)
    prior_rate: float = 5.0     # the prior's weight per second on every state (0: only through `mix`)
    confidence: float = 0.2     # the next beat's most probable time (+-2 frames) must hold this share
    coast: float = 0.1          # at a beat with an activation below this the tempo does not change
    acquire_s: float = 2.0      # no flags before this much audio


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


# ---------------------------------------------------------------- weights on disk

def save_activation(directory, cfg: ActivationConfig, tensors: dict, decoder: DecoderConfig,
                    info: dict | None = None) -> Path:
    """Write activation.safetensors + activation.json (its SHA-256, the configs, `info`)."""
    from safetensors.numpy import save_file  # here: only training writes weights

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    missing = [k for k in tensor_names(cfg) if k not in tensors]
    if missing:
        raise MidgetError(f"beat activation: tensor {missing[0]!r} missing")
    save_file({k: np.ascontiguousarray(tensors[k], np.float32) for k in tensor_names(cfg)}, str(d / WEIGHTS_FILE))
    meta = {"format": FORMAT, "config": asdict(cfg), "decoder": asdict(decoder), "info": info or {},
            "sha256": sha256(d / WEIGHTS_FILE)}
    (d / CONFIG_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    return d


def load_activation(directory=None) -> tuple[ActivationConfig, DecoderConfig, dict, dict]:
    """(config, decoder config, tensors, info) from a directory (default: the shipped one).
    The weights' checksum must match; every tensor must be there with its shape."""
    from safetensors import SafetensorError  # here: only the learned tracker reads weights
    from safetensors.numpy import load_file

    d = Path(directory) if directory is not None else WEIGHTS_DIR
    cpath, wpath = d / CONFIG_FILE, d / WEIGHTS_FILE
    try:
        meta = json.loads(cpath.read_text())
    except OSError as exc:
        raise MidgetError(f"{cpath}: cannot read the beat activation ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MidgetError(f"{cpath}: not a beat activation config ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise MidgetError(f"{cpath}: beat activation format {meta.get('format') if isinstance(meta, dict) else '?'}"
                          f" is not {FORMAT}")
    cfg = load_config(ActivationConfig, meta.get("config"), f"{cpath}: config")
    dec = load_config(DecoderConfig, meta.get("decoder"), f"{cpath}: decoder")
    if not wpath.is_file():
        raise MidgetError(f"{wpath}: the beat activation's weights are missing")
    if sha256(wpath) != meta.get("sha256"):
        raise MidgetError(f"{wpath}: checksum mismatch (the file does not match {cpath.name})")
    try:
        tensors = load_file(str(wpath))
    except (SafetensorError, OSError, ValueError) as exc:
        raise MidgetError(f"{wpath}: not a safetensors file ({exc})") from None
    shapes = expected_shapes(cfg)
    if set(tensors) != set(shapes):
        extra = sorted(set(tensors) ^ set(shapes))[0]
        raise MidgetError(f"{wpath}: tensor {extra!r} {'unexpected' if extra in tensors else 'missing'}")
    for k, shape in shapes.items():
        if tuple(tensors[k].shape) != shape:
            raise MidgetError(f"{wpath}: tensor {k!r} has shape {tuple(tensors[k].shape)}, expected {shape}")
    return cfg, dec, {k: np.ascontiguousarray(v, np.float32) for k, v in tensors.items()}, meta.get("info", {})


def expected_shapes(cfg: ActivationConfig) -> dict:
    c, m = cfg.channels, cfg.n_mels
    shapes = {"conv0.weight": (c, m, 3), "conv0.bias": (c,)}
    for i in range(len(cfg.dilations)):
        shapes[f"block{i}.weight"], shapes[f"block{i}.bias"] = (c, c, 3), (c,)
    return {**shapes, "out.weight": (1, c), "out.bias": (1,)}


_SHIPPED: tuple | None = None


def shipped_activation() -> tuple[ActivationConfig, DecoderConfig, dict, dict]:
    """The package's activation, read once per process (every frontend shares the arrays)."""
    global _SHIPPED
    if _SHIPPED is None:
        _SHIPPED = load_activation()
    return _SHIPPED


# ---------------------------------------------------------------- the net, hop by hop

def agc_bands(mel: np.ndarray, cfg: ActivationConfig) -> np.ndarray:
    """The net's input of a whole stream of log-mel frames (T, n_mels): each frame minus the
    running level (a one-pole mean of the frames' mean band, time constant agc_s, started at
    the first frame), times `scale`. float32; the same numbers `BeatActivation` computes."""
    net = BeatActivation(cfg, None)
    return np.stack([net.inputs(row) for row in np.asarray(mel, np.float32)]) if len(mel) else \
        np.zeros((0, cfg.n_mels), np.float32)


class BeatActivation:
    """The activation of one stream, a frame at a time: `step(mel) -> a` in (0, 1).

    Each convolution keeps a ring of its input's last 2 d + 1 frames (zeros before the
    stream starts: the left padding of training), so a frame costs one small matrix product
    per layer whatever the stream's length."""

    def __init__(self, cfg: ActivationConfig, tensors: dict | None):
        self.cfg = cfg
        self._alpha = 1.0 / (cfg.agc_s * cfg.fps)
        self._dil = (1, *cfg.dilations)
        if tensors is not None:
            names = ["conv0", *(f"block{i}" for i in range(len(cfg.dilations)))]
            # (C, 3 C_in): taps t - 2d, t - d, t side by side, as the ring is read
            self._w = [np.ascontiguousarray(tensors[f"{n}.weight"].transpose(0, 2, 1).reshape(cfg.channels, -1))
                       for n in names]
            self._b = [tensors[f"{n}.bias"] for n in names]
            self._wo, self._bo = np.ascontiguousarray(tensors["out.weight"][0]), float(tensors["out.bias"][0])
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self._level = None                                   # the running band level (float64)
        widths = (c.n_mels, *(c.channels for _ in c.dilations))
        self._rings = [np.zeros((2 * d + 1, w), np.float32) for d, w in zip(self._dil, widths)]
        self.frame = -1

    def inputs(self, mel: np.ndarray) -> np.ndarray:
        """(n_mels,) float32: this frame's bands minus the running level, scaled."""
        m = float(np.mean(mel, dtype=np.float64))
        self._level = m if self._level is None else self._level + self._alpha * (m - self._level)
        return ((mel - np.float32(self._level)) * np.float32(self.cfg.scale)).astype(np.float32)

    def step(self, mel: np.ndarray) -> float:
        """The next frame's log-mel bands (n_mels,) -> the beat activation of this frame."""
        self.frame += 1
        y = self.inputs(mel)
        for i, (d, ring) in enumerate(zip(self._dil, self._rings)):
            n = len(ring)
            j = self.frame % n
            ring[j] = y
            taps = ring[[(j - 2 * d) % n, (j - d) % n, j]].reshape(-1)            # (3 C_in,)
            z = np.maximum(self._w[i] @ taps + self._b[i], np.float32(0.0))       # (C,)
            y = z if i == 0 else y + z
        return float(_sigmoid(float(self._wo @ y) + self._bo))


# ---------------------------------------------------------------- the online decoder

class BeatHMM:
    """Online beat decoding of an activation (see the module docstring).

    update(a) is called once per frame with its activation; returns (beat, phase, bpm):
    whether this frame carries a beat, the beat phase in [0, 1) at the end of the frame
    (NaN before the first flag) and the tempo (0 until the first flag).
    """

    def __init__(self, cfg: DecoderConfig | None = None, fps: float = 60.0):
        self.cfg = c = cfg or DecoderConfig()
        periods = np.arange(c.period_min, c.period_max + 1)
        self.periods = periods
        n = int(periods.sum())
        self.n = n
        starts = np.concatenate([[0], np.cumsum(periods)[:-1]])
        self._first = starts                                        # position 0 (the beat) of each period
        self._last = starts + periods - 1                           # the last position of each period
        self._pidx = np.repeat(np.arange(len(periods)), periods)    # period index of each state
        self._pos = np.arange(n) - starts[self._pidx]               # position of each state
        # state i comes from state i - 1, but for the first states (filled by the transition)
        self._from = np.arange(n) - 1
        self._from[self._first] = 0
        self._k = np.where(self._pos == 0, 0, periods[self._pidx] - self._pos)   # frames to the next beat
        ratio = periods[None, :] / periods[:, None]                 # (P, P') p' / p
        trans = np.exp(-c.tempo_lambda * np.abs(ratio - 1.0))
        trans[trans < 1e-9] = 0.0
        self._trans = trans / trans.sum(axis=1, keepdims=True)      # (P, P')
        bpm = 60.0 * fps / periods
        w = np.exp(-0.5 * (np.log2(bpm / c.prior_bpm) / c.prior_octaves) ** 2)
        prior = (w / periods)[self._pidx]                           # uniform over each period's positions
        self._prior = prior / prior.sum()
        self._tilt = (w ** (c.prior_rate / fps))[self._pidx] if c.prior_rate > 0 else None   # (n,) per frame
        self._acquire = int(round(c.acquire_s * fps))
        self._alpha = 1.0 / (c.level_s * fps)
        self._fps = fps
        self.reset()

    def reset(self) -> None:
        self._p = self._prior.copy()
        self._mask = None               # (n,) allowed states while the period is held
        self.frame = -1
        self._last_flag = -(1 << 30)
        self._prev_k = -1
        self._level = None              # the activation's running mean
        self.period = 0.0               # the reported period (frames); 0 before the first flag

    # -------------------------------------------------------------- control

    def reseed(self, period: float, next_beat: float) -> None:
        """Restart from a known clock: the beat `period` frames apart, the next one at frame
        `next_beat` (fractional; continuous frames of this stream)."""
        c = self.cfg
        p = self.periods[self._pidx].astype(np.float64)
        near = np.exp(-0.5 * ((p - period) / 0.6) ** 2)
        k = (next_beat - self.frame) % p                            # frames to the next beat, per state's period
        along = (self._k - k + p / 2) % p - p / 2                   # how far each state is from that
        dist = near * np.exp(-0.5 * (along / 0.7) ** 2)
        dist = np.where(self._mask if self._mask is not None else True, dist, 0.0)
        if dist.sum() > 0:
            self._p = (1 - 10 * c.mix) * dist / dist.sum() + 10 * c.mix * self._masked_prior()
        self._last_flag = min(self._last_flag, self.frame - int(period // 2))

    def hold(self, lo: float | None, hi: float | None = None) -> None:
        """Keep the period within [lo, hi] frames (None: free again)."""
        if lo is None:
            self._mask = None
            return
        p = self.periods[self._pidx]
        mask = (p >= np.floor(lo)) & (p <= np.ceil(hi))
        if not mask.any():
            raise MidgetError(f"beat clock: no period between {lo:.1f} and {hi:.1f} frames")
        self._mask = mask
        q = np.where(mask, self._p, 0.0)
        self._p = q / q.sum() if q.sum() > 0 else self._masked_prior()

    def _masked_prior(self) -> np.ndarray:
        if self._mask is None:
            return self._prior
        q = np.where(self._mask, self._prior, 0.0)
        return q / q.sum()

    # -------------------------------------------------------------- filtering

    def update(self, a: float) -> tuple[bool, float, float]:
        self.frame += 1
        t, c, p = self.frame, self.cfg, self._p
        new = p[self._from]
        a = float(a)
        self._level = a if self._level is None else self._level + self._alpha * (a - self._level)
        # into each period's beat: the tempo may change there, unless nothing is heard (a flywheel)
        new[self._first] = p[self._last] @ self._trans if a >= c.coast else p[self._last]   # (P,)
        # the beat states against all others: the activation against its running mean
        ratio = (max(a, c.level_floor) / max(self._level, c.level_floor)) ** c.power
        new[self._first] *= min(max(ratio, c.ratio_min), c.ratio_max)
        if self._tilt is not None:
            new *= self._tilt
        if self._mask is not None:
            new[~self._mask] = 0.0
        total = new.sum()
        new = new / total if total > 0 else self._masked_prior().copy()
        self._p = (1.0 - c.mix) * new + c.mix * self._masked_prior()
        dist = np.bincount(self._k, weights=self._p, minlength=int(self.periods[-1]) + 1)   # (K,)
        k = int(np.argmax(dist))
        sure = float(dist[max(k - 2, 0):k + 3].sum())
        pm = np.bincount(self._pidx, weights=self._p, minlength=len(self.periods))        # (P,)
        m = int(np.argmax(pm))
        lo, hi = max(m - 2, 0), min(m + 3, len(pm))
        period = float(self.periods[lo:hi] @ pm[lo:hi] / pm[lo:hi].sum())
        due = k == 0 or (0 <= self._prev_k <= 2 and k > self._prev_k + 2)
        self._prev_k = k
        beat = (due and t >= self._acquire and sure >= c.confidence
                and t - self._last_flag >= 0.5 * period)
        if beat:
            self._last_flag = t
            self.period = period
        if self.period <= 0:
            return beat, float("nan"), 0.0
        nxt = t + (k if k > 0 else period)
        phase = ((t + 1 - self._last_flag) / max(nxt - self._last_flag, 1.0)) % 1.0
        return beat, float(phase), 60.0 * self._fps / period


class LearnedBeat:
    """The frontend's `"learned"` tracker: the activation of each frame's log-mel bands
    decoded online; update(mel) -> (beat, phase, bpm) like the other trackers."""

    def __init__(self, fps: float = 60.0, n_mels: int = 24, weights=None):
        cfg, dec, tensors, self.info = shipped_activation() if weights is None else load_activation(weights)
        if cfg.n_mels != n_mels:
            raise MidgetError(f"beat_tracker learned reads {cfg.n_mels} log-mel bands; this feature config "
                              f"has n_mels = {n_mels}")
        if abs(cfg.fps - fps) > 1e-9:
            raise MidgetError(f"beat_tracker learned runs at {cfg.fps:g} frames a second, not {fps:g}")
        self.net = BeatActivation(cfg, tensors)
        self.hmm = BeatHMM(dec, fps)
        self.activation = 0.0          # the newest frame's activation

    def reset(self) -> None:
        self.net.reset()
        self.hmm.reset()
        self.activation = 0.0

    def update(self, mel: np.ndarray) -> tuple[bool, float, float]:
        self.activation = self.net.step(mel)
        return self.hmm.update(self.activation)

    # VJ controls (midget/audio/beatcontrol.py)
    def reseed(self, period: float, next_beat: float) -> None:
        self.hmm.reseed(period, next_beat)

    def hold(self, lo: float, hi: float) -> None:
        self.hmm.hold(lo, hi)

    def release(self) -> None:
        self.hmm.hold(None)
