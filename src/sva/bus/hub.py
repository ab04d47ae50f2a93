"""A loopback CAN hub: one shared CAN bus for several processes on a machine without vcan.

Clients connect with python-can-remote's ``remote`` interface (``ws://127.0.0.1:PORT/``, see
:mod:`sva.bus.spec`); every frame a client sends reaches every other client whose receive
filters match it (none: every frame) once, in the order it was sent; a client changes its
filters with ``set_filters``, the hub's extension of the protocol (docs/hub.md). Each
connection gets its own bus on a python-can ``virtual`` channel private to the hub, exactly
the model of python-can-remote's server (``can_remote.server``), whose queue and sender thread
per client keep a slow client from holding the others up.

Why not ``can_remote.server.RemoteServer`` as it is: with python-can-remote 0.3.0,

* stopping the server (``shutdown()``/``server_close()``) leaves connected clients connected,
  and their handler threads keep relaying frames between them;
* a client that dies abruptly (killed process) makes its sender thread die on ``BrokenPipeError``
  before it shuts its virtual bus down: the bus stays on the channel and queues every later
  frame forever, the dead client stays in ``server.clients``, and tracebacks go to stderr;
* the status web page handler joins the request path to its folder unchecked, so
  ``GET /../../etc/passwd`` serves any file the process can read;
* a client that connects and never sends its bus request holds a handler thread forever,
  and ``HTTPServer`` does a reverse DNS look-up of the address it binds.

* it turns any field values a client sends into a ``can.Message`` (an identifier of 2**32
  then kills the sender thread of every binary-protocol receiver), allocates whatever length
  a WebSocket frame header claims, and queues frames for a client that never reads without
  bound; periodic tasks are unlimited in number and period.

So the hub keeps python-can-remote's HTTP handler (hand-shake, status page) and its protocol
encoding, and replaces the per-connection session (:class:`_HubSession`), the WebSocket reader
and the message parsing (:mod:`sva.bus.wire`: every field checked, sizes bounded) and the
fan-out (:class:`_HubBus`: bounded queues, a full one drops its client). The bounds are
:class:`~sva.bus.wire.HubLimits`. Clients see no difference: stock ``can_remote.RemoteBus``
clients work too.
"""

from __future__ import annotations

import contextlib
import http.client
import http.server
import json
import logging
import math
import mimetypes
import os.path
import queue
import select
import socket
import socketserver
import struct
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from types import TracebackType
from typing import Any, TypeGuard, cast
from urllib.parse import urlsplit

import can
import can_remote.server
from can.broadcastmanager import CyclicSendTaskABC
from can.interfaces.virtual import VirtualBus
from can.typechecking import CanFilters
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import WebsocketClosed, get_accept_key

from .lines import LineFaultMode, babble_frame, error_frame, fault_mode
from .spec import DEFAULT_HUB_HOST, hub_url, is_loopback_host
from .wire import (
    FILTERS_ANSWER,
    FILTERS_MESSAGE,
    BadMessage,
    HubLimits,
    LimitedWebSocket,
    ProtocolViolation,
    parse_binary_frame,
    parse_filters,
    parse_filters_message,
    parse_json_event,
    parse_json_frame,
)
from .wiretime import Line, LineStats

logger = logging.getLogger(__name__)

__all__ = ["DEFAULT_HUB_CHANNEL", "Hub", "HubError", "HubLimits", "HubStats", "wait_for_hub"]

#: Name of the hub's bus, reported to clients in their ``channel_info``.
DEFAULT_HUB_CHANNEL = "sva-hub"
#: Path answering 200 with a one-line status; used by :func:`wait_for_hub`.
HEALTH_PATH = "/health"
#: Path answering the hub's counters and the modelled line's statistics as JSON.
STATS_PATH = "/stats"

_WEB_ROOT = os.path.join(os.path.dirname(can_remote.server.__file__), "web")
#: Bus options a client may choose; the others (bitrate, fd, ...) mean nothing on the hub.
_CLIENT_OPTIONS = ("receive_own_messages", "can_filters")


class HubError(RuntimeError):
    """The hub cannot start (port in use, not ready in time) or is used in the wrong state."""


class _SessionError(Exception):
    """A client broke the protocol; the session ends with a close frame naming why."""


def wait_for_hub(url: str, timeout: float = 5.0, *, interval: float = 0.02) -> None:
    """Wait until a CAN hub answers HTTP at ``url`` (``ws://HOST:PORT/`` or ``hub://...``).

    Polls the port with a short connection timeout until the server answers a request
    (any HTTP status counts, so stock python-can-remote servers do too).

    :raises TimeoutError: if nothing answers within ``timeout`` seconds.
    """
    parts = urlsplit(url)
    host, port = parts.hostname, parts.port
    if not host or not port:
        raise ValueError(f"CAN hub URL {url!r} needs a host and a port")
    deadline = time.monotonic() + timeout
    last: object = "no answer"
    while True:
        left = deadline - time.monotonic()
        conn = http.client.HTTPConnection(host, port, timeout=max(0.05, min(left, 1.0)))
        try:
            conn.request("GET", HEALTH_PATH, headers={"Connection": "close"})
            response = conn.getresponse()
            response.read()
            return
        except (OSError, http.client.HTTPException) as exc:
            last = exc
        finally:
            conn.close()
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no CAN hub answering at {url} after {timeout:g} s ({last})")
        time.sleep(min(interval, left))  # poll interval, bounded by the deadline


class Hub:
    """A CAN hub on the loopback interface, relaying frames between its clients.

    ::

        with Hub(port=0) as hub:          # port 0: an ephemeral port, see hub.url
            a = open_bus(hub.url)
            b = open_bus(hub.url)

    :param host: loopback address to listen on (``127.0.0.1``, ``::1`` or ``localhost``).
    :param port: TCP port; ``0`` picks a free ephemeral port (read :attr:`url` after start).
    :param channel: the hub's bus name, shown to clients in ``channel_info``. Each hub relays
        on a private virtual channel, so two hubs in one process never share frames.
    :param close_timeout: seconds :meth:`stop` lets clients answer the close handshake before
        it cuts their connections.
    :param limits: the bounds enforced on clients (:class:`~sva.bus.wire.HubLimits`: message
        size, queue per client, periodic tasks, clients); the defaults when ``None``.
    :param line: wire time (:class:`~sva.bus.wiretime.Line`): every frame waits for its turn
        on a line of that bit rate and reaches the others when its transmission ends (see
        :class:`_LineRelay`); ``None``: no wire time, frames are relayed at once.
        ``line_clock`` drives it (a test passes a fake one and calls :meth:`pump_line`).
    :raises ValueError: if ``host`` is not a loopback address or ``port`` is out of range.
    """

    #: Seconds a new connection has to send its bus request.
    BUS_REQUEST_TIMEOUT = 5.0
    #: Seconds an HTTP connection may stay idle before its hand-shake completes.
    HANDSHAKE_TIMEOUT = 10.0
    #: Poll period of each client's sender thread (bounds how long a stop takes to notice).
    POLL_PERIOD = 0.05

    def __init__(
        self,
        host: str = DEFAULT_HUB_HOST,
        port: int = 0,
        channel: str = DEFAULT_HUB_CHANNEL,
        *,
        close_timeout: float = 1.0,
        limits: HubLimits | None = None,
        line: Line | None = None,
        line_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not is_loopback_host(host):
            raise ValueError(
                f"the CAN hub listens on loopback addresses only (127.0.0.1, ::1), not {host!r}"
            )
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port!r}")
        if not channel:
            raise ValueError("the hub channel name must not be empty")
        self.host = host.strip("[]")
        self.channel = channel
        self.close_timeout = close_timeout
        self.limits = limits if limits is not None else HubLimits()
        self._requested_port = port
        self._virtual_channel = f"sva-hub:{channel}:{uuid.uuid4().hex}"
        self._lock = threading.Lock()
        self._server: _HubHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._sessions: set[_HubSession] = set()
        # Every port (client session or in-process bus); the fan-out reads it without the
        # lock: it is replaced whole, never changed in place.
        self._ports: tuple[_HubBus, ...] = ()
        self._accepting = False
        self._stats = HubStats()
        self._line = _LineFault(self)  # fail_line(): the whole hub is one CAN line
        self._relay = _LineRelay(line, line_clock) if line is not None else None

    # -- state ---------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """``True`` between :meth:`start` and :meth:`stop`."""
        return self._server is not None

    @property
    def port(self) -> int:
        """The TCP port listened on (the real one when started with port 0)."""
        server = self._server
        return server.server_port if server is not None else self._requested_port

    @property
    def url(self) -> str:
        """Client URL, ``ws://HOST:PORT/``: pass it as ``--bus`` or to :func:`~sva.bus.open_bus`.

        :raises HubError: if the hub is not running.
        """
        server = self._server
        if server is None:
            raise HubError("the CAN hub is not running")
        return hub_url(str(server.server_address[0]), server.server_port)

    @property
    def client_count(self) -> int:
        """Number of connected clients."""
        with self._lock:
            return len(self._sessions)

    @property
    def stats(self) -> HubStats:
        """A copy of the hub's counters."""
        with self._lock:
            return HubStats(**{f.name: getattr(self._stats, f.name) for f in fields(HubStats)})

    def line_stats(self) -> LineStats | None:
        """Load, frames/s, latencies and drops of the modelled line (None: no wire time)."""
        return self._relay.stats() if self._relay is not None else None

    def pump_line(self, now: float | None = None) -> int:
        """Relay the frames whose wire time ended by ``now`` (the line's clock by default);
        how many. The hub's relay thread does this when it runs; a test on a fake clock
        calls it itself."""
        return self._relay.pump(now) if self._relay is not None else 0

    def __repr__(self) -> str:
        where = self.url if self.running else "stopped"
        return f"<{type(self).__name__} {self.channel!r} {where}>"

    # -- life cycle ----------------------------------------------------------------------

    def start(self, timeout: float = 5.0) -> str:
        """Listen and serve in a background thread; return the URL once the hub answers.

        :raises HubError: if the hub is running already, the port cannot be bound, or the hub
            does not answer within ``timeout`` seconds.
        """
        with self._lock:
            if self._server is not None:
                raise HubError(f"the CAN hub is running already at {self.url}")
            family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            try:
                server = _HubHTTPServer(self, (self.host, self._requested_port), family)
            except OSError as exc:
                raise HubError(
                    f"cannot listen on {self.host} port {self._requested_port}: "
                    f"{exc.strerror or exc}"
                ) from exc
            thread = threading.Thread(
                target=server.serve_forever,
                kwargs={"poll_interval": self.POLL_PERIOD},
                name=f"sva-hub {self.host}:{server.server_port}",
                daemon=True,
            )
            self._server, self._thread, self._accepting = server, thread, True
            thread.start()
            if self._relay is not None:
                self._relay.start()
        url = self.url
        try:
            wait_for_hub(url, timeout)
        except TimeoutError as exc:
            self.stop()
            raise HubError(str(exc)) from exc
        logger.info("CAN hub %r listening on %s", self.channel, url)
        return url

    def stop(self) -> None:
        """Stop listening, close every client connection and wait for them; idempotent.

        Clients get a WebSocket close frame (code 1001) and :attr:`close_timeout` seconds to
        answer; connections still open then are cut. The port is free when this returns.
        """
        with self._lock:
            server, thread = self._server, self._thread
            if server is None or thread is None:
                return
            self._accepting = False
            sessions = list(self._sessions)
        server.shutdown()  # waits for serve_forever() to return
        server.server_close()  # closes the listening socket: the port is free
        thread.join()
        for session in sessions:
            session.close(1001, "CAN hub stopping")
        deadline = time.monotonic() + self.close_timeout
        for session in sessions:
            session.finished.wait(max(0.0, deadline - time.monotonic()))
        late = [session for session in sessions if not session.finished.is_set()]
        for session in late:
            logger.debug("cutting connection of %s", session.peer)
            session.abort()
        deadline = time.monotonic() + self.close_timeout + 1.0
        for session in late:
            if not session.finished.wait(max(0.0, deadline - time.monotonic())):
                logger.warning("CAN hub client %s did not finish", session.peer)
        if self._relay is not None:
            self._relay.stop()
        with self._lock:
            self._server = self._thread = None
        logger.info("CAN hub %r stopped", self.channel)

    def __enter__(self) -> Hub:
        if not self.running:
            self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()

    def open_local_bus(self, **kwargs: Any) -> can.BusABC:
        """An in-process bus on the hub (a ``virtual`` bus on its private channel).

        For code running in the hub's own process; other processes connect to :attr:`url`.
        Its receive queue is unbounded unless ``rx_queue_size`` is given (it is the caller's
        to read); a full one loses the frames that do not fit, the clients are not affected.
        """
        kwargs.setdefault("rx_queue_size", 0)
        return _HubBus(self, **kwargs)

    # -- line failure, for tests (sva.bus.lines) ------------------------------------------
    def fail_line(self, mode: str = "drop") -> None:
        """Fail the hub's line for every client, from now on: ``drop`` (nothing is delivered),
        ``corrupt`` (each frame arrives as a CAN error frame), ``jam`` (a babbling node floods
        CAN-ID 0x001, the clients' frames are lost); ``none`` restores the line. Clients'
        sends still succeed (a hub client has no CAN controller to report Tx errors)."""
        self._line.set(mode)

    @property
    def line_fault(self) -> str:
        return self._line.mode.value

    # -- used by the sessions --------------------------------------------------------------

    def _register(self, session: _HubSession) -> str | None:
        """Add a session; or the reason it is refused."""
        with self._lock:
            if not self._accepting:
                return "CAN hub stopping"
            if len(self._sessions) >= self.limits.max_clients:
                self._stats.refused_connections += 1
                logger.warning(
                    "CAN hub: refusing %s: %d clients connected already",
                    session.peer,
                    len(self._sessions),
                )
                return f"CAN hub full: {self.limits.max_clients} clients connected"
            self._sessions.add(session)
            self._stats.connections += 1
            return None

    def _unregister(self, session: _HubSession) -> None:
        with self._lock:
            self._sessions.discard(session)

    def _add_port(self, bus: _HubBus) -> None:
        with self._lock:
            self._ports = (*self._ports, bus)

    def _remove_port(self, bus: _HubBus) -> None:
        with self._lock:
            self._ports = tuple(p for p in self._ports if p is not bus)

    def _open_client_bus(self, options: Mapping[str, Any]) -> _HubBus:
        return _HubBus(
            self,
            receive_own_messages=bool(options.get("receive_own_messages", False)),
            can_filters=options.get("can_filters"),
        )

    def _queues_full(self, queues: list[queue.Queue[can.Message]]) -> None:
        """Frames did not fit these queues: drop the clients they belong to."""
        with self._lock:
            slow = [s for s in self._sessions if any(s.rx_queue is q for q in queues)]
            self._stats.slow_clients_dropped += sum(1 for s in slow if not s.dropped)
        for session in slow:
            session.drop_slow()

    def _count_fan_out(self, queued: int, filtered: int) -> None:
        with self._lock:
            self._stats.frames_out += queued
            self._stats.frames_filtered += filtered

    def _count(self, name: str) -> None:
        with self._lock:
            setattr(self._stats, name, getattr(self._stats, name) + 1)

    def _status_line(self) -> str:
        return f"sva CAN hub {self.channel!r}: {self.client_count} client(s)\n"


class _HubHTTPServer(socketserver.ThreadingMixIn, http.server.HTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 64

    def __init__(self, hub: Hub, address: tuple[str, int], family: socket.AddressFamily) -> None:
        self.hub = hub
        self.address_family = family
        super().__init__(address, _HubRequestHandler)

    def server_bind(self) -> None:
        # HTTPServer.server_bind() would add a reverse DNS look-up (socket.getfqdn).
        socketserver.TCPServer.server_bind(self)
        host, port = self.server_address[:2]
        self.server_name = str(host)
        self.server_port = int(port)

    def handle_error(self, request: Any, client_address: Any) -> None:
        logger.exception("CAN hub: unexpected error serving %s", client_address)


class _HubRequestHandler(can_remote.server.ClientRequestHandler):
    """python-can-remote's handler with the hub's session and a safe status page."""

    server: _HubHTTPServer
    timeout = Hub.HANDSHAKE_TIMEOUT  # for the HTTP phase; the WebSocket phase blocks

    def do_GET(self) -> None:
        if self.headers.get("Upgrade", "").lower() == "websocket":
            self.start_websocket()
        elif self.path.split("?", 1)[0] == HEALTH_PATH:
            self._send_text(200, self.server.hub._status_line())
        elif self.path.split("?", 1)[0] == STATS_PATH:
            self._send_text(200, json.dumps(_stats_document(self.server.hub)) + "\n")
        else:
            self.send_trace_webpage()

    def start_websocket(self) -> None:
        key = self.headers.get("Sec-WebSocket-Key")
        if not key:
            self.send_error(400, "missing Sec-WebSocket-Key")
            return
        # The hand-shake of can_remote.server.ClientRequestHandler.start_websocket.
        offered = self.headers.get("Sec-WebSocket-Protocol", "can.json.v1")
        protocols = [p.strip() for p in offered.split(",")]
        protocol = "can.binary+json.v1" if "can.binary+json.v1" in protocols else "can.json.v1"
        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(key))
        self.send_header("Sec-WebSocket-Protocol", protocol)
        self.end_headers()
        self.wfile.flush()
        self.close_connection = True
        self.request.settimeout(None)
        with contextlib.suppress(OSError):
            self.request.setsockopt(
                socket.SOL_SOCKET, socket.SO_SNDBUF, self.server.hub.limits.send_buffer
            )
            # Frames are tiny and latency matters (SDO round trips): no Nagle delay.
            self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        websocket = LimitedWebSocket(self.request, protocol, self.server.hub.limits.max_message)
        _HubSession(self.server.hub, websocket, self.address_string()).run()

    def send_trace_webpage(self) -> None:
        # python-can-remote's trace page, served from its web/ folder only.
        path = self.path.split("?", 1)[0]
        if path.endswith("/"):
            path += "index.html"
        full = os.path.realpath(os.path.join(_WEB_ROOT, path.lstrip("/")))
        root = os.path.realpath(_WEB_ROOT)
        if not full.startswith(root + os.sep):
            self.send_error(404)
            return
        if os.path.exists(full + ".gz"):
            full += ".gz"
        if not os.path.isfile(full):
            self.send_error(404)
            return
        with open(full, "rb") as infile:
            body = infile.read()
        content_type, encoding = mimetypes.guess_type(full, strict=False)
        self.send_response(200)
        self.send_header("Content-Type", content_type or "application/octet-stream")
        if encoding:
            self.send_header("Content-Encoding", encoding)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def _send_text(self, status: int, text: str) -> None:
        body = text.encode()
        self.send_response(status)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


@dataclass
class HubStats:
    """Counters of a hub since it was created (read them with :attr:`Hub.stats`)."""

    connections: int = 0
    refused_connections: int = 0
    frames_in: int = 0
    bad_messages: int = 0
    protocol_violations: int = 0
    slow_clients_dropped: int = 0
    unsendable_frames: int = 0
    periodic_refused: int = 0
    #: ``set_filters`` messages applied, and frames not relayed to a client whose filters
    #: they do not match (hub-side filtering: the frame costs that client nothing).
    filter_changes: int = 0
    frames_filtered: int = 0
    #: Frame copies queued for clients (one frame to N receivers counts N).
    frames_out: int = 0


class _HubBus(VirtualBus):
    """A hub port: a ``virtual`` bus whose sends never block on, nor fail for, a full queue.

    ``VirtualBus.send`` blocks without end on a full bounded queue (or, with a timeout, fails
    the sender for someone else's queue), and deep-copies every frame. Here a full queue is
    reported to the hub, which drops the client owning it; the frame still reaches the others.

    Its receive filters (``can_filters``, :meth:`set_filters`) are applied when a frame is
    fanned out: a frame no filter of a port matches is not copied into its queue at all, so
    it costs that client neither the hub's sender thread nor the socket.
    """

    def __init__(self, hub: Hub, **kwargs: Any) -> None:
        kwargs.setdefault("rx_queue_size", hub.limits.queue_size)
        self._hub = hub
        self._match: Callable[[can.Message], bool] | None = None
        super().__init__(channel=hub._virtual_channel, preserve_timestamps=False, **kwargs)
        hub._add_port(self)

    def _apply_filters(self, filters: Any) -> None:
        # python-can's semantics (BusABC._matches_filters), as one precomputed closure that
        # the fan-out swaps in whole (no lock: another thread may be fanning out).
        self._match = _matcher(filters)

    def shutdown(self) -> None:
        self._hub._remove_port(self)
        if self._hub._relay is not None:  # a client that left sends no more: its queue goes
            self._hub._relay.forget(self)
        super().shutdown()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        if not self._hub._line.passes(self, msg):  # Hub.fail_line()
            return
        relay = self._hub._relay
        if relay is not None and relay.takes(msg):
            relay.submit(self, msg)  # fanned out when its wire time has passed
            return
        self._fan_out(msg)

    def _fan_out(self, msg: can.Message) -> None:
        timestamp = time.time()
        full = []
        sent = 0
        filtered = 0
        for port in self._hub._ports:
            if port is self and not self.receive_own_messages:
                continue
            match = port._match
            if match is not None and not match(msg):
                filtered += 1
                continue
            bus_queue = port.queue
            copy = can.Message(
                timestamp=timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytearray(msg.data),
                is_fd=msg.is_fd,
                is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                bus_queue.put_nowait(copy)
                sent += 1
            except queue.Full:
                full.append(bus_queue)
        self._hub._count_fan_out(sent, filtered)
        if full:
            self._hub._queues_full(full)


def _matcher(filters: Any) -> Callable[[can.Message], bool] | None:
    """A predicate for python-can ``can_filters`` (``None``: no filter, every frame)."""
    if not filters:
        return None
    rules = tuple((f["can_id"] & f["can_mask"], f["can_mask"], f.get("extended"))
                  for f in filters)

    def match(msg: can.Message) -> bool:
        arbitration_id, extended = msg.arbitration_id, msg.is_extended_id
        for can_id, mask, ext in rules:
            if (ext is None or ext == extended) and arbitration_id & mask == can_id:
                return True
        return False

    return match


class _HubSession:
    """One client connection: its hub bus, a sender thread and the reader (caller's thread).

    Every way out (client closes, client dies, protocol error, slow client, hub stops) goes
    through the ``finally`` of :meth:`run`, which shuts the bus down and unregisters the session.
    """

    def __init__(self, hub: Hub, websocket: LimitedWebSocket, peer: str) -> None:
        self._protocol = RemoteProtocolBase(websocket)  # its send()/send_msg() encode for us
        self._ws = websocket
        self.hub = hub
        self.peer = peer
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._bus: _HubBus | None = None
        self._tasks: dict[int, CyclicSendTaskABC] = {}
        self._dropped_reason: str | None = None

    @property
    def rx_queue(self) -> queue.Queue[can.Message] | None:
        """The queue of frames waiting for this client (``None`` before the bus request)."""
        bus = self._bus
        return bus.queue if bus is not None else None

    @property
    def dropped(self) -> bool:
        """``True`` once the session was cut for not reading its frames."""
        return self._dropped_reason is not None

    def run(self) -> None:
        sender: threading.Thread | None = None
        try:
            refusal = self.hub._register(self)
            if refusal:
                # Only once the bus request is in: python-can-remote's client reads the
                # hand-shake answer through a buffered reader that swallows anything sent
                # right behind it, which would leave it with no reason for the close.
                with contextlib.suppress(Exception):
                    self._read(self.hub.BUS_REQUEST_TIMEOUT)
                self.close(1013 if "clients" in refusal else 1001, refusal)
                return
            logger.info("CAN hub client %s connected", self.peer)
            try:
                self._bus = self._open_bus()
                sender = threading.Thread(
                    target=self._forward_to_client, name=f"sva-hub tx {self.peer}", daemon=True
                )
                sender.start()
                self._forward_from_client(self._bus)
            except (WebsocketClosed, OSError) as exc:
                if self._dropped_reason is None:
                    logger.debug("CAN hub client %s: connection ended: %s", self.peer, exc)
            except ProtocolViolation as exc:
                self.hub._count("protocol_violations")
                logger.warning("CAN hub client %s: %s", self.peer, exc.reason)
                self.close(exc.code, exc.reason)
            except _SessionError as exc:
                logger.warning("CAN hub client %s: %s", self.peer, exc)
                self.close(1002, str(exc))
            except Exception as exc:
                logger.exception("CAN hub client %s: unexpected error", self.peer)
                self.close(1011, str(exc)[:100])
        finally:
            self._end(sender)

    def _end(self, sender: threading.Thread | None) -> None:
        self._stop.set()
        for task in self._tasks.values():
            with contextlib.suppress(Exception):
                task.stop()
        if sender is not None:
            sender.join(self.hub.close_timeout + 1.0)
        if self._bus is not None:
            self._bus.shutdown()
        self.close()
        self._drain()
        self.hub._unregister(self)
        self.finished.set()
        logger.info("CAN hub client %s disconnected", self.peer)

    def close(self, code: int | None = None, reason: str = "") -> None:
        """Send a close frame (if not sent yet) and half-close; never raises."""
        with contextlib.suppress(OSError):
            self._ws.close(code, reason)

    def _drain(self) -> None:
        """Read (and drop) what the client still sends until it closes too, briefly.

        Closing a socket with unread data makes the kernel send a reset, and a reset can
        discard our close frame before the client reads it: the client would see a broken
        connection instead of the reason. Bounded in time and bytes.
        """
        sock = self._ws.socket
        deadline = time.monotonic() + min(self.hub.close_timeout, 0.5)
        left = 1 << 20
        with contextlib.suppress(OSError, ValueError):
            while left > 0 and (wait := deadline - time.monotonic()) > 0:
                if not select.select([sock], [], [], wait)[0]:
                    return
                chunk = sock.recv(min(left, 65536))
                if not chunk:
                    return
                left -= len(chunk)

    def abort(self) -> None:
        """Cut the connection: wakes the reader and a sender blocked on a full socket."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._ws.socket.shutdown(socket.SHUT_RDWR)

    def drop_slow(self) -> None:
        """The client's queue is full: cut it (a close frame would queue behind the rest)."""
        if self._dropped_reason is not None:
            return
        self._dropped_reason = "slow"
        logger.warning(
            "CAN hub client %s: %d frames queued and not read: disconnecting it",
            self.peer,
            self.hub.limits.queue_size,
        )
        self.abort()

    def send_error(self, reason: object) -> None:
        """Tell the client one of its messages was refused (python-can-remote error event)."""
        self._protocol.send("error", str(reason)[:200])

    def _read(self, timeout: float | None = None) -> can.Message | dict[str, Any] | None:
        """The next frame or event from the client (``None`` on timeout).

        :raises BadMessage: the message is refused, the connection goes on.
        :raises ProtocolViolation, WebsocketClosed, OSError: the connection ends.
        """
        if not self._ws.wait(timeout):
            return None
        data = self._ws.read()
        if isinstance(data, bytearray):
            return parse_binary_frame(data)
        event = parse_json_event(data)
        if event["type"] == "message":
            return parse_json_frame(event.get("payload"))
        return event

    def _open_bus(self) -> _HubBus:
        try:
            event = self._read(self.hub.BUS_REQUEST_TIMEOUT)
        except BadMessage as exc:
            raise _SessionError(f"malformed bus request: {exc}") from exc
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            raise _SessionError("client did not send a bus request")
        payload = event.get("payload", {})
        config = payload.get("config", {}) if isinstance(payload, dict) else None
        if not isinstance(config, dict):
            raise _SessionError("bus request config is not an object")
        options = {key: config[key] for key in _CLIENT_OPTIONS if key in config}
        ignored = sorted(set(config) - set(options))
        if ignored:
            logger.debug("CAN hub client %s: ignoring bus options %s", self.peer, ignored)
        if not isinstance(options.get("receive_own_messages", False), bool):
            raise _SessionError("receive_own_messages must be true or false")
        try:
            options["can_filters"] = parse_filters(options.get("can_filters"),
                                                   self.hub.limits.max_filters)
        except BadMessage as exc:
            raise _SessionError(f"bad can_filters: {exc}") from exc
        bus = self.hub._open_client_bus(options)
        try:
            self._protocol.send(
                "bus_response", {"channel_info": f"sva CAN hub {self.hub.channel!r}"}
            )
        except BaseException:
            bus.shutdown()
            raise
        return bus

    def _forward_to_client(self) -> None:
        """Sender thread: hub bus -> client, until the session stops or the socket fails."""
        bus = self._bus
        assert bus is not None
        try:
            while not self._stop.is_set():
                msg = bus.recv(self.hub.POLL_PERIOD)
                if msg is None:
                    continue
                try:
                    self._protocol.send_msg(msg)
                except (struct.error, ValueError, TypeError, OverflowError) as exc:
                    # Only a frame from an in-process bus can get here (client frames are
                    # checked): skip it rather than lose the client.
                    self.hub._count("unsendable_frames")
                    logger.warning("CAN hub: cannot encode frame %s: %s", msg, exc)
        except (OSError, can.CanError) as exc:
            logger.debug("CAN hub client %s: cannot send: %s", self.peer, exc)
        finally:
            if not self._stop.is_set():
                self.abort()  # wake the reader: the client cannot be written to any more

    def _forward_from_client(self, bus: _HubBus) -> None:
        """Reader: client -> hub bus, until the client closes or the connection is cut."""
        while not self._stop.is_set():
            try:
                event = self._read()
            except BadMessage as exc:
                self._refuse(exc)
                continue
            if isinstance(event, can.Message):
                self.hub._count("frames_in")
                bus.send(event)
            elif isinstance(event, dict):
                self._on_event(bus, event)

    def _on_event(self, bus: _HubBus, event: dict[str, Any]) -> None:
        kind, payload = event["type"], event.get("payload")
        try:
            if kind == "periodic_start":
                self._periodic_start(bus, payload)
            elif kind == "periodic_stop":
                self._periodic_stop(payload)
            elif kind == FILTERS_MESSAGE:
                self._set_filters(bus, payload)
            elif kind == "error":
                logger.warning("CAN hub client %s reported an error: %.200s", self.peer, payload)
            else:
                raise BadMessage(f"unknown message type {kind!r:.40}")
        except BadMessage as exc:
            self._refuse(exc)

    def _set_filters(self, bus: _HubBus, payload: Any) -> None:
        """The hub's protocol extension: new receive filters for this session (wire.py)."""
        filters = parse_filters_message(payload, self.hub.limits.max_filters)
        bus.set_filters(cast(CanFilters, filters))
        self.hub._count("filter_changes")
        logger.debug("CAN hub client %s: %d receive filters", self.peer, len(filters or ()))
        self._protocol.send(FILTERS_ANSWER, {"count": len(filters or ())})

    def _refuse(self, exc: BadMessage) -> None:
        self.hub._count("bad_messages")
        logger.debug("CAN hub client %s: refused a message: %s", self.peer, exc)
        self.send_error(exc)

    def _periodic_start(self, bus: _HubBus, payload: Any) -> None:
        limits = self.hub.limits
        if not isinstance(payload, dict):
            raise BadMessage("periodic_start payload is not an object")
        msg = parse_json_frame(payload.get("msg"))
        period, duration = payload.get("period"), payload.get("duration")
        if not _is_number(period) or not period >= limits.min_period or period > 3600:
            self.hub._count("periodic_refused")
            raise BadMessage(f"period must be {limits.min_period:g}..3600 s, got {period!r:.40}")
        if duration is not None and not (_is_number(duration) and 0 < duration <= 1e9):
            raise BadMessage(f"duration must be a positive number of seconds, got {duration!r:.40}")
        key = msg.arbitration_id  # python-can-remote's periodic_stop names the identifier only
        task = self._tasks.get(key)
        if isinstance(task, can.ModifiableCyclicTaskABC) and not getattr(task, "stopped", False):
            task.modify_data(msg)
            return
        # Tasks whose duration ran out do not count against the limit.
        for done in [k for k, t in self._tasks.items() if getattr(t, "stopped", False)]:
            del self._tasks[done]
        if len(self._tasks) >= limits.max_periodic:
            self.hub._count("periodic_refused")
            raise BadMessage(f"at most {limits.max_periodic} periodic tasks per client")
        self._tasks[key] = bus.send_periodic(msg, float(period), duration, store_task=False)

    def _periodic_stop(self, payload: Any) -> None:
        task = self._tasks.pop(payload, None) if _is_int(payload) else None
        if task is None:
            raise BadMessage(f"no periodic task for {payload!r:.40}")
        task.stop()


def _is_number(value: object) -> TypeGuard[float]:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer of hundreds of digits
        return False


def _is_int(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


class _LineFault:
    """:meth:`Hub.fail_line`: what happens to the frames of a failed hub line."""

    #: Frames a jam floods per second (a 50 kbit/s line carries some 400).
    JAM_RATE = 500

    def __init__(self, hub: Hub) -> None:
        self._hub = hub
        self.mode = LineFaultMode.NONE
        self._jammer: threading.Thread | None = None
        self._jam_bus: _HubBus | None = None
        self._lock = threading.Lock()

    def set(self, mode: str) -> None:
        with self._lock:
            self.mode = fault_mode(mode)
            logger.warning("CAN hub %r: line fault %s", self._hub.channel, self.mode.value)
            if self.mode == LineFaultMode.JAM and self._jammer is None:
                self._jam_bus = _HubBus(self._hub, rx_queue_size=1)
                self._jammer = threading.Thread(target=self._jam, name="sva-hub jam",
                                                daemon=True)
                self._jammer.start()

    def passes(self, bus: _HubBus, msg: can.Message) -> bool:
        """Whether ``msg`` goes out as it is; a corrupted one goes out as an error frame."""
        mode = self.mode
        if mode == LineFaultMode.NONE or bus is self._jam_bus:
            return True
        if mode == LineFaultMode.CORRUPT:
            if msg.is_error_frame:  # what a corrupted frame became (just below)
                return True
            bus.send(error_frame(msg))
        return False

    def _jam(self) -> None:
        bus, wait = self._jam_bus, threading.Event()
        assert bus is not None
        try:
            while self.mode == LineFaultMode.JAM and self._hub.running:
                bus.send(babble_frame())
                wait.wait(1.0 / self.JAM_RATE)  # the flood's rate, not synchronisation
        finally:
            with self._lock:
                self._jammer, self._jam_bus = None, None
            bus.shutdown()
# -- wire time (sva.bus.wiretime) ------------------------------------------------------------
class _LineRelay:
    """The hub's line with wire time: each client's frames queue on the
    :class:`~sva.bus.wiretime.Line` (one transmit queue per client, arbitration by
    identifier); one thread fans each frame out when its transmission ends, in the order the
    line carried them. A full transmit queue drops the frame (counted in the line's
    statistics), as a CAN driver refuses it. Error and CAN FD frames are not modelled: they
    are relayed at once.
    """

    def __init__(self, line: Line, clock: Callable[[], float]) -> None:
        self.line = line
        self._clock = clock
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._running = False

    @staticmethod
    def takes(msg: can.Message) -> bool:
        return not (msg.is_error_frame or msg.is_fd)

    def submit(self, bus: _HubBus, msg: can.Message) -> None:
        frame = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                            is_remote_frame=msg.is_remote_frame, dlc=msg.dlc,
                            data=bytes(msg.data))
        data = None if msg.is_remote_frame else bytes(msg.data)
        with self._cond:
            self.line.submit(bus, msg.arbitration_id, msg.dlc, data, self._clock(),
                             extended=msg.is_extended_id, remote=msg.is_remote_frame,
                             frame=frame)
            self._cond.notify()

    def pump(self, now: float | None = None) -> int:
        with self._cond:
            done = self.line.advance(self._clock() if now is None else now)
        for d in done:  # outside the lock: a fan-out may drop a slow client
            if isinstance(d.sender, _HubBus):
                d.sender._fan_out(d.frame)
        return len(done)

    def stats(self) -> LineStats:
        with self._cond:
            return self.line.stats(self._clock())

    def forget(self, bus: _HubBus) -> None:
        with self._cond:
            self.line.forget(bus)

    def start(self) -> None:
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sva-hub-line", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._running = False
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._running:
                    return
                end = self.line.next_event()
                wait = Hub.POLL_PERIOD if end is None else end - self._clock()
                if wait > 0:
                    self._cond.wait(min(wait, Hub.POLL_PERIOD))
                    continue
            self.pump()


def _stats_document(hub: Hub) -> dict[str, Any]:
    line = hub.line_stats()
    return {"clients": hub.client_count, "hub": asdict(hub.stats),
            "line": line.as_dict() if line is not None else None}
