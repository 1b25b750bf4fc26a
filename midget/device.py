"""Where the models run: ``--device auto|cpu|cuda[:N]`` for every command.

``auto`` (the default everywhere) picks the first CUDA GPU when PyTorch sees one and the
CPU otherwise, so the same command line works on a laptop and on a GPU machine.
``cuda`` on a machine without one is refused in one line instead of failing deep inside
PyTorch. The audio frontend always runs on the CPU (it is numpy); the music extractor,
the GPT and the VQ-VAE decoder follow the device.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from midget.errors import MidgetError

if TYPE_CHECKING:
    import torch

HELP = ("where the models run: auto (a CUDA GPU when there is one, else the CPU), cpu, "
        "cuda or cuda:N (default auto)")


def resolve_device(spec: str | torch.device | None = "auto") -> torch.device:
    """``auto``/``cpu``/``cuda``/``cuda:N`` (or a torch.device) -> torch.device."""
    import torch  # slow to import: this module stays light, the command line builds its --device with it

    if isinstance(spec, torch.device):
        spec = str(spec)
    spec = (spec or "auto").strip().lower()
    if spec == "auto":
        return torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu")
    if spec == "cpu":
        return torch.device("cpu")
    kind, _, index = spec.partition(":")
    if kind != "cuda" or (index and not index.isdigit()):
        raise MidgetError(f"--device: expected auto, cpu, cuda or cuda:N, got {spec!r}")
    if not torch.cuda.is_available():
        raise MidgetError(f"--device {spec}: no CUDA GPU is available here (use --device cpu or auto)")
    n = torch.cuda.device_count()
    i = int(index or 0)
    if i >= n:
        raise MidgetError(f"--device {spec}: this machine has {n} CUDA GPU(s), cuda:0 to cuda:{n - 1}")
    return torch.device("cuda", i)


def add_device_arg(p) -> None:
    """The shared ``--device`` option (resolved with `resolve_device`)."""
    p.add_argument("--device", default="auto", metavar="auto|cpu|cuda[:N]", help=HELP)


def describe(device: torch.device) -> str:
    """'cpu' or 'cuda:0 (NVIDIA H100 80GB HBM3)': for reports and benchmark headers."""
    import torch  # slow to import (see resolve_device)

    if device.type != "cuda":
        return "cpu"
    return f"{device} ({torch.cuda.get_device_name(device)})"


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work (timings on CUDA need it; no-op on the CPU)."""
    if device.type == "cuda":
        import torch  # slow to import (see resolve_device)

        torch.cuda.synchronize(device)


def cpu_times(stat: str | None = None) -> tuple[int, int] | None:
    """(steal, total) clock ticks of all CPUs since boot, from the first line of Linux's
    /proc/stat (or the given text); None where there is none.

    Steal is time the hypervisor gave this virtual machine's CPUs to someone else: on a
    shared cloud machine it slows every benchmark alike, so the benches report it.
    Total counts user, nice, system, idle, iowait, irq, softirq and steal (guest time
    is already inside user).
    """
    if stat is None:
        try:
            with open("/proc/stat") as f:
                stat = f.readline()
        except OSError:
            return None
    fields = stat.split()
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [int(v) for v in fields[1:9]]
    return ticks[7], sum(ticks)


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time stolen between two `cpu_times` readings (None if unknown)."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
