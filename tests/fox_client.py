"""A Foxglove WebSocket client for the tests (the protocol the app speaks, subprotocol
``foxglove.sdk.v1``): it subscribes to every channel the server advertises and keeps what
comes, in a thread of its own. Not a test module."""

from __future__ import annotations

import json
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA, TIME = 1, 2


def try_connect(url: str, timeout: float):
    """A connection to ``url`` once the server listens (None after ``timeout`` s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2, max_size=None)
        except (OSError, TimeoutError):
            time.sleep(0.2)
    return None


class FoxgloveClient:
    """Subscribed to every advertised channel: ``messages`` [(topic, log_ns, payload)],
    ``times`` [ns] (the server's broadcast time), ``channels`` id -> advertisement."""

    def __init__(self, ws):
        self.ws = ws
        self.server_info: dict | None = None
        self.channels: dict = {}
        self.messages: list = []
        self.times: list = []
        self.lock = threading.Lock()
        self._subs: dict = {}  # subscription id -> channel id
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            with self.ws:  # (websockets >= 17: a connection is used as a context manager)
                self._receive()
        except ConnectionClosed:
            pass

    def _receive(self) -> None:
        for frame in self.ws:
            if isinstance(frame, str):
                self._on_text(json.loads(frame))
            elif frame[0] == MESSAGE_DATA:
                sub, log_ns = struct.unpack_from("<IQ", frame, 1)
                topic = self.channels[self._subs[sub]]["topic"]
                with self.lock:
                    self.messages.append((topic, log_ns, bytes(frame[13:])))
            elif frame[0] == TIME:
                with self.lock:
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])

    def _on_text(self, msg: dict) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            subs = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                sid = len(self._subs) + 1
                self._subs[sid] = ch["id"]
                subs.append({"id": sid, "channelId": ch["id"]})
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def on(self, topic: str) -> list:
        """(log_ns, payload) of the messages received on ``topic``."""
        with self.lock:
            return [(t, p) for tp, t, p in self.messages if tp == topic]

    def schema_of(self, topic: str) -> dict:
        """The advertisement of ``topic``'s channel."""
        return next(ch for ch in self.channels.values() if ch["topic"] == topic)

    def close(self) -> None:
        self.ws.close()
        self._thread.join(5)
