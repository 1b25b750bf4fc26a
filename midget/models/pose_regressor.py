"""The ablation "w/o VQ-VAE" (the paper's Table 2): no codebook; the GPT regresses pose.

Without a VQ-VAE there are no codes. Chunk t's pose is its 8 frames of normalised motion
features (`midget.data.windows`), flattened per body half: upper 8 x 45 = 360 values,
lower 8 x 27 = 216. Two parts take the places of the VQ-VAE and of the code GPT:

- `ChunkPoses`, in the bundle's ``vqvae`` slot: the motion normalisation statistics and the
  parameter-free maps between features and chunk vectors, with the methods the training
  and generation paths call on a VQ-VAE (encode, decode, encode_joints, decoder_state,
  decode_step, ...). Where the VQ-VAE gives codes (B, T/8), ``encode`` gives chunk
  vectors (B, T/8, 360) and (B, T/8, 216).
- `PoseRegressionGPT`: the cross-conditional GPT (`midget.models.gpt`, same mask, rotary
  positions and KV cache) with its code embeddings replaced by linear projections of the
  previous chunk's pose, and its two classification heads by the linear decoder:
  hidden state (C) -> the next chunk's 8 frames of pose features.

Stage 2 (`midget.train.gpt`) trains it with the VQ-VAE's reconstruction loss (positions +
velocity + acceleration of the features, `ChunkPoses.loss`) on the predicted chunks, and
the beat-align loss on their joints directly (no straight-through estimator is needed:
the prediction is differentiable). Generation is deterministic: the prediction is the
next chunk, there is nothing to sample, so seeds and temperature change nothing.
"""

from __future__ import annotations

import torch
from torch import nn

from midget.config import CODE_FRAMES, GPTConfig, VQVAEConfig
from midget.data import windows as W
from midget.errors import MidgetError
from midget.losses import reconstruction_loss
from midget.models.gpt import CrossCondGPT
from midget.models.vqvae import DecoderState, JointFeatures

UP_CHUNK = CODE_FRAMES * W.UP_DIM        # 360 values: the upper body over one chunk
DOWN_CHUNK = CODE_FRAMES * W.DOWN_DIM    # 216 values: the lower body (root slot included)


class ChunkPoses(JointFeatures, nn.Module):
    """Normalised motion features <-> one continuous vector per chunk and body half.

    `cfg` gives the reconstruction loss (kind and velocity/acceleration weights) the
    regression is trained with, the same as a VQ-VAE of that config would use.
    """

    def __init__(self, cfg: VQVAEConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("feat_mean", torch.zeros(W.FEAT_DIM))
        self.register_buffer("feat_std", torch.ones(W.FEAT_DIM))

    # -- features <-> chunk vectors (and joints: JointFeatures)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised features (B, T, 72) -> chunks (B, T/8, 360), (B, T/8, 216)."""
        b, t, _ = x.shape
        if t % CODE_FRAMES:
            raise MidgetError(f"motion of {t} frames: chunks need a multiple of {CODE_FRAMES}")
        chunks = x.reshape(b, t // CODE_FRAMES, CODE_FRAMES, W.FEAT_DIM)       # (B, N, 8, 72)
        return chunks[..., :W.UP_DIM].flatten(2), chunks[..., W.UP_DIM:].flatten(2)

    def decode(self, up: torch.Tensor, down: torch.Tensor) -> torch.Tensor:
        """Chunks (B, N, 360), (B, N, 216) -> normalised features (B, 8N, 72)."""
        b, n, _ = up.shape
        frames = torch.cat([up.reshape(b, n, CODE_FRAMES, W.UP_DIM),
                            down.reshape(b, n, CODE_FRAMES, W.DOWN_DIM)], -1)  # (B, N, 8, 72)
        return frames.reshape(b, n * CODE_FRAMES, W.FEAT_DIM)

    def loss(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Reconstruction loss of predicted features (B, T, 72) against the real ones."""
        cfg = self.cfg
        return reconstruction_loss(pred.float(), target.float(), cfg.w_vel, cfg.w_acc, cfg.rec_loss)

    # -- streaming

    def decoder_state(self, batch: int, origin_xz: torch.Tensor | None = None) -> DecoderState:
        """A fresh streaming state: the root at origin_xz (B, 2) (default 0)."""
        dev = self.feat_mean.device
        root = torch.zeros(batch, 2, device=dev) if origin_xz is None else origin_xz.to(dev)
        return DecoderState(root_xz=root.double().clone())

    @torch.no_grad()
    def decode_step(self, state: DecoderState, up: torch.Tensor,
                    down: torch.Tensor) -> tuple[torch.Tensor, DecoderState]:
        """One chunk (B, 360), (B, 216) -> its 8 frames as joints (B, 8, 24, 3), metres."""
        x = self.decode(up[:, None], down[:, None])                             # (B, 8, 72)
        joints = self.features_to_joints(x, state.root_xz)                      # (B, 8, 24, 3)
        vel_xz = W.features_to_raw(self.normalisation.invert(x.float()))[:, :, 0, [0, 2]]  # (B, 8, 2)
        state.root_xz = state.root_xz + vel_xz.double().sum(1)
        state.steps += 1
        return joints, state


class PoseRegressionGPT(CrossCondGPT):
    """The cross-conditional GPT over pose chunks: linear pose embeddings in, the linear
    decoder out. ``forward``/``step`` take and return chunk vectors where the code GPT takes
    codes and returns logits: (B, T, 360) and (B, T, 216)."""

    def __init__(self, cfg: GPTConfig):
        if cfg.n_codes_down <= 0:
            raise MidgetError("gpt config: the pose-regression GPT has an upper and a lower stream "
                              "(n_codes_down must stay positive)")
        super().__init__(cfg)
        C = cfg.n_embd
        self.tok_up = nn.Linear(UP_CHUNK, C)          # previous chunk's pose -> its token
        self.tok_down = nn.Linear(DOWN_CHUNK, C)
        self.head_up = nn.Linear(C, UP_CHUNK)         # the linear decoder: hidden -> next chunk
        self.head_down = nn.Linear(C, DOWN_CHUNK)
        self._init_weights()

    def teacher_forcing(self, music, up, down, start: bool = False):
        """As the code GPT's, over chunk vectors (B, N, 360 | 216); there is no START pose."""
        if start:
            raise MidgetError("gpt: the pose-regression GPT has no START token; it starts from a seed pose")
        return super().teacher_forcing(music, up, down)

    def _check_inputs(self, music, up, down) -> None:
        if music.ndim != 3 or music.shape[2] != self.token_dim:
            raise MidgetError(f"gpt input: music must be (batch, steps, {self.token_dim}), "
                              f"got {tuple(music.shape)}")
        steps = tuple(music.shape[:2])
        if down is None or up.shape != (*steps, UP_CHUNK) or down.shape != (*steps, DOWN_CHUNK):
            got = f"{tuple(up.shape)}/{None if down is None else tuple(down.shape)}"
            raise MidgetError(f"gpt input: pose chunks must be {(*steps, UP_CHUNK)}/{(*steps, DOWN_CHUNK)}, "
                              f"got {got}")
