"""A loaded host on demand: busy-looping processes, for checking capture timing under CPU load.

The trigger emulator and the sim cameras run in Python on the host, so their timing depends on what else
the host is doing. The audit's checks are only meaningful if a clean capture still passes, and a faulty
one still fails, on a loaded machine; benchmarks and tests create that load with :func:`cpu_load`.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def cpu_load(n: int) -> Iterator[None]:
    """Run ``n`` busy-looping Python processes while the block runs; they are killed by pid afterwards.

    Parameters
    ----------
    n : int, number of processes (each keeps one core busy); 0 runs the block on an unloaded host
    """
    if n < 0:
        raise ValueError(f"cpu_load: n must be >= 0, got {n}")
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()
