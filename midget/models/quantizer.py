"""EMA codebook (vector quantiser) of one VQ-VAE half.

State lives in registered buffers, so it travels with ``state_dict()`` and the
safetensors weights:

- ``codebook`` (K, D): the codes;
- ``cluster_size`` (K,): EMA of how many encoder vectors each code received per step;
- ``embed_sum`` (K, D): EMA of their sum (codebook = embed_sum / cluster_size);
- ``initialised`` (): False until the first training batch has seeded the codes.

Training step (``forward`` in train mode): seed the codebook from the first batch
(k-means++ or random batch vectors), assign each vector to its nearest code,
update both EMAs (Eq. 4), then restart dead codes (EMA count below
``dead_code_threshold``) from random batch vectors, resetting both accumulators
(count = threshold, sum = vector * threshold) so the new code starts as if it had
just been used that often.

Under torch.distributed the per-step counts and sums are all-reduced, and seeding
and restarts are done on rank 0 and broadcast, so every rank holds the same
codebook after every step.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.nn as nn
import torch.nn.functional as F

from midget.losses import commitment_loss, ema_codebook_update, straight_through


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def _broadcast(*tensors: torch.Tensor) -> None:
    if _distributed():
        for t in tensors:
            dist.broadcast(t, src=0)


def kmeans_plus_plus(x: torch.Tensor, k: int) -> torch.Tensor:
    """k seeds (k, D) chosen from x (N, D) by D^2 sampling (global torch RNG)."""
    n = x.shape[0]
    seeds = [x[torch.randint(n, (1,)).item()]]
    d2 = ((x - seeds[0]) ** 2).sum(-1)  # (N,)
    for _ in range(1, k):
        total = d2.sum()
        if total <= 0:  # fewer distinct vectors than codes
            idx = torch.randint(n, (1,)).item()
        else:
            idx = torch.multinomial(d2 / total, 1).item()
        seeds.append(x[idx])
        d2 = torch.minimum(d2, ((x - x[idx]) ** 2).sum(-1))
    return torch.stack(seeds)


class EMACodebook(nn.Module):
    """Nearest-neighbour quantiser with an EMA-updated codebook."""

    def __init__(self, n_codes: int, dim: int, decay: float = 0.99, dead_code_threshold: float = 1.0,
                 init: str = "kmeans++"):
        super().__init__()
        if init not in ("kmeans++", "random"):
            raise ValueError(f"unknown codebook init {init!r} (kmeans++ or random)")
        self.n_codes, self.dim, self.decay = n_codes, dim, decay
        self.threshold, self.init = dead_code_threshold, init
        self.register_buffer("codebook", torch.zeros(n_codes, dim))
        self.register_buffer("cluster_size", torch.zeros(n_codes))
        self.register_buffer("embed_sum", torch.zeros(n_codes, dim))
        self.register_buffer("initialised", torch.tensor(False))

    # -- lookups

    def nearest(self, x: torch.Tensor) -> torch.Tensor:
        """Index (N,) of the nearest code to each row of x (N, D)."""
        cb = self.codebook
        d = (x * x).sum(-1, keepdim=True) - 2 * x @ cb.t() + (cb * cb).sum(-1)  # (N, K)
        return d.argmin(-1)

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        """Codes (..., D) of indices (...)."""
        return F.embedding(idx, self.codebook)

    def soft_lookup(self, probs: torch.Tensor) -> torch.Tensor:
        """probs (..., K) -> probs x codebook (..., D) in the forward value of the top-1 code,
        with the gradient of the soft product (straight-through, the paper's §3.3)."""
        soft = probs.float() @ self.codebook  # (..., D)
        hard = self.lookup(probs.argmax(-1))  # (..., D)
        return straight_through(soft, hard)

    # -- training-time state updates

    @torch.no_grad()
    def _seed(self, x: torch.Tensor) -> None:
        if self.init == "kmeans++":
            codes = kmeans_plus_plus(x, self.n_codes)
        else:
            codes = x[torch.randint(x.shape[0], (self.n_codes,))]
        self.codebook.copy_(codes)
        self.cluster_size.fill_(self.threshold)
        self.embed_sum.copy_(codes * self.threshold)
        self.initialised.fill_(True)
        _broadcast(self.codebook, self.cluster_size, self.embed_sum)

    @torch.no_grad()
    def _update(self, x: torch.Tensor, idx: torch.Tensor) -> None:
        counts = torch.bincount(idx, minlength=self.n_codes).to(x.dtype)  # (K,)
        sums = torch.zeros_like(self.embed_sum).index_add_(0, idx, x)  # (K, D)
        if _distributed():
            dist.all_reduce(counts)
            dist.all_reduce(sums)
        self.codebook.copy_(ema_codebook_update(self.cluster_size, self.embed_sum, counts, sums, self.decay))
        self._restart_dead(x)
        self.last_counts = counts

    @torch.no_grad()
    def _restart_dead(self, x: torch.Tensor) -> None:
        dead = self.cluster_size < self.threshold  # (K,), identical on every rank
        n_dead = int(dead.sum())
        self.last_alive = 1.0 - n_dead / self.n_codes
        if n_dead == 0:
            return
        if not _distributed() or dist.get_rank() == 0:
            fresh = x[torch.randint(x.shape[0], (n_dead,))]  # (n_dead, D)
            self.codebook[dead] = fresh
            self.embed_sum[dead] = fresh * self.threshold
            self.cluster_size[dead] = self.threshold
        _broadcast(self.codebook, self.cluster_size, self.embed_sum)

    # -- forward

    def forward(self, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """e (B, T, D) encoder output -> (quantised with straight-through (B, T, D),
        indices (B, T), commitment loss ())."""
        b, t, d = e.shape
        with torch.autocast(e.device.type, enabled=False):
            e = e.float()
            flat = e.reshape(b * t, d)  # (N, D)
            if self.training and not bool(self.initialised):
                self._seed(flat.detach())
            idx = self.nearest(flat.detach())  # (N,)
            q = self.lookup(idx).reshape(b, t, d)  # (B, T, D), codes before this step's update
            if self.training:
                self._update(flat.detach(), idx)
            commit = commitment_loss(e, q)
            return straight_through(e, q), idx.reshape(b, t), commit

    @torch.no_grad()
    def stats(self) -> dict:
        """Of the last training step: usage (% of codes alive, i.e. whose EMA count was at
        least the dead-code threshold before restarts) and the perplexity of the batch's
        code distribution (all ranks together)."""
        counts = getattr(self, "last_counts", None)
        if counts is None:
            return {"usage": float("nan"), "perplexity": float("nan")}
        return {"usage": 100.0 * self.last_alive, "perplexity": perplexity(counts)}


def perplexity(counts: torch.Tensor) -> float:
    """exp(entropy) of a code histogram (K,): K for uniform use, 1 for a single code."""
    p = counts.double() / counts.sum().clamp_min(1)
    return float(torch.exp(-(p * torch.log(p.clamp_min(1e-30))).sum()))
