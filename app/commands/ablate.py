"""`midget ablate`: train and score every variant of the paper's ablation study (Table 2)
with one budget and seed; writes OUT/report.md, OUT/report.png and OUT/results.json."""

from __future__ import annotations

from pathlib import Path

from midget.config import PRESETS
from midget.device import add_device_arg
from midget.errors import MidgetError


def register(sub) -> None:
    from midget.ablate import VARIANTS

    names = ", ".join(v.name for v in VARIANTS)
    p = sub.add_parser(
        "ablate", help="the paper's ablation study: train, evaluate and tabulate every variant",
        description="Train every ablation variant (docs/ablations.md) with the same budget and seed, "
        "evaluate each on the split as `midget eval` does, and write OUT/report.md (the paper's "
        "Table 2 layout with training times), OUT/report.png and OUT/results.json. Resumable: a "
        "finished variant is not retrained; rerun the same command to continue.")
    p.add_argument("--preset", choices=list(PRESETS), default="small", help="model size (default: small)")
    p.add_argument("--data", required=True, metavar="SOURCE",
                   help="synthetic[:COUNTxSECONDS] (built-in corpus) or aistpp:PATH")
    p.add_argument("--out", required=True, metavar="DIR", help="directory of the runs and the report")
    p.add_argument("--variants", default=None, metavar="LIST",
                   help=f"comma-separated variants (default: all): {names}")
    p.add_argument("--lookahead", default="0,1", metavar="LIST",
                   help="lookahead_codes to train every variant at: 0, 1 or 0,1 (default: both)")
    p.add_argument("--vqvae-steps", type=int, default=None, help="stage-1 steps (default: the preset's)")
    p.add_argument("--steps", type=int, default=None, help="stage-2 steps (default: the preset's)")
    p.add_argument("--batch", type=int, default=None, help="windows per step (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="seed of every run and of the synthetic corpus (default 0)")
    p.add_argument("--split", default="test", choices=("test", "val", "testval"),
                   help="sequences the variants are scored on (default: test)")
    add_device_arg(p)
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="cache for the synthetic corpus (default: $MIDGET_CACHE or ~/.cache/midget)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _list(text: str | None, what: str) -> list[str]:
    items = [t.strip() for t in (text or "").split(",") if t.strip()]
    if text is not None and not items:
        raise MidgetError(f"--{what}: empty list")
    return items


def run(args) -> int:
    from midget.ablate import Budget, run_ablation

    for name in ("vqvae_steps", "steps", "batch"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise MidgetError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    try:
        lookaheads = [int(t) for t in _list(args.lookahead, "lookahead")]
    except ValueError:
        raise MidgetError(f"--lookahead {args.lookahead}: expected 0, 1 or 0,1") from None
    budget = Budget(vqvae_steps=args.vqvae_steps, steps=args.steps, batch=args.batch, seed=args.seed)
    results = run_ablation(args.preset, args.data, args.out, variants=_list(args.variants, "variants") or None,
                           lookaheads=lookaheads, budget=budget, device=args.device, cache_dir=args.cache,
                           split=args.split, progress=not args.no_progress)
    out = Path(args.out)
    print((out / "report.md").read_text())
    print(f"wrote {out / 'report.md'}, {out / 'report.png'}, {out / 'results.json'} "
          f"({len(results['runs'])} runs)")
    return 0
