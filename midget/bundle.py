"""Complete models on disk: VQ-VAE + music extractor + GPT + configs + statistics.

A bundle is a directory with two files:

- ``bundle.json``: format version, the package version that wrote it, the full
  `ModelConfig` (preset, features, vqvae, music, gpt, training), free-form `info`
  (training data, seed, metrics) and the SHA-256 of the weights file.
- ``model.safetensors``: every tensor, named ``vqvae.*``, ``music.*``, ``gpt.*`` for
  the three models' state dicts and ``stats.*`` for the normalisation statistics
  (motion and music-feature mean/std).

Loading never unpickles: safetensors holds raw tensors only, and a file that is
not one (a renamed pickle, a truncated download) is refused with its name. Named
bundles ship inside the package under ``midget/weights/NAME/`` (whisper's model
table); `load_bundle` takes a name or a path and its error lists the names.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midget import __version__
from midget.audio.features import feature_dim
from midget.checksum import sha256
from midget.config import ModelConfig
from midget.errors import MidgetError
from midget.models.gpt import CrossCondGPT
from midget.models.int8 import Int8Linear, quantize_int8
from midget.models.music import MusicExtractor, MusicStack
from midget.models.pose_regressor import ChunkPoses, PoseRegressionGPT
from midget.models.vqvae import MotionVQVAE
from midget.options import PRECISIONS as PRECISION_NAMES

FORMAT = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
CONFIG_FILE, WEIGHTS_FILE = "bundle.json", "model.safetensors"
PARTS = ("vqvae", "music", "gpt")
MAX_HEADER = 100_000_000            # safetensors' own limit on the JSON header (bytes)
# First bytes of pickles: PROTO (protocol 2+), or the opcodes protocols 0/1 start with.
PICKLE_FIRST_BYTES = (b"\x80", b"(", b"c", b"]", b"}", b"l", b"d", b"N", b"I")
# Inference precision. bf16 and fp16 change only the GPT (the music extractor and the
# decoder stay float32: they are small, and the joints keep full precision); fp16 only on
# CUDA. int8 (CPU only, for the larger presets' memory traffic): the
# linear layers of the GPT and the music extractor, and the streaming decoder's layers, get
# int8 weights (one scale per output channel) and quantize their inputs on the fly (torch's
# dynamic quantization, fbgemm), so a step reads a quarter of the bytes; the training-time
# decoder stays float32. It cannot be undone on the same bundle.
PRECISIONS = dict(zip(PRECISION_NAMES, (torch.float32, torch.bfloat16, torch.float16, torch.qint8)))


@dataclass
class Bundle:
    cfg: ModelConfig
    vqvae: torch.nn.Module
    music: torch.nn.Module
    gpt: torch.nn.Module
    stats: dict[str, torch.Tensor]          # motion_mean/std, feat_mean/std
    info: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def name(self) -> str:
        if self.path is None:
            return "(unsaved)"
        return self.path.name if self.path.parent == WEIGHTS_DIR else str(self.path)

    def eval(self) -> "Bundle":
        for m in (self.vqvae, self.music, self.gpt):
            m.eval()
        return self

    def to(self, device) -> "Bundle":
        for m in (self.vqvae, self.music, self.gpt):
            m.to(device)
        self.stats = {k: v.to(device) for k, v in self.stats.items()}
        return self

    @property
    def precision(self) -> str:
        if any(isinstance(m, Int8Linear) for m in self.gpt.modules()):
            return "int8"
        dtype = next(self.gpt.parameters()).dtype
        return next(k for k, v in PRECISIONS.items() if v == dtype)

    def set_precision(self, precision: str) -> "Bundle":
        """Run the GPT in fp32, bf16 or fp16 (CUDA only); `DanceSession` follows it."""
        check_precision(precision, next(self.gpt.parameters()).device)
        current = self.precision
        if current == "int8" or precision == "int8":
            if current != precision and current != "fp32":
                raise MidgetError(f"--precision: a bundle in {current} cannot become {precision}; load it again")
            if precision == "int8" and current != "int8":
                if self.gpt.compiled:
                    raise MidgetError("--precision int8: the steps are compiled already; choose the precision first")
                quantize_int8(self.gpt, self.music)
                self.vqvae.stream_int8 = True     # the live decode step (models/stream_decoder.py)
            return self
        self.gpt.to(PRECISIONS[precision])
        return self

    def compile_step(self) -> "Bundle":
        """torch.compile the streaming steps of the GPT, the music extractor and the decoder
        (each one fixed-shape graph, compiled on a session's first step: seconds, once per
        number of dancers); a session's dance is the same within float rounding. Not int8."""
        check_precision(self.precision, next(self.gpt.parameters()).device, compile=True)
        for m in (self.gpt, self.music, self.vqvae):
            if hasattr(m, "compile_step"):      # the ablations' stand-ins have no streaming graph
                m.compile_step()
        return self

    def seal_compiled(self) -> "Bundle":
        """Compile nothing more: a step whose shapes have no graph yet (a number of dancers
        the warm-up did not run) runs eagerly instead (models/__init__.py FixedStep)."""
        for m in (self.gpt, self.music, self.vqvae):
            if hasattr(m, "seal_step"):         # as compile_step: the ablations' stand-ins have none
                m.seal_step()
        return self


def check_precision(precision: str, device: torch.device, compile: bool = False) -> None:
    """One-line errors for a precision (and `compile`) the device cannot run."""
    if precision not in PRECISIONS:
        raise MidgetError(f"--precision: expected {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "fp16" and device.type != "cuda":
        raise MidgetError("--precision fp16 needs a CUDA device (use bf16 on the CPU)")
    if precision == "int8" and device.type != "cpu":
        raise MidgetError("--precision int8 runs on the CPU (use bf16 or fp16 on CUDA)")
    if compile and precision == "int8":
        raise MidgetError("--compile: torch's int8 layers do not compile; use fp32, bf16 or fp16")


def build_models(cfg: ModelConfig):
    """Fresh (randomly initialised) models for a config; `cfg.ablation` picks the variant
    of each part (docs/ablations.md)."""
    vqvae, music, gpt = build_vqvae(cfg), build_music(cfg), build_gpt(cfg)  # this order: the same init
    if gpt.cfg.music_dim != music.out_dim:
        raise MidgetError(f"config gpt.music_dim: {gpt.cfg.music_dim}, but the music part "
                          f"({type(music).__name__}) gives {music.out_dim} values a step")
    return vqvae, music, gpt


def build_vqvae(cfg: ModelConfig) -> torch.nn.Module:
    """The motion part: the upper/lower VQ-VAE, a whole-body one, or (no VQ-VAE) ChunkPoses."""
    if not cfg.ablation.vqvae:
        if cfg.vqvae.pose != "joints":
            raise MidgetError(f"vqvae.pose={cfg.vqvae.pose!r} needs the VQ-VAE: the w/o VQ-VAE ablation "
                              "regresses joint features (vqvae.pose='joints')")
        return ChunkPoses(cfg.vqvae)
    return MotionVQVAE(cfg.vqvae, two_codebooks=cfg.ablation.two_codebooks)


def build_music(cfg: ModelConfig) -> torch.nn.Module:
    """The music part: the learned extractor, or the stacked frames of the "w/o Extractor" ablation."""
    return MusicExtractor(cfg.music) if cfg.ablation.extractor else MusicStack(cfg.music)


def build_gpt(cfg: ModelConfig) -> torch.nn.Module:
    """The GPT: over codes (one or two streams), or regressing pose chunks without a VQ-VAE."""
    if cfg.ablation.two_codebooks != (cfg.gpt.n_codes_down > 0):
        raise MidgetError(f"config gpt.n_codes_down: {cfg.gpt.n_codes_down} does not fit "
                          f"ablation.two_codebooks={cfg.ablation.two_codebooks} (0 means one code stream)")
    if not cfg.ablation.vqvae:
        return PoseRegressionGPT(cfg.gpt)
    return CrossCondGPT(cfg.gpt)


def available() -> list[str]:
    """Names of the bundles shipped with the package."""
    if not WEIGHTS_DIR.is_dir():
        return []
    return sorted(p.name for p in WEIGHTS_DIR.iterdir() if (p / CONFIG_FILE).is_file())


def save_bundle(bundle: Bundle, directory) -> Path:
    """Write bundle.json + model.safetensors into `directory` (created)."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
        tensors = {f"{part}.{k}": v.detach().cpu().contiguous()
                   for part in PARTS for k, v in getattr(bundle, part).state_dict().items()}
        tensors.update({f"stats.{k}": v.detach().cpu().contiguous() for k, v in bundle.stats.items()})
        tmp = d / (WEIGHTS_FILE + ".tmp")
        save_file(tensors, str(tmp))
        tmp.replace(d / WEIGHTS_FILE)
        meta = {"format": FORMAT, "version": __version__, "config": bundle.cfg.to_dict(),
                "info": bundle.info, "sha256": sha256(d / WEIGHTS_FILE)}
        (d / CONFIG_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        raise MidgetError(f"{d}: cannot write bundle ({exc.strerror})") from None
    bundle.path = d
    return d


def read_info(name_or_path) -> dict:
    """A bundle's info from its bundle.json alone (no weights read)."""
    path = resolve(name_or_path) / CONFIG_FILE
    try:
        return json.loads(path.read_text()).get("info", {})
    except (OSError, ValueError, AttributeError) as exc:
        raise MidgetError(f"{path}: cannot read the bundle's config ({exc})") from None


def update_info(directory, **fields) -> dict:
    """Set fields of a saved bundle's info (bundle.json; the weights and their checksum are
    untouched), e.g. the beat guidance it dances with by default (``beat_guide=0``); returns
    the new info."""
    path = Path(directory) / CONFIG_FILE
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MidgetError(f"{path}: cannot read the bundle's config ({exc})") from None
    meta["info"] = {**meta.get("info", {}), **fields}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return meta["info"]


def resolve(name_or_path) -> Path:
    p = Path(name_or_path)
    if (p / CONFIG_FILE).is_file():
        return p
    if isinstance(name_or_path, str) and "/" not in name_or_path and (WEIGHTS_DIR / name_or_path / CONFIG_FILE).is_file():
        return WEIGHTS_DIR / name_or_path
    if p.exists():
        raise MidgetError(f"{p}: not a bundle directory (no {CONFIG_FILE})")
    names = ", ".join(available()) or "none shipped"
    raise MidgetError(f"no bundle named or at {str(name_or_path)!r}; available: {names}")


def _check_safetensors(path: Path) -> None:
    """Refuse what is not a safetensors file before handing it to the parser.

    A pickle (any protocol) or a zip archive (torch.save) renamed to .safetensors is
    refused from its first bytes, never parsed; a file cut short is named as truncated
    (its header says how many bytes of tensors follow).
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(9)
        n = struct.unpack("<Q", head[:8])[0] if len(head) >= 8 else 0
        if head[8:9] != b"{" or n > MAX_HEADER:   # not a safetensors header: say what it is
            if head[:1] in PICKLE_FIRST_BYTES or head.startswith(b"PK"):
                raise MidgetError(f"{path}: is a pickle/zip archive, not safetensors; refusing to load it")
            if len(head) < 9:
                raise MidgetError(f"{path}: not a safetensors file (truncated: no header)")
            raise MidgetError(f"{path}: not a safetensors file (bad header)")
        if n > size - 8:
            raise MidgetError(f"{path}: not a safetensors file (truncated: the header alone needs "
                              f"{n + 8} bytes, the file has {size})")
        f.seek(8)
        try:
            header = json.loads(f.read(n))
            end = max((int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"),
                      default=0)
        except (ValueError, TypeError, KeyError, IndexError, AttributeError):
            raise MidgetError(f"{path}: not a safetensors file (unreadable header)") from None
    if 8 + n + end > size:
        raise MidgetError(f"{path}: not a safetensors file (truncated: {size} bytes, its header "
                          f"describes {8 + n + end})")


def load_bundle(name_or_path="default", device: str | torch.device = "cpu", verify: bool = True,
                precision: str = "fp32") -> Bundle:
    """Load a bundle by shipped name or directory path; checksum verified, strict weights;
    the GPT in `precision` (see `Bundle.set_precision`)."""
    d = resolve(name_or_path)
    try:
        meta = json.loads((d / CONFIG_FILE).read_text())
    except (OSError, ValueError) as exc:
        raise MidgetError(f"{d / CONFIG_FILE}: unreadable bundle config ({exc})") from None
    if not isinstance(meta, dict):
        raise MidgetError(f"{d / CONFIG_FILE}: expected a JSON object")
    for key in ("format", "config", "sha256"):
        if key not in meta:
            raise MidgetError(f"{d / CONFIG_FILE}: missing field {key!r}")
    if meta["format"] != FORMAT:
        raise MidgetError(f"{d / CONFIG_FILE}: bundle format {meta['format']} (this version reads {FORMAT})")
    try:
        cfg = ModelConfig.from_dict(meta["config"])
    except MidgetError as exc:
        raise MidgetError(f"{d / CONFIG_FILE}: {exc}") from None
    wpath = d / WEIGHTS_FILE
    if not wpath.is_file():
        raise MidgetError(f"{wpath}: missing weights file")
    _check_safetensors(wpath)
    if verify and sha256(wpath) != meta["sha256"]:
        raise MidgetError(f"{wpath}: checksum mismatch (file changed or damaged since the bundle was written)")
    try:
        tensors = load_file(str(wpath))
    except (SafetensorError, OSError, ValueError) as exc:
        raise MidgetError(f"{wpath}: cannot read weights ({exc})") from None
    try:
        vqvae, music, gpt = build_models(cfg)
    except (TypeError, ValueError, ZeroDivisionError, RuntimeError) as exc:
        raise MidgetError(f"{d / CONFIG_FILE}: the config does not describe a buildable model "
                          f"({type(exc).__name__}: {exc})") from None
    where = f"{wpath} (config: preset {cfg.preset!r})"
    for part, model in zip(PARTS, (vqvae, music, gpt)):
        sd = {k[len(part) + 1:]: v for k, v in tensors.items() if k.startswith(part + ".")}
        load_state_strict(model, sd, f"{where}: {part}")
    stats = {k[6:]: v for k, v in tensors.items() if k.startswith("stats.")}
    _check_tensors(wpath, tensors, stats, cfg)
    bundle = Bundle(cfg, vqvae, music, gpt, stats, meta.get("info", {}), d).to(device).eval()
    return bundle.set_precision(precision)


def _check_tensors(wpath: Path, tensors: dict, stats: dict, cfg: ModelConfig) -> None:
    """Refuse non-finite weights and missing or mis-sized feature statistics: either would
    only show later, as a dancer that never appears or a KeyError deep in generation."""
    for k, v in tensors.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise MidgetError(f"{wpath}: tensor {k!r} holds NaN or Inf values (damaged or diverged weights)")
    d = feature_dim(cfg.features)            # the session normalises the frontend's frames
    for k in ("feat_mean", "feat_std"):
        if k not in stats:
            raise MidgetError(f"{wpath}: missing tensor 'stats.{k}' (music-feature statistics)")
        if tuple(stats[k].shape) != (d,):
            raise MidgetError(f"{wpath}: tensor 'stats.{k}' has shape {tuple(stats[k].shape)}, "
                              f"the music frontend gives ({d},)")
    if not bool((stats["feat_std"] > 0).all()):
        raise MidgetError(f"{wpath}: tensor 'stats.feat_std' has values <= 0")


def load_state_strict(model: torch.nn.Module, sd: dict, where: str) -> None:
    """load_state_dict(strict=True) with a one-line error naming the first missing,
    unexpected or mis-shaped tensor (in the model's order: the earliest layer first)."""
    own = model.state_dict()
    missing = [k for k in own if k not in sd]
    unexpected = sorted(set(sd) - set(own))
    if missing:
        raise MidgetError(f"{where}: missing tensor {missing[0]!r} ({len(missing)} missing)")
    if unexpected:
        raise MidgetError(f"{where}: unexpected tensor {unexpected[0]!r} ({len(unexpected)} unexpected)")
    for k in own:
        if own[k].shape != sd[k].shape:
            raise MidgetError(f"{where}: tensor {k!r} has shape {tuple(sd[k].shape)}, "
                              f"the model expects {tuple(own[k].shape)}")
    model.load_state_dict(sd, strict=True)
