"""The progress bar of a run (the plant's steps)."""

from __future__ import annotations

import sys
import threading
import time

from common.model.params import DT


class Progress:
    """A bar on a terminal, a line every 10 % otherwise; nothing if ``quiet``."""

    def __init__(self, total: int, quiet: bool):
        self.total = max(total, 1)
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last_pct = -1
        self.t0 = time.monotonic()

    def update(self, k: int, lock: threading.Lock) -> None:
        if self.quiet:
            return
        pct = int(100 * k / self.total)
        if pct == self.last_pct or (not self.tty and pct % 10 and k != self.total):
            return
        self.last_pct = pct
        el = time.monotonic() - self.t0
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        text = f"[launch] [{bar}] {pct:3d}%  step {k}/{self.total}  sim {k * DT:.1f} s"
        text += f"  wall {el:.1f} s"
        with lock:
            if self.tty:
                print("\r\033[K" + text, end="", file=sys.stderr, flush=True)
            else:
                print(text, file=sys.stderr, flush=True)
