"""The metrics on the five real AIST++ slices (tests/data/aistpp_joints: 30 fps, z-up).

What they give (docs/metrics.md): after conversion to 60 fps y-up, the mean horizontal
kinetic energy is 0.05-1.8 (m/s)² per joint, the corrected energy expenditure over the
root of the kinetic energy is 4-10 1/s (white-noise jitter: about 78), the bones stay
rigid (geometric features 4 and 5 never fire; jitter fires them in ~40% of frames), and
Div_k ≈ 12.9, Div_g ≈ 7.8 among the five (self-normalised).
"""

import pathlib

import numpy as np
import pytest

from midget.metrics import evaluate, motion_features
from midget.beats import motion_beats
from midget.metrics.kinetic import kinetic_features
from midget.metrics.sources import load_motion_dir


DATA = pathlib.Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def slices():
    return load_motion_dir(DATA / "aistpp_joints", up="z", fps=30)


@pytest.fixture(scope="module")
def static_and_jitter(slices):
    first = next(iter(slices.values()))
    static = np.repeat(first[:1], len(first), axis=0)
    jitter = static + np.random.default_rng(0).normal(0.0, 0.01, static.shape)
    return static, jitter


def energy_ratio(joints):
    k = kinetic_features(joints - joints[:1, :1], energy="corrected").reshape(24, 3)
    return k[:, 2].mean() / np.sqrt((k[:, 0] + k[:, 1]).mean())


def test_slices_load_as_60fps_y_up(slices):
    assert len(slices) == 5
    for joints in slices.values():
        assert joints.shape == (299, 24, 3)
        assert np.all(joints[:, 15, 1] > joints[:, 0, 1])         # head above pelvis: y is up


def test_features_are_finite_and_unlike_a_static_pose(slices, static_and_jitter):
    static, _ = static_and_jitter
    ks, gs = motion_features(static)
    for name, joints in slices.items():
        k, g = motion_features(joints)
        assert np.isfinite(k).all() and np.isfinite(g).all(), name
        assert k[0::3].mean() > 0.03, name                         # static: exactly 0
        assert len(motion_beats(joints)) >= 3, name                # static: none
        assert np.abs(g - gs).sum() > 2.0, name                    # several relations change
    assert ks[0::3].max() == 0.0 and ks[1::3].max() == 0.0


def test_features_are_unlike_white_noise_jitter(slices, static_and_jitter):
    _, jitter = static_and_jitter
    gj = motion_features(jitter)[1]
    assert gj[4] > 0.3 and gj[5] > 0.3                              # bones stretch
    assert energy_ratio(jitter) > 50
    for name, joints in slices.items():
        g = motion_features(joints)[1]
        assert g[4] == 0.0 and g[5] == 0.0, name                   # rigid skeleton
        assert 2.0 < energy_ratio(joints) < 20.0, name             # smooth motion


def test_diversity_among_the_slices(slices, static_and_jitter):
    report = evaluate(slices, slices)
    row = report.rows["Generated"]
    # the literature's real AIST++ test set: Div_k 8.19, Div_g 7.45 (Table 1)
    assert 5.0 < row.div_k < 15.0 and 5.0 < row.div_g < 15.0
    assert row.div_k == pytest.approx(12.86, abs=0.05)
    assert row.div_g == pytest.approx(7.77, abs=0.05)
    assert abs(row.fid_k) < 1e-3 and abs(row.fid_g) < 1e-3
    assert row.ba is None                                           # no music beats here


def test_jitter_set_gets_a_constant_feature_note_not_an_fid(slices, static_and_jitter):
    static, jitter = static_and_jitter
    report = evaluate([jitter, jitter + 0.001, static], slices)
    row = report.rows["Generated"]
    assert row.fid_g is None and row.div_g is None                  # not ~1e10
    assert any("FID_g and Div_g n/a" in n and "4, 5" in n for n in row.notes)
    assert np.isfinite(row.extra["fid_g_without_constant"])
    assert 0 < row.extra["div_g_without_constant"] < 1e3
    assert row.fid_k is not None and row.fid_k > 0
