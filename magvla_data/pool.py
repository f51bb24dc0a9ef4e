"""Worker processes for per-episode work (reading and checking recordings) over the machine's cores.

The workers fork from multiprocessing's fork server, not from the caller: the caller may run threads (a progress
bar), and fork() beside threads can deadlock. The fork server imports the modules whose functions the workers run
once, when it starts (the first pool of the process), so that each worker starts with them loaded instead of
importing them again.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

# what the workers run: the episode readers of a build and of `magvla episodes` (and `__main__`, as by default)
PRELOAD = ("__main__", "magvla_data.dataset.collect", "magvla_data.episodes")


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes forked from the fork server (module docstring)."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))  # read when the server starts; a running one keeps its modules
    return ProcessPoolExecutor(workers, mp_context=context)
