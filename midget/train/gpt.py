"""Stage 2: train the music extractor + cross-conditional GPT over a frozen VQ-VAE.
build -> loop -> validate -> checkpoint, as stage 1 (`midget.train.vqvae`).

Per batch of paired windows (motion, music features, music-beat target):
- the frozen VQ-VAE encodes the (augmented) motion into code pairs (teacher targets);
- the extractor turns the normalised music features into one token per chunk;
- the GPT, teacher-forced, gives logits for the codes of chunks 1..N-1;
- loss = CE(upper) + CE(lower) + lambda * beat-align (paper Eq. 7-8): the GPT's
  probabilities go through the straight-through estimator into the frozen decoder, the
  decoded joints give a dance-beat probability per frame, compared with the music
  beats. Its gradient reaches the GPT and the extractor; the VQ-VAE has no gradient
  and never changes.

Ablations (docs/ablations.md) change these pieces: one whole-body code stream (no lower
CE term); stacked music frames instead of the extractor; `single_step`, where only each
window's last code is a target and the beat-align loss sees the real chunks before it;
and, without a VQ-VAE (`vqvae_run=None`), the GPT regresses pose chunks, trained with the
reconstruction loss and the beat-align loss on its predicted joints.

Style (`styles=True`, `midget train gpt --styles`): the GPT gets a learned embedding per
style of the corpus (`GPTConfig.styles`: every style the names of its train, val and test
splits carry, sorted; `midget.data.genres.style_of`), and every window the one of its sequence, so
a session can ask for a style (midget/generate.py). A style only val or test have keeps its
initial embedding.

A run directory holds metrics.jsonl, checkpoints/ (extractor + GPT + feature
statistics; resumable) and, when training ends, ``bundle/``: the complete model
(`midget.bundle`), which `load_bundle(RUN_DIR/bundle)` and the CLI's --bundle take.
Validation reports CE, code accuracy and the Beat Align Score of free-running
generations (`DanceSession`) on the val songs.

Augmentation follows stage 1: the motion is mirrored/rotated only when the VQ-VAE was
trained on mirrored/rotated motion. Motion is kept in the world frame, so a rotated
dance is motion a VQ-VAE trained without augmentation never saw; its codes for it are
codes it gives no real dance, and a GPT taught on them learns another code language
than the one generation speaks (on the tiny synthetic corpus: teacher-forced CE 0.65
on rotated windows against 2.1 on the real ones, and dances that ignore the music).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from midget import losses
from midget.audio.features import BEAT_FLAG, BEAT_TRACKERS, column, feature_dim
from midget.audio.io import load_audio
from midget.beatguide import BEAT_INPUTS
from midget.beats import beat_align_score, beat_frames_from_flags, clip_to_motion, load_beats_json, motion_beats
from midget.bundle import (WEIGHTS_FILE, Bundle, build_gpt, build_music, load_bundle, load_state_strict,
                           save_bundle, sha256)
from midget.config import CODE_FRAMES, AblationConfig, ModelConfig, TrainConfig, preset
from midget.data import paired as P
from midget.data import windows as W
from midget.data.aistpp import AISTDataset
from midget.data.genres import corpus_styles, style_of
from midget.data.provenance import provenance
from midget.errors import MidgetError
from midget.generate import generate
from midget.models.pose_regressor import ChunkPoses
from midget.options import GenerationOptions
from midget.train import loop as L
from midget.train.vqvae import load_vqvae

VAL_SECONDS = 20.0   # free-running validation: the first seconds of each val song
VAL_SONGS = 8
GUIDE_INFO = ("beat_guide", "guide_jerk")   # how a bundle is guided: a fine-tune keeps its init's


class MusicToDance(nn.Module):
    """The trainable part of stage 2: extractor + GPT, and the music feature statistics."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.music = build_music(cfg)
        self.gpt = build_gpt(cfg)
        d = cfg.music.in_dim
        self.register_buffer("feat_mean", torch.zeros(d))
        self.register_buffer("feat_std", torch.ones(d))

    def forward(self, feats: torch.Tensor, up: torch.Tensor, down: torch.Tensor | None, code_noise: float = 0.0,
                beat_in: torch.Tensor | None = None, style: torch.Tensor | None = None, self_feed: float = 0.0):
        """feats (B, W, D) raw frontend features, codes (B, N) -> logits for chunks 1..N-1
        (without a VQ-VAE: pose chunks (B, N, 360 | 216) -> predicted chunks). A GPT with
        beat inputs takes them from beat_in (B, W, E), frame 8j holding chunk j's; a GPT with
        styles each window's style index from style (B,)."""
        tokens = self.music((feats - self.feat_mean) / self.feat_std)              # (B, N, M)
        music_in, up_in, down_in, up_t, down_t = self.gpt.teacher_forcing(tokens, up, down)
        if self.gpt.cfg.beat_dim:  # target chunk j's beat clock, as the session appends it
            beat = beat_in[:, ::CODE_FRAMES][:, 1:up.shape[1]]                      # (B, N-1, E)
            music_in = torch.cat([music_in, beat.to(music_in.dtype)], -1)           # (B, N-1, M + E)
        if self_feed > 0:   # the model's own draws as history: what it meets when it generates
            with torch.no_grad():
                own_up, own_down = self.gpt(music_in, up_in, down_in, style)            # (B, N-1, K)
            up_in = feed_own(up_in, own_up, self_feed)
            if down_in is not None:
                down_in = feed_own(down_in, own_down, self_feed)
        if code_noise > 0:  # corrupted history: the beat has to come from the music
            up_in = corrupt(up_in, code_noise, self.gpt.cfg.n_codes_up)
            if down_in is not None:
                down_in = corrupt(down_in, code_noise, self.gpt.cfg.n_codes_down)
        logits_up, logits_down = self.gpt(music_in, up_in, down_in, style)         # (B, N-1, K)
        return logits_up, logits_down, up_t, down_t


def feed_own(codes_in: torch.Tensor, logits: torch.Tensor, p: float) -> torch.Tensor:
    """History codes (B, T) with each entry t >= 1 replaced, with probability p, by a code drawn
    from the model's own distribution for that chunk, `logits` (B, T, K) at step t - 1."""
    probs = logits.float().softmax(-1)                                            # (B, T, K)
    own = torch.multinomial(probs.flatten(0, 1), 1).view(codes_in.shape)         # (B, T): a draw for chunk t + 1
    hit = torch.rand(codes_in.shape, device=codes_in.device) < p                  # (B, T)
    out = codes_in.clone()
    out[:, 1:] = torch.where(hit[:, 1:], own[:, :-1], codes_in[:, 1:])
    return out


def corrupt(codes: torch.Tensor, p: float, n_codes: int) -> torch.Tensor:
    """codes (B, T) with each entry replaced, with probability p, by a uniformly random code."""
    hit = torch.rand(codes.shape, device=codes.device) < p                        # (B, T)
    return torch.where(hit, torch.randint_like(codes, n_codes), codes)


@dataclass
class Run:
    cfg: ModelConfig
    train_cfg: TrainConfig
    rt: L.Runtime
    out: Path
    vqvae: nn.Module                 # the frozen VQ-VAE, or ChunkPoses without one
    model: MusicToDance
    step_model: nn.Module
    optimizer: torch.optim.Optimizer
    train: P.PairedWindows
    val: P.PairedWindows
    data_root: Path
    generator: torch.Generator
    settings: dict
    step: int = 0


# ----------------------------------------------------------------------------- build

def stage2_config(vq_cfg: ModelConfig, preset_cfg: ModelConfig, lookahead: int, beat_input: bool = False,
                  beat_tracker: str | None = None, styles: tuple[str, ...] = ()) -> ModelConfig:
    """The preset's extractor/GPT sized to the stage-1 VQ-VAE, the frontend and the
    ablation switches of `vq_cfg` (one code stream: n_codes_down = 0; stacked music
    frames: music_dim = 8 x the feature dimension); `beat_input`: the GPT also takes the beat
    clock's values (`beatguide.BEAT_INPUTS` per token); `beat_tracker` sets the frontend's;
    `styles`: the GPT's style names (midget/style.py)."""
    ab = vq_cfg.ablation
    features = vq_cfg.features if beat_tracker is None else dataclasses.replace(vq_cfg.features,
                                                                                beat_tracker=beat_tracker)
    music = dataclasses.replace(preset_cfg.music, in_dim=feature_dim(features))
    gpt = dataclasses.replace(preset_cfg.gpt, n_codes_up=vq_cfg.vqvae.n_codes,
                              n_codes_down=vq_cfg.vqvae.n_codes if ab.two_codebooks else 0,
                              music_dim=music.width if ab.extractor else CODE_FRAMES * music.in_dim,
                              lookahead_codes=lookahead, beat_dim=BEAT_INPUTS if beat_input else 0,
                              styles=tuple(styles))
    return dataclasses.replace(vq_cfg, features=features, music=music, gpt=gpt, gpt_train=preset_cfg.gpt_train)


def stage1(vqvae_run, ablation: AblationConfig | None, preset_name: str | None,
           device: torch.device) -> tuple[nn.Module | None, ModelConfig]:
    """The frozen stage-1 model and its config with the run's ablation switches.

    Without a VQ-VAE (``ablation.vqvae`` False) there is no stage-1 run: the config is the
    named preset's and the model (ChunkPoses) is made once the training data are loaded.
    The VQ-VAE switches of `ablation` must match the ones stage 1 was trained with.
    """
    if ablation is not None and not ablation.vqvae:
        if vqvae_run is not None or preset_name is None:
            raise MidgetError("ablation vqvae=False: stage 2 takes no VQ-VAE run, and needs a preset name")
        return None, dataclasses.replace(preset(preset_name), ablation=ablation)
    if vqvae_run is None:
        raise MidgetError("stage 2 needs a finished VQ-VAE run (--vqvae RUN_DIR)")
    vqvae = load_vqvae(vqvae_run, device)
    vq_cfg = ModelConfig.from_dict(json.loads((Path(vqvae_run) / "vqvae.json").read_text()))
    if ablation is not None:
        if ablation.two_codebooks != vq_cfg.ablation.two_codebooks:
            raise MidgetError(f"{Path(vqvae_run) / 'vqvae.json'}: trained with ablation.two_codebooks="
                              f"{vq_cfg.ablation.two_codebooks}, this run asks for {ablation.two_codebooks}")
        vq_cfg = dataclasses.replace(vq_cfg, ablation=ablation)
    return vqvae, vq_cfg


def build(vqvae_run, data: str, out, lookahead: int = 0, steps: int | None = None,
          batch: int | None = None, device: str = "cpu", resume: bool = False, cache_dir=None,
          augment: bool = True, seed: int | None = None, beat_weight: float | None = None,
          code_noise: float | None = None, single_step: bool | None = None,
          ablation: AblationConfig | None = None, preset_name: str | None = None,
          compile_model: bool = False, beat_input: bool = False, beat_tracker: str | None = None,
          styles: bool = False, init=None, workers: int = 1, progress: bool = False,
          self_feed: float | None = None) -> Run:
    rt = L.setup_runtime(device)
    vqvae, vq_cfg = stage1(vqvae_run, ablation, preset_name, rt.device)
    if lookahead not in (0, 1):
        raise MidgetError(f"--lookahead must be 0 or 1, got {lookahead}")
    if beat_tracker not in (None, *BEAT_TRACKERS):
        raise MidgetError(f"--beat-tracker must be one of {', '.join(BEAT_TRACKERS)}, got {beat_tracker!r}")
    cfg = stage2_config(vq_cfg, preset(vq_cfg.preset), lookahead, beat_input, beat_tracker)
    tc = L.dataclass_replace(cfg.gpt_train, steps=steps, batch=batch, seed=seed,
                             beat_align_weight=beat_weight, code_noise=code_noise, single_step=single_step,
                             self_feed=self_feed)
    cfg = dataclasses.replace(cfg, gpt_train=tc)
    if vqvae is None and (tc.code_noise > 0 or tc.self_feed > 0):
        raise MidgetError("--code-noise and --self-feed replace history codes; without a VQ-VAE there are none")
    out = Path(out)
    ckpt = L.check_run_start(out, resume, tc.batch, rt)

    augment = augment and (vqvae_run is None or stage1_augmented(vqvae_run) is not False)
    root = L.resolve_data(data, vq_cfg.preset, cache_dir, seed=tc.seed, rt=rt)
    if styles:  # one embedding per style of the corpus
        cfg = dataclasses.replace(cfg, gpt=dataclasses.replace(cfg.gpt, styles=corpus_styles_of(root)))
    feat_cache = out / "features" if not _writable(root) else None
    beat_la = lookahead if cfg.gpt.beat_dim else None
    if rt.is_main:  # analyse the music once; other ranks read the cache
        P.analyse_music(root, ("train", "val"), cfg.features, feat_cache, workers, progress)
    rt.barrier()
    st = cfg.gpt.styles or None
    train = P.load_paired(root, "train", tc.window, tc.stride, cfg.features, feat_cache, beat_la, st)
    val = P.load_paired(root, "val", tc.window, tc.window, cfg.features, feat_cache, beat_la, st)
    settings = {"data": str(root), "vqvae_run": None if vqvae_run is None else str(Path(vqvae_run).resolve()),
                "augment": augment, "world_size": rt.world_size}

    if vqvae is None:  # no VQ-VAE: the motion statistics come from this training split
        vqvae = ChunkPoses(cfg.vqvae)
        vqvae.set_normalisation(train.motion.stats(augmented=augment))
        vqvae.to(rt.device)
    for p in vqvae.parameters():
        p.requires_grad_(False)
    torch.manual_seed(tc.seed)
    model = MusicToDance(cfg)
    mean, std = train.feature_stats()
    model.feat_mean.copy_(mean)
    model.feat_std.copy_(std)
    if init is not None:  # fine-tune: start from a bundle's extractor and GPT (a resumed run: checked, then overwritten)
        settings["init"] = init_from_bundle(model, cfg, vqvae, init)
    model.to(rt.device)
    train.to(rt.device)  # on a GPU the batches are cut there (no host work between steps)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr, betas=tc.betas)
    generator = torch.Generator().manual_seed(tc.seed * 1000 + rt.rank)
    torch.manual_seed(tc.seed * 1000 + rt.rank + 1)
    run = Run(cfg, tc, rt, out, vqvae, model, model, optimizer, train, val, root, generator, settings)
    if ckpt is not None:
        L.resume_run(run, ckpt, "gpt_train")
    if rt.distributed:
        run.step_model = DistributedDataParallel(
            model, device_ids=[rt.local_rank] if rt.device.type == "cuda" else None)
    run.step_model = L.maybe_compile(run.step_model, compile_model)
    return run


def init_from_bundle(model: MusicToDance, cfg: ModelConfig, vqvae: nn.Module, init) -> dict:
    """Copy a bundle's music extractor, GPT and feature statistics into `model`. The bundle
    must be the same model (features, extractor, GPT) over the same VQ-VAE, so its codes mean
    what this run's targets mean. Returns what the run records of it: path, weights SHA-256 and
    the guidance settings of its info (GUIDE_INFO), which the run's bundle keeps."""
    b = load_bundle(init, verify=True)
    where = f"--init {b.path}"
    for part in ("features", "music", "gpt"):
        diff = L.first_difference(dataclasses.asdict(getattr(b.cfg, part)), dataclasses.asdict(getattr(cfg, part)),
                                  f"{part}.")
        if diff:
            raise MidgetError(f"{where}: not the model this run trains ({diff})")
    if isinstance(vqvae, ChunkPoses):
        raise MidgetError(f"{where}: fine-tuning needs the bundle's VQ-VAE run (--vqvae)")
    ours, theirs = vqvae.state_dict(), b.vqvae.state_dict()
    if ours.keys() != theirs.keys() or any(not torch.equal(ours[k].cpu(), theirs[k].cpu()) for k in ours):
        raise MidgetError(f"{where}: its VQ-VAE is not the --vqvae run's (its codes would mean something else)")
    load_state_strict(model.music, b.music.state_dict(), f"{where}: music")
    load_state_strict(model.gpt, b.gpt.state_dict(), f"{where}: gpt")
    model.feat_mean.copy_(b.stats["feat_mean"])
    model.feat_std.copy_(b.stats["feat_std"])
    return {"path": str(b.path), "sha256": sha256(b.path / WEIGHTS_FILE),
            "guide": {k: b.info[k] for k in GUIDE_INFO if k in b.info}}


def corpus_styles_of(root: Path) -> tuple[str, ...]:
    """Every style the names of a corpus's crossmodal splits carry, sorted (midget/data/genres.py)."""
    ds = AISTDataset(root)
    names = [n for split in ("train", "val", "test") if (Path(root) / "splits" / f"crossmodal_{split}.txt").is_file()
             for n in ds.names(split)]
    return corpus_styles(names)


def stage1_augmented(vqvae_run) -> bool | None:
    """Whether the VQ-VAE run trained on mirrored/rotated motion (the settings of its
    latest checkpoint); None when the run keeps no checkpoint to tell."""
    ckpt = L.latest_checkpoint(Path(vqvae_run))
    if ckpt is None:
        return None
    return bool(L.read_checkpoint_config(ckpt).get("augment", True))


def _writable(root: Path) -> bool:
    try:
        probe = Path(root) / ".write_probe"
        probe.write_text("")
        probe.unlink()
        return True
    except OSError:
        return False




# ----------------------------------------------------------------------------- loss

def batch_loss(run: Run, raw: torch.Tensor, feats: torch.Tensor, beats: torch.Tensor,
               model: nn.Module | None = None, beat_in: torch.Tensor | None = None,
               style: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
    """Loss of one batch (raw motion (B, W, 24, 3), feats (B, W, D), beats (B, W), beat
    inputs (B, W, E) for a GPT that takes them, style indices (B,) for a GPT with styles)."""
    vq, tc = run.vqvae, run.train_cfg
    if isinstance(vq, ChunkPoses):
        return regression_loss(run, raw, feats, beats, model, beat_in, style)
    with torch.no_grad():
        up, down = vq.encode(vq.normalisation.apply(W.raw_to_features(raw)))       # (B, N); down None: one stream
    noise, own = (tc.code_noise, tc.self_feed) if model is None else (0.0, 0.0)  # validation sees clean history
    logits_up, logits_down, up_t, down_t = (model or run.step_model)(feats, up, down, noise, beat_in, style, own)
    last = slice(-1, None) if tc.single_step else slice(None)  # single_step: one target per window
    ce_up = F.cross_entropy(logits_up[:, last].flatten(0, 1).float(), up_t[:, last].flatten())
    total = ce_up
    parts = {"ce_up": ce_up.detach()}
    if down_t is not None:
        ce_down = F.cross_entropy(logits_down[:, last].flatten(0, 1).float(), down_t[:, last].flatten())
        total = total + ce_down
        parts["ce_down"] = ce_down.detach()
    parts["acc_up"] = (logits_up[:, last].argmax(-1) == up_t[:, last]).float().mean()
    if down_t is not None:
        parts["acc_down"] = (logits_down[:, last].argmax(-1) == down_t[:, last]).float().mean()
    if tc.beat_align_weight > 0:
        probs = [None if lg is None else lg.float().softmax(-1) for lg in (logits_up, logits_down)]
        if tc.single_step:  # the real codes before the last chunk, the prediction at it
            probs = [None if p is None else teacher_then_last(p, t) for p, t in zip(probs, (up_t, down_t))]
        x = vq.decode_soft(*probs)                                                  # (B, 8(N-1), 72)
        joints = vq.features_to_joints(x)                                           # (B, 8(N-1), 24, 3)
        ba = losses.beat_align_loss(joints, beats[:, CODE_FRAMES:])
        total = total + tc.beat_align_weight * ba
        parts["beat_align"] = ba.detach()
    return total, parts


def teacher_then_last(probs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """probs (B, T, K) with every step but the last replaced by the one-hot real code
    target (B, T): what `single_step` decodes, so only the predicted chunk has a gradient."""
    real = F.one_hot(target[:, :-1], probs.shape[-1]).to(probs)                    # (B, T-1, K)
    return torch.cat([real, probs[:, -1:]], 1)                                      # (B, T, K)


def regression_loss(run: Run, raw: torch.Tensor, feats: torch.Tensor, beats: torch.Tensor,
                    model: nn.Module | None = None, beat_in: torch.Tensor | None = None,
                    style: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
    """Loss of the "w/o VQ-VAE" ablation: the predicted pose chunks against the real ones
    (the reconstruction loss), plus the beat-align loss on the predicted joints."""
    vq, tc = run.vqvae, run.train_cfg
    x = vq.normalisation.apply(W.raw_to_features(raw))                              # (B, W, 72)
    up, down = vq.encode(x)                                                         # (B, N, 360 | 216)
    pred_up, pred_down, _, _ = (model or run.step_model)(feats, up, down, 0.0, beat_in, style)  # (B, N-1, 360 | 216)
    pred, target = vq.decode(pred_up, pred_down), x[:, CODE_FRAMES:]                # (B, 8(N-1), 72)
    span = slice(None)
    if tc.single_step:  # only the last chunk is predicted; the real frames come before it
        pred = torch.cat([target[:, :-CODE_FRAMES], pred[:, -CODE_FRAMES:]], 1)
        span = slice(-CODE_FRAMES - 2, None)  # the chunk and the 2 frames its acceleration needs
    total, parts = vq.loss(pred[:, span], target[:, span])
    parts = {"rec": total.detach(), **parts}
    if tc.beat_align_weight > 0:
        ba = losses.beat_align_loss(vq.features_to_joints(pred), beats[:, CODE_FRAMES:])
        total = total + tc.beat_align_weight * ba
        parts["beat_align"] = ba.detach()
    return total, parts


def train_step(run: Run) -> dict:
    per_rank = run.train_cfg.batch // run.rt.world_size
    raw, feats, beats, beat_in, style = run.train.sample(per_rank, run.generator, run.settings["augment"],
                                                         with_style=True)
    dev = run.rt.device
    style = style.to(dev) if run.cfg.gpt.styles else None
    with run.rt.autocast():
        loss, parts = batch_loss(run, raw.to(dev), feats.to(dev), beats.to(dev), beat_in=beat_in.to(dev),
                                 style=style)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    run.optimizer.step()
    return {"loss": loss.item(), **{k: float(v) for k, v in parts.items()}}


# ----------------------------------------------------------------------------- validate

def as_bundle(run: Run) -> Bundle:
    m = run.model
    stats = {"feat_mean": m.feat_mean.detach().clone(), "feat_std": m.feat_std.detach().clone()}
    info = {"data": run.settings["data"], "sources": provenance(run.settings["data"]),
            "seed": run.train_cfg.seed, "steps": run.step,
            **run.settings.get("init", {}).get("guide", {})}
    return Bundle(run.cfg, run.vqvae, m.music, m.gpt, stats, info)


@torch.no_grad()
def validate(run: Run, songs: int = VAL_SONGS, seconds: float = VAL_SECONDS) -> dict:
    """Teacher-forced CE / accuracy on val windows; BA of free-running dances of val songs,
    sampled plainly (no beat guidance): what training changes is the GPT itself."""
    model = run.model
    was = model.training
    model.eval()
    dev = run.rt.device
    sums, n = {}, 0
    for raw, feats, beats, beat_in, style in run.val.batches(16, with_style=True):
        _, parts = batch_loss(run, raw.to(dev), feats.to(dev), beats.to(dev), model=model, beat_in=beat_in.to(dev),
                              style=style.to(dev) if run.cfg.gpt.styles else None)
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(raw)
        n += len(raw)
    out = {k: v / max(n, 1) for k, v in sums.items()}
    ds = AISTDataset(run.data_root)
    bundle = as_bundle(run)
    scores = []
    for name in ds.names("val")[:songs]:
        seq = ds.load(name, require_music=True)
        audio, sr = load_audio(seq.music_path)
        style = style_of(name) if run.cfg.gpt.styles else None   # the song's own style
        motion = generate(bundle, audio[: int(seconds * sr)], sr, GenerationOptions(beat_guide=0, style=style))
        if seq.beats_path is not None:
            music = load_beats_json(seq.beats_path)
        else:  # what the frontend hears
            feats = P.music_features(seq.music_path, run.cfg.features, run.out / "features")
            music = beat_frames_from_flags(feats[:, column(run.cfg.features, BEAT_FLAG)])
        music = clip_to_motion(music, motion.frames)
        if len(music):
            scores.append(beat_align_score(music, motion_beats(motion.joints)))
    if scores:
        out["ba"] = float(np.mean(scores))
    model.train(was)
    return out


# ----------------------------------------------------------------------------- loop



def export(run: Run, metrics: dict) -> Path:
    path = run.out / "bundle"
    if run.rt.is_main:
        bundle = as_bundle(run)
        bundle.info["val"] = {k: float(v) for k, v in metrics.items()}
        save_bundle(bundle, path)
    run.rt.barrier()
    return path


def loop(run: Run, progress: bool = True, log_every: int = 10, time_limit: float | None = None) -> dict:
    tc = run.train_cfg
    logger, bar, rate, deadline = L.loop_parts(run, f"gpt {run.cfg.preset} lookahead {run.cfg.gpt.lookahead_codes}",
                                               progress, time_limit)
    last_val: dict = {}
    run.model.train()
    while run.step < tc.steps:
        terms = train_step(run)
        run.step += 1
        last = run.step == tc.steps or deadline.passed()
        bar.update(1)
        bar.set_postfix(**_postfix(terms), refresh=False)
        if run.step % log_every == 0 or last:
            logger.log(step=run.step, split="train", **terms, **rate.read(run.step))
        last_val = L.validate_and_checkpoint(
            run, last, last_val, lambda: validate(run),
            lambda v: f"step {run.step}: val {summary(v)}" + (f", BA {v['ba']:.3f}" if "ba" in v else ""),
            logger, bar, rate)
        if last:
            break
    bar.close()
    return last_val


def summary(parts: dict) -> str:
    """Validation in a few words: CE and accuracy per code stream, or the regression error."""
    if "rec" in parts:
        return f"rec {parts['rec']:.3f}"
    ce = "/".join(f"{parts[k]:.3f}" for k in ("ce_up", "ce_down") if k in parts)
    acc = "/".join(f"{parts[k]:.2f}" for k in ("acc_up", "acc_down") if k in parts)
    return f"CE {ce}, acc {acc}"


def _postfix(terms: dict) -> dict:
    accs = [terms[k] for k in ("acc_up", "acc_down") if k in terms]
    extra = {"acc": f"{sum(accs) / len(accs):.2f}"} if accs else {"rec": f"{terms['rec']:.3f}"}
    return {"loss": f"{terms['loss']:.3f}", **extra}


def train_gpt(vqvae_run, data: str, out, lookahead: int = 0, steps: int | None = None,
              batch: int | None = None, device: str = "cpu", resume: bool = False, cache_dir=None,
              augment: bool = True, seed: int | None = None, beat_weight: float | None = None,
              code_noise: float | None = None, progress: bool = True, single_step: bool | None = None,
              ablation: AblationConfig | None = None, preset_name: str | None = None,
              compile_model: bool = False, beat_input: bool = False, beat_tracker: str | None = None,
              styles: bool = False, init=None, time_limit: float | None = None, workers: int = 1,
              self_feed: float | None = None) -> dict:
    """Train (or resume) stage 2; returns the last validation metrics and the bundle path.

    `ablation` sets the model-structure switches (default: those of the VQ-VAE run); with
    ``ablation.vqvae`` False, `vqvae_run` is None and `preset_name` names the preset.
    `single_step` trains on each window's last code only. `beat_input`: the GPT also reads
    the beat clock's prediction for each chunk (`beatguide.chunk_beat_input`);
    `beat_tracker`: the frontend's beat tracker ("grid" or "pll"; default the VQ-VAE run's);
    `styles`: a style embedding per corpus style (module docstring); `init`: a bundle (name
    or path) whose extractor, GPT and feature statistics the run starts from (fine-tuning);
    `time_limit` (minutes of the loop) makes the step it ends at the last (`L.Deadline`);
    `workers`: processes that analyse the corpus's music first (`P.analyse_music`); `self_feed`: the
    share of history codes taken from the model's own draws (`feed_own`).
    """
    run = build(vqvae_run, data, out, lookahead, steps, batch, device, resume, cache_dir, augment,
                seed, beat_weight, code_noise, single_step, ablation, preset_name, compile_model,
                beat_input, beat_tracker, styles, init, workers, progress, self_feed=self_feed)
    try:
        metrics = loop(run, progress, time_limit=time_limit)
        bundle = export(run, metrics)
    finally:
        L.teardown_runtime(run.rt)
    return {"step": run.step, "steps": run.train_cfg.steps, "bundle": str(bundle), **metrics}
