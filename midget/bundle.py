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

import hashlib
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midget import __version__
from midget.config import ModelConfig
from midget.errors import MidgetError

FORMAT = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
CONFIG_FILE, WEIGHTS_FILE = "bundle.json", "model.safetensors"
PARTS = ("vqvae", "music", "gpt")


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


def build_models(cfg: ModelConfig):
    """Fresh (randomly initialised) models for a config."""
    from midget.models.gpt import CrossCondGPT
    from midget.models.music import MusicExtractor
    from midget.models.vqvae import MotionVQVAE
    return MotionVQVAE(cfg.vqvae), MusicExtractor(cfg.music), CrossCondGPT(cfg.gpt)


def available() -> list[str]:
    """Names of the bundles shipped with the package."""
    if not WEIGHTS_DIR.is_dir():
        return []
    return sorted(p.name for p in WEIGHTS_DIR.iterdir() if (p / CONFIG_FILE).is_file())


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    """Refuse what is not a safetensors file before handing it to the parser."""
    with open(path, "rb") as f:
        head = f.read(9)
    if head[:2] == b"\x80\x04" or head[:1] == b"\x80" or head.startswith(b"PK"):
        raise MidgetError(f"{path}: is a pickle/zip archive, not safetensors; refusing to load it")
    if len(head) < 9:
        raise MidgetError(f"{path}: truncated (no safetensors header)")
    (n,) = struct.unpack("<Q", head[:8])
    if head[8:9] != b"{" or n > path.stat().st_size - 8:
        raise MidgetError(f"{path}: not a safetensors file (bad header)")


def load_bundle(name_or_path="default", device: str | torch.device = "cpu", verify: bool = True) -> Bundle:
    """Load a bundle by shipped name or directory path; checksum verified, strict weights."""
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
    cfg = ModelConfig.from_dict(meta["config"])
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
    vqvae, music, gpt = build_models(cfg)
    for part, model in zip(PARTS, (vqvae, music, gpt)):
        sd = {k[len(part) + 1:]: v for k, v in tensors.items() if k.startswith(part + ".")}
        load_state_strict(model, sd, f"{wpath}: {part}")
    stats = {k[6:]: v for k, v in tensors.items() if k.startswith("stats.")}
    return Bundle(cfg, vqvae, music, gpt, stats, meta.get("info", {}), d).to(device).eval()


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
