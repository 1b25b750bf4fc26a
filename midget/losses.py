"""Training losses, one section per loss (the paper's Eq. 2-7).

VQ-VAE stage (Eq. 2):  L = L_REC + L_VQ + beta * L_COM

- L_REC (Eq. 3), `reconstruction_loss`: positions + alpha1 * velocity + alpha2 *
  acceleration, on the normalised features. The paper writes ||.||_2; the public code
  the paper's configuration comes from (Bailando's VQ-VAE) uses the mean absolute
  error for all three terms, and so does the default here (``rec_loss = "l1"``):
  L1 does not let the few jittery or badly fitted frames of motion capture dominate
  the gradient and keeps fast motion sharp instead of averaging it out. ``"l2"``
  (mean squared error) is the literal reading of the paper.
- L_VQ (Eq. 4), `ema_codebook_update`: not a gradient loss; the codebook follows an
  exponential moving average of the encoder outputs assigned to each code.
- L_COM (Eq. 5), `commitment_loss`: ||e - sg[q]||^2 averaged over elements, pulling
  the encoder output e towards its (fixed) code q.

Straight-through (the paper's §3.3), `straight_through`: the forward value of the
hard choice with the gradient of the soft one.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


# ----------------------------------------------------------------------------- L_REC (Eq. 3)

def _distance(a: torch.Tensor, b: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "l1":
        return F.l1_loss(a, b)
    if kind == "l2":
        return F.mse_loss(a, b)
    raise ValueError(f"unknown reconstruction loss {kind!r} (l1 or l2)")


def reconstruction_loss(pred: torch.Tensor, target: torch.Tensor, w_vel: float = 1.0,
                        w_acc: float = 1.0, kind: str = "l1") -> tuple[torch.Tensor, dict]:
    """Positions + velocity + acceleration error of sequences (B, T, C), time on dim 1.

    Returns (total, {"pos", "vel", "acc"}) with the parts detached.
    """
    pos = _distance(pred, target, kind)
    vel_p, vel_t = pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1]  # (B, T-1, C)
    vel = _distance(vel_p, vel_t, kind)
    acc = _distance(vel_p[:, 1:] - vel_p[:, :-1], vel_t[:, 1:] - vel_t[:, :-1], kind)  # (B, T-2, C)
    total = pos + w_vel * vel + w_acc * acc
    return total, {"pos": pos.detach(), "vel": vel.detach(), "acc": acc.detach()}


# ----------------------------------------------------------------------------- L_VQ (Eq. 4)

@torch.no_grad()
def ema_codebook_update(cluster_size: torch.Tensor, embed_sum: torch.Tensor, counts: torch.Tensor,
                        sums: torch.Tensor, decay: float, eps: float = 1e-5) -> torch.Tensor:
    """One EMA step of a codebook, in place; returns the new codebook (K, D).

    cluster_size (K,) and embed_sum (K, D) are the running averages of how many encoder
    vectors each code received and of their sum; counts (K,) and sums (K, D) are this
    batch's. The codebook is embed_sum / cluster_size, with Laplace smoothing so a code
    with no mass does not divide by zero.
    """
    cluster_size.mul_(decay).add_(counts, alpha=1 - decay)
    embed_sum.mul_(decay).add_(sums, alpha=1 - decay)
    n = cluster_size.sum()
    k = cluster_size.numel()
    smoothed = (cluster_size + eps) / (n + k * eps) * n  # (K,)
    return embed_sum / smoothed[:, None]


# ----------------------------------------------------------------------------- L_COM (Eq. 5)

def commitment_loss(e: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """||e - sg[q]||^2, mean over elements."""
    return F.mse_loss(e, q.detach())


# ----------------------------------------------------------------------------- straight-through

def straight_through(soft: torch.Tensor, hard: torch.Tensor) -> torch.Tensor:
    """Value of `hard`, gradient of `soft`: soft + sg[hard - soft]."""
    return soft + (hard - soft).detach()


# ----------------------------------------------------------------------------- beat align (Eq. 7-8)

BEAT_SIGMA2 = 0.5  # on speed relative to the window's mean speed


def dance_beat_probability(joints: torch.Tensor, sigma2: float = BEAT_SIGMA2) -> torch.Tensor:
    """Eq. 8: per-frame dance-beat probability of joints (B, T, 24, 3) -> (B, T).

    The speed s_t = mean over joints of |x_{t+1} - x_t| (the last frame repeats the
    previous speed); B_d = exp(-(s_t / mean_t s_t) / sigma^2). The paper divides the
    absolute displacement by sigma^2; dividing by the window's mean speed first makes
    the probability independent of how energetic the dance is (a slow dance has beats
    too) and of the frame rate, so one sigma serves every dataset.
    """
    step = (joints[:, 1:] - joints[:, :-1]).norm(dim=-1).mean(-1)          # (B, T-1)
    speed = torch.cat([step, step[:, -1:]], 1)                             # (B, T)
    rel = speed / speed.mean(1, keepdim=True).clamp_min(1e-6)
    return torch.exp(-rel / sigma2)


def beat_align_loss(joints: torch.Tensor, music_beats: torch.Tensor, sigma2: float = BEAT_SIGMA2) -> torch.Tensor:
    """Eq. 7: ||B_d - B_m||_2 as a mean square over frames.

    joints (B, T, 24, 3) decoded (differentiably) from the GPT's probabilities;
    music_beats (B, T) the music-beat target in [0, 1] (`midget.data.paired.beat_target`).
    """
    bd = dance_beat_probability(joints, sigma2)
    return F.mse_loss(bd, music_beats[:, : bd.shape[1]])
