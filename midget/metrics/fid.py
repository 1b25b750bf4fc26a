"""Fréchet distance, diversity and the real-set normalisation (facts.md §4).

Both sets are normalised with the *real* set's per-feature mean and standard deviation
(population std, ``(x - mean) / (std + 1e-10)``) before any score, as the published
numbers were. A feature that is constant over the real set but varies in the generated
set turns into values of order 1e10 after that normalisation and swamps the FID;
`constant_features` finds such features so the caller can report them instead of a
meaningless number.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg
from scipy.spatial.distance import pdist

STD_EPS = 1e-10
COV_EPS = 1e-5
CONSTANT_STD = 1e-9          # a real-set std at or below this counts as constant


def real_stats(real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and population std of the real features (N, D)."""
    real = np.asarray(real, dtype=np.float64)
    return real.mean(axis=0), real.std(axis=0)


def normalize(real: np.ndarray, generated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise both feature sets (N, D), (M, D) with the real set's mean and std."""
    mean, std = real_stats(real)
    scale = std + STD_EPS
    return ((np.asarray(real, np.float64) - mean) / scale,
            (np.asarray(generated, np.float64) - mean) / scale)


def constant_features(real: np.ndarray, generated: np.ndarray) -> list[int]:
    """Indices of features constant over the real set whose generated values differ from
    that constant (the ones that make a normalised FID meaningless)."""
    mean, std = real_stats(real)
    gen = np.asarray(generated, dtype=np.float64)
    differs = np.any(np.abs(gen - mean) > CONSTANT_STD, axis=0)
    return [int(i) for i in np.flatnonzero((std <= CONSTANT_STD) & differs)]


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to feature sets a (N, D) and b (M, D).

    ‖μa − μb‖² + Tr Σa + Tr Σb − 2 Tr sqrt(Σa Σb), Σ = np.cov(rowvar=False). When the
    matrix square root is not finite, 1e-5·I is added to both covariances; the real part
    of the result is returned.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"feature sets must be (N, D) and (M, D), got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2:
        raise ValueError("FID needs at least two samples in each set")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    sig_a = np.atleast_2d(np.cov(a, rowvar=False))
    sig_b = np.atleast_2d(np.cov(b, rowvar=False))
    with warnings.catch_warnings():
        # fewer samples than features (the usual case) makes the product singular
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(sig_a @ sig_b)
        if not np.isfinite(covmean).all():
            offset = np.eye(len(sig_a)) * COV_EPS
            covmean = linalg.sqrtm((sig_a + offset) @ (sig_b + offset))
    diff = mu_a - mu_b
    value = diff @ diff + np.trace(sig_a) + np.trace(sig_b) - 2.0 * np.trace(covmean)
    return float(np.real(value))


def diversity(features: np.ndarray) -> float:
    """Mean pairwise Euclidean distance between the rows of features (N, D), N >= 2."""
    features = np.asarray(features, dtype=np.float64)
    if len(features) < 2:
        raise ValueError("diversity needs at least two samples")
    return float(np.mean(pdist(features)))
