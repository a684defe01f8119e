"""A Foxglove WebSocket protocol client for the live-view tests (the ``websockets`` library).

It speaks the protocol as the Foxglove app does (``foxglove.sdk.v1``, falling back to
``foxglove.websocket.v1``): reads ``serverInfo`` and ``advertise``, subscribes to channels by
id, and decodes binary *message data* frames (opcode 1: subscription id u32, log time u64, then
the payload, little-endian). It runs its own event loop in a thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1


@dataclass
class Received:
    """What one client saw."""

    server_info: dict[str, Any] = field(default_factory=dict)
    subprotocol: str | None = None
    #: Advertised channels by topic (``id``, ``encoding``, ``schemaName``, ``schema``, ...).
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: ``(log_time_ns, payload)`` by topic, in arrival order.
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=lambda: defaultdict(list))
    closed: str = ""

    def json(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        return [(t, json.loads(d)) for t, d in self.messages.get(topic, [])]

    def rate_hz(self, topic: str) -> float:
        """Messages per second of log time (the session's clock)."""
        t = [t for t, _ in self.messages.get(topic, [])]
        return (len(t) - 1) / ((max(t) - min(t)) * 1e-9) if len(t) > 2 else 0.0


async def _advertised(ws: Any, out: Received) -> None:
    while not out.channels:
        msg = json.loads(await ws.recv())
        if msg["op"] == "serverInfo":
            out.server_info = msg
        elif msg["op"] == "advertise":
            out.channels.update({c["topic"]: c for c in msg["channels"]})


async def _subscribe(ws: Any, out: Received, topics: list[str] | None) -> dict[int, str]:
    chosen = [c for t, c in out.channels.items() if topics is None or t in topics]
    subs = [{"id": i + 1, "channelId": c["id"]} for i, c in enumerate(chosen)]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return {s["id"]: c["topic"] for s, c in zip(subs, chosen, strict=True)}


async def _listen(url: str, out: Received, topics: list[str] | None, stop: threading.Event):
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        out.subprotocol = ws.subprotocol
        await _advertised(ws, out)
        by_sub = await _subscribe(ws, out, topics)
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed as exc:
                out.closed = str(exc)
                return
            if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                out.messages[by_sub[sub]].append((log_time, msg[13:]))


class Client(threading.Thread):
    """Subscribe to ``topics`` (default: everything advertised) and record until the server
    closes the connection or :meth:`stop`."""

    def __init__(self, port: int, topics: list[str] | None = None) -> None:
        super().__init__(daemon=True)
        self.url = f"ws://127.0.0.1:{port}"
        self.topics = topics
        self.received = Received()
        self.error: BaseException | None = None
        self._stop_event = threading.Event()

    def run(self) -> None:
        try:
            asyncio.run(_listen(self.url, self.received, self.topics, self._stop_event))
        except BaseException as exc:
            self.error = exc

    def stop(self) -> Received:
        self._stop_event.set()
        self.join(timeout=10)
        return self.received


class FlappingClient(threading.Thread):
    """Connects, subscribes to everything, disconnects; again and again until stopped."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.url = f"ws://127.0.0.1:{port}"
        self.cycles = 0
        self.errors: list[str] = []
        self._stop_event = threading.Event()

    async def _cycle(self) -> None:
        async with websockets.connect(self.url, subprotocols=SUBPROTOCOLS, close_timeout=1) as ws:
            out = Received()
            await _advertised(ws, out)
            await _subscribe(ws, out, None)
            await asyncio.sleep(0.02)

    def run(self) -> None:
        async def main() -> None:
            while not self._stop_event.is_set():
                try:
                    await self._cycle()
                    self.cycles += 1
                except (OSError, websockets.WebSocketException) as exc:
                    self.errors.append(repr(exc))
                    await asyncio.sleep(0.05)

        asyncio.run(main())

    def stop(self) -> int:
        self._stop_event.set()
        self.join(timeout=10)
        return self.cycles


class SlowClient(threading.Thread):
    """Subscribes to everything, images included, then never reads: the server's sends back
    up (``max_queue=1`` stops the library reading for it) until the server drops its messages."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.url = f"ws://127.0.0.1:{port}"
        self.subscribed = threading.Event()
        self._stop_event = threading.Event()

    def run(self) -> None:
        async def main() -> None:
            ws = await websockets.connect(
                self.url, subprotocols=SUBPROTOCOLS, max_size=None, max_queue=1
            )
            out = Received()
            await _advertised(ws, out)
            await _subscribe(ws, out, None)
            self.subscribed.set()
            while not self._stop_event.is_set():
                await asyncio.sleep(0.05)
            ws.transport.abort()  # as a hung viewer dies: no closing handshake

        with contextlib.suppress(OSError, websockets.WebSocketException):
            asyncio.run(main())  # the server may give up on it

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=10)
