"""Shared command-line plumbing: argparse that fails with one line and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys


class CliError(Exception):
    """Bad user input: reported as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints usage first; keep it one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {v}")
        return v

    return parse


def fraction(text: str) -> float:
    v = positive_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return v


def fail(prog: str, message: str, code: int = 2) -> NoReturn:  # noqa: F821
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
    sys.exit(code)


def run_entry_point(prog: str, parser: argparse.ArgumentParser, main) -> NoReturn:  # noqa: F821
    """The one shape of every process entry point: parse, run ``main(args)``, turn bad
    input (ValueError, a one-line message) into exit code 2 and Ctrl-C into 130."""
    args = parser.parse_args()
    name = getattr(args, "role", None) or prog
    try:
        sys.exit(main(args))
    except ValueError as exc:
        fail(name, str(exc))
    except KeyboardInterrupt:
        sys.exit(130)
