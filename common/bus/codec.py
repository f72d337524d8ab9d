"""The one encoding of the bus and the recordings: compact JSON, through orjson.

Every message on the bus and every record in an MCAP file is encoded and decoded here, so
changing the encoding is this module (plus the schema encoding the recordings declare).
orjson is 10-20 times faster than the standard library on the control path, and refuses
NaN and Infinity when decoding.
"""

from __future__ import annotations

import json

import orjson

#: the MCAP message encoding of every channel, and the schema encoding of its schemas
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


class CodecError(ValueError):
    """A value that cannot be encoded, or a payload that does not decode; ``non_finite``:
    it would be valid but for NaN or infinity."""

    def __init__(self, text: str, non_finite: bool = False):
        super().__init__(text)
        self.non_finite = non_finite


def encode(obj) -> bytes:
    """Compact bytes of ``obj`` (the caller has validated it: NaN would become null)."""
    try:
        return orjson.dumps(obj)
    except (TypeError, orjson.JSONEncodeError) as exc:  # e.g. an int beyond 64 bits
        raise CodecError(f"not encodable ({str(exc).splitlines()[0][:80]})") from None


def encode_finite(obj) -> bytes:
    """``encode``, refusing NaN and infinity anywhere in ``obj`` (for unvalidated data)."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError) as exc:
        raise CodecError(f"not encodable ({str(exc)[:80]})", "out of range" in str(exc)) from None


def decode(payload):
    """The value of a payload (bytes, str or memoryview); CodecError if it does not decode."""
    try:
        return orjson.loads(payload)
    except (orjson.JSONDecodeError, TypeError, RecursionError) as exc:
        raise CodecError(f"not valid JSON ({str(exc)[:80]})", _non_finite(payload, exc)) from None


def decode_or_none(payload):
    """The value of a payload, or None if it does not decode (recorded garbage)."""
    try:
        return decode(payload)
    except (CodecError, UnicodeDecodeError):
        return None


def _non_finite(payload, exc) -> bool:
    """Whether a payload orjson refused is JSON but for NaN / Infinity (the standard
    library reads those tokens) or a number beyond a double."""
    if "infinity when parsed" in str(exc):
        return True
    if isinstance(payload, str):
        payload = payload.encode("utf-8", "surrogatepass")
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        return False
    if not (b"NaN" in payload or b"Infinity" in payload):
        return False
    try:
        json.loads(bytes(payload))
    except Exception:  # noqa: BLE001 - any failure: it is not JSON, whatever the reason
        return False
    return True
