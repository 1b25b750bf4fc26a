"""DanceSession: the one generation path, for live streams and whole files alike.

Audio goes in block by block (`push`); the causal music frontend turns it into 60 fps
feature frames; every 8 frames (one chunk, 133 ms) the music extractor emits a music
token; the GPT, with its KV cache, samples the next upper/lower code pair per dancer;
the VQ-VAE's streaming decoder turns the pair into 8 new frames of joints.

Chunk timing. Chunk t covers motion frames [8t, 8t + 8), i.e. audio time
[8t / 60, (8t + 8) / 60) s. Chunk 0 is the seed pair (a standing pose, or codes the
caller gives), emitted on the first push. Chunk t >= 1 is sampled from the codes of
chunk t - 1 and the music token of chunk t - 1 + lookahead:
- lookahead 0 (live default): chunk t is ready as soon as chunk t - 1's audio has
  arrived, i.e. when its own audio starts, so it can be shown while it plays;
- lookahead 1 (the paper): chunk t waits for its own audio, one chunk (133 ms) later.
The lookahead is the GPT's trained setting (`GPTConfig.lookahead_codes`).

`generate(bundle, song)` is this session fed the whole file: streaming the same audio
in blocks of any size yields the same chunks, bit for bit on CPU, because every step
runs the same operations on the same inputs whatever the block boundaries.

Beat guidance (`beat_guide` K > 1, the default; midget/beatguide.py): each step draws K
code pairs per dancer from the GPT's distribution, decodes all of them in one batched call
and keeps, per dancer, the pair whose 8 frames pause nearest the beats of the causal beat
clock. K 0 or 1 is plain sampling; greedy decoding (temperature 0) is never guided.

Smoothing (`smooth`, 0.5 by default; midget/smoothing.py): what leaves the session is first
smoothed by a causal one-pole filter on the skeleton (root and local rotations; one frame of
delay at 0.5), which takes out the jumps between chunks; 0 turns it off.

Foot lock (`foot_lock`, on by default; midget/footlock.py): what leaves the session, every
chunk's joints and rotations, has its planted feet held where they landed (two-bone IK on
the legs, causal, blended out at release). The model's own state (the decoder, the beat
guidance's last frame) keeps the decoded motion, so the codes do not depend on it.

Beat inputs (`GPTConfig.beat_dim` > 0, `midget train gpt --beat-input`): the music token of
each step is followed by what the beat clock knows of the chunk it conditions
(`beatguide.chunk_beat_input`: where the beats fall in its 8 frames, and the beat phase),
computed by the same function that made the training inputs, from the same past audio.

Style (`style`, midget/style.py): a bundle trained with `--styles` takes a style name with
every step, added to its music token. `style=NAME` holds one style; `"auto"` (and None, the
default) follows the music: a `StyleFollower` reads the same frames the music tokens are made
of, chunk by chunk, and the step of chunk t takes the style it named after the frames of
chunk t's music token, so streaming = offline holds with auto too. `set_style` changes it
live, from the next step on. A bundle without styles refuses any style name (auto and None
change nothing there).

Dancers share one batched GPT and decoder call; each has its own sampling generator
(seed + k), so dancer k's dance does not depend on how many dancers run beside it only
through sampling (they all hear the same music).

Every ablation of docs/ablations.md runs through this same session and KV cache: with one
whole-body codebook there is one code per chunk (`codes_down` is -1); without a VQ-VAE the
GPT's output is the next chunk's pose itself, nothing is sampled (seeds and temperature
change nothing) and both code arrays are -1.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from midget import skeleton as sk
from midget.audio.features import MusicFrontend
from midget.audio.io import AudioStream
from midget.beatguide import REACH, BeatClock, chunk_beat_input, guided_decode, near_beats
from midget.bundle import Bundle
from midget.config import CODE_FRAMES
from midget.errors import MidgetError
from midget.footlock import FootLock
from midget.metrics.prepare import prepare_joints
from midget.motion import Motion
from midget.options import GenerationOptions
from midget.smoothing import PoseSmoother
from midget.style import AUTO, StyleFollower, check_style, pick_style, profiles


@dataclass
class PoseChunk:
    index: int                 # chunk number t
    joints: np.ndarray         # (N, 8, 24, 3) float32, metres, y-up
    codes_up: np.ndarray       # (N,) int64 (-1: the model has no such codes, see the module docstring)
    codes_down: np.ndarray     # (N,)
    rotations: np.ndarray | None = None  # (N, 8, 24, 3, 3) float32 local rotations of the joints'
                                         # pose (SMPL skeleton, root = joints[..., 0, :]); None: a
                                         # "joints" model, whose joints have no rotations
    style: str | None = None   # the style it was generated in (None: a bundle without styles)

    @property
    def start_frame(self) -> int:
        return self.index * CODE_FRAMES


def standing_pose(frames: int = CODE_FRAMES) -> np.ndarray:
    """A relaxed standing pose (arms down, feet on y = 0), (frames, 24, 3)."""
    aa = np.zeros((24, 3))
    aa[16] = [0, 0, -1.2]   # left shoulder: arm down
    aa[17] = [0, 0, 1.2]    # right shoulder
    joints = sk.fk_np(aa[None])[0]
    joints[:, 1] -= joints[:, 1].min()
    return np.repeat(joints[None], frames, 0).astype(np.float32)


class DanceSession:
    """Streaming music-to-dance for `options.dancers` dancers; see the module docstring.

    `options` (midget/options.py) is resolved against the bundle once, here; what the show
    changes live (seed, temperature, dancers, style) replaces it through the methods below."""

    def __init__(self, bundle: Bundle, options: GenerationOptions | None = None,
                 seed_joints: np.ndarray | None = None, lookahead: int | None = None):
        if lookahead is not None and lookahead != bundle.cfg.gpt.lookahead_codes:
            raise MidgetError(f"bundle {bundle.name} was trained with lookahead_codes="
                              f"{bundle.cfg.gpt.lookahead_codes}; lookahead {lookahead} needs a bundle trained for it")
        self.bundle = bundle
        self.options = (options or GenerationOptions()).for_bundle(bundle.info)
        self.lookahead = bundle.cfg.gpt.lookahead_codes
        self.continuous = not bundle.cfg.ablation.vqvae   # the GPT regresses pose chunks
        n, smooth = self.options.dancers, self.options.smooth
        self.smoother = PoseSmoother(n, smooth) if smooth else None          # causal low-pass (midget/smoothing.py)
        self.footlock = FootLock(n) if self.options.foot_lock else None      # planted feet stay put (midget/footlock.py)
        self.clock = BeatClock(bundle.cfg.features)
        self.device = next(bundle.gpt.parameters()).device
        self.dtype = next(bundle.gpt.parameters()).dtype      # the GPT's precision (Bundle.set_precision)
        self.frontend = MusicFrontend(bundle.cfg.features)
        self.feat_mean = bundle.stats["feat_mean"].to(self.device, torch.float32)
        self.feat_std = bundle.stats["feat_std"].to(self.device, torch.float32)
        self.seed_joints = standing_pose() if seed_joints is None else np.asarray(seed_joints, np.float32)
        self.styles = tuple(bundle.cfg.gpt.styles)        # the bundle's style names ((): none)
        # auto's follower hears every chunk, so a switch to auto mid-session knows the music
        self.follower = (StyleFollower(bundle.cfg.features, self.styles)
                         if any(s in profiles() for s in self.styles) else None)
        self.set_style(self.options.style)
        self.reset()

    # the settings in use, read from the options
    n = property(lambda self: self.options.dancers)
    seed = property(lambda self: self.options.seed)
    temperature = property(lambda self: self.options.temperature)
    beat_guide = property(lambda self: self.options.beat_guide)   # code pairs drawn a step (midget/beatguide.py)

    def set_temperature(self, t: float) -> None:
        """Sample at temperature t (clamped at 0) from the next step on."""
        self.options = self.options.replace(temperature=max(0.0, float(t)))

    # ------------------------------------------------------------------ style

    def set_style(self, style: str | None) -> None:
        """Dance in style NAME, or follow the music ("auto"; None: auto when the bundle has
        styles), from the next step on; a name the bundle does not know is refused."""
        request = check_style(style, self.styles)
        if request == AUTO and self.styles and self.follower is None:
            pick_style(0.0, None, self.styles)    # the one-line error: no style auto could pick
        self.style_request = request
        self.options = self.options.replace(style=request)
        if not self.styles:
            self.style = None                     # the name of the style in use (None: no styles)
        elif self.auto_style:
            self.style = self.follower.style
        else:
            self.style = request or self.styles[0]

    @property
    def auto_style(self) -> bool:
        """Whether the style follows the music (auto, or None on a bundle auto can serve)."""
        return self.follower is not None and self.style_request in (None, AUTO)

    def _style_index(self) -> torch.Tensor | None:
        """(N,) the current style's index for every dancer; None without styles."""
        if not self.styles:
            return None
        return torch.full((self.n,), self.styles.index(self.style), dtype=torch.int64, device=self.device)

    # ------------------------------------------------------------------ state

    @torch.inference_mode()
    def reset(self, seed: int | None = None) -> None:
        """Start over (a new stream from frame 0), optionally with a new seed."""
        b = self.bundle
        self.frontend.reset()
        self.clock.reset()
        if self.follower is not None:
            self.follower.reset()
            if self.auto_style:
                self.style = self.follower.style
        self.music_state = b.music.init_state(1, device=self.device)
        self.pending = np.zeros((0, self.frontend.dim), np.float32)  # frames not yet a whole chunk
        self.tokens = 0                # music tokens produced
        self.next_chunk = 0            # index of the next chunk to emit
        self.dropped = 0               # chunks skipped to catch up
        self.last_frame = None         # the newest feature frame (HUD: tempo, beat)
        self.new_dance(seed)

    @torch.inference_mode()
    def new_dance(self, seed: int | None = None, dancers: int | None = None) -> None:
        """A fresh dance from the seed pose, keeping the audio stream (frontend, music
        extractor, chunk clock): new seed, optionally a new number of dancers."""
        if seed is not None:
            self.options = self.options.replace(seed=seed)
        if dancers is not None:
            self.options = self.options.replace(dancers=dancers)
        b, n = self.bundle, self.n
        self.generators = [torch.Generator(device="cpu").manual_seed(self.seed + k) for k in range(n)]
        self.cache = b.gpt.init_cache(n)
        self.dec_state = b.vqvae.decoder_state(n)
        seed_pose = torch.as_tensor(self.seed_joints[None], device=self.device)
        up, down = b.vqvae.encode_joints(seed_pose)                   # (1, 1) codes, or (1, 1, P) pose chunks
        self.prev_up = up[:, 0].expand(n, *up.shape[2:]).clone()      # (N,) or (N, P)
        self.prev_down = None if down is None else down[:, 0].expand(n, *down.shape[2:]).clone()
        self.recent = np.repeat(self.seed_joints[None, -1:], n, 0)   # (N, H <= 3, 24, 3) the newest frames decoded
        if self.smoother is not None:
            self.smoother.reset(dancers=n)
        if self.footlock is not None:
            self.footlock.reset(dancers=n)

    # ------------------------------------------------------------------ steps

    def _sample(self, logits: torch.Tensor | None) -> torch.Tensor | None:
        """(N, K) logits -> (N,) codes: greedy at temperature 0, else top-k sampling. A
        regressed pose chunk (no VQ-VAE) is the next chunk as it is."""
        if logits is None or self.continuous:
            return logits
        if self.temperature <= 0:
            return logits.argmax(-1)
        return self._draw(logits, 1)[:, 0]

    def _draw(self, logits: torch.Tensor | None, k: int) -> torch.Tensor | None:
        """(N, K) logits -> (N, k) codes drawn with replacement (temperature, top-k)."""
        if logits is None:
            return None
        logits = logits.float() / self.temperature
        top_k = self.options.top_k
        if top_k:
            kth = torch.topk(logits, min(top_k, logits.shape[-1]), dim=-1).values[:, -1:]
            logits = logits.masked_fill(logits < kth, float("-inf"))
        probs = torch.softmax(logits, -1).cpu()
        return torch.stack([torch.multinomial(probs[i], k, replacement=True, generator=g)
                            for i, g in enumerate(self.generators)]).to(logits.device)

    def _emit(self, up: torch.Tensor, down: torch.Tensor) -> PoseChunk:
        frames, self.dec_state = self.bundle.vqvae.decode_step(self.dec_state, up, down)  # (N, 8, 24, 3)
        return self._chunk(frames.float().cpu().numpy(), up, down)

    def _chunk(self, joints: np.ndarray, up: torch.Tensor, down: torch.Tensor | None) -> PoseChunk:
        rot = self.dec_state.rotations                                    # (N, 8, 24, 3, 3) or None
        rot = None if rot is None else rot.float().cpu().numpy()
        self.recent = np.concatenate([self.recent, joints], 1)[:, -3:]   # the model's own motion: guidance scores from it
        if self.smoother is not None:         # what leaves the session: smoothed, then planted feet pinned
            joints, rot = self.smoother(joints, rot)
        if self.footlock is not None:
            joints, rot = self.footlock(joints, rot)
        chunk = PoseChunk(self.next_chunk, joints, self._codes(up), self._codes(down), rot, self.style)
        self.prev_up, self.prev_down = up, down
        self.next_chunk += 1
        return chunk

    def _guided(self, logits_up: torch.Tensor, logits_down: torch.Tensor | None) -> PoseChunk:
        """Draw `beat_guide` code pairs per dancer, decode them all, keep each dancer's best
        (midget/beatguide.py)."""
        k = self.beat_guide
        up, down = self._draw(logits_up, k), self._draw(logits_down, k)                # (N, k)
        f0 = self.next_chunk * CODE_FRAMES
        heard = (self.next_chunk + self.lookahead) * CODE_FRAMES   # the frames its music token covers
        beats = self.clock.around(f0 - REACH, f0 + CODE_FRAMES + REACH, heard)
        self.dec_state, joints, best = guided_decode(self.bundle.vqvae, self.dec_state, up, down, self.recent,
                                                     near_beats(f0 + np.arange(CODE_FRAMES), beats),
                                                     self.options.guide_jerk)
        pick = torch.as_tensor(best, device=up.device)[:, None]                          # (N, 1)
        return self._chunk(joints, up.gather(1, pick)[:, 0],
                           None if down is None else down.gather(1, pick)[:, 0])

    def _codes(self, codes: torch.Tensor | None) -> np.ndarray:
        """(N,) codes as numpy; -1 where there are none (one codebook, or a pose chunk)."""
        if codes is None or self.continuous:
            return np.full(self.n, -1, np.int64)
        return codes.cpu().numpy()

    def _logits(self, token: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The GPT's step: this chunk's music token and the previous codes -> the next codes'
        logits (N, K) each (the cache advances)."""
        return self.bundle.gpt.step(self.cache, self._cast(token.expand(self.n, -1)),
                                    self._cast(self.prev_up), self._cast(self.prev_down), self._style_index())

    def _gpt_step(self, token: torch.Tensor) -> PoseChunk:
        logits_up, logits_down = self._logits(token)
        if self.options.guided and not self.continuous:
            return self._guided(self._float(logits_up), self._float(logits_down))
        return self._emit(self._sample(self._float(logits_up)), self._sample(self._float(logits_down)))

    def _with_beats(self, index: int, token: torch.Tensor) -> torch.Tensor:
        """The music token (1, M) of chunk `index`, followed by what the beat clock knows of
        that chunk when the GPT takes beat inputs (`GPTConfig.beat_dim`): (1, M + beat_dim)."""
        if not self.bundle.cfg.gpt.beat_dim:
            return token
        beat = torch.as_tensor(chunk_beat_input(self.clock, index, self.lookahead), device=token.device)
        return torch.cat([token, beat[None].to(token.dtype)], 1)                    # (1, M + beat_dim)

    def _cast(self, x: torch.Tensor | None) -> torch.Tensor | None:
        """Float inputs (music tokens, regressed pose chunks) in the GPT's precision; codes as they are."""
        return x.to(self.dtype) if x is not None and x.is_floating_point() else x

    @staticmethod
    def _float(x: torch.Tensor | None) -> torch.Tensor | None:
        return None if x is None else x.float()

    @torch.inference_mode()
    def _frames(self, feats: np.ndarray, catch_up: bool) -> list[PoseChunk]:
        out: list[PoseChunk] = []
        if self.next_chunk == 0:
            out.append(self._emit(self.prev_up, self.prev_down))     # chunk 0: the seed pair
        if len(feats):
            self.clock.note(feats)
            self.last_frame = feats[-1]
            self.pending = np.concatenate([self.pending, feats])
        ready = len(self.pending) // CODE_FRAMES
        tokens, heard = [], []
        for _ in range(ready):   # frames leave `pending` only once their token exists
            x = torch.as_tensor(self.pending[:CODE_FRAMES], device=self.device)
            x = ((x - self.feat_mean) / self.feat_std)[None]         # (1, 8, D)
            tokens.append(self.bundle.music.step(self.music_state, x))  # (1, M)
            # auto style: what the follower says once it has heard this token's frames
            heard.append(None if self.follower is None else self.follower.note(self.pending[:CODE_FRAMES]))
            self.tokens += 1
            self.pending = self.pending[CODE_FRAMES:]
        # music token c conditions chunk c + 1 - lookahead (chunk 0 is the seed)
        steps = [(c + 1 - self.lookahead, tok, st)
                 for c, tok, st in zip(range(self.tokens - ready, self.tokens), tokens, heard)
                 if c + 1 - self.lookahead >= 1]
        if catch_up and len(steps) > 1:
            self.dropped += len(steps) - 1
            steps = steps[-1:]
        for index, tok, st in steps:
            self.next_chunk = index      # the chunk clock follows the music, even after a failed step
            if self.auto_style:
                self.style = st
            out.append(self._gpt_step(self._with_beats(index, tok)))
        self.clock.forget(self.next_chunk * CODE_FRAMES - REACH)
        return out

    def push(self, samples, sr: int, catch_up: bool = False) -> list[PoseChunk]:
        """Feed an audio block (any length, any rate); return the chunks it completed.

        With `catch_up`, when one block completes several chunks only the newest is
        generated; the skipped ones are counted in `dropped` (live use when behind).
        """
        return self._frames(self.frontend.push(samples, sr), catch_up)

    def flush(self) -> list[PoseChunk]:
        """End of stream: the frontend's last frame, then any chunk it completes."""
        return self._frames(self.frontend.flush(), False)


def warm_up(bundle: Bundle, options: GenerationOptions | None = None) -> None:
    """One second of silence through a throwaway session, so that a compiled bundle
    (`Bundle.compile_step`) builds its graphs for `options.dancers` dancers (and its guidance)
    before a show starts; then it is sealed (`Bundle.seal_compiled`): another number of dancers
    later runs eager steps rather than stopping the show for a compile."""
    session = DanceSession(bundle, options)
    rate = bundle.cfg.features.sample_rate
    session.push(np.zeros(rate, np.float32), rate)
    bundle.seal_compiled()


def generate(bundle: Bundle, song, sr: int | None = None, options: GenerationOptions | None = None,
             block: int = 1 << 15) -> Motion:
    """A whole song (path or array at `sr`) -> Motion; the streaming session over the file
    (read block by block, so memory grows with the dance, not with the audio)."""
    session = DanceSession(bundle, options)
    chunks: list[PoseChunk] = []
    with contextlib.ExitStack() as stack:
        if isinstance(song, np.ndarray):
            if sr is None:
                raise MidgetError("generate(array) needs its sample rate")
            blocks = (song[i:i + block] for i in range(0, len(song), block))
        else:
            stream = stack.enter_context(AudioStream(song, quiet=True))
            sr, blocks = stream.samplerate, stream.blocks(block)
        samples = 0
        for x in blocks:
            chunks.extend(session.push(x, sr))
            samples += len(x)
    chunks.extend(session.flush())
    return chunks_to_motion(chunks, frames=int(np.ceil(samples / sr * 60)), dancers=session.n)


def chunks_to_motion(chunks: list[PoseChunk], frames: int | None = None, dancers: int = 1) -> Motion:
    joints = np.concatenate([c.joints for c in chunks], axis=1)   # (N, T, 24, 3)
    up = np.stack([c.codes_up for c in chunks], 1)                # (N, S)
    down = np.stack([c.codes_down for c in chunks], 1)
    rots = (None if any(c.rotations is None for c in chunks)
            else np.concatenate([c.rotations for c in chunks], axis=1))   # (N, T, 24, 3, 3)
    if frames is not None:
        joints = joints[:, :frames]
        rots = None if rots is None else rots[:, :frames]
    if dancers == 1:
        joints, up, down = joints[0], up[0], down[0]
        rots = None if rots is None else rots[0]
    return Motion(joints=joints, fps=60.0, codes_up=up, codes_down=down, rotations=rots)


def dances_for_split(bundle: Bundle, real, options: GenerationOptions | None = None, progress=None,
                     label: str | None = None) -> dict:
    """A dance for the song of every sequence of an evaluated split (`real`, a
    `midget.metrics.sources.RealSource`), one dancer each, seed `options.seed` + k for the k-th
    sequence so the dancers of one song differ: the set `midget eval` scores a bundle by.
    Returns name -> joints (T, 24, 3), 60 fps, y-up, checked by `prepare_joints`."""
    options = (options or GenerationOptions()).replace(dancers=1)
    label = label or bundle.name
    names = real.split_names
    out = {}
    for k, name in enumerate(progress(names) if progress else names):
        song = real.music_file(name)
        if song is None:
            raise MidgetError(f"{name}: no music file to generate a dance for")
        motion = generate(bundle, song, options=options.replace(seed=options.seed + k))
        out[name] = prepare_joints(motion.joints, motion.fps, "y", f"{label} on {song}")
    return out
