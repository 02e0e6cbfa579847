"""The provenance line every bench and experiment puts under its result's title: the commit, the
date and the machine that produced it.

    python -m tools.bench.provenance      # prints it

``header()`` -> ``commit 1a2b3c4 (+ uncommitted changes) · 2026-12-17 · Linux x86_64, 2 CPU cores, no GPU``
(``commit unknown`` where git or the repository is not there; the date is today's, UTC).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str:
    """``git ARGS``' output in the repository root (``CalledProcessError`` / ``OSError`` when it fails)."""
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30).stdout


def commit() -> str:
    """``commit <short hash>``, with `` (+ uncommitted changes)`` when the work tree differs from it."""
    try:
        short = _git("rev-parse", "--short", "HEAD").strip()
        dirty = bool(_git("status", "--porcelain").strip())
    except (OSError, subprocess.SubprocessError):
        return "commit unknown"
    if not short:
        return "commit unknown"
    return f"commit {short}" + (" (+ uncommitted changes)" if dirty else "")


def machine() -> str:
    """``<OS> <arch>, <n> CPU cores, <GPU name | no GPU>``. The GPU is asked of torch only when the
    bench has loaded it already: a libigl-only bench must not pay torch's import inside its timing."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    gpu = "no GPU"
    torch = sys.modules.get("torch")
    try:
        if torch is not None and torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    except Exception:  # a broken CUDA set-up: say no GPU rather than fail a bench
        pass
    if torch is None and Path("/dev/nvidiactl").exists():
        gpu = "an NVIDIA GPU (not used)"
    return f"{platform.system()} {platform.machine()}, {cores} CPU core{'s' if cores != 1 else ''}, {gpu}"


def header() -> str:
    """One line: ``commit <hash>[ (+ uncommitted changes)] · <YYYY-MM-DD> · <machine>``."""
    today = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    return f"{commit()} · {today} · {machine()}"


def titled(markdown: str, line: str | None = None) -> str:
    """``markdown`` with the provenance ``line`` (default ``header()``) as its own paragraph right
    after its title (a first line starting with ``#``), or first where it has none."""
    line = header() if line is None else line
    first, _, rest = markdown.partition("\n")
    if first.startswith("#"):
        body = rest.lstrip("\n")
        return f"{first}\n\n{line}\n\n{body}"
    return f"{line}\n\n{markdown}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.provenance", description=__doc__.splitlines()[0])
    ap.parse_args(argv)
    print(header())
    return 0


if __name__ == "__main__":
    sys.exit(main())
