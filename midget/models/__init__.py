"""The models: VQ-VAE (vqvae.py, quantizer.py, stream_decoder.py), music extractor (music.py),
cross-conditional GPT (gpt.py), the no-VQ-VAE ablation (pose_regressor.py)."""

from __future__ import annotations

import torch


class FixedStep:
    """A streaming step compiled by torch.compile into fixed-shape graphs (one graph, no
    dynamic shapes), one per input signature (the shapes, dtypes and devices of its tensors:
    in a session, the number of streams), each compiled on the first call that needs it.

    `seal()` ends the compiling: a signature first seen after it runs the eager step, with
    the same results. A live show seals its model once the warm-up has built the show's
    graphs, so that adding a dancer does not stop the dance for the half a minute a new
    graph takes to compile. `Bundle.compile_step` refuses int8, whose layers do not compile.
    """

    def __init__(self, fn):
        self.eager = fn
        self.compiled = torch.compile(fn, fullgraph=True, dynamic=False)
        self.signatures: set[tuple] = set()
        self.sealed = False

    def __call__(self, *args):
        sig = signature(args)
        if sig not in self.signatures:
            if self.sealed:
                return self.eager(*args)
            self.signatures.add(sig)
        return self.compiled(*args)

    def seal(self) -> None:
        self.sealed = True


def signature(args) -> tuple:
    """(shape, dtype, device) of each tensor argument, or of the first tensor in a list one."""
    sig = []
    for a in args:
        if isinstance(a, (list, tuple)):
            a = next((x for x in a if isinstance(x, torch.Tensor)), None)
        if isinstance(a, torch.Tensor):
            sig.append((tuple(a.shape), a.dtype, a.device))
    return tuple(sig)


def seal_steps(*objects) -> None:
    """Seal every FixedStep held by the objects (see FixedStep.seal)."""
    for obj in objects:
        for v in vars(obj).values():
            if isinstance(v, FixedStep):
                v.seal()
