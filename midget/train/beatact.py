"""Training the learned beat activation (midget/audio/beatlearn.py) on known and reference beats.

Every training song is a stream of the frontend's log-mel bands (T, n_mels) and its beat
times: the synthetic corpus's exact beats and real songs' offline reference beats (an
offline tracker distilled into the causal net). A song's target is 1 on the frame holding
a beat, 1/2 on its two neighbours and 0 elsewhere; the loss is the binary cross-entropy of
the net's activation over random crops of `crop_s` seconds, each stretched in time by a
random factor (linear interpolation of the bands' frames, the beats moved with them) so the
net meets more tempi than the songs have. The net (`ActivationNet`) is the numpy runtime's
exact shape in torch: causal convolutions padded on the left and a linear read-out; its
tensors are exported under the runtime's names. Seeded: the same songs, seed and settings
give the same weights on the same machine (one torch thread).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from midget.audio.beatlearn import ActivationConfig, DecoderConfig, agc_bands, save_activation


class ActivationNet(nn.Module):
    """(B, T, n_mels) AGC'd bands -> (B, T) beat logits, causal: a convolution, residual
    blocks of dilated convolutions (all kernel 3, padded on the left), a linear read-out."""

    def __init__(self, cfg: ActivationConfig):
        super().__init__()
        self.cfg = cfg
        self.conv0 = nn.Conv1d(cfg.n_mels, cfg.channels, 3)
        self.blocks = nn.ModuleList(nn.Conv1d(cfg.channels, cfg.channels, 3, dilation=d) for d in cfg.dilations)
        self.out = nn.Linear(cfg.channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.conv0(nn.functional.pad(x.transpose(1, 2), (2, 0))))     # (B, C, T)
        for conv, d in zip(self.blocks, self.cfg.dilations):
            y = y + torch.relu(conv(nn.functional.pad(y, (2 * d, 0))))                # (B, C, T)
        return self.out(y.transpose(1, 2))[..., 0]                                   # (B, T)

    def tensors(self) -> dict:
        """The runtime's tensors (midget/audio/beatlearn.py `tensor_names`) as numpy arrays."""
        sd = {k: v.detach().cpu().numpy() for k, v in self.state_dict().items()}
        out = {"conv0.weight": sd["conv0.weight"], "conv0.bias": sd["conv0.bias"],
               "out.weight": sd["out.weight"], "out.bias": sd["out.bias"]}
        for i in range(len(self.cfg.dilations)):
            out[f"block{i}.weight"], out[f"block{i}.bias"] = sd[f"blocks.{i}.weight"], sd[f"blocks.{i}.bias"]
        return out


@dataclass(frozen=True)
class ActivationTraining:
    steps: int = 3000
    batch: int = 16
    crop_s: float = 8.0
    lr: float = 3e-3
    stretch: float = 0.2        # crops are stretched by a factor in [1 / (1 + s), 1 + s]
    real_share: float = 0.6     # share of each batch's crops taken from the real songs
    seed: int = 0


def beat_targets(beats_s, frames: int, fps: float) -> np.ndarray:
    """(frames,) float32: 1 on each beat's frame, 1/2 on its neighbours."""
    y = np.zeros(frames, np.float32)
    f = np.floor(np.asarray(beats_s, np.float64) * fps).astype(np.int64)
    for d, v in ((-1, 0.5), (1, 0.5), (0, 1.0)):
        g = f + d
        g = g[(g >= 0) & (g < frames)]
        y[g] = np.maximum(y[g], v)
    return y


class Songs:
    """Songs as (AGC'd bands, beat times) for crops; `pick` draws a stretched crop."""

    def __init__(self, songs: list[tuple[np.ndarray, np.ndarray]], cfg: ActivationConfig):
        self.cfg = cfg
        self.x = [agc_bands(mel, cfg) for mel, _ in songs]
        self.beats = [np.asarray(b, np.float64) for _, b in songs]
        self.frames = np.array([len(x) for x in self.x])

    def __len__(self) -> int:
        return len(self.x)

    def pick(self, rng: np.random.Generator, frames: int, stretch: float) -> tuple[np.ndarray, np.ndarray]:
        fps = self.cfg.fps
        r = float(np.exp(rng.uniform(-np.log1p(stretch), np.log1p(stretch))))   # > 1: faster music
        need = int(np.ceil(frames * r)) + 2
        i = int(rng.choice(len(self.x), p=self.frames / self.frames.sum()))
        x = self.x[i]
        if len(x) < need:
            x = np.concatenate([x, np.repeat(x[-1:], need - len(x), 0)])
        start = int(rng.integers(0, len(x) - need + 1))
        src = start + np.arange(frames) * r                                       # source frame of each output frame
        lo = np.floor(src).astype(np.int64)
        w = (src - lo)[:, None].astype(np.float32)
        crop = (1 - w) * x[lo] + w * x[np.minimum(lo + 1, len(x) - 1)]            # (frames, M)
        b = (self.beats[i] * fps - start) / r / fps                               # beats in the crop's time
        return crop.astype(np.float32), beat_targets(b[(b >= 0) & (b < frames / fps)], frames, fps)


def train_activation(synthetic: list, real: list, cfg: ActivationConfig | None = None,
                     training: ActivationTraining | None = None, progress=None) -> ActivationNet:
    """Train an `ActivationNet` on songs [(mel (T, n_mels), beat times (s)), ...]; `progress`
    wraps the step range (e.g. tqdm)."""
    cfg, tr = cfg or ActivationConfig(), training or ActivationTraining()
    torch.manual_seed(tr.seed)
    rng = np.random.default_rng(tr.seed)
    sets = [Songs(s, cfg) for s in (synthetic, real) if s]
    shares = [1.0] if len(sets) == 1 else [1.0 - tr.real_share, tr.real_share]
    net = ActivationNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=tr.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, tr.steps)
    frames = int(round(tr.crop_s * cfg.fps))
    loss_fn = nn.BCEWithLogitsLoss()
    steps = range(tr.steps)
    net.losses = []
    for _ in (progress(steps) if progress else steps):
        xs, ys = [], []
        for _ in range(tr.batch):
            s = sets[int(rng.choice(len(sets), p=shares))]
            x, y = s.pick(rng, frames, tr.stretch)
            xs.append(x)
            ys.append(y)
        x = torch.as_tensor(np.stack(xs))                                        # (B, T, M)
        y = torch.as_tensor(np.stack(ys))                                        # (B, T)
        loss = loss_fn(net(x), y)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        net.losses.append(float(loss.detach()))
    return net.eval()


def export_activation(net: ActivationNet, directory, decoder: DecoderConfig | None = None,
                      info: dict | None = None):
    """Write the trained net where `midget.audio.beatlearn.load_activation` reads it."""
    return save_activation(directory, net.cfg, net.tensors(), decoder or DecoderConfig(), info)
