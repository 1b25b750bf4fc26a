"""Motion VQ-VAE: two half models (upper body, lower body + root), the paper's §3.1.

Features and shapes (see `midget.data.windows`): normalised features x (B, T, 72) =
[upper 45 | lower 27], the lower half's first 3 values being the root's world-frame
velocity (x, z, metres per frame) and height (y). T is a multiple of 8; one code per
8 frames, so codes are (B, T/8).

Each half (`HalfVQVAE`, attributes ``encoder``, ``quantizer``, ``decoder``):

- encoder: conv k3 -> 3 x [stride-2 conv k4 -> residual stack] -> conv k3 to the code
  width. A residual stack has ``depth`` blocks with dilations 1, g, g^2, ... (g =
  ``dilation_growth``); a block is x + conv1(relu(conv3_dilated(relu(x)))), its conv1
  zero-initialised so every block starts as the identity (trains faster and steadier).
- quantizer: `midget.models.quantizer.EMACodebook`; the codes are
  ``vq.up.quantizer.codebook`` and ``vq.down.quantizer.codebook``, each (K, D).
- decoder, mirroring the encoder: conv k3 -> 3 x [residual stack (dilations reversed)
  -> nearest x2 upsampling -> conv k3] -> conv k3 to the half's 45 or 27 values.

With ``cfg.causal`` (the live presets) every convolution is left-padded: the frames of
code t depend only on codes <= t, and code t sees only frames <= 8t+7 (its own chunk
and the past). Without it the padding is symmetric.

The model (`MotionVQVAE`, attributes ``up``, ``down``, and the normalisation buffers
``feat_mean``/``feat_std`` (72,) set from the training split) offers:

- ``encode(x) -> (codes_up, codes_down)``, ``decode(codes_up, codes_down) -> x``:
  normalised features, codes (B, T/8) int64;
- ``decode_soft(probs_up, probs_down) -> x``: probs (B, T/8, K) times the codebook,
  forward value of the top-1 codes, gradient through the probabilities (§3.3);
- ``encode_joints(joints)``, ``decode_joints(codes_up, codes_down, origin_xz)``:
  the same on joints (B, T, 24, 3) metres, the root integrated from origin_xz (B, 2);
- streaming: ``state = vq.decoder_state(batch)``, then
  ``frames, state = vq.decode_step(state, code_up (B,), code_down (B,))`` gives the 8
  new frames as joints (B, 8, 24, 3), equal to the full causal decode; the step runs
  both halves' decoders as one (`midget.models.stream_decoder`).

Pose (``cfg.pose``): with "joints" the decoders emit the 72 features themselves, free joint
positions. With "rotations" they emit a pose on SMPL's skeleton instead: the upper half the
local rotations of the 15 upper joints (6D each, 90 values), the lower half the root's
velocity x/z and height (normalised like the features' root slot) then the local rotations
of the 9 lower joints (57 values; the pelvis's rotation is the global orientation), every 6D
a residual from the identity. Gram-Schmidt gives the matrices, forward kinematics with
SMPL's offsets (`skeleton.fk_levels`) the joints, so every bone has SMPL's length in every frame;
the joints become the same 72 features, and every method below returns what it returns for
"joints" (the encoder still reads the 72 features, so ``encode_joints`` and the seed pose
work from joints alone). The local rotations (B, T, 24, 3, 3) come with them:
``VQOutput.rotations``, ``decode_pose`` and the streaming state's ``rotations`` (the last
step's 8 frames); None for "joints". ``loss`` adds the rotation term (L1 on the 6D, when the
batch has target rotations) and, with ``cfg.w_contact``, the foot-contact loss
(`midget.losses`).

Whole-body mode (``two_codebooks=False``, the ablation "w/o upper/lower"): one
`HalfVQVAE` named ``body`` over all 72 values and one codebook; every method keeps
its signature, the single code stream travels as ``codes_up`` and ``codes_down`` is
None (``halves`` lists the streams in order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from midget import losses
from midget import skeleton as sk
from midget.config import CODE_FRAMES, VQVAEConfig
from midget.data import windows as W
from midget.errors import MidgetError
from midget.losses import reconstruction_loss
from midget.models import seal_steps
from midget.models.quantizer import EMACodebook
from midget.models.stream_decoder import StackedDecoder

POSES = ("joints", "rotations")
ROT_UP_DIM = 6 * len(sk.UPPER)          # 90: the upper joints' local rotations
ROT_DOWN_DIM = 3 + 6 * len(sk.LOWER)    # 57: root velocity x/z and height, the lower joints' rotations
_ROT_SLOT = [(list(sk.UPPER) + list(sk.LOWER)).index(j) for j in range(sk.NUM_JOINTS)]  # joint -> 6D slot

# ----------------------------------------------------------------------------- layers

class TemporalConv(nn.Conv1d):
    """Conv1d over time, left-padded when causal, symmetric otherwise (streaming: see
    `midget.models.stream_decoder`, which holds each layer's previous inputs instead)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, dilation: int = 1,
                 causal: bool = True):
        super().__init__(c_in, c_out, kernel, stride=stride, dilation=dilation)
        self.causal = causal
        self.pad = dilation * (kernel - 1) + 1 - stride  # keeps T_out = T_in / stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        left = self.pad if self.causal else self.pad // 2
        x = F.pad(x, (left, self.pad - left))  # (B, C, T + pad)
        return self._conv_forward(x, self.weight, self.bias)


class ResBlock(nn.Module):
    def __init__(self, width: int, dilation: int, causal: bool):
        super().__init__()
        self.conv = TemporalConv(width, width, 3, dilation=dilation, causal=causal)
        self.proj = TemporalConv(width, width, 1, causal=causal)
        nn.init.zeros_(self.proj.weight)  # each block starts as the identity: faster, stabler start
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv(F.relu(x))  # (B, W, T)
        return x + self.proj(F.relu(h))


class ResStack(nn.Module):
    def __init__(self, width: int, depth: int, growth: int, causal: bool, reverse: bool = False):
        super().__init__()
        dilations = [growth ** i for i in range(depth)]
        if reverse:
            dilations = dilations[::-1]
        self.blocks = nn.ModuleList(ResBlock(width, d, causal) for d in dilations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x)
        return x


class Encoder(nn.Module):
    """(B, C_in, T) -> (B, code_dim, T / 2**stages)."""

    def __init__(self, c_in: int, cfg: VQVAEConfig):
        super().__init__()
        w, c = cfg.width, cfg.causal and not cfg.encoder_lookahead
        self.conv_in = TemporalConv(c_in, w, 3, causal=c)
        self.stages = nn.ModuleList(
            nn.ModuleDict({"down": TemporalConv(w, w, 4, stride=2, causal=c),
                           "res": ResStack(w, cfg.depth, cfg.dilation_growth, c)})
            for _ in range(cfg.stages))
        self.conv_out = TemporalConv(w, cfg.code_dim, 3, causal=c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv_in(x)  # (B, W, T)
        for stage in self.stages:
            h = stage["res"](stage["down"](h))  # (B, W, T / 2)
        return self.conv_out(h)  # (B, D, T / 8)


class Decoder(nn.Module):
    """(B, code_dim, T') -> (B, C_out, T' * 2**stages)."""

    def __init__(self, c_out: int, cfg: VQVAEConfig):
        super().__init__()
        w, c = cfg.width, cfg.causal
        self.conv_in = TemporalConv(cfg.code_dim, w, 3, causal=c)
        self.stages = nn.ModuleList(
            nn.ModuleDict({"res": ResStack(w, cfg.depth, cfg.dilation_growth, c, reverse=True),
                           "up": TemporalConv(w, w, 3, causal=c)})
            for _ in range(cfg.stages))
        self.conv_out = TemporalConv(w, c_out, 3, causal=c)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.conv_in(z)  # (B, W, T')
        for stage in self.stages:
            h = stage["res"](h)
            h = stage["up"](h.repeat_interleave(2, dim=-1))  # (B, W, 2 T')
        return self.conv_out(h)  # (B, C_out, 8 T')


# ----------------------------------------------------------------------------- halves

class HalfVQVAE(nn.Module):
    """Encoder, EMA codebook and decoder for one body half: `dim` values a frame in, `out`
    (default `dim`) out."""

    def __init__(self, dim: int, cfg: VQVAEConfig, out: int | None = None):
        super().__init__()
        self.dim = dim
        self.encoder = Encoder(dim, cfg)
        self.quantizer = EMACodebook(cfg.n_codes, cfg.code_dim, cfg.decay, cfg.dead_code_threshold,
                                     cfg.codebook_init)
        self.decoder = Decoder(dim if out is None else out, cfg)

    def encode_continuous(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, T, C) -> encoder output (B, T/8, D)."""
        return self.encoder(x.transpose(1, 2)).transpose(1, 2)

    def decode_codes(self, q: torch.Tensor) -> torch.Tensor:
        """Code vectors (B, T', D) -> (B, 8 T', C)."""
        return self.decoder(q.transpose(1, 2)).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x (B, T, C) -> (reconstruction (B, T, C), codes (B, T/8), commitment loss)."""
        e = self.encode_continuous(x)  # (B, T/8, D)
        q, idx, commit = self.quantizer(e)
        return self.decode_codes(q), idx, commit


@dataclass
class DecoderState:
    """Streaming decoder state: the stacked decoder and its layers' held inputs (see
    `midget.models.stream_decoder`), world root x/z, and the local rotations of the last
    step's frames ("rotations" models)."""
    root_xz: torch.Tensor | None = None  # (B, 2) float64, the root before the next frame
    steps: int = 0
    decoder: StackedDecoder | None = None
    held: list = field(default_factory=list)
    rotations: torch.Tensor | None = None  # (B, 8, 24, 3, 3) of the last step; None: none yet, or "joints"

    def repeat(self, k: int) -> "DecoderState":
        """Each stream's state k times in a row: (B,) streams -> (B k,), stream b at b k .. b k + k - 1."""
        rot = None if self.rotations is None else self.rotations.repeat_interleave(k, 0)
        return DecoderState(self.root_xz.repeat_interleave(k, 0), self.steps, self.decoder,
                            [None if h is None else h.repeat_interleave(k, 1) for h in self.held], rot)

    def select(self, rows: torch.Tensor) -> "DecoderState":
        """The states of the given streams (rows (B',) indices), in that order."""
        rot = None if self.rotations is None else self.rotations[rows]
        return DecoderState(self.root_xz[rows], self.steps, self.decoder,
                            [None if h is None else h.index_select(1, rows) for h in self.held], rot)


@dataclass
class VQOutput:
    recon: torch.Tensor        # (B, T, 72) normalised features
    codes_up: torch.Tensor     # (B, T/8)
    codes_down: torch.Tensor | None  # (B, T/8); None with one codebook
    commit: torch.Tensor       # () commitment loss, both halves
    rotations: torch.Tensor | None = None  # (B, T, 24, 3, 3) local rotations ("rotations" models)


# ----------------------------------------------------------------------------- the model

class JointFeatures:
    """Joints <-> a model's normalised motion features (72,), for the VQ-VAE and the w/o-VQ-VAE
    ablation's `ChunkPoses` (midget/models/pose_regressor.py) alike: the model holds the
    normalisation buffers ``feat_mean``/``feat_std`` (72,) and an ``encode(features)`` giving
    (upper, lower or None)."""

    def set_normalisation(self, norm: W.Normalisation) -> None:
        self.feat_mean.copy_(norm.mean)
        self.feat_std.copy_(norm.std)

    @property
    def normalisation(self) -> W.Normalisation:
        return W.Normalisation(self.feat_mean, self.feat_std)

    def features_to_joints(self, x: torch.Tensor, origin_xz: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised features (B, T, 72) -> joints (B, T, 24, 3); differentiable."""
        return W.raw_to_joints(W.features_to_raw(self.normalisation.invert(x.float())), origin_xz)

    def joints_to_features(self, joints: torch.Tensor, prev_root: torch.Tensor | None = None) -> torch.Tensor:
        """Joints (B, T, 24, 3) -> normalised features (B, T, 72)."""
        raw = W.joints_to_raw(joints.to(self.feat_mean), prev_root)
        return self.normalisation.apply(W.raw_to_features(raw))

    def encode_joints(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Joints (B, T, 24, 3) or (T, 24, 3), metres -> `encode` of their features: codes (B, T/8)
        (the VQ-VAE), chunk vectors (B, T/8, 360 | 216) (ChunkPoses); without the batch
        dimension for (T, 24, 3)."""
        single = joints.dim() == 3
        j = joints[None] if single else joints
        up, down = self.encode(self.joints_to_features(j))
        if single:
            return up[0], (None if down is None else down[0])
        return up, down


class MotionVQVAE(JointFeatures, nn.Module):
    def __init__(self, cfg: VQVAEConfig, two_codebooks: bool = True):
        super().__init__()
        if 2 ** cfg.stages != CODE_FRAMES:
            raise MidgetError(f"vqvae.stages: {cfg.stages} stride-2 stages give {2 ** cfg.stages} "
                              f"frames a code; the project runs at {CODE_FRAMES}")
        if cfg.rec_loss not in ("l1", "l2"):
            raise MidgetError(f"vqvae.rec_loss: expected 'l1' or 'l2', got {cfg.rec_loss!r}")
        if cfg.codebook_init not in ("kmeans++", "random"):
            raise MidgetError(f"vqvae.codebook_init: expected 'kmeans++' or 'random', got {cfg.codebook_init!r}")
        if cfg.pose not in POSES:
            raise MidgetError(f"vqvae.pose: expected 'joints' or 'rotations', got {cfg.pose!r}")
        self.cfg = cfg
        self.two_codebooks = two_codebooks
        rigged = cfg.pose == "rotations"
        up, down = (ROT_UP_DIM, ROT_DOWN_DIM) if rigged else (W.UP_DIM, W.DOWN_DIM)
        if two_codebooks:
            self.up = HalfVQVAE(W.UP_DIM, cfg, up)
            self.down = HalfVQVAE(W.DOWN_DIM, cfg, down)
        else:
            self.body = HalfVQVAE(W.FEAT_DIM, cfg, up + down)
        self.register_buffer("feat_mean", torch.zeros(W.FEAT_DIM))
        self.register_buffer("feat_std", torch.ones(W.FEAT_DIM))
        self.stream_int8 = False      # the streaming decode step in int8 (Bundle int8; stream_decoder.py)
        self.stream_compile = False   # the streaming decode step compiled (compile_step)

    @property
    def halves(self) -> list[HalfVQVAE]:
        """The code streams in order: [upper, lower], or [whole body] with one codebook."""
        return [self.up, self.down] if self.two_codebooks else [self.body]

    def _parts(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Features (..., 72) -> each stream's slice: (..., 45), (..., 27); or x itself."""
        return [x[..., :W.UP_DIM], x[..., W.UP_DIM:]] if self.two_codebooks else [x]

    # -- training

    def forward(self, x: torch.Tensor) -> VQOutput:
        self._check_length(x.shape[1])
        if not self.two_codebooks:
            y, idx, commit = self.body(x)
            recon, rot = self._pose(y)
            return VQOutput(recon, idx, None, commit, rot)
        rec_up, idx_up, commit_up = self.up(x[..., :W.UP_DIM])
        rec_down, idx_down, commit_down = self.down(x[..., W.UP_DIM:])
        recon, rot = self._pose(torch.cat([rec_up, rec_down], -1))  # (B, T, 72)
        return VQOutput(recon, idx_up, idx_down, commit_up + commit_down, rot)

    def loss(self, out: VQOutput, x: torch.Tensor,
             rotations: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """Eq. 2 without the EMA term (it is not a gradient loss): L_REC + beta * L_COM; for a
        "rotations" model plus w_rot times the rotation term when the batch's local rotations
        (B, T, 24, 3, 3) are given; plus w_root times the root velocity term; plus w_contact times
        the foot-contact loss; plus w_timing times the timing term."""
        cfg = self.cfg
        rec, parts = reconstruction_loss(out.recon.float(), x.float(), cfg.w_vel, cfg.w_acc, cfg.rec_loss)
        total = rec + cfg.beta * out.commit
        parts = dict(parts, rec=rec.detach(), commit=out.commit.detach())
        if cfg.w_root > 0:  # the root's travel: its x/z velocity slots on their own
            vel = slice(W.UP_DIM, W.UP_DIM + 3, 2)                     # features 45 and 47: vx, vz
            root = losses.distance(out.recon.float()[..., vel], x.float()[..., vel], cfg.rec_loss)
            total, parts["root"] = total + cfg.w_root * root, root.detach()
        if out.rotations is not None and rotations is not None and cfg.w_rot > 0:
            rot = losses.rotation_loss(out.rotations, rotations.to(out.rotations))
            total, parts["rot"] = total + cfg.w_rot * rot, rot.detach()
        # The terms on the skeleton share the real motion's FK (no gradient); each runs its own FK of
        # the reconstruction, as the shipped models were trained (one shared graph sums the two
        # gradients in another order, and `make default-model` would no longer give the same weights).
        real = self.features_to_joints(x) if cfg.w_contact > 0 or cfg.w_timing > 0 else None  # (B, T, 24, 3)
        if cfg.w_contact > 0:
            labels = losses.foot_contact_labels(real)  # (B, T-1, 4)
            contact = losses.foot_contact_loss(self.features_to_joints(out.recon), labels)
            total, parts["contact"] = total + cfg.w_contact * contact, contact.detach()
        if cfg.w_timing > 0:  # the decoded pauses where the real ones are
            timing = losses.timing_loss(self.features_to_joints(out.recon), real)
            total, parts["timing"] = total + cfg.w_timing * timing, timing.detach()
        return total, parts

    # -- pose on the skeleton

    def _pose(self, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Decoder output (..., 72 | 147) -> (normalised features (..., 72), local rotations
        (..., 24, 3, 3) or None): "joints" output is the features; "rotations" output goes
        through Gram-Schmidt and forward kinematics (module docstring), in float32."""
        if self.cfg.pose == "joints":
            return y, None
        with torch.autocast(y.device.type, enabled=False):
            y = y.float()
            up6 = y[..., :ROT_UP_DIM].unflatten(-1, (len(sk.UPPER), 6))            # (..., 15, 6)
            root = y[..., ROT_UP_DIM:ROT_UP_DIM + 3]                               # (..., 3) normalised
            down6 = y[..., ROT_UP_DIM + 3:].unflatten(-1, (len(sk.LOWER), 6))      # (..., 9, 6)
            eye = torch.tensor(sk.IDENTITY_6D, dtype=y.dtype, device=y.device)
            d6 = torch.cat([up6, down6], -2)[..., _ROT_SLOT, :] + eye              # (..., 24, 6)
            rot = sk.sixd_to_matrix(d6)                                            # (..., 24, 3, 3)
            rel = sk.fk_levels(rot)                                                # (..., 24, 3), root at 0
            lo = W.UP_DIM
            root = root * self.feat_std[lo:lo + 3] + self.feat_mean[lo:lo + 3]     # (..., 3) = (vx, y, vz)
            raw = torch.cat([root[..., None, :], rel[..., 1:, :]], -2)             # (..., 24, 3)
            return self.normalisation.apply(W.raw_to_features(raw)), rot

    # -- codes <-> normalised features

    def _check_length(self, t: int) -> None:
        if t % CODE_FRAMES:
            raise MidgetError(f"motion of {t} frames: the VQ-VAE needs a multiple of {CODE_FRAMES}")

    @torch.no_grad()
    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised features (B, T, 72) -> codes (B, T/8) for each half (lower: None with one codebook)."""
        self._check_length(x.shape[1])
        codes = []
        for half, part in zip(self.halves, self._parts(x)):
            e = half.encode_continuous(part).float()  # (B, T/8, D)
            codes.append(half.quantizer.nearest(e.flatten(0, 1)).view(e.shape[:2]))
        return codes[0], (codes[1] if self.two_codebooks else None)

    def decode_pose(self, codes_up: torch.Tensor,
                    codes_down: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Codes (B, T') each -> (normalised features (B, 8 T', 72), local rotations
        (B, 8 T', 24, 3, 3), None for "joints")."""
        parts = [half.decode_codes(half.quantizer.lookup(c))  # (B, 8 T', 45 | 27 | 72 or 90 | 57 | 147)
                 for half, c in zip(self.halves, (codes_up, codes_down))]
        return self._pose(torch.cat(parts, -1))

    def decode(self, codes_up: torch.Tensor, codes_down: torch.Tensor | None) -> torch.Tensor:
        """Codes (B, T') each -> normalised features (B, 8 T', 72)."""
        return self.decode_pose(codes_up, codes_down)[0]

    def decode_soft(self, probs_up: torch.Tensor, probs_down: torch.Tensor | None) -> torch.Tensor:
        """Code probabilities (B, T', K) each -> normalised features (B, 8 T', 72), the
        forward value of the top-1 codes with gradients flowing into the probabilities."""
        parts = [half.decode_codes(half.quantizer.soft_lookup(p))
                 for half, p in zip(self.halves, (probs_up, probs_down))]
        return self._pose(torch.cat(parts, -1))[0]

    # -- joints (features_to_joints, joints_to_features, encode_joints: JointFeatures)

    @torch.no_grad()
    def decode_joints(self, codes_up: torch.Tensor, codes_down: torch.Tensor | None,
                      origin_xz: torch.Tensor | None = None) -> torch.Tensor:
        """Codes (B, T') -> joints (B, 8 T', 24, 3) with the root integrated from origin_xz (B, 2)."""
        return self.features_to_joints(self.decode(codes_up, codes_down), origin_xz)

    # -- streaming

    def compile_step(self) -> "MotionVQVAE":
        """Compile the streaming decode step (models/stream_decoder.py) with torch.compile."""
        self.stream_compile = True
        return self

    def seal_step(self) -> None:
        """Compile no more graphs of the streaming decode step (models/__init__.py FixedStep.seal)."""
        if self.stream_compile:
            seal_steps(StackedDecoder.of(self))

    def decoder_state(self, batch: int, origin_xz: torch.Tensor | None = None) -> DecoderState:
        """A fresh streaming state: no codes heard, the root at origin_xz (B, 2) (default 0)."""
        if not self.cfg.causal:
            raise MidgetError("vqvae.causal is false: this decoder looks at future codes and cannot stream")
        dev = self.feat_mean.device
        root = torch.zeros(batch, 2, device=dev) if origin_xz is None else origin_xz.to(dev)
        decoder = StackedDecoder.of(self)
        return DecoderState(root_xz=root.double().clone(), decoder=decoder, held=decoder.start(batch))

    @torch.no_grad()
    def decode_step(self, state: DecoderState, code_up: torch.Tensor,
                    code_down: torch.Tensor | None) -> tuple[torch.Tensor, DecoderState]:
        """One code pair (B,) each -> the 8 frames it finalises, joints (B, 8, 24, 3) metres
        (their local rotations in ``state.rotations`` for a "rotations" model)."""
        q = torch.stack([half.quantizer.lookup(c[:, None])  # (H, B, 1, D)
                         for half, c in zip(self.halves, (code_up, code_down))])
        x, state.rotations = self._pose(torch.cat(state.decoder.step(state.held, q), -1))  # (B, 8, 72)
        raw = W.features_to_raw(self.normalisation.invert(x.float()))  # (B, 8, 24, 3), as features_to_joints
        joints = W.raw_to_joints(raw, state.root_xz)  # (B, 8, 24, 3)
        vel_xz = raw[:, :, 0, [0, 2]]  # (B, 8, 2)
        state.root_xz = state.root_xz + vel_xz.double().sum(1)
        state.steps += 1
        return joints, state
