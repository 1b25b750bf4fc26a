"""The paper's ablation study (Table 2) as one resumable run: `midget ablate`.

Every variant of `VARIANTS` (defined in docs/ablations.md) is trained with the same
budget and seed by the ordinary training functions, at each requested lookahead,
generated for every song of the evaluated split and scored by the functions `midget eval`
uses (`midget.generate.dances_for_split`, `midget.metrics.sources.evaluate_against`).

Layout of the output directory::

    settings.json                  preset, data, budget: a rerun must match them
    vqvae-two_codebooks/           stage 1, shared by every variant with the upper/lower
    vqvae-whole_body/              VQ-VAE (and by both lookaheads); the whole-body one
    VARIANT-laL/                   stage 2 of a variant at lookahead L: checkpoints,
                                   bundle/, time.json, eval.json, result.json (= done)
    results.json, report.md, report.png

Resuming: a variant with result.json is neither retrained nor re-evaluated; a finished
stage (vqvae.json, bundle/) is not retrained; an interrupted stage continues from its
newest checkpoint. Training time is the wall time of the stage's training call
(validation and the end-of-run export included); a stage that was resumed reports the
time of the call that finished it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from midget.config import AblationConfig, preset
from midget.data.aistpp import AISTDataset
from midget.device import resolve_device
from midget.errors import MidgetError
from midget.metrics.plot import pyplot, save_png
from midget.metrics.sources import evaluate_against, open_real
from midget.options import GenerationOptions

# The command line imports this module to build its parser (VARIANTS), so the training and
# generation stack (the models, training loops, music features: slow to import, scipy.signal
# among them) is imported inside the functions that run a study.

METRICS = (("fid_k", "FID_k ↓"), ("fid_g", "FID_g ↓"), ("ba", "BA ↑"), ("bc", "BC ↑"))


@dataclass(frozen=True)
class Variant:
    """One row of Table 2: the switches that make it (docs/ablations.md)."""
    name: str                       # command-line name; run directory VARIANT-laL
    label: str                      # the paper's row name
    ablation: AblationConfig = field(default_factory=AblationConfig)
    beat_weight: float | None = None  # None: the preset's beat-align weight
    single_step: bool = False

    @property
    def stage1(self) -> str | None:
        """The shared stage-1 run directory this variant trains on (None: no VQ-VAE)."""
        if not self.ablation.vqvae:
            return None
        return "vqvae-two_codebooks" if self.ablation.two_codebooks else "vqvae-whole_body"


# In the order of the paper's Table 2.
VARIANTS = (
    Variant("no_vqvae", "w/o VQ-VAE", AblationConfig(vqvae=False)),
    Variant("single_codebook", "w/o upper/lower", AblationConfig(two_codebooks=False)),
    Variant("no_extractor", "w/o Extractor", AblationConfig(extractor=False)),
    Variant("no_beat_loss", "w/o L_BA", beat_weight=0.0),
    Variant("single_step", "Single Generated", single_step=True),
    Variant("midget", "MIDGET"),
)
BY_NAME = {v.name: v for v in VARIANTS}

# The paper's Table 2 (AIST++ test set): FID_k, FID_g, BA, BC.
PAPER = {
    "no_vqvae": (120.45, 41.24, 0.259, 0.200),
    "single_codebook": (64.07, 14.82, 0.246, 0.203),
    "no_extractor": (30.43, 11.42, 0.243, 0.203),
    "no_beat_loss": (29.10, 7.25, 0.239, 0.205),
    "single_step": (29.34, 9.84, 0.288, 0.209),
    "midget": (28.51, 8.87, 0.254, 0.212),
}


@dataclass(frozen=True)
class Budget:
    """What every variant gets alike. None: the preset's value."""
    vqvae_steps: int | None = None
    steps: int | None = None
    batch: int | None = None
    seed: int = 0


def select(names: list[str] | None) -> list[Variant]:
    """Variants by name, in the table's order; None or empty: all of them."""
    if not names:
        return list(VARIANTS)
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise MidgetError(f"unknown variant {unknown[0]!r}; available: {', '.join(BY_NAME)}")
    return [v for v in VARIANTS if v.name in names]


# ----------------------------------------------------------------------------- running

def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MidgetError(f"{path}: unreadable ({exc})") from None


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


def _check_settings(out: Path, settings: dict) -> None:
    """The first run writes settings.json; later runs must match it (a resumed table never
    mixes budgets)."""
    path = out / "settings.json"
    if not path.is_file():
        _write_json(path, settings)
        return
    saved = _read_json(path)
    for key in settings:
        if saved.get(key) != settings[key]:
            raise MidgetError(f"{path}: this directory holds an ablation with {key} = {saved.get(key)!r}, "
                              f"this run has {settings[key]!r} (use another --out)")


def _timed(fn, run_dir: Path, **kwargs) -> float:
    """Run a training call into run_dir (resuming a checkpoint there); its wall time, saved."""
    from midget.train.loop import latest_checkpoint  # slow to import: see the note above METRICS

    t0 = time.perf_counter()
    fn(out=run_dir, resume=latest_checkpoint(run_dir) is not None, **kwargs)
    seconds = time.perf_counter() - t0
    _write_json(run_dir / "time.json", {"seconds": seconds})
    return seconds


def _stage_time(run_dir: Path) -> float | None:
    path = run_dir / "time.json"
    return _read_json(path)["seconds"] if path.is_file() else None


def train_variant(v: Variant, lookahead: int, ctx: dict) -> tuple[Path, float | None, float | None]:
    """Stage 1 (shared, once) and stage 2 of a variant; returns (bundle, stage-1 s, stage-2 s)."""
    from midget.train.gpt import train_gpt  # slow to import: see the note above METRICS
    from midget.train.vqvae import train_vqvae  # slow to import: see the note above METRICS

    out, b, common = ctx["out"], ctx["budget"], ctx["common"]
    vq_dir = None
    if v.stage1:
        vq_dir = out / v.stage1
        if not (vq_dir / "vqvae.json").is_file():
            ctx["log"](f"{v.stage1}: training stage 1")
            _timed(train_vqvae, vq_dir, preset_name=ctx["preset"], steps=b.vqvae_steps,
                   ablation=AblationConfig(two_codebooks=v.ablation.two_codebooks), **common)
    run_dir = out / f"{v.name}-la{lookahead}"
    if not (run_dir / "bundle" / "bundle.json").is_file():
        ctx["log"](f"{run_dir.name}: training stage 2")
        _timed(train_gpt, run_dir, vqvae_run=vq_dir, lookahead=lookahead, steps=b.steps,
               beat_weight=v.beat_weight, single_step=v.single_step or None, ablation=v.ablation,
               preset_name=None if vq_dir else ctx["preset"], **common)
    return run_dir / "bundle", (_stage_time(vq_dir) if vq_dir else None), _stage_time(run_dir)


def evaluate_variant(v: Variant, lookahead: int, bundle_dir: Path, real, progress) -> dict:
    """Generate for every song of the split and score it as `midget eval --beat-guide 0` does:
    plain sampling, so the table compares the models, not the sampler."""
    from midget.bundle import load_bundle  # slow to import: see the note above METRICS
    from midget.generate import dances_for_split  # slow to import: see the note above METRICS

    t0 = time.perf_counter()
    generated = dances_for_split(load_bundle(bundle_dir), real, GenerationOptions(beat_guide=0), progress,
                                 label=f"{v.name}-la{lookahead}")
    report = evaluate_against(generated, real, label=v.label)
    (bundle_dir.parent / "eval.json").write_text(report.dumps() + "\n")
    js = report.to_json()["rows"]
    row, gt = js[v.label], js.get("Ground Truth", {})
    return {"eval_s": time.perf_counter() - t0, "n": row["n"], "notes": row["notes"],
            **{k: row[k] for k, _ in METRICS},
            "ground_truth": {k: gt.get(k) for k, _ in METRICS} | {"n": gt.get("n")}}


def run_ablation(preset_name: str, data: str, out, variants: list[str] | None = None,
                 lookaheads=(0, 1), budget: Budget = Budget(), device: str = "cpu", cache_dir=None,
                 split: str = "test", progress: bool = True, log=print) -> dict:
    """Train, evaluate and report every selected variant at every lookahead (module docstring).
    Returns the results (also written to OUT/results.json, report.md, report.png)."""
    from midget.train.loop import resolve_data  # slow to import: see the note above METRICS

    preset(preset_name)  # unknown names fail here, before anything is written
    chosen = select(variants)
    lookaheads = sorted(set(lookaheads))
    if not lookaheads or any(la not in (0, 1) for la in lookaheads):
        raise MidgetError(f"--lookahead: expected 0, 1 or both, got {lookaheads}")
    device = resolve_device(device).type
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"preset": preset_name, "data": data, "split": split, "device": device,
                "vqvae_steps": budget.vqvae_steps, "steps": budget.steps, "batch": budget.batch,
                "seed": budget.seed}
    _check_settings(out, settings)
    root = resolve_data(data, preset_name, cache_dir, seed=budget.seed, progress=progress)
    _prewarm_features(root, preset_name)
    real = open_real(f"aistpp:{root}", split)
    bar = _progress_fn("generating") if progress else None
    common = {"data": data, "batch": budget.batch, "device": device, "cache_dir": cache_dir,
              "seed": budget.seed, "progress": progress}
    ctx = {"out": out, "budget": budget, "common": common, "preset": preset_name, "log": log}
    runs = []
    for lookahead in lookaheads:
        for v in chosen:
            runs.append(_run_one(v, lookahead, ctx, real, bar))
    results = {"settings": settings, "data_root": str(root), "n_test": len(real.split_names),
               "runs": runs}
    _write_json(out / "results.json", results)
    write_report(results, out)
    return results


def _run_one(v: Variant, lookahead: int, ctx: dict, real, bar) -> dict:
    done = ctx["out"] / f"{v.name}-la{lookahead}" / "result.json"
    if done.is_file():
        ctx["log"](f"{done.parent.name}: done, skipped")
        return _read_json(done)
    bundle, vq_s, gpt_s = train_variant(v, lookahead, ctx)
    ctx["log"](f"{done.parent.name}: evaluating")
    result = {"variant": v.name, "label": v.label, "lookahead": lookahead,
              "vqvae_s": vq_s, "gpt_s": gpt_s, **evaluate_variant(v, lookahead, bundle, real, bar)}
    _write_json(done, result)
    return result


def _prewarm_features(root: Path, preset_name: str) -> None:
    """Analyse the corpus' music once before any timing starts, into the dataset's own
    feature cache, so no variant's training time includes it (a read-only dataset keeps a
    cache per run instead: every variant then pays the same analysis)."""
    from midget.data.paired import music_features  # slow to import: see the note above METRICS
    from midget.train.gpt import _writable  # slow to import: see the note above METRICS

    if not _writable(root):
        return
    cfg = preset(preset_name).features
    ds = AISTDataset(root)
    for split in ("train", "val"):
        for name in ds.names(split):
            music_features(ds.load(name, require_music=True).music_path, cfg, Path(root) / "features")


def _progress_fn(desc: str):
    from tqdm import tqdm  # slow to import; only the progress bar needs it

    return lambda items: tqdm(items, desc=desc, unit="seq", leave=False)


# ----------------------------------------------------------------------------- report

def _cell(value, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _seconds(value) -> str:
    return "–" if value is None else f"{value:.0f}"


def markdown_table(runs: list[dict], lookahead: int, ground_truth: dict | None = None) -> str:
    """The rows of one lookahead in the layout of the paper's Table 2, training times beside."""
    head = ["Method", *(h for _, h in METRICS), "VQ-VAE (s)", "GPT (s)"]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    rows = []
    if ground_truth:
        rows.append(["Ground Truth", *(_cell(ground_truth.get(k), 4 if k in ("ba", "bc") else 2)
                                       for k, _ in METRICS), "–", "–"])
    by_name = {r["variant"]: r for r in runs if r["lookahead"] == lookahead}
    for v in VARIANTS:
        r = by_name.get(v.name)
        if r is None:
            continue
        rows.append([r["label"], *(_cell(r[k], 4 if k in ("ba", "bc") else 2) for k, _ in METRICS),
                     _seconds(r["vqvae_s"]), _seconds(r["gpt_s"])])
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def paper_table() -> str:
    head = ["Method", *(h for _, h in METRICS)]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for v in VARIANTS:
        fk, fg, ba, bc = PAPER[v.name]
        lines.append(f"| {v.label} | {fk:.2f} | {fg:.2f} | {ba:.3f} | {bc:.3f} |")
    return "\n".join(lines)


def report_markdown(results: dict) -> str:
    """report.md: one table per lookahead, the paper's table, and the notes of n/a cells."""
    s, runs = results["settings"], results["runs"]
    budget = ", ".join(f"{k} {s[k] if s[k] is not None else 'preset'}" for k in ("vqvae_steps", "steps", "batch"))
    gt = next((r["ground_truth"] for r in runs if r.get("ground_truth")), None)
    parts = [f"# Ablations: preset {s['preset']}, data {s['data']}",
             "",
             f"{s['split']} split ({results.get('n_test', '?')} sequences), scored as `midget eval` scores a "
             f"bundle; budget: {budget}, seed {s['seed']}, device {s['device']}.",
             "VQ-VAE (s) is the shared stage-1 run the variant uses (trained once for all variants "
             "and lookaheads with the same VQ-VAE); GPT (s) is the variant's own stage 2."]
    for la in sorted({r["lookahead"] for r in runs}):
        parts += ["", f"## lookahead_codes = {la}", "", markdown_table(runs, la, gt)]
    parts += ["", "## The paper (Table 2, AIST++ test set, lookahead 1)", "", paper_table()]
    notes = [f"- {r['label']} (lookahead {r['lookahead']}): {n}" for r in runs for n in r.get("notes", [])]
    if notes:
        parts += ["", "## Notes", "", *notes]
    return "\n".join(parts) + "\n"


def write_report(results: dict, out) -> tuple[Path, Path]:
    """OUT/report.md and OUT/report.png from the results."""
    out = Path(out)
    md = out / "report.md"
    md.write_text(report_markdown(results))
    return md, plot_report(results, out / "report.png")


def plot_report(results: dict, path) -> Path:
    """A bar chart per metric: one bar per variant and lookahead, Ground Truth dashed."""
    plt = pyplot()
    runs = results["runs"]
    names = [v.name for v in VARIANTS if any(r["variant"] == v.name for r in runs)]
    labels = [BY_NAME[n].label for n in names]
    lookaheads = sorted({r["lookahead"] for r in runs})
    gt = next((r["ground_truth"] for r in runs if r.get("ground_truth")), {})
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 4.2), dpi=100)
    width = 0.8 / len(lookaheads)
    x = np.arange(len(names))
    for ax, (key, title) in zip(axes, METRICS):
        for i, la in enumerate(lookaheads):
            by = {r["variant"]: r for r in runs if r["lookahead"] == la}
            vals = [by[n][key] if n in by and by[n][key] is not None else np.nan for n in names]
            ax.bar(x + (i - (len(lookaheads) - 1) / 2) * width, vals, width, label=f"lookahead {la}")
        if gt.get(key) is not None:
            ax.axhline(gt[key], color="black", ls="--", lw=1, label="Ground Truth")
        ax.set_title(title)
        ax.set_xticks(x, labels, rotation=35, ha="right", fontsize=8)
    axes[0].legend(fontsize=8)
    s = results["settings"]
    fig.suptitle(f"Ablations: preset {s['preset']}, data {s['data']}", fontsize=10)
    fig.tight_layout()
    return save_png(fig, path)
