"""Independent jobs over files, in one process or several (corpus writers, music analysis)."""

from __future__ import annotations

import multiprocessing as mp


def run_each(fn, jobs: list, workers: int, bar) -> None:
    """`fn(job)` for every job: in `workers` spawned processes when that is more than one
    (and there is more than one job), else here in order; `bar.update(1)` after each.
    `fn` must be a module-level function; each job's output depends on that job alone."""
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for _ in pool.imap_unordered(fn, jobs):
                bar.update(1)
    else:
        for job in jobs:
            fn(job)
            bar.update(1)
