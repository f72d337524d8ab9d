"""CPU hogs: busy-loop processes that make this machine slower and busier on purpose.

Used by the test suite (``pytest --cpu-hog N``) and by ``bench.load``. A hog runs at the
priority of whoever starts it (other work on a shared computer: nice 0), burns one core,
and exits by itself once its parent is gone, so that not even a killed test run leaves one
behind.
"""

from __future__ import annotations

import subprocess
import sys

#: the hog: spin until re-parented (the parent died), checking every 10^5 iterations
HOG = "import os\nwhile os.getppid() != 1:\n    for _ in range(100000):\n        pass\n"


def start_hogs(n: int) -> list[subprocess.Popen]:
    """Start ``n`` hogs (``n`` >= 0)."""
    if n < 0:
        raise ValueError(f"the number of CPU hogs must be 0 or more, got {n}")
    return [
        subprocess.Popen([sys.executable, "-c", HOG], stdin=subprocess.DEVNULL) for _ in range(n)
    ]


def stop_hogs(hogs: list[subprocess.Popen]) -> None:
    for p in hogs:
        p.kill()
        p.wait()
