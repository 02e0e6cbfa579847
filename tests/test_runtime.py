"""The CPU thread policy (sdfnet/runtime.py): the policy itself on a scripted run queue (what it
does must not depend on what else the machine runs), and the run-queue reading against real
competing processes (only what holds however busy the machine is)."""

import subprocess
import sys
import time

import pytest
import torch

from sdfnet import runtime

SPIN = "import time\nt = time.time()\nwhile time.time() - t < 20: pass\n"


def test_threads_follow_the_run_queue_and_drop_only_after_two_crowded_checks(monkeypatch):
    """On 4 cores: one check that sees others running keeps every thread (a kernel thread caught
    once must not halve a lone process), two in a row drop to the free cores, a free check brings
    them all back at once, and an explicit count is kept whatever the queue says."""
    queue = iter([2, 2, 0, 3, 0, 3, 3, 3])
    monkeypatch.setattr(runtime, "_lower_votes", 0)
    monkeypatch.setattr(runtime, "LEAVE_TO_TORCH", False)
    monkeypatch.setattr(runtime, "cpu_cores", lambda: 4)
    monkeypatch.setattr(runtime, "runnable_elsewhere", lambda: next(queue))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(4)
        got = [runtime.adapt_cpu_threads(0) for _ in range(7)]
        assert got == [4, 2, 4, 4, 4, 4, 1], got
        assert torch.get_num_threads() == 1
        assert runtime.adapt_cpu_threads(3) == 3 and torch.get_num_threads() == 3  # the queue is not read
        assert next(queue) == 3
    finally:
        torch.set_num_threads(before)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_two_spinning_processes_are_seen_in_the_run_queue():
    """Whatever else runs, two processes that always spin are among the runnable ones, so the
    free cores the policy counts are at most all but two."""
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(2)]
    try:
        time.sleep(0.5)  # let them start spinning
        assert runtime.runnable_elsewhere() >= 2
        assert runtime.auto_threads() <= max(1, runtime.cpu_cores() - 2)
    finally:
        for p in spinners:
            p.kill()
            p.wait()
