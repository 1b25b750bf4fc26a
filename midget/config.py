"""Dataclass configs and the presets "paper", "small", "tiny".

Every checkpoint and bundle stores these as plain dicts; they are rebuilt with
`load_config(Cls, saved)`, which fails loudly (naming the field) on unknown or
missing keys, like nanoGPT's GPTConfig and whisper's ModelDimensions.

Rates are tied by construction: audio at `FeatureConfig.sample_rate` = 30720 Hz
with hop 512 gives 60 feature frames a second, one per motion frame; the VQ-VAE
and the music extractor downsample by 2**3 = 8, so one code covers 8 frames.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field

from midget.errors import MidgetError

FPS = 60
SAMPLE_RATE = 30720
HOP = 512
assert SAMPLE_RATE // HOP == FPS and SAMPLE_RATE % HOP == 0
CODE_FRAMES = 8  # frames per code: 3 stride-2 stages


@dataclass(frozen=True)
class FeatureConfig:
    """The causal music frontend (midget/audio/features.py)."""
    sample_rate: int = SAMPLE_RATE
    hop: int = HOP
    win: int = 2048            # analysis window (samples at sample_rate)
    n_mels: int = 24           # log-mel bands
    mel_fmin: float = 30.0     # Hz, edges of the log-mel filterbank
    mel_fmax: float = 15000.0
    n_mfcc: int = 20
    onset_method: str = "specflux"  # aubio.onset descriptor
    tempo_method: str = "default"   # aubio.tempo onset descriptor
    tempogram_seconds: float = 5.0
    tempogram_bins: int = 32   # lags covering bpm_min..bpm_max
    bpm_min: float = 60.0
    bpm_max: float = 240.0
    silence_db: float = -70.0  # frame RMS (dBFS) below which a frame counts as silent
    beat_hold_s: float = 2.0   # beat flags stop this long after the last non-silent frame
    beat_phase_window: int = 8       # beats scored when fitting the beat grid's phase (0: aubio's grid)
    beat_phase_margin: float = 1.5   # score ratio that moves the beat grid to another phase
    beat_bpm_min: float = 80.0       # slower tracker tempi are doubled (half-tempo locks)
    beat_tracker: str = "grid"       # beat flags: "grid" (aubio's period, fitted phase) or "pll" (phase-locked loop)

    @property
    def fps(self) -> float:
        return self.sample_rate / self.hop


@dataclass(frozen=True)
class VQVAEConfig:
    """One config for both halves (upper 45 values, lower 27 + root)."""
    width: int = 512           # conv channels
    depth: int = 3             # residual blocks per stage
    dilation_growth: int = 3
    stages: int = 3            # stride-2 stages: 2**3 = 8 frames per code
    code_dim: int = 512
    n_codes: int = 512
    decay: float = 0.99        # EMA codebook decay
    beta: float = 0.02         # commitment weight
    dead_code_threshold: float = 1.0  # EMA cluster size below which a code is restarted
    causal: bool = True        # left-padded decoder (and encoder): live presets
    encoder_lookahead: bool = False  # the encoder's padding symmetric even when causal: it sees the
                               # frames after its chunk too (it makes training targets and seeds,
                               # never runs live); the decoder stays causal
    w_vel: float = 1.0         # reconstruction weights: positions + velocity + acceleration
    w_acc: float = 1.0
    rec_loss: str = "l1"       # "l1" (the reference code) or "l2" (the paper's notation)
    codebook_init: str = "kmeans++"  # seeding from the first batch: "kmeans++" or "random"
    pose: str = "joints"       # decoder output: "joints" (free joint positions) or "rotations"
                               # (root + local 6D rotations, forward kinematics on SMPL's skeleton)
    w_rot: float = 1.0         # "rotations": weight of the L1 on the 6D rotations (data with rotations)
    w_contact: float = 0.0     # weight of the foot-contact loss (speed of the planted feet, m/s)
    w_timing: float = 0.0      # weight of the timing term: the decoded motion's dance-beat
                               # probability (losses.dance_beat_probability) against the real one's
    w_root: float = 0.0        # weight of an L1 term on the root's x/z velocity slots alone (2 of
                               # the 72 features: without it the codes leave the travel out)


@dataclass(frozen=True)
class MusicConfig:
    """The learned music feature extractor (midget/models/music.py).

    Its output has `width` channels, so `GPTConfig.music_dim` equals `width`.
    """
    in_dim: int = 0            # frontend feature dimension, filled from FeatureConfig
    width: int = 512           # conv channels and output width
    depth: int = 3             # residual blocks after each stride-2 stage
    dilation_growth: int = 3   # dilations 1, 3, 9, ... inside a residual stack
    stages: int = 3            # stride-2 stages: 2**3 = 8 frames per code step
    kernel: int = 3
    causal: bool = True        # left-padded convolutions: live presets


@dataclass(frozen=True)
class GPTConfig:
    """The cross-conditional GPT (midget/models/gpt.py)."""
    n_layer_base: int = 6
    n_layer_head: int = 6
    n_head: int = 12
    n_embd: int = 768
    context: int = 30          # code steps in the attention window
    dropout: float = 0.1
    n_codes_up: int = 512
    n_codes_down: int = 512
    music_dim: int = 512       # width of the extractor's output (MusicConfig.width)
    lookahead_codes: int = 0   # music token of step t is chunk t-1+lookahead (see gpt.py)
    rope_base: float = 10000.0  # rotary position frequencies over the code-step index
    beat_dim: int = 0          # beat-clock values appended to each music token (0: none; see beatguide.beat_inputs)
    styles: tuple[str, ...] = ()  # style names, one learned embedding each added to the music token
                                  # (empty: no style input; midget/style.py)

    def __post_init__(self):
        object.__setattr__(self, "styles", tuple(self.styles))


@dataclass(frozen=True)
class TrainConfig:
    lr: float = 3e-4
    betas: tuple[float, float] = (0.5, 0.999)
    batch: int = 32
    steps: int = 10000
    window: int = 240          # frames per training window (30 codes)
    stride: int = 8            # frames between window starts
    beat_align_weight: float = 1.0
    code_noise: float = 0.0    # stage 2: chance that a previous-code input is replaced by a random code
    self_feed: float = 0.0     # stage 2: chance that a previous-code input is the GPT's own draw for that
                               # chunk (a first, gradient-free pass), so it learns to go on from its own samples
    val_every: int = 500
    ckpt_every: int = 1000
    seed: int = 0
    single_step: bool = False  # stage 2: loss on each window's last code only (ablation "Single Generated")

    def __post_init__(self):
        object.__setattr__(self, "betas", tuple(self.betas))


@dataclass(frozen=True)
class AblationConfig:
    """The model-structure switches of the paper's ablations (Table 2); all True is MIDGET.

    The training-only ablations live where their setting already is: "w/o L_BA" is
    `TrainConfig.beat_align_weight = 0`, "Single Generated" is `TrainConfig.single_step`,
    and the music lookahead is `GPTConfig.lookahead_codes`. docs/ablations.md defines
    each variant; a config saved without this field loads with every switch on.
    """
    vqvae: bool = True          # False: the GPT regresses continuous pose chunks (w/o VQ-VAE)
    two_codebooks: bool = True  # False: one whole-body VQ-VAE and code stream (w/o upper/lower)
    extractor: bool = True      # False: a chunk's feature frames stacked, not learned (w/o Extractor)

    def __post_init__(self):
        if not self.vqvae and not self.two_codebooks:
            raise MidgetError("ablation: two_codebooks=False needs the VQ-VAE (vqvae=False has no codebook)")


@dataclass(frozen=True)
class ModelConfig:
    """All parts of a model; what a bundle stores."""
    preset: str = "paper"
    features: FeatureConfig = field(default_factory=FeatureConfig)
    vqvae: VQVAEConfig = field(default_factory=VQVAEConfig)
    music: MusicConfig = field(default_factory=MusicConfig)
    gpt: GPTConfig = field(default_factory=GPTConfig)
    vqvae_train: TrainConfig = field(default_factory=lambda: TrainConfig(lr=3e-5))
    gpt_train: TrainConfig = field(default_factory=TrainConfig)
    ablation: AblationConfig = field(default_factory=AblationConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        return load_config(cls, d)


def load_config(cls, saved: dict, where: str = "config"):
    """Rebuild a (nested) config dataclass from a saved dict; unknown or missing keys fail."""
    if not isinstance(saved, dict):
        raise MidgetError(f"{where}: expected a mapping for {cls.__name__}, got {type(saved).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise MidgetError(f"{where}: unknown field {unknown[0]!r} for {cls.__name__}")
    kwargs = {}
    for name, value in saved.items():
        ftype = fields[name].type
        sub = _CONFIG_TYPES.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        kwargs[name] = load_config(sub, value, f"{where}.{name}") if sub else value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise MidgetError(f"{where}: {exc}") from None


_CONFIG_TYPES = {c.__name__: c for c in (FeatureConfig, VQVAEConfig, MusicConfig, GPTConfig, TrainConfig,
                                           AblationConfig)}


def gpt_window(context: int) -> int:
    """GPT training window in frames: 2 * context + 1 code steps, so the banded attention
    window (context steps) actually slides during training as it does in generation
    (with windows of `context` steps or fewer, deep layers would never meet keys that
    carry history from before their window). The paper trained on 240 frames."""
    return CODE_FRAMES * (2 * context + 1)


def _paper() -> ModelConfig:
    return ModelConfig(preset="paper", gpt_train=TrainConfig(window=gpt_window(30), stride=16))


def _small() -> ModelConfig:
    # Sized to run live on a 2-core CPU with headroom (one step well under 10 ms).
    return ModelConfig(
        preset="small",
        vqvae=VQVAEConfig(width=128, depth=2, code_dim=128, n_codes=256),
        music=MusicConfig(width=128, depth=2),
        gpt=GPTConfig(n_layer_base=3, n_layer_head=3, n_head=4, n_embd=192, context=30,
                      n_codes_up=256, n_codes_down=256, music_dim=128),
        vqvae_train=TrainConfig(lr=3e-4, batch=32, steps=4000),
        gpt_train=TrainConfig(lr=3e-4, batch=32, steps=4000, window=gpt_window(30), stride=16),
    )


def _tiny() -> ModelConfig:
    # For tests: trains in seconds.
    return ModelConfig(
        preset="tiny",
        features=FeatureConfig(),
        vqvae=VQVAEConfig(width=32, depth=1, code_dim=32, n_codes=32, decay=0.9),
        music=MusicConfig(width=32, depth=1),
        gpt=GPTConfig(n_layer_base=1, n_layer_head=1, n_head=2, n_embd=32, context=8,
                      dropout=0.0, n_codes_up=32, n_codes_down=32, music_dim=32),
        vqvae_train=TrainConfig(lr=1e-3, batch=32, steps=200, window=64, stride=16, val_every=100, ckpt_every=100),
        gpt_train=TrainConfig(lr=1e-3, batch=8, steps=200, window=gpt_window(8), stride=16, val_every=100,
                              ckpt_every=100),
    )


PRESETS = {"paper": _paper, "small": _small, "tiny": _tiny}


def preset(name: str) -> ModelConfig:
    """The named preset; the error lists the available names."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise MidgetError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}") from None
