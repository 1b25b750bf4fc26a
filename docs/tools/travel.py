"""Where a VQ-VAE loses the dancer's travel: the figures of docs/variety.md, "The travel".

    .venv/bin/python docs/tools/travel.py CORPUS [VQVAE ...] [--n 20]

VQVAE: a bundle name or path, or a stage-1 run's folder (vqvae.json + vqvae.safetensors);
default: the `default` bundle. For the first N test dances of CORPUS (an AIST++-layout corpus
with splits), real and encoded-decoded (the decode starts where the real root starts):

- joint speed (m/s, mean over joints and frames) in the world, of the root alone (x/z and
  height), and root-relative, each joint's decoded/real ratio of root-relative speed;
- the root's x/z travel: per-frame velocity correlation of decoded with real, displacement over
  8, 32 and 120 frames;
- a linear probe (least squares on half of 64 training windows, R² on the other half) of each
  8-frame chunk's mean root x/z velocity from the lower encoder's output and from its code;
- the root's step from the planted foot (minus the root-relative step of the lower ankle) on
  the real and on the decoded dances, against the real root's step.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from midget.config import CODE_FRAMES, FPS  # noqa: E402
from midget.data import windows as W  # noqa: E402
from midget.data.aistpp import AISTDataset  # noqa: E402

ANKLES = np.array([7, 8])


def load_vqvae(spec: str):
    if (Path(spec) / "vqvae.json").is_file():
        from midget.train.vqvae import load_vqvae as load_run
        return load_run(spec).eval()
    from midget.bundle import load_bundle
    return load_bundle(spec).vqvae.eval()


def speeds(j: np.ndarray) -> dict:
    v = np.diff(j, axis=0) * FPS                                         # (T-1, 24, 3) m/s
    rel = v - v[:, :1]
    return {"world": np.linalg.norm(v, axis=-1).mean(), "root_xz": np.linalg.norm(v[:, 0, [0, 2]], axis=-1).mean(),
            "root_y": np.abs(v[:, 0, 1]).mean(), "relative": np.linalg.norm(rel, axis=-1)[:, 1:].mean(),
            "per_joint": np.linalg.norm(rel, axis=-1).mean(0)}


def step_from_feet(j: np.ndarray) -> np.ndarray:
    """(T-1, 2) the root's x/z step implied by the lower ankle staying where it is."""
    rel = j - j[:, :1]
    foot = ANKLES[np.argmin(j[:-1, ANKLES, 1], axis=1)]                  # (T-1,) the lower ankle
    t = np.arange(len(j) - 1)
    return -(rel[t + 1, foot][:, [0, 2]] - rel[t, foot][:, [0, 2]])


def corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def probe(vq, corpus: Path) -> tuple[float, float]:
    """R² of the chunk-mean root x/z velocity from the lower encoder's output and from its code."""
    train = W.load_split(corpus, "train", 240, 120, rotations=vq.cfg.pose == "rotations")
    x, _ = train.sample_with_rotations(64, torch.Generator().manual_seed(0), vq.normalisation, True)
    lower = x[..., W.UP_DIM:]
    with torch.no_grad():
        e = vq.down.encode_continuous(lower).float()                     # (64, 30, D)
        q = vq.down.quantizer.lookup(vq.encode(x)[1])                    # (64, 30, D)
    v = x[..., [W.UP_DIM, W.UP_DIM + 2]].unflatten(1, (-1, CODE_FRAMES)).mean(2).reshape(-1, 2).numpy()

    def r2(feat: torch.Tensor) -> float:
        a = np.c_[feat.reshape(-1, feat.shape[-1]).numpy(), np.ones(len(v))]
        n = len(a) // 2
        w, *_ = np.linalg.lstsq(a[:n], v[:n], rcond=None)
        return float(1 - ((a[n:] @ w - v[n:]) ** 2).sum() / ((v[n:] - v[n:].mean(0)) ** 2).sum())

    return r2(e), r2(q)


def report(spec: str, corpus: Path, n: int) -> None:
    vq, ds = load_vqvae(spec), AISTDataset(corpus)
    real, dec, feet = [], [], []
    for name in ds.names("test")[:n]:
        j = ds.load(name).joints
        j = j[: len(j) // CODE_FRAMES * CODE_FRAMES].astype(np.float32)
        t = torch.as_tensor(j)[None]
        with torch.no_grad():
            d = vq.decode_joints(*vq.encode_joints(t), t[:, 0, 0, [0, 2]])[0].numpy()
        step = np.diff(j[:, 0, [0, 2]], axis=0)
        real.append({**speeds(j), **{f"disp{w}": np.linalg.norm(j[w:, 0, [0, 2]] - j[:-w, 0, [0, 2]], axis=-1).mean()
                                     for w in (8, 32, 120)}})
        dec.append({**speeds(d), "corr": corr(step, np.diff(d[:, 0, [0, 2]], axis=0)),
                    **{f"disp{w}": np.linalg.norm(d[w:, 0, [0, 2]] - d[:-w, 0, [0, 2]], axis=-1).mean()
                       for w in (8, 32, 120)}})
        fr, fd = step_from_feet(j), step_from_feet(d)
        feet.append([np.linalg.norm(fr, axis=-1).mean() * FPS, corr(step, fr),
                     np.linalg.norm(fd, axis=-1).mean() * FPS, corr(step, fd)])
    m = lambda rows, k: float(np.mean([r[k] for r in rows], axis=0))  # noqa: E731
    print(f"{spec}: {n} test dances of {corpus}")
    for label, rows in (("real", real), ("decoded", dec)):
        print(f"  {label:8s} joint speed world {m(rows, 'world'):.3f}, root x/z {m(rows, 'root_xz'):.3f}, "
              f"root height {m(rows, 'root_y'):.3f}, root-relative {m(rows, 'relative'):.3f} m/s; root x/z "
              f"displacement over 8 / 32 / 120 frames {m(rows, 'disp8'):.4f} / {m(rows, 'disp32'):.4f} / "
              f"{m(rows, 'disp120'):.4f} m")
    ratio = np.mean([r["per_joint"] for r in dec], 0) / np.maximum(np.mean([r["per_joint"] for r in real], 0), 1e-9)
    print(f"  decoded root x/z velocity against the real one: correlation {m(dec, 'corr'):.3f}")
    print("  decoded / real root-relative speed by joint (1-23): " + " ".join(f"{x:.2f}" for x in ratio[1:]))
    e, q = probe(vq, corpus)
    print(f"  chunk root x/z velocity, linear probe R²: from the lower encoder's output {e:.2f}, from its code {q:.2f}")
    f = np.mean(feet, 0)
    print(f"  root step from the planted ankle: real dances {f[0]:.3f} m/s (correlation with the root's step "
          f"{f[1]:.3f}), decoded {f[2]:.3f} m/s ({f[3]:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("corpus", type=Path)
    ap.add_argument("vqvae", nargs="*", default=["default"])
    ap.add_argument("--n", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for spec in args.vqvae:
        report(spec, args.corpus, args.n)


if __name__ == "__main__":
    main()
