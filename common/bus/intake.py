"""What every receiving process does with a sample before it files it, written once.

``Intake.receive`` admits a sample (``common.bus.admission``: its size, then its
publisher's budget), decodes and validates it (``common.bus.messages.decode_on_key``) and
hands it on; anything refused is counted in the inbox by reason and key and, with a node,
announced (``common.bus.rejections``). The two rules of a receiver that knows its step:
``check_seq`` (a message from a step the receiver has moved past is ``stale_seq``; one
further ahead than a legitimate sender can be is ``future_seq``) and ``first_copy`` (a
second message for a filled slot is a ``duplicate``, the first one wins, except the
sender's own flagged re-send, which is ignored).
"""

from __future__ import annotations

from common.bus import messages as M
from common.bus.admission import Gate
from common.bus.messages import MessageError, decode_on_key
from common.bus.rejections import RejectionReporter


class Intake:
    """Admission, decoding and rejection counting of one receiver's samples."""

    def __init__(self, inbox, max_bytes: int | None = None, node=None, step=lambda: (0, 0.0)):
        """``inbox`` counts the rejections; ``max_bytes`` caps every payload (beside its
        type's cap); with ``node``, the counts are published, stamped with ``step()``."""
        self.inbox = inbox
        self.gate = Gate(inbox.reject, max_bytes=max_bytes)
        self.reporter = RejectionReporter(node, inbox.rejections, step) if node else None

    def receive(self, sample, mtype, handle, key_check=None) -> None:
        """Admit, (``key_check(key)``: rule out by the key alone), decode, then
        ``handle(msg)``; a MessageError anywhere is counted, never raised."""
        key = str(sample.key_expr)
        if not self.gate.admit(sample, key):
            return
        try:
            if key_check is not None:
                key_check(key)
            handle(decode_on_key(key, sample.payload, mtype))
        except MessageError as exc:
            self.inbox.reject(exc.reason, key)

    def close(self) -> None:
        """Publish the final counts now (if there is a node)."""
        if self.reporter is not None:
            self.reporter.close()


def check_seq(what: str, seq: int, step: int, ahead: int | None = None) -> None:
    """The stale and future rules against the receiver's ``step`` (-1: none yet): older
    than ``step - 1`` is stale; more than ``ahead`` past ``step`` is in the future."""
    if step < 0:
        return
    if seq < step - 1:
        raise MessageError(f"{what}: seq {seq} is older than step {step - 1}", M.STALE_SEQ)
    if ahead is not None and seq > step + ahead:
        raise MessageError(f"{what}: seq {seq} is ahead of step {step + ahead}", M.FUTURE_SEQ)


#: the plant's events after which no more inputs of a step come
END_KINDS = ("finished", "error", "stopped")


def ends_run(event: dict) -> bool:
    """Whether an event is the plant's end of the run."""
    return event["source"] == "plant" and event["kind"] in END_KINDS


def file_step_input(inbox, kind: str, msg: dict, newest: int) -> bool:
    """The rule for a step's input (a state, a measurement): not older than the step
    before ``newest``, a re-sent copy noted under ("resent", seq) (its sender still waits
    for that step), only the first copy filed. True when the caller should file it under
    (kind, seq); raises MessageError (stale, duplicate)."""
    seq = msg["seq"]
    check_seq(kind, seq, newest)
    if msg.get("resent"):
        inbox.put(("resent", seq), msg)
    return first_copy(inbox.get((kind, seq)) is not None, msg, kind)


def first_copy(filled: bool, msg: dict, what: str) -> bool:
    """Whether ``msg`` is the first for its slot (``filled``: the slot has one already):
    True to file it; False for the sender's flagged re-send (ignored); else a duplicate."""
    if not filled:
        return True
    if msg.get("resent"):
        return False
    raise MessageError(f"{what}: a second copy for step {msg['seq']}", M.DUPLICATE)
