import json
import os
import pickle
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from app.cli import main
from midget import skeleton as sk
from midget.errors import MidgetError
from midget.models.vqvae import MotionVQVAE
from midget.train import loop as L
from midget.train import vqvae as V

ROOT = Path(__file__).resolve().parents[1]


def _real_corpus(root: Path, data_dir: Path) -> Path:
    """An AIST++-layout directory from the real test motions: the five AIST++ joint slices
    (z-up, 30 fps -> y-up, 60 fps, through IK to SMPL parameters) and the SMPL sample."""
    (root / "motions").mkdir(parents=True)
    (root / "splits").mkdir()
    names = []
    for i, csv in enumerate(sorted((data_dir / "aistpp_joints").glob("*.csv"))):
        j = sk.zup_to_yup(np.loadtxt(csv, delimiter=",").reshape(-1, 24, 3))
        t30, t60 = np.arange(len(j)) / 30, np.arange(2 * len(j) - 1) / 60
        flat = j.reshape(len(j), -1)
        j60 = np.stack([np.interp(t60, t30, flat[:, k]) for k in range(72)], -1).reshape(-1, 24, 3)
        poses, trans = sk.joints_to_smpl(j60)
        name = csv.stem.rsplit("_slice", 1)[0][:-2] + f"{i:02d}"
        with open(root / "motions" / f"{name}.pkl", "wb") as f:
            pickle.dump({"smpl_poses": poses, "smpl_trans": trans, "smpl_scaling": np.array([1.0])}, f)
        names.append(name)
    with open(data_dir / "sample_smpl_motion.pkl", "rb") as f:
        sample = pickle.load(f)
    sample["smpl_scaling"] = np.array([1.0])
    with open(root / "motions" / "gPO_sBM_cAll_d10_mPO0_ch01.pkl", "wb") as f:
        pickle.dump(sample, f)
    train = names + ["gPO_sBM_cAll_d10_mPO0_ch01"]
    (root / "splits" / "crossmodal_train.txt").write_text("\n".join(train) + "\n")
    # validation on two of the training motions: a fit check on real motion
    (root / "splits" / "crossmodal_val.txt").write_text("\n".join(names[:2]) + "\n")
    (root / "splits" / "crossmodal_test.txt").write_text(names[4] + "\n")
    return root


@pytest.fixture(scope="session")
def synthetic_cache(tmp_path_factory) -> Path:
    """A cache holding the tiny preset's synthetic corpus (32 dances x 8 s), made once
    through the same path as `--data synthetic`."""
    cache = tmp_path_factory.mktemp("cache")
    L.resolve_data("synthetic", "tiny", cache)
    return cache


@pytest.fixture(scope="session")
def synthetic(synthetic_cache) -> Path:
    return L.resolve_data("synthetic", "tiny", synthetic_cache)


@pytest.fixture(scope="session")
def corpus(tmp_path_factory) -> Path:
    """The real-motion AIST++-layout directory."""
    return _real_corpus(tmp_path_factory.mktemp("real") / "data", ROOT / "tests" / "data")


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny models run fastest single-threaded on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _train(corpus, out, steps, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return V.train_vqvae("tiny", str(corpus), out, steps=steps, progress=False, **kw)


@pytest.mark.slow
def test_tiny_training_reconstructs_far_better_than_untrained(synthetic, tmp_path):
    # without augmentation: 200 steps measure fitting, not rotation invariance
    run = V.build("tiny", str(synthetic), tmp_path / "untrained")
    untrained = V.validate(run.model, run.val, run.rt.device)
    result = _train(synthetic, tmp_path / "run", steps=200, augment=False)
    print(f"\nval MPJPE untrained {untrained['mpjpe_mm']:.1f} mm -> trained {result['mpjpe_mm']:.1f} mm "
          f"(world {untrained['mpjpe_world_mm']:.1f} -> {result['mpjpe_world_mm']:.1f} mm)")
    assert result["mpjpe_mm"] < 0.6 * untrained["mpjpe_mm"]
    model = result["model"]
    usage = [model.up.quantizer.stats()["usage"], model.down.quantizer.stats()["usage"]]
    print(f"codebook usage up/down {usage[0]:.0f}% / {usage[1]:.0f}%")
    assert min(usage) > 50
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train_lines = [x for x in lines if x["split"] == "train"]
    assert {"loss", "pos", "vel", "acc", "commit", "usage_up", "perplexity_down", "steps_per_s"} <= set(train_lines[0])
    assert [x["step"] for x in lines if x["split"] == "val"] == [100, 200]


def test_resume_continues_bit_for_bit_and_keeps_the_codebook(corpus, tmp_path):
    straight = _train(corpus, tmp_path / "a", steps=24, batch=4)
    first = _train(corpus, tmp_path / "b", steps=12, batch=4)
    ckpt = L.latest_checkpoint(tmp_path / "b")
    assert ckpt.name == "step_0000012"
    saved = load_file(str(ckpt / "model.safetensors"))
    assert bool(saved["up.quantizer.initialised"])
    # loading restores the trained codebook exactly (strictly), never a fresh one
    fresh = MotionVQVAE(first["model"].cfg)
    L.load_checkpoint(ckpt, fresh, None, torch.device("cpu"))
    assert torch.equal(fresh.up.quantizer.codebook, saved["up.quantizer.codebook"])
    resumed = _train(corpus, tmp_path / "b", steps=24, batch=4, resume=True)
    a, b = straight["model"].state_dict(), resumed["model"].state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert resumed["mpjpe_mm"] == straight["mpjpe_mm"]
    # the finished run exports the model for the next stage
    loaded = V.load_vqvae(tmp_path / "b")
    assert torch.equal(loaded.down.quantizer.codebook, b["down.quantizer.codebook"])
    assert torch.equal(loaded.feat_std, b["feat_std"])


def test_time_limit_ends_the_run_at_a_step_that_resumes_bit_for_bit(corpus, tmp_path, capsys):
    straight = _train(corpus, tmp_path / "a", steps=6, batch=4)
    args = ["train", "vqvae", "--preset", "tiny", "--data", f"aistpp:{corpus}", "--out", str(tmp_path / "b"),
            "--steps", "6", "--batch", "4", "--no-progress"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args + ["--time-limit", "1e-9"]) == 0  # passed by the end of the first step
        assert "time limit: stopped at step 1 of 6" in capsys.readouterr().out
        # the stop is a last step: validated, checkpointed, exported
        assert L.latest_checkpoint(tmp_path / "b").name == "step_0000001"
        lines = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
        assert [x["step"] for x in lines if x["split"] == "val"] == [1]
        assert V.load_vqvae(tmp_path / "b").up.quantizer.initialised
        assert main(args + ["--resume"]) == 0
        assert "time limit" not in capsys.readouterr().out
    a, b = straight["model"].state_dict(), V.load_vqvae(tmp_path / "b").state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert main(args + ["--resume", "--time-limit", "0"]) == 2
    assert "--time-limit must be more than 0 minutes, got 0" in capsys.readouterr().err


def test_resume_refuses_a_different_preset_or_setting(corpus, tmp_path):
    _train(corpus, tmp_path / "r", steps=2, batch=4)
    with pytest.raises(MidgetError, match=r"checkpoint has model.vqvae_train.batch = 4 but this run has 8"):
        _train(corpus, tmp_path / "r", steps=4, batch=8, resume=True)
    with pytest.raises(MidgetError, match=r"checkpoint has model.preset = 'tiny' but this run has 'small'"):
        V.build("small", str(corpus), tmp_path / "r", resume=True)
    with pytest.raises(MidgetError, match="already holds checkpoints"):
        _train(corpus, tmp_path / "r", steps=4, batch=4)
    with pytest.raises(MidgetError, match="--resume: no checkpoint"):
        _train(corpus, tmp_path / "empty", steps=4, resume=True)
    # strict loading of a damaged export names the tensor
    tensors = load_file(str(tmp_path / "r" / "vqvae.safetensors"))
    del tensors["up.quantizer.cluster_size"]
    save_file(tensors, str(tmp_path / "r" / "vqvae.safetensors"))
    with pytest.raises(MidgetError, match="missing tensor 'up.quantizer.cluster_size'"):
        V.load_vqvae(tmp_path / "r")


def test_cli_trains_and_names_bad_data(corpus, tmp_path, capsys):
    out = tmp_path / "cli"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["train", "vqvae", "--preset", "tiny", "--data", f"aistpp:{corpus}", "--out", str(out),
                   "--steps", "3", "--batch", "2", "--no-progress"])
    assert rc == 0
    assert "val MPJPE" in capsys.readouterr().out
    assert (out / "vqvae.safetensors").is_file() and (out / "checkpoints" / "latest").is_file()
    config = json.loads((out / "checkpoints" / "step_0000003" / "config.json").read_text())
    assert config["model"]["preset"] == "tiny" and config["model"]["vqvae_train"]["steps"] == 3
    state = torch.load(out / "checkpoints" / "step_0000003" / "train_state.pt", weights_only=True)
    assert state["step"] == 3 and len(state["rng"]) == 1

    other = str(tmp_path / "other")
    assert main(["train", "vqvae", "--preset", "tiny", "--data", str(tmp_path / "nope"), "--out", other]) == 2
    assert "--data " + str(tmp_path / "nope") + ": no such directory" in capsys.readouterr().err
    (tmp_path / "flat").mkdir()
    assert main(["train", "vqvae", "--preset", "tiny", "--data", str(tmp_path / "flat"), "--out", other]) == 2
    assert "not an AIST++ directory (no motions/ folder)" in capsys.readouterr().err
    assert main(["train", "vqvae", "--data", str(corpus), "--out", other, "--steps", "0"]) == 2
    assert "--steps must be at least 1" in capsys.readouterr().err
    assert main(["train", "vqvae", "--data", str(corpus), "--out", str(out)]) == 2
    assert "already holds checkpoints" in capsys.readouterr().err


def test_cli_trains_a_rotations_model_whose_bones_keep_their_length(corpus, tmp_path, capsys):
    """`--pose rotations`: the run stores the switch, trains with the rotation term of the
    motion pickles' SMPL poses (and the contact loss with --contact-weight), and the trained
    model decodes onto SMPL's skeleton."""
    out = tmp_path / "rig"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["train", "vqvae", "--preset", "tiny", "--data", f"aistpp:{corpus}", "--out", str(out),
                   "--steps", "4", "--batch", "4", "--no-progress", "--pose", "rotations",
                   "--contact-weight", "0.5"])
    assert rc == 0 and "val MPJPE" in capsys.readouterr().out
    saved = json.loads((out / "vqvae.json").read_text())["vqvae"]
    assert (saved["pose"], saved["w_contact"]) == ("rotations", 0.5)
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    train = [x for x in lines if x["split"] == "train"]
    assert train[-1]["rot"] > 0 and "contact" in train[-1]
    model = V.load_vqvae(out)
    codes = torch.randint(model.cfg.n_codes, (2, 2, 6), generator=torch.Generator().manual_seed(0))
    joints = model.decode_joints(codes[0], codes[1]).double()                     # (2, 48, 24, 3)
    bones = torch.stack([(joints[..., j, :] - joints[..., p, :]).norm(dim=-1)
                         for j, p in enumerate(sk.PARENTS) if p >= 0], -1)
    assert (bones - torch.as_tensor(sk.BONE_LENGTHS[1:])).abs().max().item() < 2e-6
    assert main(["train", "vqvae", "--data", str(corpus), "--out", str(tmp_path / "x"),
                 "--contact-weight", "-1"]) == 2
    assert "--contact-weight must be 0 or more" in capsys.readouterr().err


def test_cli_data_synthetic_uses_the_cached_corpus(synthetic_cache, tmp_path, capsys):
    out = tmp_path / "syn"
    rc = main(["train", "vqvae", "--preset", "tiny", "--data", "synthetic", "--cache", str(synthetic_cache),
               "--out", str(out), "--steps", "2", "--batch", "2", "--no-progress"])
    assert rc == 0
    config = json.loads((out / "checkpoints" / "step_0000002" / "config.json").read_text())
    assert config["data"] == str(synthetic_cache / "synthetic-32x8s-seed0")
    assert main(["train", "vqvae", "--data", "synthetic:twelve", "--out", str(tmp_path / "x")]) == 2
    assert "expected synthetic:COUNTxSECONDS" in capsys.readouterr().err


DDP_SCRIPT = textwrap.dedent("""
    import os, sys, warnings
    warnings.simplefilter("ignore")
    import torch
    from safetensors.torch import save_file
    from midget.train import vqvae as V
    corpus, out = sys.argv[1], sys.argv[2]
    run = V.build("tiny", corpus, out, steps=6, batch=4)
    V.loop(run, progress=False)
    rank = run.rt.rank
    save_file({k: v.contiguous() for k, v in run.model.state_dict().items()}, f"{out}/rank{rank}.safetensors")
    V.L.teardown_runtime(run.rt)
""")


@pytest.mark.slow
def test_ddp_two_processes_hold_identical_codebooks(corpus, tmp_path):
    torchrun = ROOT / ".venv" / "bin" / "torchrun"
    if not torchrun.exists():
        torchrun = Path(sys.executable).with_name("torchrun")
    script = tmp_path / "ddp_train.py"
    script.write_text(DDP_SCRIPT)
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", str(script), str(corpus), str(out)],
                          env=env, capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = load_file(str(out / "rank0.safetensors")), load_file(str(out / "rank1.safetensors"))
    for half in ("up", "down"):
        for buf in ("codebook", "cluster_size", "embed_sum"):
            key = f"{half}.quantizer.{buf}"
            assert torch.equal(r0[key], r1[key]), key
    for k in r0:  # parameters too: DDP averaged the gradients
        assert torch.equal(r0[k], r1[k]), k
    state = torch.load(L.latest_checkpoint(out) / "train_state.pt", weights_only=True)
    assert len(state["rng"]) == 2  # each rank's RNG, for resuming
    # the two ranks drew different windows (their data generators differ)
    assert not torch.equal(state["rng"][0]["data"], state["rng"][1]["data"])
