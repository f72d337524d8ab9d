"""Message types of the bus (contract), each defined once; JSON Schemas generated from them.

Every message is a JSON object with ``seq`` (the step it belongs to), ``t`` (simulation
time, s) and ``stamp_ns`` (the sender's wall clock when sent, ns since the Unix epoch).
``decode`` validates a payload against its type and raises ``MessageError`` with a one-line
reason, so nothing malformed (wrong type or length, NaN, infinity) reaches a controller or
the plant.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import orjson


class MessageError(ValueError):
    """A payload that is not a valid message of its type."""


@dataclass(frozen=True)
class F:
    """A field: ``kind`` one of int, number, string, bool, vector, matrix, int_map; vectors
    have ``length`` (or None: any), matrices ``cols`` per row."""

    name: str
    kind: str
    doc: str
    length: int | None = None
    cols: int | None = None
    required: bool = True


HEADER = (
    F("seq", "int", "step index k the message belongs to"),
    F("t", "number", "simulation time of step k, s"),
    F("stamp_ns", "int", "sender's wall clock when sent, ns since the Unix epoch"),
)


class MessageType:
    def __init__(self, name: str, doc: str, fields: tuple):
        self.name = name
        self.doc = doc
        self.fields = HEADER + tuple(fields)
        self._by_name = {f.name: f for f in self.fields}

    # -- schema -------------------------------------------------------------------------
    def schema(self) -> dict:
        props = {f.name: _field_schema(f) for f in self.fields}
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"dmpc.{self.name}",
            "description": self.doc,
            "type": "object",
            "properties": props,
            "required": [f.name for f in self.fields if f.required],
        }

    # -- encode / decode ----------------------------------------------------------------
    def encode(self, msg: dict) -> bytes:
        """JSON bytes of msg (validated; stamp_ns filled in if missing)."""
        msg = dict(msg)
        msg.setdefault("stamp_ns", time.time_ns())
        self.validate(msg)
        return orjson.dumps(msg)  # validated above: no NaN or infinity can reach it

    def decode(self, payload: bytes | str) -> dict:
        """Parse and validate; raises MessageError."""
        try:
            msg = orjson.loads(payload)  # rejects NaN and Infinity literals
        except (orjson.JSONDecodeError, TypeError) as exc:
            raise MessageError(f"{self.name}: not valid JSON ({str(exc)[:80]})") from None
        self.validate(msg)
        return msg

    def validate(self, msg) -> None:
        if not isinstance(msg, dict):
            raise MessageError(f"{self.name}: expected a JSON object")
        for f in self.fields:
            if f.name not in msg:
                if f.required:
                    raise MessageError(f"{self.name}: missing field '{f.name}'")
                continue
            _check(self.name, f, msg[f.name])
        if msg["seq"] < 0:
            raise MessageError(f"{self.name}: seq must be >= 0")


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check(tname: str, f: F, v) -> None:
    where = f"{tname}.{f.name}"
    k = f.kind
    if k == "int":
        if not (isinstance(v, int) and not isinstance(v, bool)):
            raise MessageError(f"{where}: expected an integer")
    elif k == "number":
        if not _is_num(v):
            raise MessageError(f"{where}: expected a finite number")
    elif k == "string":
        if not isinstance(v, str) or len(v) > 4096:
            raise MessageError(f"{where}: expected a string (at most 4096 characters)")
    elif k == "bool":
        if not isinstance(v, bool):
            raise MessageError(f"{where}: expected true or false")
    elif k == "vector":
        if not isinstance(v, list) or (f.length is not None and len(v) != f.length) or len(v) > 10000:
            raise MessageError(f"{where}: expected a list of {f.length or 'some'} numbers")
        _check_numbers(where, v, 1)
    elif k == "matrix":
        if not isinstance(v, list) or len(v) > 10000 or not all(isinstance(row, list) for row in v):
            raise MessageError(f"{where}: expected a list of rows")
        if v and f.cols is not None and any(len(row) != f.cols for row in v):
            raise MessageError(f"{where}: expected rows of {f.cols} numbers")
        if v:
            _check_numbers(where, v, 2)
    elif k == "int_map":
        if not isinstance(v, dict) or len(v) > 64:
            raise MessageError(f"{where}: expected an object of integers")
        if not all(isinstance(x, int) and not isinstance(x, bool) for x in v.values()):
            raise MessageError(f"{where}: expected integer values")
    elif k == "any":
        pass
    else:  # pragma: no cover - a programming error in a type definition
        raise AssertionError(k)


def _check_numbers(where: str, v: list, ndim: int) -> None:
    """All entries finite JSON numbers (no bools, strings or nulls), checked by NumPy: a
    plan's 84-number trajectory is validated in microseconds, not a Python loop."""
    try:
        arr = np.asarray(v)
    except ValueError:  # ragged
        raise MessageError(f"{where}: expected rows of equal length") from None
    if arr.ndim != ndim or arr.dtype.kind not in "fi":
        raise MessageError(f"{where}: expected finite numbers")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise MessageError(f"{where}: expected finite numbers")


def _field_schema(f: F) -> dict:
    num = {"type": "number"}
    if f.kind == "int":
        s = {"type": "integer"}
    elif f.kind == "number":
        s = dict(num)
    elif f.kind == "string":
        s = {"type": "string"}
    elif f.kind == "bool":
        s = {"type": "boolean"}
    elif f.kind == "vector":
        s = {"type": "array", "items": num}
        if f.length is not None:
            s.update(minItems=f.length, maxItems=f.length)
    elif f.kind == "matrix":
        row = {"type": "array", "items": num}
        if f.cols is not None:
            row.update(minItems=f.cols, maxItems=f.cols)
        s = {"type": "array", "items": row}
    elif f.kind == "int_map":
        s = {"type": "object", "additionalProperties": {"type": "integer"}}
    else:
        s = {}
    s["description"] = f.doc
    return s


STATE = MessageType(
    "state",
    "Plant state at step k (published by the plant before the controllers plan step k).",
    (
        F("eta", "vector", "pose [x, y, z, phi, theta, psi] (m, rad), NED", 6),
        F("nu", "vector", "body velocity [u, v, w, p, q, r] (m/s, rad/s)", 6),
        F("eta_ref", "vector", "the user's reference pose at t (level kinematic reference)", 6),
        F("nu_ref", "vector", "the user's reference body velocity at t", 6),
        F("final", "bool", "true for the state after the last step (no plans are awaited)"),
    ),
)
REFERENCE = MessageType(
    "reference",
    "The target the controllers track over the horizon from step k (feasible or kinematic).",
    (
        F("target", "string", "'feasible' (trajectory optimisation) or 'kinematic'"),
        F("x_ref", "matrix", "target states, N+1 rows of 12", cols=12),
        F("u_ref", "matrix", "target actuated forces [X, Z, K, M, N], N rows of 5", cols=5),
    ),
)
PLAN = MessageType(
    "plan",
    "A controller's plan for step k: its inputs over the horizon and the predicted trajectory.",
    (
        F("controller", "string", "surge, heave, roll, pitch, yaw, cmpc or bsc"),
        F("round", "int", "exchange round within step k (0-based)"),
        F("final", "bool", "true for the last round of step k (the one the plant applies)"),
        F("u", "any", "inputs over the horizon: N numbers (subsystem) or N lists of 5 (cmpc)"),
        F("x_pred", "matrix", "predicted 12-state trajectory, N+1 rows", cols=12),
        F("solve_ms", "number", "wall time of the solve, inputs ready to solution, ms"),
        F("status", "string", "'ok' or why not"),
        F("iterations", "int", "solver iterations"),
        F("peer_seq", "int_map", "seq of each peer plan this plan was built on (-1: none)"),
        F("stale", "bool", "built on a peer plan older than the previous step"),
        F("state_recv_ns", "int", "agent's wall clock when the state of step k arrived, ns", required=False),
        F("ready_ns", "int", "agent's wall clock when this round's inputs were all in (solve start), ns", required=False),
    ),
)
THRUST = MessageType(
    "thrust",
    "What the plant applied over step k: thrusts after saturation and the resulting force.",
    (
        F("u_cmd", "vector", "commanded actuated forces [X, Z, K, M, N] (N, N m)", 5),
        F("thrusts", "vector", "thrusts of T1..T5 after saturation, N", 5),
        F("tau", "vector", "generalised force of the thrusters after saturation, no disturbance", 6),
        F("disturbance", "vector", "disturbance generalised force at the start of the step", 6),
        F("saturated", "bool", "a thruster hit its limit"),
        F("state_stamp_ns", "int", "stamp_ns of the state message of step k"),
        F("plans_in_ns", "int", "plant's wall clock when the last plan for step k arrived, ns"),
        F("deadline_miss", "int_map", "controllers whose plan missed its deadline (1 each)"),
        F("plan_recv_ns", "int_map", "plant's wall clock when each controller's final plan for k arrived, ns", required=False),
        F("fallback", "int_map", "controllers whose inputs came from the plant's safe hold this step, their plans run out (1 each)", required=False),
    ),
)
EVENT = MessageType(
    "event",
    "Lifecycle notices, warnings and errors of any process.",
    (
        F("source", "string", "the role that sent it"),
        F("level", "string", "info, warning or error"),
        F("kind", "string", "machine-readable kind, e.g. ready, started, finished, error"),
        F("text", "string", "human-readable text"),
        F("data", "any", "kind-specific details", required=False),
    ),
)
PATH = MessageType(
    "path",
    "The whole reference path of the run, sent once before step 0 (for display).",
    (
        F("points", "matrix", "the user's reference positions [x, y, z], one per step", cols=3),
        F("target_points", "matrix", "the controllers' target positions, one per step", cols=3),
        F("dt", "number", "sampling period, s"),
    ),
)

TYPES = {m.name: m for m in (STATE, REFERENCE, PLAN, THRUST, EVENT, PATH)}


def type_for_key(key: str) -> MessageType | None:
    """The message type published on a run key (None for keys that are not messages)."""
    parts = str(key).split("/")
    if len(parts) >= 3 and parts[2] == "plan":
        return PLAN
    return TYPES.get(parts[2]) if len(parts) == 3 else None
