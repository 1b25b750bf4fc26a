"""Does a bundle, on this machine, generate the dance it was recorded generating?

`record(bundle)` runs the bundle on a built-in song (synthetic house, 10 s, seed 0) and
writes what it made beside its weights (`selfcheck.safetensors`): the music features, the
greedy dance (codes, the two best logits of every step, the decoded joints) and the codes
of the dance as generation makes it by default (seed 0, beat-guided). `check(bundle)` runs
the same song again and compares. Another CPU or another build of numpy, torch or aubio
rounds differently, so floats are compared within tolerances derived from float32 rounding
and decisions are compared exactly wherever rounding cannot flip them:

- features: the beat and onset flags exactly; every other column within FEATURE_ULPS
  float32 ulps of the column's largest magnitude. Two machines with different library
  builds were measured 1-27 ulps apart (sums reordered by SIMD width: the MFCCs are a DCT
  of log-mel sums); a gain change of 1e-6 on the input moves them 220 ulps, a real change
  to the frontend (one sample of delay, another window) by thousands;
- the GPT, given the recorded greedy history at every step (teacher-forced, so one flipped
  decision does not change every later input): the two best logits of every step within
  LOGIT_TOL, and the greedy code equal to the recorded one wherever the recorded margin
  between the best two logits exceeds twice LOGIT_TOL (closer calls are counted as ties
  that rounding may decide either way);
- the decoder: the recorded greedy codes decode to joints within JOINT_TOL_M;
- the dance as generation makes it (sampled, beat-guided): reported, not judged. Its draws
  and the guided choice are decisions on rounded numbers; the same versions on the same
  kind of CPU give the same dance bit for bit, another machine may part from it at some
  chunk and then dance differently (equally well: the checks above hold).
"""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

from midget.audio.features import BEAT_FLAG, ONSET_FLAG, MusicFrontend, column
from midget.bundle import Bundle
from midget.data.synthetic import render_song
from midget.errors import MidgetError
from midget.generate import DanceSession, generate
from midget.options import BEAT_GUIDE, GenerationOptions

GREEDY = GenerationOptions(temperature=0.0, foot_lock=False, smooth=0.0)   # the model's own greedy codes and joints
DANCE = GenerationOptions(seed=0, beat_guide=BEAT_GUIDE)                  # the default dance, as live

REFERENCE_FILE = "selfcheck.safetensors"
SONG = {"style": "house", "seconds": 10.0, "seed": 0}   # midget.data.synthetic.render_song
FEATURE_ULPS = 256
LOGIT_TOL = 1e-4           # the shipped model's best logits are 8-10: ~100 float32 ulps (compiled kernels moved them 2.4e-6)
JOINT_TOL_M = 1e-4         # 0.1 mm: joints are sums of a few hundred float32 products of size ~1 m


@dataclass
class Check:
    name: str
    ok: bool | None        # None: reported, not judged
    detail: str


def reference_song() -> tuple[np.ndarray, int]:
    return render_song(SONG["style"], SONG["seconds"], seed=SONG["seed"])


class ForcedSession(DanceSession):
    """A greedy session whose history is given: at step t the GPT sees the given codes of
    chunks < t (not its own choices); the logits of every step are kept."""

    def __init__(self, bundle: Bundle, codes_up: np.ndarray, codes_down: np.ndarray):
        super().__init__(bundle, GREEDY.replace(beat_guide=0))  # the decoder itself
        self.forced_up, self.forced_down = codes_up, codes_down
        self.logits: list[tuple[torch.Tensor, torch.Tensor]] = []

    def _gpt_step(self, token: torch.Tensor):
        logits_up, logits_down = self._logits(token)
        self.logits.append((logits_up[0].float().cpu(), logits_down[0].float().cpu()))     # (K,), (K,)
        t = self.next_chunk
        return self._emit(torch.tensor([int(self.forced_up[t])], device=self.device),
                          torch.tensor([int(self.forced_down[t])], device=self.device))


def _feed(session: DanceSession, audio: np.ndarray, sr: int):
    return session.push(audio, sr) + session.flush()


def _top2(logits: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[np.ndarray, np.ndarray]:
    """Per step the two best logits, (S, 2) for the upper and the lower codes."""
    up = np.stack([torch.topk(u, 2).values.numpy() for u, _ in logits])
    down = np.stack([torch.topk(d, 2).values.numpy() for _, d in logits])
    return up, down


def _guard(bundle: Bundle) -> None:
    if not bundle.cfg.ablation.vqvae or not bundle.cfg.ablation.two_codebooks:
        raise MidgetError(f"bundle {bundle.name}: selfcheck needs the two-codebook model")
    if bundle.precision != "fp32":
        raise MidgetError(f"bundle {bundle.name}: selfcheck runs the model in fp32 (it is {bundle.precision})")


def generated(bundle: Bundle) -> dict[str, np.ndarray]:
    """What the bundle makes of the reference song on this machine."""
    _guard(bundle)
    audio, sr = reference_song()
    feats = MusicFrontend(bundle.cfg.features).extract(audio, sr)                    # (T, D)
    greedy = generate(bundle, audio, sr, GREEDY)
    forced = ForcedSession(bundle, greedy.codes_up, greedy.codes_down)
    _feed(forced, audio, sr)
    top_up, top_down = _top2(forced.logits)
    dance = generate(bundle, audio, sr, DANCE)
    return {"features": feats, "greedy_up": greedy.codes_up, "greedy_down": greedy.codes_down,
            "greedy_top_up": top_up, "greedy_top_down": top_down, "greedy_joints": greedy.joints,
            "dance_up": dance.codes_up, "dance_down": dance.codes_down}


def record(bundle: Bundle, directory: str | Path | None = None) -> Path:
    """Write the reference beside the bundle's weights (or into `directory`)."""
    directory = Path(directory or bundle.path or ".")
    made = generated(bundle)
    meta = {"song": f"{SONG['style']}, {SONG['seconds']} s, seed {SONG['seed']}",
            "torch": torch.__version__, "numpy": np.__version__, "machine": platform.machine(),
            "cpu": _cpu_name()}
    path = directory / REFERENCE_FILE
    save_file({k: np.ascontiguousarray(v) for k, v in made.items()}, str(path), metadata=meta)
    return path


def load_reference(bundle: Bundle) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    path = Path(bundle.path or ".") / REFERENCE_FILE
    if not path.is_file():
        raise MidgetError(f"{path}: no selfcheck reference for bundle {bundle.name} "
                          f"(`midget selfcheck --bundle {bundle.name} --record` writes one)")
    try:
        with safe_open(str(path), "np") as f:
            meta = f.metadata() or {}
        return load_file(str(path)), meta
    except Exception as e:  # noqa: BLE001 - a damaged file is the user's problem to hear about in one line
        raise MidgetError(f"{path}: not a selfcheck reference ({type(e).__name__}: {e})") from None


def float32_slack(expected: np.ndarray, ulps: float) -> np.ndarray:
    """Per column of (T, D) `expected`: `ulps` float32 ulps of the column's largest magnitude."""
    scale = np.abs(expected).max(axis=0).astype(np.float32)
    return ulps * np.spacing(np.maximum(scale, np.float32(np.finfo(np.float32).tiny)))


def compare_features(got: np.ndarray, want: np.ndarray, cfg) -> Check:
    if got.shape != want.shape:
        return Check("features", False, f"shape {got.shape}, recorded {want.shape}")
    flags = [column(cfg, BEAT_FLAG), column(cfg, ONSET_FLAG)]
    moved = [c for c in flags if not np.array_equal(got[:, c], want[:, c])]
    if moved:
        return Check("features", False, f"beat/onset flags differ in {len(moved)} column(s)")
    rest = np.setdiff1d(np.arange(want.shape[1]), flags)
    err = np.abs(got[:, rest].astype(np.float64) - want[:, rest])
    ulps = err / (float32_slack(want[:, rest], 1.0))
    worst = float(ulps.max()) if ulps.size else 0.0
    return Check("features", worst <= FEATURE_ULPS,
                 f"flags equal; other columns within {worst:.0f} ulps of their scale (limit {FEATURE_ULPS})")


def compare_gpt(top_got: tuple[np.ndarray, np.ndarray], ref: dict[str, np.ndarray],
                codes_got: tuple[np.ndarray, np.ndarray]) -> Check:
    worst, flips, ties = 0.0, 0, 0
    for half, top, codes in (("up", top_got[0], codes_got[0]), ("down", top_got[1], codes_got[1])):
        want = ref[f"greedy_top_{half}"]
        if top.shape != want.shape:
            return Check("gpt", False, f"{len(top)} steps, recorded {len(want)}")
        worst = max(worst, float(np.abs(top - want).max()))
        margin = want[:, 0] - want[:, 1]
        differ = codes != ref[f"greedy_{half}"][1:]
        ties += int((margin <= 2 * LOGIT_TOL).sum())
        flips += int((differ & (margin > 2 * LOGIT_TOL)).sum())
    steps = len(top_got[0])
    ok = worst <= LOGIT_TOL and flips == 0
    return Check("gpt", ok, f"{steps} teacher-forced steps: best logits within {worst:.1e} "
                            f"(limit {LOGIT_TOL:.0e}), {flips} greedy codes changed, {ties} near-ties")


def compare_joints(got: np.ndarray, want: np.ndarray) -> Check:
    if got.shape != want.shape:
        return Check("decoder", False, f"joints {got.shape}, recorded {want.shape}")
    err = float(np.abs(got.astype(np.float64) - want).max())
    return Check("decoder", err <= JOINT_TOL_M,
                 f"recorded greedy codes decode within {1000 * err:.4f} mm (limit {1000 * JOINT_TOL_M:.1f} mm)")


def compare_dance(up: np.ndarray, down: np.ndarray, ref: dict[str, np.ndarray]) -> Check:
    part = np.flatnonzero((up != ref["dance_up"]) | (down != ref["dance_down"]))
    if part.size == 0:
        return Check("dance", None, f"the default dance (seed 0, beat-guided): all {len(up)} chunks identical")
    return Check("dance", None, f"the default dance (seed 0, beat-guided) parts from the recorded one at "
                                f"chunk {part[0]} of {len(up)} (a sampled decision rounded the other way)")


def check(bundle: Bundle) -> tuple[list[Check], dict[str, str]]:
    """Every comparison of the module docstring; (checks, the reference's metadata)."""
    ref, meta = load_reference(bundle)
    _guard(bundle)
    audio, sr = reference_song()
    out = [compare_features(MusicFrontend(bundle.cfg.features).extract(audio, sr), ref["features"],
                            bundle.cfg.features)]
    forced = ForcedSession(bundle, ref["greedy_up"], ref["greedy_down"])
    chunks = _feed(forced, audio, sr)
    greedy = (np.array([u.argmax().item() for u, _ in forced.logits]),      # (S - 1,) chunks 1..S-1
              np.array([d.argmax().item() for _, d in forced.logits]))
    out.append(compare_gpt(_top2(forced.logits), ref, greedy))
    joints = np.concatenate([c.joints[0] for c in chunks])[:len(ref["greedy_joints"])]
    out.append(compare_joints(joints, ref["greedy_joints"]))
    dance = generate(bundle, audio, sr, DANCE)
    out.append(compare_dance(dance.codes_up, dance.codes_down, ref))
    return out, meta


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
