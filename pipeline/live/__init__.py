"""The live view: a session's streams over foxglove-sdk's WebSocket server while it runs.

``live.enabled=true`` on capture, control or calibrate serves ``ws://<live.host>:<live.port>``
with the recording's topics (:data:`pipeline.recording.TOPICS`) and the view's own
(:mod:`pipeline.live.topics`). The loop never waits for the view: :meth:`LiveView.publish` and
:meth:`LiveView.log` append to a bounded deque that one publisher thread drains; what falls
behind is dropped and counted, and a view that cannot start is a warning. Nothing here touches
the recording. See docs/live.md.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import Iterator
from typing import Any

import foxglove
from foxglove import Channel, Context, Schema

from pipeline.live import topics as lt
from pipeline.live.topics import ALL_TOPICS, LIVE_TOPICS
from pipeline.recording import records as rec

__all__ = ["LIVE_TOPICS", "LiveView", "live_view"]

log = logging.getLogger(__name__)

#: Idle wait of the publisher thread when its queue is empty, s.
_IDLE_S = 0.002
#: ``/live/status`` period, s of wall clock.
_STATUS_S = 1.0
#: The publisher's last messages after ``close`` are sent for at most this long, s.
_DRAIN_S = 2.0
#: How long close waits for the server to stop, s.
_STOP_WAIT_S = 1.0
#: Time the server gets at close to send its clients what it holds, s.
_FLUSH_S = 0.25
#: After a client's first subscription, time for the rest of its burst (Foxglove subscribes
#: panel by panel), s.
_SETTLE_S = 0.5


class _Listener:
    """foxglove-sdk's :class:`~foxglove.websocket.ServerListener`: counts clients and their
    subscriptions, logs who comes and goes."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self.lock = threading.Lock()
        self.subs: dict[int, set[int]] = {}
        self.clients_seen: set[int] = set()
        self.subscribed = threading.Event()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            new = client.id not in self.subs
            self.subs.setdefault(client.id, set()).add(channel.id)
            self.clients_seen.add(client.id)
        if new:
            log.info("live view: client %d subscribed (first: %s)", client.id, channel.topic)
        self.subscribed.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            subs = self.subs.get(client.id)
            if subs is None:
                return
            subs.discard(channel.id)
            gone = not subs
            if gone:
                del self.subs[client.id]
        if gone:
            log.info("live view: client %d left (no subscription remains)", client.id)

    def counts(self) -> tuple[int, int]:
        with self.lock:
            return len(self.subs), sum(len(s) for s in self.subs.values())


#: foxglove-sdk's logger that says a client's outbox is full (it then drops that client's
#: oldest messages).
_SDK_SEND_LOGGER = "foxglove.websocket.connected_client.send_lossy"


class _SlowClientWatch(logging.Handler):
    """Turns foxglove-sdk's "outbox for client ... full" into one warning per client."""

    def __init__(self, view: LiveView) -> None:
        super().__init__(logging.INFO)
        self.view = view
        self.seen: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "outbox for client" not in text or "full" not in text:
            return
        client = text.split("outbox for client", 1)[1].split()[0]
        if client in self.seen:
            return
        self.seen.add(client)
        self.view.stats["slow_clients"] += 1
        log.warning(
            "live view: client %s does not keep up: the server drops its oldest messages "
            "(it holds live.client_backlog=%d per client); the run is not affected",
            client,
            self.view.cfg.client_backlog,
        )


class LiveView:
    """One live view: server, channels, a bounded queue and its publisher thread.

    Parameters
    ----------
    cfg
        The ``live`` config (:class:`pipeline.config.LiveConfig`).
    name
        The server's name as Foxglove shows it.
    annotator
        Draws markers and angles on frames (:class:`pipeline.live.annotate.FrameAnnotator`);
        ``None``: no annotated frames.
    estimator
        Estimates from recorded streams (:class:`pipeline.live.estimates.StreamEstimator`);
        ``None``: no capture-side estimates (a controller logs its own).
    """

    def __init__(
        self,
        cfg: Any,
        *,
        name: str = "fibercal",
        annotator: Any = None,
        estimator: Any = None,
    ) -> None:
        self.cfg = cfg
        self.name = name
        self.annotator = annotator
        self.estimator = estimator
        self.context = Context()
        self.server: Any = None
        self.port: int | None = None
        self.channels: dict[str, Channel] = {}
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque(
            maxlen=int(cfg.queue_size)
        )
        self._seq = 0  # items enqueued; gaps in what the publisher sees are drops
        self._listener = _Listener(self)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending_frame: tuple[bytes, int, int] | None = None  # image message, log time, seq
        self._frame_seq = 0
        self._next_frame_s = 0.0
        self._warned: set[str] = set()
        self._last_t_ns = 0
        self.stats = {
            "queued": 0,
            "published": 0,
            "dropped": 0,
            "frames_annotated": 0,
            "frames_skipped": 0,
            "errors": 0,
            "clients": 0,
            "subscriptions": 0,
            "slow_clients": 0,
        }
        self._watch = _SlowClientWatch(self)
        bank = getattr(estimator, "bank", None)
        if bank is not None:  # the model versions the live estimates run, in every status
            self.stats["models"] = bank.versions()

    # ------------------------------------------------------------------ producer side
    # One producing thread (the run's loop): a gap in the sequence numbers the publisher sees
    # is then exactly what the full deque dropped.
    def publish(self, topic: str, data: bytes, t_ns: int) -> None:
        """A recording message as written (the :class:`RecordingWriter` tap); never blocks."""
        self._seq += 1
        self._queue.append((self._seq, topic, data, t_ns))

    def log(self, stream: str, record: Any, t_ns: int) -> None:
        """A rig loop's record (:class:`rig.interfaces.LiveSink`); never blocks."""
        self._seq += 1
        self._queue.append((self._seq, None, (stream, record), t_ns))

    # ------------------------------------------------------------------ lifetime
    def start(self) -> LiveView:
        """Start the server (on a free port if ``live.port`` is taken) and the publisher."""
        cfg = self.cfg
        kwargs = {
            "name": self.name,
            "host": cfg.host,
            "context": self.context,
            "server_listener": self._listener,
            "message_backlog_size": int(cfg.client_backlog),
        }
        sdk_log = logging.getLogger(_SDK_SEND_LOGGER)
        if sdk_log.getEffectiveLevel() > logging.INFO:
            sdk_log.setLevel(logging.INFO)  # the SDK reports a full outbox at INFO
        sdk_log.addHandler(self._watch)
        try:
            self.server = foxglove.start_server(port=int(cfg.port), **kwargs)
        except RuntimeError as exc:
            if int(cfg.port) == 0 or "in use" not in str(exc):
                sdk_log.removeHandler(self._watch)
                raise
            self.server = foxglove.start_server(port=0, **kwargs)
            log.warning(
                "live view: port %d on %s is in use (%s); serving on port %d instead: connect "
                "Foxglove to ws://%s:%d",
                cfg.port, cfg.host, exc, self.server.port, _host(cfg.host), self.server.port,
            )  # fmt: skip
        try:
            self.port = int(self.server.port)
            for topic, spec in ALL_TOPICS.items():
                schema = Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                data=spec.schema_data)  # fmt: skip
                self.channels[topic] = Channel(
                    topic,
                    schema=schema,
                    message_encoding=spec.message_encoding,
                    context=self.context,
                    metadata={"fibercal_schema_version": str(rec.SCHEMA_VERSION)},
                )
            self._thread = threading.Thread(target=self._run, name="fibercal-live", daemon=True)
            self._thread.start()
        except BaseException:
            _stop_quietly(self.server)
            sdk_log.removeHandler(self._watch)
            raise
        log.info("live view: serving on ws://%s:%d", _host(cfg.host), self.port)
        return self

    def wait_for_client(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` until some client subscribes (then half a second more for
        the rest of its subscriptions); True if one did."""
        if timeout_s <= 0:
            return self._listener.subscribed.is_set()
        log.info("live view: waiting up to %.0f s for a client on port %d", timeout_s, self.port)
        ok = self._listener.subscribed.wait(timeout_s)
        if ok:
            time.sleep(_SETTLE_S)
        else:
            log.warning("live view: no client after %.0f s; starting without one", timeout_s)
        return ok

    def close(self) -> dict[str, Any]:
        """Send what is queued (for up to 2 s), stop the thread and the server; the counts."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=_DRAIN_S + 5.0)
        if self._listener.counts()[0]:
            time.sleep(_FLUSH_S)  # the server sends what it holds; stopping drops the rest
        if self.server is not None:
            # A client that stopped reading holds a graceful stop up for tens of seconds: stop
            # in the background and wait only briefly (the run's end must not wait for it).
            stopper = threading.Thread(target=_stop_quietly, args=(self.server,), daemon=True)
            stopper.start()
            stopper.join(timeout=_STOP_WAIT_S)
            if stopper.is_alive():
                log.warning(
                    "live view: the server is still stopping after %.0f s (a client that does "
                    "not read holds it up); it finishes in the background",
                    _STOP_WAIT_S,
                )
            self.server = None
        logging.getLogger(_SDK_SEND_LOGGER).removeHandler(self._watch)
        for ch in self.channels.values():
            with contextlib.suppress(Exception):
                ch.close()
        s = self.stats
        s["clients_seen"] = len(self._listener.clients_seen)
        level = logging.WARNING if s["dropped"] or s["errors"] else logging.INFO
        log.log(
            level,
            "live view closed: %d messages published, %d dropped (publisher behind), %d frames "
            "annotated, %d skipped, %d errors, %d client(s) over the run (%d too slow)",
            s["published"], s["dropped"], s["frames_annotated"], s["frames_skipped"],
            s["errors"], s["clients_seen"], s["slow_clients"],
        )  # fmt: skip
        return dict(s)

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ publisher thread
    def _run(self) -> None:
        last_seq = 0
        next_status = time.monotonic()
        deadline: float | None = None
        while True:
            if self._stop.is_set() and deadline is None:
                deadline = time.monotonic() + _DRAIN_S
            try:
                item = self._queue.popleft()
            except IndexError:
                if self._pending_frame is not None:
                    self._annotate_pending()
                    continue
                if deadline is not None:
                    break
                time.sleep(_IDLE_S)
            else:
                seq = item[0]
                if seq != last_seq + 1:
                    self.stats["dropped"] += seq - last_seq - 1
                    self._warn_once("dropped", "the publisher fell behind: oldest messages dropped")
                last_seq = seq
                self._handle(item)
            if deadline is not None and time.monotonic() > deadline:
                left = len(self._queue)
                self.stats["dropped"] += left
                self._queue.clear()
                if left:
                    log.warning("live view: %d messages left unsent at close", left)
                break
            now = time.monotonic()
            if now >= next_status:
                next_status = now + _STATUS_S
                try:
                    self._status()
                except Exception as exc:
                    self.stats["errors"] += 1
                    self._warn_once("status", f"{lt.TOPIC_STATUS}: {exc}")
        self.stats["queued"] = self._seq

    def _handle(self, item: tuple[Any, ...]) -> None:
        _, topic, data, t_ns = item
        try:
            if topic is None:
                stream, record = data
                topic, data = lt.stream_payload(stream, record, t_ns)
            self._send(topic, data, t_ns)
            self._derive(topic, data, t_ns)
        except Exception as exc:
            self.stats["errors"] += 1
            self._warn_once(f"error:{topic}", f"{topic}: {type(exc).__name__}: {exc}")

    def _send(self, topic: str, data: bytes, t_ns: int) -> None:
        self.channels[topic].log(data, log_time=int(t_ns))
        self.stats["published"] += 1
        self._last_t_ns = max(self._last_t_ns, int(t_ns))

    def _derive(self, topic: str, data: bytes, t_ns: int) -> None:
        """The live topics worked out from a recording message."""
        est = self.estimator
        if topic == rec.TOPIC_COLOR:
            if self.annotator is not None:
                if self._pending_frame is not None:
                    self.stats["frames_skipped"] += 1
                self._pending_frame = (data, t_ns, self._frame_seq)
            self._frame_seq += 1
        elif topic == rec.TOPIC_MOTOR_STATE and est is not None:
            out = est.on_motor(json.loads(data), t_ns)
            if out:
                self._send(lt.TOPIC_ESTIMATES, lt.estimate_payload(t_ns, out), t_ns)
        elif topic == rec.TOPIC_BOARD and est is not None:
            est.on_board(json.loads(data), t_ns)
        elif topic == rec.TOPIC_PHASE and est is not None:
            est.on_phase(json.loads(data))
        elif topic == rec.TOPIC_TRUTH:
            batch = json.loads(data)
            sources = batch.get("source") or []
            for i, src in enumerate(sources):
                if src == "step":
                    row = {k: v[i] for k, v in batch.items() if isinstance(v, list)}
                    self._send(lt.TOPIC_TRUTH, lt.truth_payload(row), row["t_ns"])

    def _annotate_pending(self) -> None:
        pending, self._pending_frame = self._pending_frame, None
        assert pending is not None
        data, t_ns, frame = pending
        now = time.monotonic()
        wanted = (
            self.channels[lt.TOPIC_ANNOTATED].has_sinks()
            or self.channels[lt.TOPIC_LABELS].has_sinks()
        )
        if now < self._next_frame_s or not wanted:
            self.stats["frames_skipped"] += 1
            return
        self._next_frame_s = now + 1.0 / float(self.cfg.image_hz)
        try:
            jpeg, result = self.annotator.annotate(rec.decode_image(data))
            self._send(lt.TOPIC_ANNOTATED, rec.encode_image(t_ns, jpeg), t_ns)
            labels = {"host_time_ns": int(t_ns), "frame": frame}
            labels |= {k: lt.finite(a) for k, a in zip(lt.ANGLES, result.angles_deg, strict=True)}
            labels |= {"label_ok": bool(result.label_ok), "flags": list(result.flags)}
            self._send(lt.TOPIC_LABELS, rec.encode_json(labels), t_ns)
            self.stats["frames_annotated"] += 1
        except Exception as exc:
            self.stats["errors"] += 1
            self._warn_once("annotate", f"frame {frame} not annotated: {exc}")

    def _status(self) -> None:
        clients, subs = self._listener.counts()
        self.stats["clients"], self.stats["subscriptions"] = clients, subs
        self.stats["queued"] = self._seq
        # On the run's clock (simulated on the twin), as every other topic.
        t_ns = self._last_t_ns or time.monotonic_ns()
        self.channels[lt.TOPIC_STATUS].log(rec.encode_json(dict(self.stats)), log_time=t_ns)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("live view: %s", text)


def _stop_quietly(server: Any) -> None:
    with contextlib.suppress(Exception):
        server.stop()


def _host(host: str) -> str:
    return "localhost" if host in ("127.0.0.1", "0.0.0.0", "::") else host


@contextlib.contextmanager
def live_view(cfg: Any, *, name: str = "fibercal", kind: str = "capture") -> Iterator[Any]:
    """The live view of a run configured by ``cfg`` (a :class:`pipeline.config.Config`), or
    ``None`` when ``live.enabled`` is false or the view cannot start (a warning says why).

    ``kind="capture"`` also annotates frames and, with ``live.estimates``, runs the newest
    exported models on the recorded streams. The view waits for a client up to
    ``live.wait_for_client_s`` before the block runs, and is closed after it.
    """
    live = cfg.live
    if not live.enabled:
        yield None
        return
    annotator = estimator = None
    if kind == "capture":
        from pipeline.live.annotate import FrameAnnotator

        colours = {m: tuple(getattr(cfg.rig.markers, m).bgr) for m in ("base", "mcp", "pip",
                   "dip", "tip")}  # fmt: skip
        annotator = FrameAnnotator(cfg.markers, colours, cfg.rig.finger.hard_stops_deg)
        if live.estimates:
            from pipeline.live.estimates import StreamEstimator, load_models

            # The session's calibrated versions where it has them (a session in use).
            session = getattr(cfg, "session", None)
            bank = load_models(cfg.paths.models, session, getattr(cfg, "labels", "camera"))
            estimator = StreamEstimator(bank) if bank is not None else None
    view = LiveView(live, name=name, annotator=annotator, estimator=estimator)
    try:
        view.start()
    except Exception as exc:
        log.warning("live view off: the server did not start on %s:%s (%s)", live.host,
                    live.port, exc)  # fmt: skip
        yield None
        return
    try:
        view.wait_for_client(float(live.wait_for_client_s))
        yield view
    finally:
        view.close()
