"""The learned music feature extractor: frontend features at 60 fps -> one vector per code step.

MIDGET (paper §3.2) replaces Bailando's fixed downsampling of the music features with a
small 1-D convolutional network. Here it is, in the layout of the motion encoder:

    input conv (kernel 3) -> ReLU
    3 x [ stride-2 conv (kernel 3) -> residual stack (depth blocks, dilations 1, g, g^2, ...) ]
    output conv (kernel 3)

Three stride-2 stages turn 8 feature frames (one chunk, 133 ms) into one code-rate vector
of `cfg.width` channels (7.5 per second), the music token the GPT reads.

Causality (the live presets, `cfg.causal`): every convolution is left-padded so that an
output never depends on a later input. A stride-2 convolution with kernel k gets
k - 2 frames of left padding, so its output j covers inputs 2j+2-k .. 2j+1: the whole
stride group and nothing after it. After three stages, output t depends on frames
<= 8t + 7, i.e. on chunk t and the past only; it is final as soon as chunk t has arrived.

Streaming: `init_state(B)` holds, per convolution, the last inputs its left padding
would have supplied (zeros at the start, exactly like the offline padding), and
`step(state, feats8)` runs the same convolutions over [held inputs | 8 new frames]. The
offline `forward` is the same computation over the whole sequence, so stepping chunk by
chunk gives the offline output (to float rounding of differently sized convolutions).

`MusicStack` is the ablation without the extractor ("w/o Extractor" in the paper's Table 2):
the chunk's frames stacked, Bailando's way to bring the features to the code rate.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from midget.config import CODE_FRAMES, MusicConfig
from midget.errors import MidgetError
from midget.models import FixedStep, seal_steps


class Conv(nn.Module):
    """A 1-D convolution over time-major (B, T, C) tensors, causal (streamable) or centred.

    Computed as one matrix product over the stacked kernel taps (the weight is a Linear of
    kernel * c_in inputs, tap-major), which is fast for the few frames of a streaming step
    and identical in the offline pass.
    """

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, dilation: int = 1,
                 causal: bool = True):
        super().__init__()
        self.cin, self.kernel, self.stride, self.dilation = cin, kernel, stride, dilation
        self.lin = nn.Linear(kernel * cin, cout)
        span = dilation * (kernel - 1)
        self.causal = causal
        if causal:
            # Left padding that makes output j end exactly at input stride*j + stride - 1.
            self.left, self.right = span - (stride - 1), 0
            if self.left < 0:
                raise MidgetError(f"music config: kernel {kernel} is shorter than stride {stride}")
        else:
            self.left, self.right = span // 2, span - span // 2

    def _conv(self, xp: torch.Tensor) -> torch.Tensor:
        """xp (B, L, C) already padded -> (B, L_out, cout), no further padding."""
        k, d, s = self.kernel, self.dilation, self.stride
        n = (xp.shape[1] - d * (k - 1) - 1) // s + 1
        taps = [xp[:, j * d: j * d + s * (n - 1) + 1: s] for j in range(k)]  # k x (B, n, C)
        return self.lin(torch.cat(taps, dim=2))                          # (B, n, cout)

    def forward(self, x: torch.Tensor, held: torch.Tensor | None = None):
        """x (B, T, C); held (B, left, C) = the inputs before x (None: zeros). Returns (y, held')."""
        if not self.causal:
            return self._conv(F.pad(x, (0, 0, self.left, self.right))), None
        if held is None:
            held = x.new_zeros(x.shape[0], self.left, x.shape[2])
        xp = torch.cat([held, x], dim=1)                                 # (B, left + T, C)
        return self._conv(xp), xp[:, xp.shape[1] - self.left:]


class ResBlock(nn.Module):
    """x + conv1x1(relu(conv_k,dilated(relu(x)))), as in Bailando's Resnet1D."""

    def __init__(self, width: int, kernel: int, dilation: int, causal: bool):
        super().__init__()
        self.conv1 = Conv(width, width, kernel, dilation=dilation, causal=causal)
        self.conv2 = nn.Linear(width, width)                             # the 1x1 convolution

    def forward(self, x: torch.Tensor, held: torch.Tensor | None = None):
        h, held = self.conv1(F.relu(x), held)                            # (B, T, W)
        return x + self.conv2(F.relu(h)), held


class MusicExtractor(nn.Module):
    """Frontend features (B, T, in_dim) at 60 fps -> music tokens (B, T/8, width)."""

    def __init__(self, cfg: MusicConfig):
        super().__init__()
        if cfg.in_dim <= 0:
            raise MidgetError("music config: in_dim must be the frontend feature dimension "
                              f"(got {cfg.in_dim})")
        if 2 ** cfg.stages != CODE_FRAMES:
            raise MidgetError(f"music config: stages={cfg.stages} gives {2 ** cfg.stages} frames "
                              f"per step, the code rate needs {CODE_FRAMES}")
        self.cfg = cfg
        w, k, c = cfg.width, cfg.kernel, cfg.causal
        self.inp = Conv(cfg.in_dim, w, k, causal=c)
        body: list[nn.Module] = []
        for _ in range(cfg.stages):
            body.append(Conv(w, w, k, stride=2, causal=c))
            body += [ResBlock(w, k, cfg.dilation_growth ** i, c) for i in range(cfg.depth)]
        self.body = nn.ModuleList(body)
        self.out = Conv(w, w, k, causal=c)
        self._step_run, self.compiled = self._run, False

    @property
    def out_dim(self) -> int:
        return self.cfg.width

    def compile_step(self) -> "MusicExtractor":
        """torch.compile the streaming step (fixed shapes: one graph, compiled on the first
        step; a compiled session dances the eager dance, tests/test_generate.py)."""
        self._step_run, self.compiled = FixedStep(self._run), True
        return self

    def seal_step(self) -> None:
        """Compile no more graphs (models/__init__.py FixedStep.seal)."""
        seal_steps(self)

    def _units(self) -> list[nn.Module]:
        """The streamable layers in order; the streaming state has one entry per unit."""
        return [self.inp, *self.body, self.out]

    def _check(self, feats: torch.Tensor) -> None:
        if feats.ndim != 3 or feats.shape[2] != self.cfg.in_dim:
            raise MidgetError(f"music features: expected (batch, frames, {self.cfg.in_dim}), "
                              f"got {tuple(feats.shape)}")
        if feats.shape[1] % CODE_FRAMES:
            raise MidgetError(f"music features: {feats.shape[1]} frames is not a multiple of "
                              f"{CODE_FRAMES} (one code step)")

    def _run(self, feats: torch.Tensor, state: list | None):
        x = feats                                              # (B, T, in_dim)
        held = [None] * len(self._units()) if state is None else state
        new_state = []
        for unit, h in zip(self._units(), held):
            x, h = unit(x, h)                                  # (B, T / strides so far, width)
            x = F.relu(x) if unit is self.inp else x
            new_state.append(h)
        return x, new_state                                    # (B, T/8, width)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """feats (B, T, in_dim), T a multiple of 8 -> (B, T/8, width)."""
        self._check(feats)
        return self._run(feats, None)[0]

    def init_state(self, batch: int, device=None, dtype=torch.float32) -> list:
        """Streaming state: the zero left padding of every causal convolution."""
        if not self.cfg.causal:
            raise MidgetError("music config: streaming needs causal=True (a centred extractor "
                              "looks into the future)")
        state = []
        for unit in self._units():
            conv = unit if isinstance(unit, Conv) else unit.conv1
            state.append(torch.zeros(batch, conv.left, conv.cin, device=device, dtype=dtype))
        return state

    def step(self, state: list, feats8: torch.Tensor) -> torch.Tensor:
        """One chunk: feats8 (B, 8, in_dim) -> (B, width); updates `state` in place."""
        self._check(feats8)
        if feats8.shape[1] != CODE_FRAMES:
            raise MidgetError(f"music features: a step takes {CODE_FRAMES} frames, "
                              f"got {feats8.shape[1]}")
        out, new_state = self._step_run(feats8, state)
        if self.compiled:                     # one graph: the state keeps init_state's layout
            new_state = [h.clone(memory_format=torch.contiguous_format) for h in new_state]
        state[:] = new_state
        return out[:, 0]                                       # (B, width)


class MusicStack(nn.Module):
    """The ablation "w/o Extractor": no learned downsampling. The 8 feature frames of a chunk
    are laid side by side as one vector, as Bailando turns its 60 fps music features into
    code-rate tokens (``view(b, t // 8, 8 * c)``); the GPT's linear music projection is then
    the only learned map from music to its tokens.

    Same interface as `MusicExtractor`: frames (B, T, in_dim) -> tokens (B, T/8, 8 * in_dim).
    A token depends on its own chunk only, so it is causal, and streaming holds no state.
    """

    def __init__(self, cfg: MusicConfig):
        super().__init__()
        if cfg.in_dim <= 0:
            raise MidgetError("music config: in_dim must be the frontend feature dimension "
                              f"(got {cfg.in_dim})")
        self.cfg = cfg

    @property
    def out_dim(self) -> int:
        return CODE_FRAMES * self.cfg.in_dim

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """feats (B, T, in_dim), T a multiple of 8 -> (B, T/8, 8 * in_dim)."""
        if feats.ndim != 3 or feats.shape[2] != self.cfg.in_dim or feats.shape[1] % CODE_FRAMES:
            raise MidgetError(f"music features: expected (batch, frames, {self.cfg.in_dim}) with "
                              f"frames a multiple of {CODE_FRAMES}, got {tuple(feats.shape)}")
        b, t, d = feats.shape
        return feats.reshape(b, t // CODE_FRAMES, CODE_FRAMES * d)           # (B, T/8, 8 D)

    def init_state(self, batch: int, device=None, dtype=torch.float32) -> list:
        """Nothing to hold: a token sees only its own chunk."""
        return []

    def step(self, state: list, feats8: torch.Tensor) -> torch.Tensor:
        """One chunk: feats8 (B, 8, in_dim) -> (B, 8 * in_dim)."""
        if feats8.ndim != 3 or feats8.shape[1:] != (CODE_FRAMES, self.cfg.in_dim):
            raise MidgetError(f"music features: a step takes ({CODE_FRAMES}, {self.cfg.in_dim}) "
                              f"frames, got {tuple(feats8.shape)}")
        return feats8.reshape(feats8.shape[0], -1)                           # (B, 8 D)
