"""Worker pools of the campaigns (Monte Carlo, robustness): one rule for how they start.

A campaign hands chunks of run indices to workers that each load the kernels once
(``initializer``). Workers start by ``forkserver`` where the platform has it (else ``spawn``):
never by ``fork``, which copies a parent's threads' locks mid-use, and a parent that holds DDS
threads (a test process, a node) then deadlocks its children (seen: a futex wait in a forked
Monte Carlo worker after a test had spun an rclpy executor). With one worker the chunks run in
this process, initialised the same way.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Sequence
from typing import Any


def start_method() -> str:
    """``forkserver`` where available, else ``spawn``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def run_chunks(
    chunks: Sequence[Any],
    work: Callable[[Any], Any],
    *,
    workers: int,
    initializer: Callable[..., None],
    initargs: tuple,
    collect: Callable[[Any], None],
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """``collect(work(chunk))`` for every chunk, in completion order, on ``workers`` processes
    each set up by ``initializer(*initargs)`` (in this process with one worker); then
    ``progress(done, total)`` in items of the chunks (each a sequence, as is its result)."""
    total = sum(len(chunk) for chunk in chunks)
    done = 0

    def take(result: Any) -> None:
        nonlocal done
        collect(result)
        done += len(result)
        if progress is not None:
            progress(done, total)

    if workers == 1:
        initializer(*initargs)
        results: Iterable[Any] = map(work, chunks)
        for result in results:
            take(result)
        return
    ctx = multiprocessing.get_context(start_method())
    with ctx.Pool(min(workers, len(chunks)), initializer=initializer, initargs=initargs) as pool:
        for result in pool.imap_unordered(work, chunks):
            take(result)
