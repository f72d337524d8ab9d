"""What every benchmark's results file holds beside its own figures: when, where and how.

Each benchmark whose figures the docs quote writes, with its ``--out DIR``, one JSON file
(``DIR/<name>.json``) whose top level is ``stamp``'s: the date, the checkout's commit,
the machine (CPU, cores, Python and the packages the figures depend on, and the CPU-speed
reference of ``bench.cpu``), the exact command, its conditions in words, and ``figures``:
the headline figures the docs quote. Its committed copy, ``docs/results/bench/<name>.json``,
is what the docs' bench tables are generated from (``analysis.bench_tables``).
"""

from __future__ import annotations

import datetime as dt
import shlex
import sys

#: the keys every benchmark's results file has
REQUIRED = ("bench", "date", "commit", "command", "conditions", "machine", "figures")


def command(name: str, argv: list[str] | None) -> str:
    """The command as a user types it: ``python -m bench.NAME`` and its arguments."""
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join(["python -m bench." + name, *(shlex.quote(a) for a in args)])


def stamp(
    name: str,
    argv,
    conditions: str,
    figures: dict,
    reference: dict | None = None,
    more_machine: dict | None = None,
) -> dict:
    """The top of ``name``'s results file. ``reference`` is the CPU-speed reference the
    benchmark measured itself (else one is measured here); ``more_machine``, what else it
    records of the machine."""
    from analysis.results import checkout_commit, machine

    return {
        "bench": name,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": checkout_commit(),
        "command": command(name, argv),
        "conditions": conditions,
        "machine": {**machine(reference), **(more_machine or {})},
        "figures": figures,
    }


def missing(record: dict) -> list[str]:
    """The keys of ``REQUIRED`` a results file lacks or leaves empty."""
    return [k for k in REQUIRED if not record.get(k)]
