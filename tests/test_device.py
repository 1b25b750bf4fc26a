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
    from midget.bench import StepBench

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


def test_cpu_steal_is_read_from_proc_stat_lines():
    from midget.device import cpu_times, steal_share
    # user nice system idle iowait irq softirq steal guest guest_nice
    before = cpu_times("cpu  100 0 20 800 10 0 5 65 40 0\n")
    after = cpu_times("cpu  160 0 30 900 10 0 5 95 70 0\n")
    assert before == (65, 1000) and after == (95, 1200)   # guest time is inside user already
    assert steal_share(before, after) == pytest.approx(30 / 200)
    assert cpu_times("intr 1 2 3") is None and steal_share(None, after) is None
    assert steal_share(after, after) is None              # no time passed: unknown, not 0


@pytest.mark.skipif(not __import__("os").path.exists("/proc/stat"), reason="needs Linux's /proc/stat")
def test_bench_reports_the_cpu_time_the_hypervisor_took(capsys):
    import json
    assert main(["bench", "frontend", "--seconds", "0.5", "--json"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["target"] == "frontend" and 0.0 <= last["cpu_steal"] <= 1.0
