"""A loopback CAN hub: one shared CAN bus for several processes on a machine without vcan.

Clients connect with python-can-remote's ``remote`` interface (``ws://127.0.0.1:PORT/``, see
:mod:`sva.bus.spec`); every frame a client sends reaches every other client once, in the order
it was sent. Each connection gets its own bus on a python-can ``virtual`` channel private to the
hub, exactly the model of python-can-remote's server (``can_remote.server``), whose queue and
sender thread per client keep a slow client from holding the others up.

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

So the hub keeps python-can-remote's HTTP handler (hand-shake, status page) and its protocol and
WebSocket classes, and replaces the per-connection session (:class:`_HubSession`) and the parts
above. Clients see no difference: stock ``can_remote.RemoteBus`` clients work too.
"""

from __future__ import annotations

import contextlib
import http.client
import http.server
import logging
import mimetypes
import os.path
import socket
import socketserver
import threading
import time
import uuid
from collections.abc import Mapping
from types import TracebackType
from typing import Any
from urllib.parse import urlsplit

import can
import can_remote.server
from can.broadcastmanager import CyclicSendTaskABC
from can.interfaces.virtual import VirtualBus
from can_remote.protocol import RemoteError, RemoteProtocolBase
from can_remote.websocket import WebSocket, WebsocketClosed, get_accept_key

from .spec import DEFAULT_HUB_HOST, hub_url, is_loopback_host

logger = logging.getLogger(__name__)

__all__ = ["DEFAULT_HUB_CHANNEL", "Hub", "HubError", "wait_for_hub"]

#: Name of the hub's bus, reported to clients in their ``channel_info``.
DEFAULT_HUB_CHANNEL = "sva-hub"
#: Path answering 200 with a one-line status; used by :func:`wait_for_hub`.
HEALTH_PATH = "/health"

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
        self._requested_port = port
        self._virtual_channel = f"sva-hub:{channel}:{uuid.uuid4().hex}"
        self._lock = threading.Lock()
        self._server: _HubHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._sessions: set[_HubSession] = set()
        self._accepting = False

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
        """
        return VirtualBus(channel=self._virtual_channel, **kwargs)

    # -- used by the sessions --------------------------------------------------------------

    def _register(self, session: _HubSession) -> bool:
        with self._lock:
            if not self._accepting:
                return False
            self._sessions.add(session)
            return True

    def _unregister(self, session: _HubSession) -> None:
        with self._lock:
            self._sessions.discard(session)

    def _open_client_bus(self, options: Mapping[str, Any]) -> VirtualBus:
        return VirtualBus(
            channel=self._virtual_channel,
            receive_own_messages=bool(options.get("receive_own_messages", False)),
            can_filters=options.get("can_filters"),
            rx_queue_size=0,
            preserve_timestamps=False,
        )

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
        websocket = WebSocket(None, protocol, sock=self.request)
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


class _HubSession(RemoteProtocolBase):
    """One client connection: its virtual bus, a sender thread and the reader (caller's thread).

    Every way out (client closes, client dies, protocol error, hub stops) goes through the
    ``finally`` of :meth:`run`, which shuts the bus down and unregisters the session.
    """

    def __init__(self, hub: Hub, websocket: WebSocket, peer: str) -> None:
        super().__init__(websocket)
        self.hub = hub
        self.peer = peer
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._bus: VirtualBus | None = None
        self._tasks: dict[int, CyclicSendTaskABC] = {}

    def run(self) -> None:
        sender: threading.Thread | None = None
        try:
            if not self.hub._register(self):
                self.close(1001, "CAN hub stopping")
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
                logger.debug("CAN hub client %s: connection ended: %s", self.peer, exc)
            except _SessionError as exc:
                logger.warning("CAN hub client %s: %s", self.peer, exc)
                self.close(1002, str(exc))
            except Exception as exc:
                logger.exception("CAN hub client %s: unexpected error", self.peer)
                self.close(1011, str(exc))
        finally:
            self._stop.set()
            if sender is not None:
                sender.join(self.hub.close_timeout + 1.0)
            for task in self._tasks.values():
                with contextlib.suppress(Exception):
                    task.stop()
            if self._bus is not None:
                self._bus.shutdown()
            self.close()
            self.hub._unregister(self)
            self.finished.set()
            logger.info("CAN hub client %s disconnected", self.peer)

    def close(self, code: int | None = None, reason: str = "") -> None:
        """Send a close frame (if not sent yet) and half-close; never raises."""
        with contextlib.suppress(OSError):
            self._ws.close(code, reason)

    def abort(self) -> None:
        """Cut the connection: wakes the reader and a sender blocked on a full socket."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._ws.socket.shutdown(socket.SHUT_RDWR)

    def _open_bus(self) -> VirtualBus:
        try:
            event = self.recv(self.hub.BUS_REQUEST_TIMEOUT)
        except ValueError as exc:
            raise _SessionError(f"malformed bus request: {exc}") from exc
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            raise _SessionError("client did not send a bus request")
        config = event.get("payload", {}).get("config", {})
        if not isinstance(config, dict):
            raise _SessionError("bus request config is not an object")
        options = {key: config[key] for key in _CLIENT_OPTIONS if key in config}
        ignored = sorted(set(config) - set(options))
        if ignored:
            logger.debug("CAN hub client %s: ignoring bus options %s", self.peer, ignored)
        _check_filters(options.get("can_filters"))
        bus = self.hub._open_client_bus(options)
        try:
            self.send("bus_response", {"channel_info": f"sva CAN hub {self.hub.channel!r}"})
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
                if msg is not None:
                    self.send_msg(msg)
        except (OSError, can.CanError) as exc:
            logger.debug("CAN hub client %s: cannot send: %s", self.peer, exc)
        finally:
            if not self._stop.is_set():
                self.abort()  # wake the reader: the client cannot be written to any more

    def _forward_from_client(self, bus: VirtualBus) -> None:
        """Reader: client -> hub bus, until the client closes or the connection is cut."""
        while not self._stop.is_set():
            try:
                event = self.recv()
            except RemoteError as exc:
                logger.warning("CAN hub client %s reported an error: %s", self.peer, exc)
                continue
            except ValueError as exc:  # not JSON
                raise _SessionError(f"malformed message: {exc}") from exc
            if event is None:
                continue
            if isinstance(event, can.Message):
                try:
                    bus.send(event)
                except can.CanError as exc:
                    self.send_error(exc)
            elif isinstance(event, dict) and event.get("type") == "periodic_start":
                self._periodic_start(bus, event.get("payload"))
            elif isinstance(event, dict) and event.get("type") == "periodic_stop":
                arbitration_id = event.get("payload")
                task = (
                    self._tasks.pop(arbitration_id, None)
                    if isinstance(arbitration_id, int)
                    else None
                )
                if task is None:
                    self.send_error(f"no periodic task for {arbitration_id!r}")
                else:
                    task.stop()
            else:
                logger.debug("CAN hub client %s: ignoring event %r", self.peer, event)

    def _periodic_start(self, bus: VirtualBus, payload: Any) -> None:
        try:
            msg = can.Message(**payload["msg"])
            period = float(payload["period"])
            duration = payload.get("duration")
        except (TypeError, KeyError, ValueError) as exc:
            self.send_error(f"bad periodic_start: {exc}")
            return
        task = self._tasks.get(msg.arbitration_id)
        if task is not None and hasattr(task, "modify_data"):
            task.modify_data(msg)
        else:
            self._tasks[msg.arbitration_id] = bus.send_periodic(msg, period, duration)


def _check_filters(filters: Any) -> None:
    if filters is None:
        return
    if not isinstance(filters, list):
        raise _SessionError("can_filters must be a list")
    for item in filters:
        if not (
            isinstance(item, dict)
            and isinstance(item.get("can_id"), int)
            and isinstance(item.get("can_mask"), int)
            and isinstance(item.get("extended", False), bool)
        ):
            raise _SessionError(f"bad CAN filter {item!r}")
