"""The CPU thread policy (sdfnet/runtime.py) against real competing processes."""

import subprocess
import sys
import time

import pytest
import torch

from sdfnet import runtime

SPIN = "import time\nt = time.time()\nwhile time.time() - t < 20: pass\n"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_threads_fall_to_the_free_cores_beside_busy_processes_and_come_back(monkeypatch):
    # the vote count is process-wide: a fit in an earlier test that saw a crowded check once
    # would make this test's first crowded check the second in a row
    monkeypatch.setattr(runtime, "_lower_votes", 0)
    before = torch.get_num_threads()
    cores = runtime.cpu_cores()
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(2)]
    try:
        time.sleep(0.5)  # let them start spinning
        # two other processes always runnable: at most cores - 2 free (at least one thread)
        assert runtime.runnable_elsewhere() >= 2
        assert runtime.auto_threads() <= max(1, cores - 2)
        torch.set_num_threads(cores)
        first = runtime.adapt_cpu_threads(0)  # one crowded check is not enough to lower ...
        second = runtime.adapt_cpu_threads(0)  # ... two in a row are
        assert first == cores and second <= max(1, cores - 2)
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    try:
        time.sleep(0.2)
        # alone again: back to every core as soon as a check finds them free (a few tries: a
        # kernel thread may be caught running once)
        assert any(runtime.adapt_cpu_threads(0) == cores or time.sleep(0.05) for _ in range(10))
        assert runtime.adapt_cpu_threads(3) == 3 and torch.get_num_threads() == 3  # explicit counts are kept
    finally:
        torch.set_num_threads(before)
