"""A seeded fault injector on a process's outgoing messages: drop, delay by k steps,
duplicate, reorder, for chosen keys. A testing aid (``--faults``), off unless asked for.

    --faults "plan/*:drop=0.1,delay=0.05@1"     --fault-seed 7
    --faults "plan/yaw:duplicate=0.2;state:reorder=0.05"

A spec is rules separated by ``;``. A rule is ``KEYS:FAULT=P[,FAULT=P...]`` where KEYS is
a key expression relative to ``dmpc/<robot>/`` (``*`` matches one chunk, ``**`` any
number of chunks) and P the probability, per message, of:

* ``drop``: the message is not sent;
* ``delay=P@K``: it is held back and sent right after the first message of step
  seq + K on the same key (K steps late, behind newer messages; K defaults to 1);
* ``duplicate``: it is sent twice;
* ``reorder``: it is held back and sent right after the next message on the same key.

At most one fault per message, drawn in that order. Each process draws from its own
stream, ``random.Random(f"{seed}:{role}")``, so a run is reproducible. The injector
counts what it did; the process reports the counts in an event at its end.
"""

from __future__ import annotations

import random
import re
from collections import defaultdict
from dataclasses import dataclass, field
from functools import cache

KINDS = ("drop", "delay", "duplicate", "reorder")


@dataclass(frozen=True)
class FaultRule:
    keys: str  #: key expression relative to dmpc/<robot>/
    drop: float = 0.0
    delay: float = 0.0
    delay_steps: int = 1
    duplicate: float = 0.0
    reorder: float = 0.0

    def matches(self, key: str) -> bool:
        return _compile(self.keys).fullmatch(key) is not None


@cache  # matched on every outgoing message
def _compile(expr: str) -> re.Pattern:
    parts = []
    for chunk in expr.split("/"):
        if chunk == "**":
            parts.append(".*")
        else:
            parts.append(re.escape(chunk).replace(r"\*", "[^/]*"))
    return re.compile("/".join(parts))


def parse_faults(spec: str | None) -> list[FaultRule]:
    """The rules of a ``--faults`` spec; a malformed spec is a one-line ValueError."""
    if not spec:
        return []
    rules = []
    for text in (r.strip() for r in spec.split(";")):
        if not text:
            continue
        keys, sep, faults = text.partition(":")
        if not sep or not keys.strip() or not faults.strip():
            raise ValueError(f"--faults: expected KEYS:FAULT=P[,FAULT=P...], got {text!r}")
        kw: dict = {}
        for item in faults.split(","):
            name, eq, value = item.strip().partition("=")
            if name not in KINDS or not eq:
                raise ValueError(
                    f"--faults: unknown fault {item.strip()!r} "
                    f"(expected one of {', '.join(KINDS)} with =P)"
                )
            if name == "delay" and "@" in value:
                value, _, steps = value.partition("@")
                try:
                    kw["delay_steps"] = int(steps)
                except ValueError:
                    raise ValueError(
                        f"--faults: delay steps must be an integer, got {steps!r}"
                    ) from None
                if kw["delay_steps"] < 1:
                    raise ValueError("--faults: delay steps must be at least 1")
            try:
                p = float(value)
            except ValueError:
                raise ValueError(
                    f"--faults: {name} probability must be a number, got {value!r}"
                ) from None
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"--faults: {name} probability must be in [0, 1], got {p:g}")
            kw[name] = p
        if sum(kw.get(k, 0.0) for k in KINDS) > 1.0 + 1e-12:
            raise ValueError(
                f"--faults: the probabilities of {keys.strip()!r} add up to more than 1"
            )
        rules.append(FaultRule(keys.strip(), **kw))
    return rules


@dataclass
class FaultInjector:
    """Applies the first matching rule to each outgoing message; ``outgoing`` returns the
    payloads to send now, in order."""

    rules: list
    seed: int = 0
    role: str = ""
    counts: dict = field(default_factory=lambda: defaultdict(int))

    def __post_init__(self):
        self._rng = random.Random(f"{self.seed}:{self.role}")
        self._delayed: dict[str, list[tuple[int, bytes]]] = defaultdict(
            list
        )  # key -> (release seq, payload)
        self._swapped: dict[str, list[bytes]] = defaultdict(
            list
        )  # key -> held until the next message

    def outgoing(self, key: str, seq: int, payload: bytes) -> list[bytes]:
        """key relative to dmpc/<robot>/; seq the message's step."""
        rule = next((r for r in self.rules if r.matches(key)), None)
        now: list[bytes] = []
        if rule is None:
            now.append(payload)
        else:
            x = self._rng.random()
            edges = (
                ("drop", rule.drop),
                ("delay", rule.delay),
                ("duplicate", rule.duplicate),
                ("reorder", rule.reorder),
            )
            kind, acc = None, 0.0
            for name, p in edges:
                acc += p
                if x < acc:
                    kind = name
                    break
            if kind is not None:
                self.counts[f"{kind}:{key}"] += 1
            if kind == "drop":
                pass
            elif kind == "delay":
                self._delayed[key].append((seq + rule.delay_steps, payload))
            elif kind == "duplicate":
                now += [payload, payload]
            elif kind == "reorder":  # the one held before goes now; this one waits for the next
                now += self._swapped.pop(key, [])
                self._swapped[key] = [payload]
                return self._release(key, seq, now, keep_swapped=True)
            else:
                now.append(payload)
        return self._release(key, seq, now)

    def _release(
        self, key: str, seq: int, now: list[bytes], keep_swapped: bool = False
    ) -> list[bytes]:
        if not keep_swapped and self._swapped.get(key):
            now += self._swapped.pop(key)
        held = self._delayed.get(key)
        if held:
            due = [p for s, p in held if s <= seq]
            if due:
                self._delayed[key] = [(s, p) for s, p in held if s > seq]
                now += due
        return now

    def flush(self) -> list[tuple[str, bytes]]:
        """(key, payload) of every message still held back (delayed or reordered past the
        last message on its key), to send at the end: held, not dropped."""
        out = [(k, p) for k, held in self._swapped.items() for p in held]
        out += [(k, p) for k, held in self._delayed.items() for _, p in held]
        self._swapped.clear()
        self._delayed.clear()
        return out

    def summary(self) -> dict:
        """Counts by fault kind (over all keys) and by 'kind:key'."""
        by_kind: dict[str, int] = defaultdict(int)
        for name, n in self.counts.items():
            by_kind[name.split(":", 1)[0]] += n
        return {"by_kind": dict(by_kind), "by_key": dict(self.counts)}
