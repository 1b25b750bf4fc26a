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

Rigged VQ-VAE (``vqvae.pose = "rotations"``, `midget.models.vqvae`): L_REC on the
features of the forward-kinematics joints, plus `rotation_loss` (L1 on the 6D of the local
rotations, where the data has them) and `foot_contact_loss` (speed of the feet the data
has planted, `foot_contact_labels`), weighted by ``vqvae.w_rot`` and ``vqvae.w_contact``.

Straight-through (the paper's §3.3), `straight_through`: the forward value of the
hard choice with the gradient of the soft one.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from midget import skeleton


# ----------------------------------------------------------------------------- L_REC (Eq. 3)

def distance(a: torch.Tensor, b: torch.Tensor, kind: str) -> torch.Tensor:
    """L1 or L2 (mean squared) distance of two tensors."""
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
    pos = distance(pred, target, kind)
    vel_p, vel_t = pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1]  # (B, T-1, C)
    vel = distance(vel_p, vel_t, kind)
    acc = distance(vel_p[:, 1:] - vel_p[:, :-1], vel_t[:, 1:] - vel_t[:, :-1], kind)  # (B, T-2, C)
    total = pos + w_vel * vel + w_acc * acc
    return total, {"pos": pos.detach(), "vel": vel.detach(), "acc": acc.detach()}


# ----------------------------------------------------------------------------- rotations and contact

CONTACT_JOINTS = (7, 8, 10, 11)              # left/right ankle, left/right toe
CONTACT_HEIGHT = (0.09, 0.09, 0.03, 0.03)    # m above the window's floor (a flat foot's ankle is 6 cm up)
CONTACT_SPEED = 0.3                          # m/s, 3-D speed of the joint over the frame step
CONTACT_FPS = 60


def rotation_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 between the 6D representations of local rotations (..., 24, 3, 3)."""
    return F.l1_loss(skeleton.matrix_to_6d(pred), skeleton.matrix_to_6d(target))


def foot_contact_labels(joints: torch.Tensor) -> torch.Tensor:
    """Planted feet of joints (B, T, 24, 3), y-up metres, 60 fps -> (B, T-1, 4) float 0/1.

    A joint of `CONTACT_JOINTS` is planted over the step t -> t+1 when it is at most
    `CONTACT_HEIGHT` above the window's floor at both frames (the floor: the lowest toe
    height of the window) and moves at most `CONTACT_SPEED` over the step."""
    feet = joints[:, :, list(CONTACT_JOINTS)]                                      # (B, T, 4, 3)
    floor = joints[:, :, [10, 11], 1].amin(dim=(1, 2))[:, None, None]              # (B, 1, 1)
    limit = torch.tensor(CONTACT_HEIGHT, dtype=joints.dtype, device=joints.device)
    low = (feet[..., 1] - floor) <= limit                                          # (B, T, 4)
    speed = (feet[:, 1:] - feet[:, :-1]).norm(dim=-1) * CONTACT_FPS                # (B, T-1, 4)
    return (low[:, 1:] & low[:, :-1] & (speed <= CONTACT_SPEED)).to(joints.dtype)


def foot_contact_loss(joints: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean speed (m/s) of the predicted feet (B, T, 24, 3) over the steps `labels` (B, T-1, 4)
    marks planted, over every (step, foot joint): what a planted foot slides (EDGE's
    foot-contact loss with the labels of the data)."""
    feet = joints[:, :, list(CONTACT_JOINTS)]                                      # (B, T, 4, 3)
    step = (feet[:, 1:] - feet[:, :-1]).square().sum(-1)                           # (B, T-1, 4)
    return ((step + 1e-12).sqrt() * CONTACT_FPS * labels).mean()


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


def timing_loss(joints: torch.Tensor, target: torch.Tensor, sigma2: float = BEAT_SIGMA2) -> torch.Tensor:
    """Stage 1's timing term: mean square between the dance-beat probabilities (Eq. 8) of
    reconstructed joints (B, T, 24, 3) and of the real ones, so the decoder's pauses fall
    on the frames where the dancer's do."""
    with torch.no_grad():
        want = dance_beat_probability(target.float(), sigma2)                  # (B, T)
    return F.mse_loss(dance_beat_probability(joints.float(), sigma2), want)
