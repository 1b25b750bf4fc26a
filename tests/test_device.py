"""--device auto|cpu|cuda: resolution, refusals, and the batched step path on any device."""

import numpy as np
import pytest
import torch

from app.cli import main
from midget.device import resolve_device
from midget.errors import MidgetError

no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")


def test_auto_picks_cuda_only_when_there_is_one():
    expected = torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu")
    assert resolve_device("auto") == expected
    assert resolve_device(None) == expected
    assert resolve_device("CPU") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")


@pytest.mark.parametrize("spec", ["tpu", "cuda:x", "gpu0", "cuda:-1"])
def test_unknown_device_is_refused_in_one_line(spec):
    with pytest.raises(MidgetError, match="expected auto, cpu, cuda or cuda:N") as e:
        resolve_device(spec)
    assert "\n" not in str(e.value)


@no_cuda
@pytest.mark.parametrize("spec", ["cuda", "cuda:1"])
def test_cuda_without_a_gpu_is_refused(spec):
    with pytest.raises(MidgetError, match="no CUDA GPU is available"):
        resolve_device(spec)


@no_cuda
@pytest.mark.parametrize("argv", [
    ["generate", "song.wav", "-o", "out.npz", "--device", "cuda"],
    ["train", "vqvae", "--data", "synthetic:2x2", "--out", "run", "--device", "cuda"],
    ["bench", "gpt", "--device", "cuda"],
    ["eval", "--generated", "g", "--real", "r", "--device", "cuda"],
    ["soak", "--hours", "0.01", "--device", "cuda"],
])
def test_every_command_refuses_cuda_without_a_gpu(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["midget: error: --device cuda: no CUDA GPU is available here (use --device cpu or auto)"]
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


@pytest.mark.parametrize("command", ["generate", "render", "live", "record", "eval", "soak", "bench",
                                     "ablate"])
def test_device_option_is_offered(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "--device auto|cpu|cuda[:N]" in capsys.readouterr().out


def test_train_stages_offer_device(capsys):
    for stage in ("vqvae", "gpt", "all"):
        with pytest.raises(SystemExit):
            main(["train", stage, "--help"])
        assert "--device auto|cpu|cuda[:N]" in capsys.readouterr().out


def test_batched_bench_step_serves_every_dancer_alike():
    """B dancers of one song from the same start code, greedy: every dancer's codes equal
    the single dancer's (batching changes the cost, not the dance)."""
    from midget.config import preset
    from midget.models.bench import StepBench

    def codes(dancers: int) -> np.ndarray:
        b = StepBench(preset("tiny"), seed=0)
        p = b.new_pipeline(dancers)
        step = b.cached(dancers)
        out = []
        with torch.inference_mode():
            for _ in range(12):
                b.step(p, step, b.audio_block())
                out.append(torch.stack([p.up, p.down], -1).numpy())    # (B, 2)
        return np.stack(out, 1)                                         # (B, steps, 2)

    one, five = codes(1), codes(5)
    assert five.shape == (5, 12, 2)
    for k in range(5):
        np.testing.assert_array_equal(five[k], one[0])
