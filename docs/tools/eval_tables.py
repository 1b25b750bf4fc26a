"""Markdown tables from `midget eval --json` reports (docs/ballroom.md, the README).

    .venv/bin/python docs/tools/eval_tables.py "LABEL=REPORT.json[#ROW]" ...

Each argument names one table row: a label, a report and the report's row (default the
generated one: the row whose name starts with "Generated"). Prints three tables: the
motion-quality and beat scores, the physical checks, and per style (the style from each
sequence's name, `midget.data.genres.style_of`) the per-sequence means of BA and the physical
checks. FID and Div per style are not printed: a style has 1-3 test dances. An FID or Div
that is n/a because a feature is constant over the reference set is given over the other
features and marked with ¹ (`extra.*_without_constant`; reports written before eval gave
Div that way have only the FID's, and their Div is n/a).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from midget.data.genres import style_of  # noqa: E402


def pick(spec: str):
    label, _, rest = spec.partition("=")
    path, _, row = rest.partition("#")
    report = json.loads(Path(path).read_text())
    if not row:
        row = next(r for r in report["rows"] if r.startswith("Generated"))
    return label, report["rows"][row], [s for s in report["per_sequence"] if s["row"] == row]


def score(r: dict, key: str, fmt: str = "{:.2f}") -> str:
    extra = r.get("extra", {})
    constant = f"fid_{key[-1]}_without_constant" in extra    # a constant feature: FID and Div n/a
    if r.get(key) is not None and not (key.startswith("div") and constant):
        return fmt.format(r[key])
    alt = extra.get(f"{key}_without_constant")
    return fmt.format(alt) + "¹" if alt is not None else "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rows", nargs="+", metavar="LABEL=REPORT.json[#ROW]")
    rows = [pick(s) for s in ap.parse_args().rows]

    print("| | FID_k | FID_g | Div_k | Div_g | BA | BC |\n|---|---:|---:|---:|---:|---:|---:|")
    for label, r, _ in rows:
        print(f"| {label} | {score(r, 'fid_k')} | {score(r, 'fid_g')} | {score(r, 'div_k')} | "
              f"{score(r, 'div_g')} | {score(r, 'ba', '{:.3f}')} | {score(r, 'bc', '{:.3f}')} |")

    print("\n| | PFC (5 s clips) | bone CV (worst) | toe sliding, m/s | on the floor | penetration, mm (max) | jitter, m/s³ |"
          "\n|---|---:|---:|---:|---:|---:|---:|")
    for label, r, _ in rows:
        print(f"| {label} | {r['pfc_5s']:.3f} | {100 * r['bone_cv_worst']:.2f} % | {r['foot_slide']:.3f} | "
              f"{100 * r['contact_share']:.0f} % | {1000 * r['penetration_mean']:.1f} ({1000 * r['penetration_max']:.0f}) "
              f"| {r['jitter']:.0f} |")

    styles = sorted({style_of(s["name"]) for _, _, seqs in rows for s in seqs})
    print("\nPer style, mean over its test dances: BA / toe sliding (m/s) / jitter (m/s³)\n")
    print("| | " + " | ".join(f"{st} ({sum(style_of(s['name']) == st for s in rows[0][2])})" for st in styles)
          + " |\n|---|" + "---:|" * len(styles))
    for label, _, seqs in rows:
        by = defaultdict(list)
        for s in seqs:
            by[style_of(s["name"])].append(s)
        cells = []
        for st in styles:
            g = by.get(st, [])
            mean = lambda k: sum(x[k] for x in g if x[k] is not None) / max(1, sum(x[k] is not None for x in g))  # noqa: E731
            cells.append(f"{mean('ba'):.3f} / {mean('foot_slide'):.3f} / {mean('jitter'):.0f}" if g else "")
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
