"""Message types of the bus (contract), each defined once; JSON Schemas generated from them.

Every message is a JSON object with ``seq`` (the step it belongs to), ``t`` (simulation
time, s) and ``stamp_ns`` (the sender's wall clock when sent, ns since the Unix epoch).
``decode`` validates a payload against its type and raises ``MessageError`` with a one-line
reason, so nothing malformed (wrong type or length, NaN, infinity) reaches a controller or
the plant.

Hostile input (docs/failures.md, "Hostile and malformed input"): ``decode`` checks the
payload's size before parsing it (``max_bytes``: ``MAX_PAYLOAD_BYTES``, or
``MAX_PATH_PAYLOAD_BYTES`` for the one-off ``path``), then JSON, then every field: its JSON
type (``true`` is not a number, not even inside an array), its shape, finiteness and its
limits (``F.bound``: generous physical bounds a legitimate sender never reaches, e.g.
thrusts within the thrusters' limits, attitude within the model's domain), and that a
step's ``t`` is ``seq * DT``. Every ``MessageError`` carries a short, stable ``reason`` (one of
``REASONS``); the receivers add the reasons that need context (unknown controller, stale or
duplicate ``seq``) and count rejections by these codes, so that counts add up across
processes (summary.json ``rejected_messages``).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, fields
from typing import ClassVar

import numpy as np

from common.bus import codec
from common.bus.keys import parse_key
from common.control import registry
from common.model.params import DT, RobotParams

# -- reasons a message is rejected (contract: the keys of summary.json rejected_messages) ---
OVERSIZE = "oversize"  #: payload larger than its type's max_bytes (not parsed)
JSON = "json"  #: not JSON (or not UTF-8, or nested too deep)
NON_FINITE = "non_finite"  #: NaN or +-Infinity (JSON tokens, or a number beyond a double)
SCHEMA = "schema"  #: not a JSON object, or a required field missing
TYPE = "type"  #: a field of the wrong JSON type (e.g. true or "1" where a number belongs)
SHAPE = "shape"  #: wrong length, rows of the wrong length, ragged or too long
LIMIT = "limit"  #: a value beyond its limit (input or thrust limit, attitude domain, seq range)
TIME = "time"  #: t does not match seq * DT
UNKNOWN_CONTROLLER = "unknown_controller"  #: a plan from a controller that is not in the run
KEY_MISMATCH = "key_mismatch"  #: published on another key than its content says (plan/<controller>)
STALE_SEQ = "stale_seq"  #: seq older than what the receiver has moved past (a replay)
FUTURE_SEQ = "future_seq"  #: seq further ahead than any legitimate sender can be
DUPLICATE = "duplicate"  #: a second message for a slot already filled (the first one wins)
RATE_LIMITED = (
    "rate_limited"  #: beyond its publisher's budget: dropped undecoded (common.bus.admission)
)
BAD_PATH = "bad_path"  #: a path request the planner cannot follow (too few samples, ...)
REASONS = (
    OVERSIZE,
    JSON,
    NON_FINITE,
    SCHEMA,
    TYPE,
    SHAPE,
    LIMIT,
    TIME,
    UNKNOWN_CONTROLLER,
    KEY_MISMATCH,
    STALE_SEQ,
    FUTURE_SEQ,
    DUPLICATE,
    RATE_LIMITED,
    BAD_PATH,
)

#: largest payload of a plan or a reference, bytes: the largest legitimate ones, at the
#: largest horizon (N = 100: 1712 numbers), are about 40 KB: 6x margin. A receiver that
#: knows the run's horizon holds them to ``horizon_max_bytes(N)`` before decoding.
MAX_PAYLOAD_BYTES = 256 * 1024
#: largest payload of the messages whose size does not grow with the horizon (state,
#: thrust: under 1 KB), bytes
MAX_FIXED_PAYLOAD_BYTES = 8 * 1024
#: largest ``event`` payload, bytes: a text of at most 4096 characters and its data (a
#: process's rejection counts by key: under 4 KB)
MAX_EVENT_PAYLOAD_BYTES = 64 * 1024
#: largest ``path`` payload, bytes: the one-off path of the whole run (134 KB for 120 s);
#: its matrices hold at most 10000 rows (a 1000 s run), at most about 1.4 MB of JSON
MAX_PATH_PAYLOAD_BYTES = 2 * 1024 * 1024
#: largest seq accepted (3 years of 0.1 s steps)
MAX_SEQ = 10**9
#: tolerance of t against seq * DT, s
TIME_TOLERANCE_S = 1e-6

_P = RobotParams()
#: bounds of a 12-state [x, y, z, phi, theta, psi, u, v, w, p, q, r]: positions within 10 km,
#: roll and pitch within the model's domain (J2 is singular at pi/2; the plant stops at
#: 1.45 rad), heading (unwrapped) within 10^4 rad, velocities within 100 m/s or rad/s
STATE_BOUND = (1e4, 1e4, 1e4, 1.5, 1.5, 1e4) + (100.0,) * 6
#: bound of forces and moments that are not limited by the actuators (reference feed-forward
#: of the kinematic target, disturbance, tau), N or N m
FORCE_BOUND = 1e4
#: limits of the actuated generalised forces [X, Z, K, M, N] (common.model.params), N and N m
TAU_MAX = tuple(float(v) for v in _P.tau_max)
#: limits of the thrusts T1..T5 (common.model.params), N
THRUST_MAX = tuple(float(v) for v in _P.geometry.thrust_max)
#: doc of the ``resent`` flag of state, reference and plan
RESENT_DOC = (
    "true for a copy of a message sent before: the plant re-sends the step's inputs while "
    "it waits (lockstep), an agent its final plan in answer"
)
_REL = 1 + 1e-9  #: a limit is met up to rounding


class MessageError(ValueError):
    """A payload that is not a valid message of its type; ``reason`` is one of ``REASONS``
    (the message itself is one line)."""

    def __init__(self, text: str, reason: str = SCHEMA):
        super().__init__(text)
        self.reason = reason


@dataclass(frozen=True)
class F:
    """A field: ``kind`` one of int, number, string, bool, vector, matrix, int_map; vectors
    have ``length`` (or None: any), matrices ``cols`` per row. ``bound``: for int a range
    (lo, hi); for number, vector and matrix the largest magnitude, one for all or one per
    element (vector) or column (matrix)."""

    name: str
    kind: str
    doc: str
    length: int | None = None
    cols: int | None = None
    required: bool = True
    bound: object = None


def spec(kind: str, doc: str, length=None, cols=None, bound=None, required=True, **kw):
    """A message field: its kind and doc (``F``); an optional field defaults to None and
    is left out of the message then. ``default`` gives a required field a default (the
    header's ``stamp_ns``, filled in when the message is sent)."""
    meta = {"spec": dict(kind=kind, doc=doc, length=length, cols=cols, bound=bound)}
    meta["spec"]["required"] = required
    if "default" in kw or not required:
        return field(default=kw.get("default"), metadata=meta)
    return field(metadata=meta)


@dataclass(frozen=True, kw_only=True)
class Message:
    """The header of every message: the step it belongs to, its time and its stamp."""

    seq: int = spec("int", "step index k the message belongs to", bound=(0, MAX_SEQ))
    t: float = spec("number", "simulation time of step k, s")
    stamp_ns: int | None = spec(
        "int",
        "sender's wall clock when sent, ns since the Unix epoch",
        bound=(0, 2**64 - 1),
        default=None,
    )

    TYPE: ClassVar[MessageType]

    def to_dict(self) -> dict:
        """The message as it goes on the bus (fields that are None left out)."""
        d = self.__dict__
        return {n: d[n] for n in self.TYPE.names if d[n] is not None}

    @classmethod
    def from_dict(cls, msg: dict):
        """The typed message of a decoded (validated) one; fields it does not declare are
        left behind."""
        return cls(**{f.name: msg[f.name] for f in fields(cls) if f.name in msg})


class MessageType:
    """A message type on the bus: its typed class, its name (the key's kind), its fields
    (``F``: validation and JSON Schema) and its limits."""

    def __init__(self, cls, name: str, stepped: bool = False, max_bytes: int = MAX_PAYLOAD_BYTES):
        """``stepped``: the message belongs to step ``seq`` at ``t = seq * DT``;
        ``max_bytes``: larger payloads are rejected before they are parsed."""
        self.cls = cls
        cls.TYPE = self
        self.name = name
        self.doc = " ".join((cls.__doc__ or "").split())
        self.fields = tuple(F(f.name, **f.metadata["spec"]) for f in fields(cls))
        self.names = tuple(f.name for f in self.fields)
        unknown = [f.name for f in self.fields if f.kind not in CHECKS]
        if unknown:  # a programming error in a type's declaration
            raise TypeError(f"{name}: fields of no known kind: {unknown}")
        self._by_name = {f.name: f for f in self.fields}
        #: (field, its name in a reason, its check): built once, not per message
        self._checks = tuple((f, f"{name}.{f.name}", CHECKS[f.kind]) for f in self.fields)
        self.stepped = stepped
        self.max_bytes = max_bytes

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
        try:  # validated above: no NaN or infinity can reach it
            return codec.encode(msg)
        except codec.CodecError as exc:  # e.g. an int beyond 64 bits in a free-form field
            raise MessageError(f"{self.name}: {exc}", TYPE) from None

    def decode(self, payload: bytes | str) -> dict:
        """Check the size, parse and validate; raises MessageError (and nothing else)."""
        try:
            size = len(payload)
        except TypeError:
            raise MessageError(f"{self.name}: expected bytes", JSON) from None
        if size > self.max_bytes:
            raise MessageError(
                f"{self.name}: payload of {size} bytes, more than {self.max_bytes}", OVERSIZE
            )
        if type(payload) not in (bytes, bytearray, memoryview, str):  # e.g. Zenoh's ZBytes
            try:
                payload = bytes(payload)
            except Exception:  # noqa: BLE001 - whatever it is, it is not a payload
                raise MessageError(f"{self.name}: expected bytes", JSON) from None
        try:
            msg = codec.decode(payload)  # rejects NaN and Infinity literals
        except codec.CodecError as exc:
            if exc.non_finite:
                raise MessageError(
                    f"{self.name}: NaN or infinity, not valid JSON", NON_FINITE
                ) from None
            raise MessageError(f"{self.name}: {exc}", JSON) from None
        self.validate(msg)
        return msg

    def validate(self, msg) -> None:
        if not isinstance(msg, dict):
            raise MessageError(f"{self.name}: expected a JSON object")
        for f, where, check in self._checks:
            if f.name not in msg:
                if f.required:
                    raise MessageError(f"{self.name}: missing field '{f.name}'")
                continue
            check(where, f, msg[f.name])
        if self.stepped and abs(msg["t"] - msg["seq"] * DT) > TIME_TOLERANCE_S:
            raise MessageError(
                f"{self.name}: t = {msg['t']:.9g} s is not seq * {DT:g} s (seq {msg['seq']})", TIME
            )
        if self is PLAN:
            if msg["controller"] not in registry.BY_NAME:
                raise MessageError(
                    f"plan: unknown controller {msg['controller'][:64]!r}", UNKNOWN_CONTROLLER
                )
            _check_plan_inputs(msg["controller"], msg["u"])
            if msg.get("cost") is not None and msg["cost"] < 0:
                raise MessageError("plan.cost: a cost is not negative", LIMIT)
            if msg.get("response") is not None:
                _check_response(msg["response"], len(msg["u"]))


def _check_response(response, n: int) -> None:
    """A combined round's ``response``: for some of the subsystems, n numbers each within
    that subsystem's input limit."""
    if not isinstance(response, dict):
        raise MessageError("plan.response: expected an object of input sequences", TYPE)
    if not 1 <= len(response) <= 5:
        raise MessageError("plan.response: expected 1 to 5 inputs", SHAPE)
    for name, u in response.items():
        c = registry.BY_NAME.get(name)
        if c is None or len(c.inputs) != 1:
            raise MessageError(
                f"plan.response: {name[:64]!r} is not a subsystem", UNKNOWN_CONTROLLER
            )
        number_array(f"plan.response.{name}", u, (n,), TAU_MAX[c.inputs[0]])


def _check_plan_inputs(controller: str, u) -> None:
    """A plan's ``u`` for its controller (``common.control.registry``): 1..1000 samples
    over the horizon, or one sample, of the inputs it decides, within their limits. The
    receivers, who know the run's horizon N, check it besides."""
    c = registry.BY_NAME[controller]
    if not isinstance(u, list):
        raise MessageError("plan.u: expected a list", TYPE)
    if not 1 <= len(u) <= 1000:
        raise MessageError("plan.u: expected 1 to 1000 samples", SHAPE)
    shape = c.plan_shape(len(u)) if c.plan == registry.HORIZON else c.plan_shape(0)
    number_array("plan.u", u, shape, [TAU_MAX[i] for i in c.inputs])


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_int(where: str, f: F, v) -> None:
    if not _is_int(v):
        raise MessageError(f"{where}: expected an integer", TYPE)
    if f.bound is not None and not f.bound[0] <= v <= f.bound[1]:
        raise MessageError(f"{where}: expected an integer in {f.bound[0]}..{f.bound[1]}", LIMIT)


def _check_number(where: str, f: F, v) -> None:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise MessageError(f"{where}: expected a finite number", TYPE)
    try:
        finite = math.isfinite(v)
    except OverflowError:  # an int beyond a double
        finite = False
    if not finite:
        raise MessageError(f"{where}: expected a finite number", NON_FINITE)
    if f.bound is not None and abs(v) > f.bound * _REL:
        raise MessageError(f"{where}: magnitude beyond {f.bound:g}", LIMIT)


def _check_string(where: str, f: F, v) -> None:
    if not isinstance(v, str):
        raise MessageError(f"{where}: expected a string", TYPE)
    if len(v) > 4096:
        raise MessageError(f"{where}: expected a string (at most 4096 characters)", SHAPE)


def _check_bool(where: str, f: F, v) -> None:
    if not isinstance(v, bool):
        raise MessageError(f"{where}: expected true or false", TYPE)


def _check_vector(where: str, f: F, v) -> None:
    if not isinstance(v, list):
        raise MessageError(f"{where}: expected a list of {f.length or 'some'} numbers", TYPE)
    if (f.length is not None and len(v) != f.length) or len(v) > 10000:
        raise MessageError(f"{where}: expected a list of {f.length or 'some'} numbers", SHAPE)
    _check_numbers(where, v, v, f.bound)


def _check_matrix(where: str, f: F, v) -> None:
    if not isinstance(v, list) or not all(isinstance(row, list) for row in v):
        raise MessageError(f"{where}: expected a list of rows", TYPE)
    if len(v) > 10000:
        raise MessageError(f"{where}: expected at most 10000 rows", SHAPE)
    if v and f.cols is not None and any(len(row) != f.cols for row in v):
        raise MessageError(f"{where}: expected rows of {f.cols} numbers", SHAPE)
    if v:
        _check_numbers(where, v, itertools.chain.from_iterable(v), f.bound)


def _check_int_map(where: str, f: F, v) -> None:
    if not isinstance(v, dict):
        raise MessageError(f"{where}: expected an object of integers", TYPE)
    if len(v) > 64:
        raise MessageError(f"{where}: expected at most 64 entries", SHAPE)
    if not all(_is_int(x) for x in v.values()):
        raise MessageError(f"{where}: expected integer values", TYPE)
    if f.bound is not None and not all(f.bound[0] <= x <= f.bound[1] for x in v.values()):
        raise MessageError(f"{where}: expected integers in {f.bound[0]}..{f.bound[1]}", LIMIT)


#: the check of each field kind ("any": free-form, checked by whoever reads it)
CHECKS = {
    "int": _check_int,
    "number": _check_number,
    "string": _check_string,
    "bool": _check_bool,
    "vector": _check_vector,
    "matrix": _check_matrix,
    "int_map": _check_int_map,
    "any": lambda where, f, v: None,
}


_NUMBER_TYPES = {int, float}


#: a list of at most this many numbers is checked in Python: below it NumPy's per-call cost
#: (an array made, three ufuncs) is most of the check (a state's four 6-vectors: 30 us in
#: NumPy, a few in Python)
SHORT_LIST = 32
_limits_cache: dict = {}


def _limits(bound, n: int):
    """The magnitude limit of each of n numbers (``bound``: one for all, or one each), the
    rounding allowance included; None when ``bound`` does not give one per number."""
    try:
        key = (bound, n)
        hit = _limits_cache.get(key)
    except TypeError:  # an unhashable bound (a list, an array): computed each time
        key, hit = None, None
    if hit is None:
        b = np.broadcast_to(np.asarray(bound, dtype=float), (n,)) if np.ndim(bound) <= 1 else None
        hit = tuple(float(x) * _REL for x in b) if b is not None and b.shape == (n,) else ()
        if key is not None:
            _limits_cache[key] = hit
    return hit or None


def _short_numbers_ok(where: str, v: list, bound) -> bool:
    """The check of ``_check_numbers`` for a short flat list, in Python; False when it
    cannot say (a bound of another shape): NumPy's check then decides."""
    limits = None
    if bound is not None:
        try:
            limits = _limits(bound, len(v))
        except ValueError:  # a bound that does not broadcast to v
            return False
        if limits is None:
            return False
    for x in v:
        if type(x) not in _NUMBER_TYPES:
            raise MessageError(f"{where}: expected numbers only", TYPE)
    try:
        values = [float(x) for x in v]
    except OverflowError:  # an int beyond a double
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE) from None
    if not all(map(math.isfinite, values)):
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE)
    if limits is not None and any(abs(x) > b for x, b in zip(values, limits, strict=True)):
        raise MessageError(f"{where}: a value beyond its limit", LIMIT)
    return True


def _check_numbers(where: str, v: list, entries, bound) -> None:
    """All entries (``entries``: v's numbers, flattened) JSON numbers, not bools, strings,
    nulls or lists (checked on their Python types first: NumPy would read ``true`` as 1.0),
    then finite and within ``bound``: a short flat list in Python, anything else by NumPy
    (a plan's 84-number trajectory is validated in microseconds, not a Python loop)."""
    if entries is v and len(v) <= SHORT_LIST and _short_numbers_ok(where, v, bound):
        return
    if not set(map(type, entries)) <= _NUMBER_TYPES:
        raise MessageError(f"{where}: expected numbers only", TYPE)
    try:
        arr = np.asarray(v, dtype=float)
    except (OverflowError, ValueError, TypeError):  # an int beyond a double
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE) from None
    if not np.isfinite(arr).all():
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE)
    if bound is not None and np.any(np.abs(arr) > np.asarray(bound) * _REL):
        raise MessageError(f"{where}: a value beyond its limit", LIMIT)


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


@dataclass(frozen=True, kw_only=True)
class StateMessage(Message):
    """The state the controllers use at step k: the estimator's estimate (with the
    estimated disturbance ``d_hat``), or, with ideal sensors and no estimator, the plant's
    true state."""

    eta: list = spec(
        "vector", "pose [x, y, z, phi, theta, psi] (m, rad), NED", 6, bound=STATE_BOUND[:6]
    )
    nu: list = spec(
        "vector", "body velocity [u, v, w, p, q, r] (m/s, rad/s)", 6, bound=STATE_BOUND[6:]
    )
    final: bool = spec("bool", "true for the state after the last step (no plans are awaited)")
    eta_ref: list | None = spec(
        "vector",
        "the user's reference pose at t (level kinematic reference); from the plant only (the "
        "truth has it always)",
        6,
        bound=STATE_BOUND[:6],
        required=False,
    )
    nu_ref: list | None = spec(
        "vector",
        "the user's reference body velocity at t; from the plant only",
        6,
        bound=STATE_BOUND[6:],
        required=False,
    )
    resent: bool | None = spec("bool", RESENT_DOC, required=False)
    d_hat: list | None = spec(
        "vector",
        "estimated generalised disturbance force [X, Y, Z, K, M, N], body frame (N, N m): "
        "what the model lacks, disturbance and model error together; the MPCs predict with it",
        6,
        bound=FORCE_BOUND,
        required=False,
    )
    d_rate: list | None = spec(
        "vector",
        "the estimated rate of change of d_hat (N/s, N m/s); the MPCs extrapolate d_hat "
        "with it over their horizon",
        6,
        bound=FORCE_BOUND,
        required=False,
    )
    sigma: list | None = spec(
        "vector",
        "the estimate's standard deviations: the 12 states, the 6 of d_hat, the 6 of d_rate",
        24,
        bound=FORCE_BOUND,
        required=False,
    )
    agile_chance: float | None = spec(
        "number",
        "the chance of the estimator's agile force model against its calm one, 0..1 (absent "
        "when the sensors let the two be one)",
        bound=1.0,
        required=False,
    )


#: the measured components of each sensor, their bounds (the measurement's bounds: the
#: state's, a little beyond for noise)
SENSOR_FIELDS = {
    "position": STATE_BOUND[0:2],
    "depth": STATE_BOUND[2:3],
    "attitude": (1.6, 1.6, 3.2),
    "rates": STATE_BOUND[9:12],
    "velocity": STATE_BOUND[6:9],
}


@dataclass(frozen=True, kw_only=True)
class MeasurementMessage(Message):
    """What the robot's sensors gave at step k (common.model.sensors), each sensor that
    sampled at k, and the generalised force the robot commanded over the step before: what
    an estimator has."""

    position: list | None = spec(
        "vector", "x, y in NED, m", 2, bound=SENSOR_FIELDS["position"], required=False
    )
    depth: list | None = spec("vector", "z, m", 1, bound=SENSOR_FIELDS["depth"], required=False)
    attitude: list | None = spec(
        "vector",
        "phi, theta, psi (psi wrapped to (-pi, pi]), rad",
        3,
        bound=SENSOR_FIELDS["attitude"],
        required=False,
    )
    rates: list | None = spec(
        "vector", "body rates p, q, r, rad/s", 3, bound=SENSOR_FIELDS["rates"], required=False
    )
    velocity: list | None = spec(
        "vector", "body velocity u, v, w, m/s", 3, bound=SENSOR_FIELDS["velocity"], required=False
    )
    sampled_ns: dict = spec(
        "int_map", "each sensor's sample stamp, ns since the Unix epoch", bound=(0, 2**63 - 1)
    )
    tau_cmd: list = spec(
        "vector",
        "generalised force the thrusters were commanded over the step from k-1 to k, after "
        "allocation and saturation [X, Y, Z, K, M, N] (zeros at k = 0)",
        6,
        bound=FORCE_BOUND,
    )
    final: bool = spec("bool", "true for the measurement after the last step")
    resent: bool | None = spec("bool", RESENT_DOC, required=False)


@dataclass(frozen=True, kw_only=True)
class TruthMessage(Message):
    """The simulator's ground truth at step k: the robot's true state and the true
    disturbance force (for the record and the summaries; no controller reads it)."""

    eta: list = spec(
        "vector", "true pose [x, y, z, phi, theta, psi] (m, rad), NED", 6, bound=STATE_BOUND[:6]
    )
    nu: list = spec(
        "vector", "true body velocity [u, v, w, p, q, r] (m/s, rad/s)", 6, bound=STATE_BOUND[6:]
    )
    eta_ref: list = spec("vector", "the user's reference pose at t", 6, bound=STATE_BOUND[:6])
    nu_ref: list = spec(
        "vector", "the user's reference body velocity at t", 6, bound=STATE_BOUND[6:]
    )
    disturbance: list = spec(
        "vector",
        "true disturbance generalised force at t, body frame (a current is not in it: it acts "
        "through the velocity relative to the oil)",
        6,
        bound=FORCE_BOUND,
    )


@dataclass(frozen=True, kw_only=True)
class ReferenceMessage(Message):
    """The target the controllers track over the horizon from step k (feasible or
    kinematic)."""

    target: str = spec("string", "'feasible' (trajectory optimisation) or 'kinematic'")
    x_ref: list = spec("matrix", "target states, N+1 rows of 12", cols=12, bound=STATE_BOUND)
    u_ref: list = spec(
        "matrix",
        "target actuated forces [X, Z, K, M, N], N rows of 5",
        cols=5,
        bound=FORCE_BOUND,
    )
    final_rounds: dict | None = spec(
        "int_map",
        "the round of each controller's final plan of step k - 1 that the plant applied "
        "(the exchange's round 0 of step k plans on those)",
        required=False,
        bound=(0, 49),
    )
    held: dict | None = spec(
        "int_map",
        "the controllers whose inputs the plant's safe hold had at step k - 1 (1 each; the "
        "planner reads it: every step says it whole)",
        required=False,
        bound=(1, 1),
    )
    resent: bool | None = spec("bool", RESENT_DOC, required=False)


@dataclass(frozen=True, kw_only=True)
class PlanMessage(Message):
    """A controller's plan for step k: its inputs over the horizon and the predicted
    trajectory."""

    controller: str = spec("string", "the controller's name (common.control.registry)")
    round: int = spec("int", "exchange round within step k (0-based)", bound=(0, 999))
    final: bool = spec("bool", "true for the last round of step k (the one the plant applies)")
    u: list = spec(
        "any",
        "inputs over the horizon, in the controller's plan shape (common.control.registry):"
        " N numbers (one input), N lists (several), or one sample (a control law), within"
        " the input limits",
    )
    x_pred: list = spec("matrix", "predicted 12-state trajectory, N+1 rows", cols=12)
    solve_ms: float = spec("number", "wall time of the solve, inputs ready to solution, ms")
    status: str = spec("string", "'ok' or why not")
    iterations: int = spec("int", "solver iterations", bound=(0, 10**9))
    peer_seq: dict = spec(
        "int_map", "seq of each peer plan this plan was built on (-1: none)", bound=(-1, MAX_SEQ)
    )
    stale: bool = spec("bool", "built on a peer plan older than the previous step")
    state_recv_ns: int | None = spec(
        "int", "agent's wall clock when the state of step k arrived, ns", required=False
    )
    ready_ns: int | None = spec(
        "int",
        "agent's wall clock when this round's inputs were all in (solve start), ns",
        required=False,
    )
    resent: bool | None = spec("bool", RESENT_DOC, required=False)
    cost: float | None = spec(
        "number",
        "the plant-wide cost J (the centralised MPC's objective) of the plans this one is "
        "applied with: its own and its peers' as this controller has them (combined rounds: "
        "the common plans of the round, the same at every agent; it never rises from one "
        "round to the next)",
        required=False,
    )
    response: dict | None = spec(
        "any",
        "combined rounds (--combine subspace): this agent's best response to the round's "
        "common plans, by controller: N numbers for each input it optimised (its own and its "
        "partners'), within their limits",
        required=False,
    )


@dataclass(frozen=True, kw_only=True)
class ThrustMessage(Message):
    """What the plant applied over step k: thrusts after saturation and the resulting
    force."""

    u_cmd: list = spec(
        "vector", "commanded actuated forces [X, Z, K, M, N] (N, N m)", 5, bound=TAU_MAX
    )
    thrusts: list = spec("vector", "thrusts of T1..T5 after saturation, N", 5, bound=THRUST_MAX)
    tau: list = spec(
        "vector",
        "generalised force of the thrusters after saturation (with a thruster lag: its mean "
        "over the step), no disturbance",
        6,
        bound=FORCE_BOUND,
    )
    disturbance: list = spec(
        "vector",
        "disturbance generalised force at the start of the step (a current is not in it: it "
        "acts through the velocity relative to the oil)",
        6,
        bound=FORCE_BOUND,
    )
    saturated: bool = spec("bool", "a thruster hit its limit")
    state_stamp_ns: int = spec("int", "stamp_ns of the state message of step k")
    plans_in_ns: int = spec("int", "plant's wall clock when the last plan for step k arrived, ns")
    deadline_miss: dict = spec("int_map", "controllers whose plan missed its deadline (1 each)")
    plan_recv_ns: dict | None = spec(
        "int_map",
        "plant's wall clock when each controller's final plan for k arrived, ns",
        required=False,
    )
    fallback: dict | None = spec(
        "int_map",
        "controllers whose inputs came from the plant's safe hold this step, their plans "
        "run out (1 each)",
        required=False,
    )


@dataclass(frozen=True, kw_only=True)
class EventMessage(Message):
    """Lifecycle notices, warnings and errors of any process."""

    source: str = spec("string", "the role that sent it")
    level: str = spec("string", "info, warning or error")
    kind: str = spec("string", "machine-readable kind, e.g. ready, started, finished, error")
    text: str = spec("string", "human-readable text")
    data: object = spec("any", "kind-specific details", required=False)


@dataclass(frozen=True, kw_only=True)
class PathMessage(Message):
    """The whole reference path of the run, sent once before step 0 (for display)."""

    points: list = spec(
        "matrix",
        "the user's reference positions [x, y, z], one per step",
        cols=3,
        bound=STATE_BOUND[:3],
    )
    target_points: list = spec(
        "matrix",
        "the controllers' target positions, one per step",
        cols=3,
        bound=STATE_BOUND[:3],
    )
    dt: float = spec("number", "sampling period, s", bound=3600.0)


@dataclass(frozen=True, kw_only=True)
class TargetMessage(Message):
    """A window of the controllers' target from the planner, from step ``seq`` on: the
    plant takes each step's horizon of it (the newest window covering a step wins) and
    publishes it as ``reference``. Its first ``kept`` samples are final; the rest, as far
    as the horizon looks, is overtaken by the next window."""

    window: int = spec("int", "the window's number in the run (0, 1, ...)", bound=(0, MAX_SEQ))
    reason: str = spec(
        "string",
        "why it was planned: start, ahead (continuing the target), replan (from the "
        "robot's state, far from the target) or path (a new path requested)",
    )
    status: str = spec(
        "string", "the optimisation's status, or fallback(...) for the best continuation"
    )
    target: str = spec("string", "'feasible' (trajectory optimisation) or 'kinematic'")
    kept: int = spec("int", "samples of it that are final", bound=(1, 10000))
    x: list = spec("matrix", "target states from step seq, rows of 12", cols=12, bound=STATE_BOUND)
    u: list = spec(
        "matrix", "target actuated forces [X, Z, K, M, N], rows of 5", cols=5, bound=FORCE_BOUND
    )
    eta_ref: list = spec(
        "matrix", "the user's reference pose on the same steps", cols=6, bound=STATE_BOUND[:6]
    )
    nu_ref: list = spec(
        "matrix", "the user's reference velocity on the same steps", cols=6, bound=STATE_BOUND[6:]
    )
    solve_ms: float = spec("number", "wall time of its optimisation, ms")


@dataclass(frozen=True, kw_only=True)
class TargetCheckMessage(Message):
    """The planner's verdict on the state of step ``seq``, sent in lockstep only, once per
    state: it has compared the state with the target, and either leaves the target as it
    is (``window`` -1) or is planning window ``window`` from the state, from step seq + 1
    on. A lockstep plant does not begin step seq + 1 before it has the verdict (and, with a
    window, that window): whether and when the target is re-planned is then a matter of
    the run's steps, never of how fast the planner or the machine is."""

    window: int = spec(
        "int",
        "the window being planned from step seq + 1 (a replan), or -1: the target stays",
        bound=(-1, MAX_SEQ),
    )


#: bounds of a requested path's rows: t (s, within a year) and x, y, z
PATH_POINT_BOUND = (3.2e7,) + STATE_BOUND[:3]


@dataclass(frozen=True, kw_only=True)
class PathRequestMessage(Message):
    """A new path for the rest of the run (``seq``: the request's number, the sender's
    own; ``t``: 0), either ``points`` or ``waypoints`` with a ``speed``. The planner joins
    it from the current target (a start out of reach by a transfer) and answers with a
    ``path_accepted`` or ``path_rejected`` event carrying the request's number (and a
    reason code when rejected)."""

    points: list | None = spec(
        "matrix",
        "the path's samples [t, x, y, z]: t (s) from the path's time 0 (see clock), strictly "
        "increasing from 0, at least 10 Hz; x, y, z (m, NED)",
        cols=4,
        bound=PATH_POINT_BOUND,
        required=False,
    )
    waypoints: list | None = spec(
        "matrix",
        "waypoints [x, y, z] (m, NED), flown in straight legs from the target's position",
        cols=3,
        bound=STATE_BOUND[:3],
        required=False,
    )
    speed: float | None = spec(
        "number", "the speed along the waypoints, m/s (with waypoints)", bound=10.0, required=False
    )
    name: str | None = spec("string", "a name for the path (shown in events)", required=False)
    clock: str | None = spec(
        "string",
        "when the path's time 0 is: 'joined' (default: once the target has reached its "
        "start, by a transfer when that is out of reach) or 'receipt' (the request's)",
        required=False,
    )


@dataclass(frozen=True, kw_only=True)
class HeartbeatMessage(Message):
    """A process's main loop is alive (``seq``: the beat's number since the process was
    ready; ``t``: 0). Sent once a second while the loop runs, on ``heartbeat/<role>``;
    none while it is stuck (``common.process.heartbeat``)."""

    role: str = spec("string", "the role of the process that beats")
    loop_age_s: float = spec("number", "seconds since its main loop's last beat", bound=3600.0)


@dataclass(frozen=True, kw_only=True)
class RunMessage(Message):
    """The run's settings, from launch.py every second until the run ends, so that a host
    that joins it (``launch.py join``) starts its roles with them (``seq`` counts the
    messages; ``t``: 0)."""

    config: object = spec("any", "the run's settings by name (common.config, run scope)")
    remote: object = spec("any", "the roles the run waits for from other hosts")
    ends: bool = spec("bool", "the run is ending: a joined host stops its roles")


STATE = MessageType(StateMessage, "state", stepped=True, max_bytes=MAX_FIXED_PAYLOAD_BYTES)
TRUTH = MessageType(TruthMessage, "truth", stepped=True, max_bytes=MAX_FIXED_PAYLOAD_BYTES)
REFERENCE = MessageType(ReferenceMessage, "reference", stepped=True)
PLAN = MessageType(PlanMessage, "plan", stepped=True)
THRUST = MessageType(ThrustMessage, "thrust", stepped=True, max_bytes=MAX_FIXED_PAYLOAD_BYTES)
MEASUREMENT = MessageType(
    MeasurementMessage, "measurement", stepped=True, max_bytes=MAX_FIXED_PAYLOAD_BYTES
)
EVENT = MessageType(EventMessage, "event", max_bytes=MAX_EVENT_PAYLOAD_BYTES)
PATH = MessageType(PathMessage, "path", max_bytes=MAX_PATH_PAYLOAD_BYTES)
TARGET = MessageType(TargetMessage, "target", stepped=True)
TARGET_CHECK = MessageType(
    TargetCheckMessage, "target_check", stepped=True, max_bytes=MAX_FIXED_PAYLOAD_BYTES
)
PATH_REQUEST = MessageType(PathRequestMessage, "path_request", max_bytes=MAX_PATH_PAYLOAD_BYTES)
HEARTBEAT = MessageType(HeartbeatMessage, "heartbeat", max_bytes=1024)
RUN = MessageType(RunMessage, "run", max_bytes=MAX_FIXED_PAYLOAD_BYTES)
TYPES = {
    m.name: m
    for m in (
        STATE, TRUTH, MEASUREMENT, REFERENCE, PLAN, THRUST, EVENT, PATH, TARGET, TARGET_CHECK,
        PATH_REQUEST, HEARTBEAT, RUN,
    )
}  # fmt: skip


def type_for_key(key: str) -> MessageType | None:
    """The message type published on a run key (None for keys that are not messages)."""
    kind, name = parse_key(key)
    if kind in ("plan", "round"):  # a final plan, a round's plan
        return PLAN if name else None
    if kind == "path" and name == "request":
        return PATH_REQUEST
    if kind == "heartbeat":
        return HEARTBEAT if name else None
    if kind == "event":  # event/<role>; a bare event is a recording made before that
        return EVENT
    return TYPES.get(kind) if name is None else None


def horizon_max_bytes(horizon: int) -> int:
    """The largest plan or reference a receiver of a run with horizon N takes, bytes: about
    three times the largest legitimate one (~360 bytes a sample: 12 states and 5 inputs),
    never above ``MAX_PAYLOAD_BYTES``."""
    return min(MAX_PAYLOAD_BYTES, 8192 + 1024 * (horizon + 1))


def max_bytes_for_key(key: str) -> int:
    """The largest payload accepted (or recorded whole) on a key."""
    mtype = type_for_key(key)
    return mtype.max_bytes if mtype is not None else MAX_PAYLOAD_BYTES


def decode_on_key(key: str, payload, mtype: MessageType | None = None) -> dict:
    """Decode a payload received on ``key`` (a Zenoh ``ZBytes`` or bytes). What the key
    alone rules out is rejected before the payload is touched (a key of no message, a plan
    on the key of no controller), then its size before it is copied or parsed; a plan must
    come on ``plan/<its controller>``. ``mtype`` defaults to the key's type. Raises
    MessageError only."""
    key = str(key)
    mtype = mtype or type_for_key(key)
    if mtype is None:
        raise MessageError(f"{key[:200]}: not a message key", SCHEMA)
    on_key = parse_key(key)[1] if mtype in (PLAN, EVENT, HEARTBEAT) else None
    if mtype is PLAN and on_key is not None and on_key not in registry.BY_NAME:
        raise MessageError(
            f"plan: on the key of an unknown controller {on_key[:64]!r}", UNKNOWN_CONTROLLER
        )
    msg = mtype.decode(payload)  # its size first, before it is copied or parsed
    if on_key is not None:
        sender = msg["controller"] if mtype is PLAN else msg.get("source", msg.get("role"))
        if on_key != sender:
            raise MessageError(
                f"{mtype.name}: from {sender[:64]!r} on the key of {on_key[:64]!r}", KEY_MISMATCH
            )
    return msg


def number_array(where: str, v, shape: tuple, bound=None) -> np.ndarray:
    """``v`` (decoded JSON) as a float array of ``shape``: JSON numbers only (no bools),
    finite, magnitudes within ``bound`` (scalar, or per last index). Raises MessageError."""
    if not isinstance(v, list):
        raise MessageError(f"{where}: expected a list", TYPE)
    if len(shape) == 1 and len(v) == shape[0] <= SHORT_LIST and _short_numbers_ok(where, v, bound):
        return np.array(v, dtype=float)
    if len(shape) == 2:
        if not all(isinstance(row, list) for row in v):
            raise MessageError(f"{where}: expected a list of rows", TYPE)
        entries = itertools.chain.from_iterable(v)
    else:
        entries = v
    if not set(map(type, entries)) <= _NUMBER_TYPES:
        raise MessageError(f"{where}: expected numbers only", TYPE)
    try:
        arr = np.asarray(v, dtype=float)
    except OverflowError:
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE) from None
    except (ValueError, TypeError):  # ragged
        raise MessageError(f"{where}: expected numbers of shape {shape}", SHAPE) from None
    if arr.shape != tuple(shape):
        raise MessageError(f"{where}: expected numbers of shape {tuple(shape)}", SHAPE)
    if not np.isfinite(arr).all():
        raise MessageError(f"{where}: expected finite numbers", NON_FINITE)
    if bound is not None and np.any(np.abs(arr) > np.asarray(bound) * _REL):
        raise MessageError(f"{where}: beyond the limit", LIMIT)
    return arr
