"""The cross-conditional GPT: music and the previous code pair -> the next upper and lower codes.

Tokens. Code step t (one 8-frame chunk, 133 ms) contributes three tokens, in this order:

    m_t = music token: the extractor's output for chunk t - 1 + lookahead_codes
    u_t = the upper-body code of chunk t - 1 (the previous step's code)
    l_t = the lower-body code of chunk t - 1

and the outputs at u_t and l_t are the logits of the upper and lower codes of chunk t. So
the model predicts chunk t from the codes up to chunk t - 1 and the music up to chunk
t - 1 + lookahead_codes, never from anything of chunk t's own codes. `lookahead_codes = 1`
is the paper (Bailando and MIDGET condition code t on its own chunk's music, so a chunk can
only be generated once its audio has been heard); `lookahead_codes = 0` is the live
default: code t is known when chunk t - 1 has been heard, so chunk t can be shown while its
audio plays. Step 0 has no previous codes: it takes a seed pair (the paper seeds with one
real code pair) or the learned START token (index n_codes of each embedding table).
`teacher_forcing` builds these inputs and targets from chunk-aligned music and codes.

Style. With `GPTConfig.styles` (names, midget/style.py) the model has one learned
embedding per style, added to every step's music token m_t: the style index is an input
of `forward` and `step` (`style`, (B,) per sequence or (B, T) per step), like the music.
Without styles (the default, and every config saved before the field) there is no such
embedding and no style input: the model is exactly what it was.

One code stream. With `n_codes_down = 0` (the ablation "w/o upper/lower": one whole-body
codebook) a step has two tokens [m_t | u_t], u being the whole-body code; there is no lower
embedding or head, the lower codes are None everywhere, and all that follows holds with
S = 2 tokens a step instead of 3.

Mask. The sequence is interleaved [m_0 u_0 l_0 m_1 u_1 l_1 ...]; a token at step t sees
every token of the three streams at steps t - W < s <= t (W = `context`), itself and its
own step's other two tokens included: the paper's cross-conditional causal attention, so
the upper head at step t sees the lower stream up to step t and vice versa. The window
bound W is part of the model: training uses the same banded mask, and generation with the
KV cache computes exactly this model however long it runs.

Positions. Rotary embeddings (RoPE) over the code-step index, the same phase for the three
tokens of a step (the stream is told apart by the embeddings themselves). Attention scores
then depend only on step differences, which inside a window are 0 .. W-1, so:
  - a model trained on sequences of any length >= W has seen every relative offset it will
    meet in generation (learned absolute positions, as in Bailando, would be out of
    distribution as soon as the window slides);
  - the cache can store each key rotated once, at its own step's phase, and rotate each
    query at the newest step's: the score of a query at step n and a key at step m is
    q R(n)^T R(m) k = q R(m - n) k, what the full-sequence forward computes. The phases of
    step n are computed in float64 from the integer n and only then rounded, so a session
    of any length (a step count in the millions) rotates as exactly as step 0 (test).

KV cache. Per layer a preallocated ring buffer (B, heads, 3W, head_dim) for rotated keys
and for values; step n writes its three tokens into slot n mod W, evicting step n - W.
Nothing grows: memory and cost per step are constant for a session of any length, and a
step touches the window once (attention), with no per-step re-rotation of cached keys.
What a sliding-window KV cache computes is the banded model above over the whole history
(`forward` on all steps so far), which is what the tests compare it to. It equals a
recompute over only the last W steps (Bailando's sampler) until the window first slides,
and for a one-layer model always; with more layers the recompute differs, because it
drops what the older tokens of the window had seen before the window began.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from midget.config import GPTConfig
from midget.errors import MidgetError
from midget.models import FixedStep, seal_steps


def rope_tables(positions: torch.Tensor, head_dim: int, base: float):
    """cos, sin (N, head_dim) for rotary phases at `positions` (N,), halves paired as in GPT-NeoX."""
    inv = base ** (-torch.arange(0, head_dim, 2, dtype=torch.float64, device=positions.device)
                   / head_dim)                                                      # (hd/2,)
    ang = positions.to(torch.float64)[:, None] * inv[None, :]                      # (N, hd/2)
    ang = torch.cat([ang, ang], dim=1)                                             # (N, hd)
    return ang.cos().float(), ang.sin().float()


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    a, b = x.chunk(2, dim=-1)
    return torch.cat([-b, a], dim=-1)


def rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate x (..., N, hd) by phases cos/sin (N, hd)."""
    return x * cos + rotate_half(x) * sin


@dataclass
class KVCache:
    """Ring buffers of the last W steps (S W tokens, S = 3 a step or 2 with one code stream) for
    every layer; see the module docstring."""
    k: list[torch.Tensor]     # per layer (B, H, SW, hd): keys, rotated at their step's phase
    v: list[torch.Tensor]     # per layer (B, H, SW, hd)
    n: int = 0                # steps appended so far
    start: int = 0            # the position of step 0 (any start gives the same logits)

    @property
    def batch(self) -> int:
        return self.k[0].shape[0] if self.k else 0


# One dancer's step multiplies S = 3 rows (2 with one code stream) by every weight matrix, and
# a step of a large GPT is bound by reading its weights. At so few rows MKL's GEMM, nn.Linear's
# path, reads an (out, in) weight at one core's pace however many threads torch has: the `paper`
# GPT's step took as long at two threads as at one. Two other layouts read it faster: oneDNN's
# (`to_mkldnn`), whose matrix-vector kernel splits the rows of the weight over the threads (1.7x
# the step at two threads), and at one thread a contiguous (in, out) copy (1.15x). Both pay off
# only where the weights stream from memory: a matrix of STEP_MIN_WEIGHTS or more elements (the
# `small` GPT's, all in cache, are faster through nn.Linear), and only up to STEP_ROWS rows (from
# 2 dancers on nn.Linear's path is as fast); training never takes this path. Figures: README,
# "Performance"; bench: `midget bench gpt --presets paper --threads 1|2`.
STEP_ROWS = 3
STEP_MIN_WEIGHTS = 1 << 19
ONEDNN = torch.backends.mkldnn.is_available()


def step_linear(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """layer(x) for a step's x (B, S, C): for a large float32 nn.Linear on the CPU and at most
    STEP_ROWS rows, through a copy of its weight in the faster layout for the thread count (see
    above), made on first use and again after the weight changes (an optimiser step, another
    precision); otherwise layer(x) itself. The same product within float32 rounding."""
    w = getattr(layer, "weight", None)
    if (type(layer) is not nn.Linear or x.shape[0] * x.shape[1] > STEP_ROWS or w.numel() < STEP_MIN_WEIGHTS
            or w.dtype != torch.float32 or w.device.type != "cpu" or torch.compiler.is_compiling()):
        return layer(x)
    rows = x.reshape(-1, x.shape[-1])                                                # (B S, in)
    fresh = getattr(layer, "_step_key", None) == (w.data_ptr(), w._version)
    if not fresh:
        layer._step_copies, layer._step_key = {}, (w.data_ptr(), w._version)
    copies = layer._step_copies
    if ONEDNN and torch.get_num_threads() > 1:
        if "onednn" not in copies:
            copies["onednn"] = (w.detach().to_mkldnn(), None if layer.bias is None else layer.bias.detach().to_mkldnn())
        y = torch._C._nn.mkldnn_linear(rows.to_mkldnn(), *copies["onednn"]).to_dense()  # (B S, out)
    else:
        if "t" not in copies:
            copies["t"] = w.detach().t().contiguous()                                # (in, out)
        y = rows @ copies["t"]                                                       # (B S, out)
        if layer.bias is not None:
            y += layer.bias
    return y.view(*x.shape[:-1], -1)                                                 # (B, S, out)


class Attention(nn.Module):
    def __init__(self, cfg: GPTConfig):
        super().__init__()
        self.n_head, self.head_dim = cfg.n_head, cfg.n_embd // cfg.n_head
        self.qkv = nn.Linear(cfg.n_embd, 3 * cfg.n_embd)
        self.proj = nn.Linear(cfg.n_embd, cfg.n_embd)
        self.dropout = cfg.dropout

    def _split(self, x: torch.Tensor):
        B, N, _ = x.shape
        qkv = self.qkv(x).view(B, N, 3, self.n_head, self.head_dim)  # (B, N, 3, H, hd)
        return qkv.permute(2, 0, 3, 1, 4).unbind(0)                   # 3 x (B, H, N, hd)

    def _merge(self, y: torch.Tensor) -> torch.Tensor:
        B, H, N, hd = y.shape
        return self.proj(y.transpose(1, 2).reshape(B, N, H * hd))     # (B, N, C)

    def forward(self, x, cos, sin, mask):
        """x (B, N, C); cos/sin (N, hd); mask (N, N) bool, True = may attend."""
        q, k, v = self._split(x)
        q, k = rope(q, cos, sin), rope(k, cos, sin)
        drop = self.dropout if self.training else 0.0
        return self._merge(F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=drop))

    def step(self, x, keys, values, rows, cos, sin, mask):
        """x (B, S, C): the new step's S tokens, written at `rows` (S,) of this layer's ring
        keys/values (B, H, SW, hd); cos/sin (1, hd): this step's phase; mask (1, SW)."""
        B, S, _ = x.shape
        qkv = step_linear(self.qkv, x).view(B, S, 3, self.n_head, self.head_dim)  # (B, S, 3, H, hd)
        qkv = qkv.permute(2, 0, 3, 1, 4)                              # (3, B, H, S, hd)
        qk = rope(qkv[:2], cos, sin)                                  # (2, B, H, S, hd) rotated
        keys.index_copy_(2, rows, qk[1])
        values.index_copy_(2, rows, qkv[2])
        y = F.scaled_dot_product_attention(qk[0], keys, values, attn_mask=mask)  # (B, H, S, hd)
        return step_linear(self.proj, y.transpose(1, 2).reshape(B, S, -1))       # (B, S, C)


class Block(nn.Module):
    """Pre-LayerNorm transformer block: attention then a 4x GELU MLP, both residual."""

    def __init__(self, cfg: GPTConfig):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(cfg.n_embd), nn.LayerNorm(cfg.n_embd)
        self.attn = Attention(cfg)
        self.mlp = nn.Sequential(nn.Linear(cfg.n_embd, 4 * cfg.n_embd), nn.GELU(),
                                 nn.Linear(4 * cfg.n_embd, cfg.n_embd))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, cos, sin, mask):
        x = x + self.drop(self.attn(self.ln1(x), cos, sin, mask))
        return x + self.drop(self.mlp(self.ln2(x)))

    def step(self, x, keys, values, rows, cos, sin, mask):
        x = x + self.attn.step(self.ln1(x), keys, values, rows, cos, sin, mask)
        up, act, down = self.mlp
        return x + step_linear(down, act(step_linear(up, self.ln2(x))))


class CrossCondGPT(nn.Module):
    """Music tokens + previous code pairs -> logits of the upper and lower codes (module docstring)."""

    def __init__(self, cfg: GPTConfig):
        super().__init__()
        _check_config(cfg)
        self.cfg = cfg
        C = cfg.n_embd
        self.head_dim = C // cfg.n_head
        self.start_up, self.start_down = cfg.n_codes_up, cfg.n_codes_down  # START token ids
        self.two_streams = cfg.n_codes_down > 0
        self.tokens_per_step = 3 if self.two_streams else 2          # [music | upper | lower]
        self.music_proj = nn.Linear(cfg.music_dim + cfg.beat_dim, C)  # the extractor's token [+ beat clock]
        self.tok_up = nn.Embedding(cfg.n_codes_up + 1, C)
        if self.two_streams:
            self.tok_down = nn.Embedding(cfg.n_codes_down + 1, C)
        self.drop = nn.Dropout(cfg.dropout)
        # "base" then "head" blocks, as in Bailando's CrossCondGPT2; they run in sequence.
        self.base = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layer_base))
        self.head = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layer_head))
        self.ln_f = nn.LayerNorm(C)
        self.head_up = nn.Linear(C, cfg.n_codes_up, bias=False)
        if self.two_streams:
            self.head_down = nn.Linear(C, cfg.n_codes_down, bias=False)
        if cfg.styles:  # registered last and drawn by _init_weights: the others initialise as without styles
            self.style_emb = nn.Embedding.from_pretrained(torch.zeros(len(cfg.styles), C), freeze=False)
        self._init_weights()
        # Per ring slot, the rows of its S tokens, and which rows hold steps while the ring
        # fills (slot s newest: slots 0..s; row W-1, all of them, serves every step after).
        S, W = self.tokens_per_step, cfg.context
        self.register_buffer("slot_rows", torch.arange(S * W).view(W, S), persistent=False)
        self.register_buffer("fill_mask", (torch.arange(S * W) // S <= torch.arange(W)[:, None])[:, None],
                             persistent=False)                         # (W, 1, SW) bool
        self._layers_step = self._layers_step_eager

    def _init_weights(self) -> None:
        n_layer = self.cfg.n_layer_base + self.cfg.n_layer_head
        for name, p in self.named_parameters():
            if p.dim() >= 2:
                # GPT-2: residual output projections scaled by depth.
                last = name.endswith(("attn.proj.weight", "mlp.2.weight"))
                nn.init.normal_(p, 0.0, 0.02 / math.sqrt(2 * n_layer) if last else 0.02)
            elif name.endswith("bias") and "ln" not in name:
                nn.init.zeros_(p)

    @property
    def blocks(self) -> list[Block]:
        return [*self.base, *self.head]

    @property
    def lookahead(self) -> int:
        return self.cfg.lookahead_codes

    @property
    def token_dim(self) -> int:
        """Width of a step's music input: the extractor's token, then `beat_dim` beat-clock values."""
        return self.cfg.music_dim + self.cfg.beat_dim

    # --- training ---------------------------------------------------------------------

    def teacher_forcing(self, music: torch.Tensor, up: torch.Tensor, down: torch.Tensor | None,
                        start: bool = False):
        """Inputs and targets for chunks 1..N-1 of chunk-aligned music (B, N, M) and codes (B, N).

        Target chunk j takes music of chunk j - 1 + lookahead and the codes of chunk j - 1.
        Returns (music_in (B, N-1, M), up_in, down_in, up_target, down_target), each (B, N-1)
        (the lower ones None with one code stream).
        `start=True` replaces step 0's previous codes with START, teaching the model to
        begin without a seed.
        """
        N, la = up.shape[1], self.lookahead
        music_in = music[:, la:N - 1 + la]                             # (B, N-1, M)
        up_in = up[:, :-1].clone()                                     # (B, N-1)
        down_in = None if down is None else down[:, :-1].clone()
        if start:
            up_in[:, 0] = self.start_up
            if down_in is not None:
                down_in[:, 0] = self.start_down
        return music_in, up_in, down_in, up[:, 1:], (None if down is None else down[:, 1:])

    def _embed(self, music, up, down, style=None) -> torch.Tensor:
        m = step_linear(self.music_proj, music)                        # (B, T, C)
        if style is not None:                                          # (B,) or (B, T) style indices
            s = self.style_emb(style)                                  # (B, C) or (B, T, C)
            m = m + (s[:, None] if s.dim() == 2 else s)                # (B, T, C)
        streams = [m, self.tok_up(up)]
        if self.two_streams:
            streams.append(self.tok_down(down))
        tokens = torch.stack(streams, dim=2)                           # (B, T, S, C)
        return tokens.flatten(1, 2)                                    # (B, S T, C)

    def _logits(self, h: torch.Tensor):
        """h (B, T, S, C) -> logits at the upper and lower tokens (lower: None with one stream)."""
        h = self.ln_f(h[:, :, 1:])                                     # (B, T, S-1, C)
        down = step_linear(self.head_down, h[:, :, 1]) if self.two_streams else None
        return step_linear(self.head_up, h[:, :, 0]), down             # (B, T, K)

    def forward(self, music: torch.Tensor, up: torch.Tensor, down: torch.Tensor | None,
                style: torch.Tensor | None = None):
        """Teacher-forced logits. music (B, T, M): step t's music token; up, down (B, T): the
        codes of the previous step (START allowed); style (B,) or (B, T): style indices (a
        GPT with styles only). Returns (B, T, K_up), (B, T, K_down) for the codes of step t.
        T may exceed `context`: the banded mask keeps every window W.
        """
        self._check_inputs(music, up, down)
        self._check_style(style, music.shape[:2])
        B, T, _ = music.shape
        S = self.tokens_per_step
        x = self.drop(self._embed(music, up, down, style))             # (B, S T, C)
        step = torch.arange(S * T, device=x.device) // S               # (S T,) code step of each token
        # token i sees token j iff step(j) <= step(i) and step(i) - step(j) < W (all three streams)
        mask = (step[None, :] <= step[:, None]) & (step[:, None] - step[None, :] < self.cfg.context)
        cos, sin = rope_tables(torch.arange(T), self.head_dim, self.cfg.rope_base)
        cos, sin = (t.to(x).repeat_interleave(S, dim=0) for t in (cos, sin))  # (S T, hd)
        for block in self.blocks:
            x = block(x, cos, sin, mask)
        return self._logits(x.view(B, T, S, -1))

    def _check_inputs(self, music, up, down) -> None:
        if music.ndim != 3 or music.shape[2] != self.token_dim:
            raise MidgetError(f"gpt input: music must be (batch, steps, {self.token_dim}), "
                              f"got {tuple(music.shape)}")
        if (down is not None) != self.two_streams:
            raise MidgetError("gpt input: lower-body codes are needed by a two-stream GPT and refused "
                              "by a one-stream (whole-body) one")
        if up.shape != music.shape[:2] or (down is not None and down.shape != music.shape[:2]):
            shapes = f"{tuple(up.shape)}/{None if down is None else tuple(down.shape)}"
            raise MidgetError(f"gpt input: codes {shapes} do not match music steps {tuple(music.shape[:2])}")
        streams = [("upper", up, self.start_up)] + ([("lower", down, self.start_down)] if self.two_streams else [])
        for name, codes, k in streams:
            if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) > k):
                raise MidgetError(f"gpt input: {name} codes must lie in 0..{k} ({k} = START)")

    def _check_style(self, style: torch.Tensor | None, steps: tuple[int, int]) -> None:
        """style (B,) or (B, T) indices into `cfg.styles`; None exactly when the GPT has no styles."""
        names = self.cfg.styles
        if style is None:
            if names:
                raise MidgetError(f"gpt input: this GPT is style-conditioned ({', '.join(names)}): "
                                  "give a style index per sequence")
            return
        if not names:
            raise MidgetError("gpt input: this GPT has no styles; a style index is refused")
        if style.dtype not in (torch.int32, torch.int64) or tuple(style.shape) not in (steps[:1], tuple(steps)):
            raise MidgetError(f"gpt input: style must be integer indices (batch,) or (batch, steps) for "
                              f"{tuple(steps)}, got {style.dtype} {tuple(style.shape)}")
        if style.numel() and (int(style.min()) < 0 or int(style.max()) >= len(names)):
            raise MidgetError(f"gpt input: style indices must lie in 0..{len(names) - 1} ({', '.join(names)})")

    # --- generation -------------------------------------------------------------------

    @torch.inference_mode()
    def init_cache(self, batch: int) -> KVCache:
        """An empty cache for `batch` sessions; its buffers never grow."""
        p = self.ln_f.weight
        shape = (batch, self.cfg.n_head, self.tokens_per_step * self.cfg.context, self.head_dim)
        new = lambda: [p.new_zeros(shape) for _ in self.blocks]         # noqa: E731
        return KVCache(k=new(), v=new())

    @torch.inference_mode()
    def step(self, cache: KVCache, music_t: torch.Tensor, up_prev: torch.Tensor,
             down_prev: torch.Tensor | None, style: torch.Tensor | None = None):
        """Append one step (music_t (B, M), up_prev, down_prev (B,), style (B,) for a GPT
        with styles) and return the logits (B, K_up), (B, K_down) of its codes (lower: None
        with one stream). Runs as in eval mode (no dropout)."""
        W, S = self.cfg.context, self.tokens_per_step
        slot = cache.n % W
        self._check_style(style, (music_t.shape[0], 1))
        x = self._embed(music_t[:, None], up_prev[:, None],
                        None if down_prev is None else down_prev[:, None], style)  # (B, S, C)
        pos = torch.full((1,), float(cache.start + cache.n), dtype=torch.float64, device=x.device)
        cos, sin = (t.to(x) for t in rope_tables(pos, self.head_dim, self.cfg.rope_base))  # (1, hd)
        mask = self.fill_mask[min(cache.n, W - 1)]                     # (1, SW): the ring fills in order
        logits_up, logits_down = self._layers_step(x, cache.k, cache.v, self.slot_rows[slot], cos, sin, mask)
        cache.n += 1
        return logits_up, logits_down

    def _layers_step_eager(self, x, keys, values, rows, cos, sin, mask):
        """The blocks and heads of one step: x (B, S, C) -> logits (B, K_up), (B, K_down).
        Fixed shapes and no Python branching on values: `compile_step` makes it one graph."""
        for block, k, v in zip(self.blocks, keys, values):
            x = block.step(x, k, v, rows, cos, sin, mask)
        logits_up, logits_down = self._logits(x.view(x.shape[0], 1, self.tokens_per_step, -1))
        return logits_up[:, 0], (None if logits_down is None else logits_down[:, 0])

    @property
    def compiled(self) -> bool:
        return isinstance(self._layers_step, FixedStep)

    def compile_step(self) -> "CrossCondGPT":
        """torch.compile the layers of `step` (one graph per batch size, compiled on its
        first step: models/__init__.py FixedStep; the same results within float rounding,
        the tests compare them)."""
        self._layers_step = FixedStep(self._layers_step_eager)
        return self

    def seal_step(self) -> None:
        """Compile no more graphs (models/__init__.py FixedStep.seal)."""
        seal_steps(self)


def _check_config(cfg: GPTConfig) -> None:
    problems = []
    if cfg.n_embd % cfg.n_head or (cfg.n_embd // cfg.n_head) % 2:
        problems.append(f"n_embd {cfg.n_embd} must split into {cfg.n_head} heads of even width")
    if cfg.lookahead_codes not in (0, 1):
        problems.append(f"lookahead_codes must be 0 or 1, got {cfg.lookahead_codes}")
    if cfg.beat_dim < 0:
        problems.append(f"beat_dim must be 0 or more, got {cfg.beat_dim}")
    if not all(isinstance(n, str) and n for n in cfg.styles) or len(set(cfg.styles)) != len(cfg.styles):
        problems.append(f"styles must be distinct non-empty names, got {list(cfg.styles)}")
    if cfg.context < 1 or cfg.n_layer_base < 0 or cfg.n_layer_head < 0 \
            or cfg.n_layer_base + cfg.n_layer_head < 1:
        problems.append("context and the layer count must be at least 1")
    if problems:
        raise MidgetError(f"gpt config: {problems[0]}")


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
