"""Run work in one spawned worker process beside work in this one (the 2-core pattern of perception training)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


def run_beside(worker_calls: Sequence[Callable[[], Any]], here: Callable[[], T]) -> tuple[T, list[Any]]:
    """Run ``worker_calls`` in order in one spawned worker while ``here`` runs in this process.

    Returns ``here``'s result and the worker calls' results. The calls must be picklable (module-level
    functions or partials of them). Spawn, not fork: a forked child would inherit this process's torch thread
    pool and any open renderer. On any error or Ctrl-C the worker is terminated rather than waited for; what
    it already wrote (renders, checkpoints) stays, so a rerun resumes.
    """
    pool = multiprocessing.get_context("spawn").Pool(processes=1)
    try:
        pending = [pool.apply_async(call) for call in worker_calls]
        result = here()
        collected = [p.get() for p in pending]
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return result, collected
