"""Shared command-line plumbing: argparse that fails with one line and exit code 2."""

from __future__ import annotations

import argparse
import math


class Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints usage first; keep it one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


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


def float_in(lo: float, hi: float):
    """A parser of a number in [lo, hi]."""

    def parse(text: str) -> float:
        v = positive_float(text) if lo > 0 else float(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a number in {lo:g}..{hi:g}, got {text!r}")
        return v

    return parse


def fraction(text: str) -> float:
    v = positive_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return v


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port); the host defaults to 127.0.0.1. ValueError (one
    line) on anything else."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    if not port.isdigit() or not 1 <= int(port) <= 65535 or (sep and not host) or " " in host:
        raise ValueError(f"invalid address {text!r}: give [HOST:]PORT, PORT in 1-65535")
    return host, int(port)


def address(text: str) -> str:
    """A flag's ``[HOST:]PORT`` (checked by ``parse_address``), as given."""
    try:
        parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text
