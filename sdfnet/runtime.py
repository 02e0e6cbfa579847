"""Runtime: how many CPU threads torch uses, so that a busy machine costs about its share of
cores instead of stalling every process on it.

Measured by ``python -m tools.bench.busy`` (docs/results.md, "Speed on a busy machine"): with torch's defaults
(one intra-op thread per core; OpenMP threads that spin while they wait for work) three sdfnet
processes on two cores starve each other far beyond their share (an epoch 13x slower beside two
trainings). Making the threads sleep instead (``OMP_WAIT_POLICY=PASSIVE``) cures that but costs
1.3-2.6x when the process is alone, since every small kernel then waits for threads to wake.
One thread never spins (there is no one to wait for), so the policy here is:

- ``threads = 0`` (auto): as many threads as there are cores not running other work; alone
  that is every core (torch's spinning speed), beside other work it falls to one thread;
- re-checked while the work runs (``adapt_cpu_threads``, every epoch and every few fit
  iterations), so a process that started alone gives its cores back when others arrive.

``SDFNET_THREADS=torch`` in the environment leaves the thread count to torch (the former
behaviour); a positive ``threads`` setting fixes it.
"""

from __future__ import annotations

import os
import sys
import time

LEAVE_TO_TORCH = os.environ.get("SDFNET_THREADS", "") == "torch"


def _running_threads(stat_paths) -> int:
    n = 0
    for path in stat_paths:
        try:
            with open(path) as f:
                # the state follows the parenthesised command name, which may hold spaces
                n += f.read().rsplit(")", 1)[1].split()[0] == "R"
        except (OSError, IndexError):
            pass
    return n


RUNNABLE_SAMPLES = 3
"""Reads of the run queue per check; the least is kept. A single read races with this process's
own threads going to sleep between the two files read, and sees transient kernel threads: one
such misread dropped a lone training to one thread on ~1 epoch in 10 (149 k instead of 230 k
samples/s in the demo)."""


def _own_running() -> int:
    return _running_threads(f"/proc/self/task/{t}/stat" for t in os.listdir("/proc/self/task"))


def runnable_elsewhere() -> int:
    """Threads of other processes runnable right now: the kernel's count (``/proc/loadavg``)
    less this process's own running threads (the least of a few reads); 0 where the kernel does
    not say."""
    counts = []
    try:
        for _ in range(RUNNABLE_SAMPLES):
            before = _own_running()
            with open("/proc/loadavg") as f:
                running = int(f.read().split()[3].split("/")[0])
            own = max(before, _own_running(), 1)  # this thread runs while it reads
            counts.append(max(running - own, 0))
    except (OSError, ValueError, IndexError):
        return 0
    return min(counts)


def cpu_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def auto_threads() -> int:
    """Cores not busy with other work now (at least 1, at most the cores this process may use)."""
    return max(1, cpu_cores() - runnable_elsewhere())


LOWER_AFTER = 2
"""Consecutive checks that must see fewer free cores before the thread count drops: a kernel
thread or a short command caught running once (1 check in ~40 on an idle machine here) must not
cost a lone process half its speed; real competitors are seen at every check."""
_lower_votes = 0
_last_check = -float("inf")


def adapt_cpu_threads(threads: int = 0, min_interval_s: float = 0.0) -> int:
    """Set torch's intra-op threads: ``threads`` if positive, else ``auto_threads()`` (lowered
    only after ``LOWER_AFTER`` checks in a row agree); returns the count in use. A check costs
    ~0.2 ms of /proc reads: callers in a loop pass ``min_interval_s`` and calls sooner than that
    after the last check keep the current count. Leaves torch alone under
    ``SDFNET_THREADS=torch``."""
    global _lower_votes, _last_check
    import torch

    current = torch.get_num_threads()
    if LEAVE_TO_TORCH:
        return current
    if threads > 0:  # a fixed count: no check needed
        n = threads
    else:
        now = time.monotonic()
        if now - _last_check < min_interval_s:
            return current
        _last_check = now
        n = auto_threads()
        if n < current:
            _lower_votes += 1
            if _lower_votes < LOWER_AFTER:
                return current
        _lower_votes = 0
    if n != current:
        torch.set_num_threads(n)
    return n


def progress_bar(it=None, enabled: bool = True, desc: str = "", unit: str = "it", **kw):
    """``it`` wrapped in a tqdm bar on stderr (``it`` None: a manual bar, ``total=`` in ``kw``), or
    ``it`` itself when not ``enabled``. Every progress bar of sdfnet is one of these."""
    if not enabled:
        return it
    from tqdm import tqdm

    # redirected to a file or CI log: update every 10 s instead of filling it with \r frames
    interval = 0.1 if sys.stderr.isatty() else 10.0
    return tqdm(it, desc=desc, unit=unit, dynamic_ncols=True, mininterval=interval, **kw)
