"""One forward round of the search on several cores.

The candidates of a round are independent: each is the round's model plus
one term, searched, fitted and scored on its own. They run in forked worker
processes that inherit the prepared recording (it is never pickled); each
sends back its trial and what the parent needs of what it built (a sensor
delay's column, a hysteresis form's first-stage grid states, which later
rounds reuse). The result is the same as one process trying them in order:
every candidate starts from the round's state, whatever ran before it.
"""

from __future__ import annotations

from typing import Any

#: Fewest kept samples for which a round is spread over processes: below
#: it a whole round takes well under a second, less than forking costs.
PARALLEL_MIN_KEPT = 30_000

#: What forked workers read: (prepared recording, model, unit MSE of the round).
_SHARED: list = []


def _one(term: str, grid: Any):
    """A candidate in a worker: its trial and the parent's share of its
    by-products."""
    from .search import try_term
    pr, model, cur_unit = _SHARED
    before = set(pr.grid_states)
    tr = try_term(pr, model, term, grid, cur_unit)
    made = {"delay": {term: pr.ctx.delay_cols[term]} if term in pr.ctx.delay_cols else {},
            "grid": {k: v for k, v in pr.grid_states.items() if k not in before}}
    return tr, made


def try_round(pr, model, cands, cur_unit, say, workers=None) -> list:
    """The trials of every candidate ``(term, grid)`` on ``model``, in the
    candidates' order. ``say(text)`` reports progress; ``workers`` None is
    :func:`identify.fit.default_workers` (``IDENTIFY_WORKERS``)."""
    from ..fit import default_workers
    from .search import try_term
    n = default_workers() if workers is None else max(1, int(workers))
    kept = len(pr.y)
    if n < 2 or len(cands) < 2 or kept < PARALLEL_MIN_KEPT:
        out = []
        for j, (term, grid) in enumerate(cands):
            say(f"candidate {j + 1}/{len(cands)}: {term}")
            out.append(try_term(pr, model, term, grid, cur_unit))
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from ..blas import single_threaded_blas
    global _SHARED
    _SHARED = [pr, model, cur_unit]
    trials: list = [None] * len(cands)
    try:
        # One BLAS thread per process: the cores are the workers' (explain
        # holds it so already; kept here for a direct caller).
        with single_threaded_blas(), ProcessPoolExecutor(
                min(n, len(cands)), mp_context=mp.get_context("fork")) as pool:
            futs = {pool.submit(_one, term, grid): j for j, (term, grid) in enumerate(cands)}
            for k, fu in enumerate(as_completed(futs), 1):
                j = futs[fu]
                tr, made = fu.result()
                trials[j] = tr
                pr.ctx.delay_cols.update(made["delay"])
                pr.grid_states.update(made["grid"])
                say(f"{k}/{len(cands)} candidates tried, last {cands[j][0]}")
    finally:
        _SHARED = []
    return trials
