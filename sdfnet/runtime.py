"""Runtime: how many CPU threads torch uses, so that a busy machine costs about its share of
cores instead of stalling every process on it.

Measured in ``tools/bench_busy.py`` (README, "Speed on a busy machine"): with torch's defaults
(one intra-op thread per core, OpenMP threads that spin while they wait) three sdfnet processes
on two cores starve each other far beyond their share. Two defaults fix that:

- ``OMP_WAIT_POLICY=PASSIVE`` (set in ``sdfnet/__init__.py`` before torch loads, unless the user
  set it): an OpenMP thread waiting for work sleeps instead of spinning on a core another
  process needs;
- ``threads = 0`` (auto) takes the cores that are not running other work when a stage starts
  (at least one), from the kernel's count of runnable threads.

``SDFNET_THREADS=torch`` in the environment leaves both to torch (the former behaviour).
"""

from __future__ import annotations

import os

LEAVE_TO_TORCH = os.environ.get("SDFNET_THREADS", "") == "torch"


def runnable_elsewhere() -> int:
    """Threads runnable right now other than this one (``/proc/loadavg``'s running count),
    or 0 where the kernel does not say."""
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return 0
    return max(running - 1, 0)


def auto_threads() -> int:
    """Cores not busy with other work now (at least 1, at most the cores this process may use)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, cores - runnable_elsewhere())


def configure_cpu_threads(threads: int = 0) -> int:
    """Set torch's intra-op threads: ``threads`` if positive, else ``auto_threads()``; returns
    the count in use. Does nothing under ``SDFNET_THREADS=torch``."""
    import torch

    if LEAVE_TO_TORCH:
        return torch.get_num_threads()
    n = threads if threads > 0 else auto_threads()
    if n != torch.get_num_threads():
        torch.set_num_threads(n)
    return n
