"""Client side of the CAN hub: python-can-remote's ``remote`` interface, hardened.

:class:`HubClientBus` speaks python-can-remote's protocol (``can.binary+json.v1`` over a
WebSocket) exactly as :class:`can_remote.RemoteBus` does, so it works against both
``svahub`` and a stock ``python -m can_remote`` server. It fixes the client problems found in
python-can-remote 0.3.0:

* ``modify_data()`` of its periodic tasks raises ``TypeError`` (``super(self)``), which breaks
  canopen's PDO/heartbeat updates: periodic sending here uses python-can's own thread-based
  task (:meth:`can.BusABC._send_periodic_internal`), which sends through :meth:`send`.
* ``recv()`` is overridden wholesale, so filters set with ``set_filters()`` are ignored and
  non-message events end a timed wait early: here :meth:`_recv_internal` is implemented and
  python-can's :meth:`~can.BusABC.recv` does the filtering and timeout bookkeeping.
* Filters reach the server only in the request that opens the session: here
  ``set_filters()`` also sends them to the hub (``set_filters``, the hub's extension of the
  protocol, :mod:`sva.bus.wire`), which from then on relays only matching frames. A stock
  server ignores the message; the client keeps filtering either way.
* A lost connection surfaces as ``WebsocketClosed`` (not a ``CanError``), sends after the server
  closed are silently dropped, and ``shutdown()`` can loop forever or raise ``OSError`` when the
  server is gone: here these become :class:`can.CanOperationError`, and ``shutdown()`` is
  bounded (:attr:`HubClientBus.CLOSE_TIMEOUT`) and never raises for network errors.
* Connection failures raise ``ConnectionRefusedError``/``AssertionError`` and leak the socket:
  here they raise :class:`can.CanInitializationError` naming the URL.
* Nagle's algorithm is switched off on the client socket (the server does so on its side), so
  back-to-back frames are not held back waiting for ACKs.

:class:`ReconnectingHubBus` wraps it for long-running processes (``svanode``): when the hub
goes away it reconnects with backoff instead of failing every call.
"""

from __future__ import annotations

import contextlib
import http.client
import logging
import socket
import threading
import time
from typing import Any

import can
from can.typechecking import CanFilters
from can_remote.client import DEFAULT_SSL_CONTEXT, RemoteBus, RemoteClientProtocol
from can_remote.protocol import RemoteError
from can_remote.websocket import WebSocket, WebsocketClosed

from .wire import FILTERS_ANSWER, FILTERS_MESSAGE, MAX_FILTERS, BadMessage, parse_filters

logger = logging.getLogger(__name__)

__all__ = ["HubClientBus", "ReconnectingHubBus"]

#: WebSocket sub-protocols offered to the server, preferred first (as python-can-remote).
PROTOCOLS = ["can.binary+json.v1", "can.json.v1"]


class HubClientBus(RemoteBus):
    """A CAN bus reached through a CAN hub (python-can-remote protocol).

    :param channel: hub URL, ``ws://HOST:PORT/`` (``ws://`` is added when missing).
    :param ssl_context: for ``wss://`` URLs; default accepts self-signed certificates.
    :param can_filters: applied here and sent to the server, which filters too.
    :param config: further bus options sent to the server in the bus request (e.g.
        ``bitrate``, ``receive_own_messages``); a stock python-can-remote server opens its bus
        with them, ``svahub`` honours ``receive_own_messages`` and ``can_filters`` only.
    :raises can.CanInitializationError: if the hub cannot be reached or refuses the bus.
    """

    #: Seconds :meth:`shutdown` waits for the server to answer the WebSocket close handshake.
    CLOSE_TIMEOUT = 1.0

    # python-can's generic implementations instead of python-can-remote's overrides.
    recv = can.BusABC.recv
    _send_periodic_internal = can.BusABC._send_periodic_internal

    def __init__(
        self,
        channel: str,
        ssl_context: Any = None,
        can_filters: CanFilters | None = None,
        **config: Any,
    ) -> None:
        # Not RemoteBus.__init__: it cannot close its socket when the handshake fails.
        url = channel if "://" in channel else "ws://" + channel
        if ssl_context is None:
            ssl_context = DEFAULT_SSL_CONTEXT
        if can_filters is not None:
            config["can_filters"] = _hub_filters(can_filters, channel)
        try:
            websocket = WebSocket(url, PROTOCOLS, ssl_context=ssl_context)
        except (OSError, AssertionError, http.client.HTTPException) as exc:
            reason = str(exc) or type(exc).__name__
            raise can.CanInitializationError(
                f"cannot connect to CAN hub {url}: {reason} (is svahub running there?)"
            ) from exc
        try:
            protocol = RemoteClientProtocol(config, websocket)
        except WebsocketClosed as exc:
            _close_quietly(websocket.socket)
            raise can.CanInitializationError(
                f"CAN hub {url} refused the bus: {exc.reason or exc.code}"
            ) from exc
        except (RemoteError, OSError, ValueError) as exc:
            _close_quietly(websocket.socket)
            raise can.CanInitializationError(f"CAN hub {url} refused the bus: {exc}") from exc
        self.remote_protocol = protocol
        self._websocket = websocket
        self.socket = websocket.socket
        with contextlib.suppress(OSError):
            self.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.channel_info = protocol.channel_info
        self.channel = channel
        self.url = url
        # One reader at a time: shutdown() drains the socket, maybe while a Notifier reads.
        self._recv_lock = threading.Lock()
        #: Filters the hub confirmed (``filters_set``) and changes sent: a stock
        #: python-can-remote server confirms none.
        self.hub_filters_confirmed = 0
        self.hub_filter_changes = 0
        self._opening = True  # BusABC.__init__ applies can_filters: the request carried them
        can.BusABC.__init__(self, channel, can_filters=can_filters)
        self._opening = False
        logger.debug("connected to %s", self.channel_info)

    def _apply_filters(self, filters: CanFilters | None) -> None:
        """Send new filters to the hub (python-can keeps and applies them here too)."""
        if self._opening:
            return
        payload = _hub_filters(filters, self.url)
        self._check_open()
        try:
            self.remote_protocol.send(FILTERS_MESSAGE, {"can_filters": payload})
        except OSError as exc:
            raise can.CanOperationError(f"cannot send to CAN hub {self.url}: {exc}") from exc
        self.hub_filter_changes += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        try:
            with self._recv_lock:
                event = self.remote_protocol.recv(timeout)
        except WebsocketClosed as exc:
            raise can.CanOperationError(
                f"CAN hub {self.url} closed the connection ({exc.reason or exc.code})"
            ) from exc
        except OSError as exc:
            raise can.CanOperationError(f"connection to CAN hub {self.url} lost: {exc}") from exc
        except ValueError as exc:  # malformed JSON from the server
            raise can.CanOperationError(f"bad data from CAN hub {self.url}: {exc}") from exc
        if isinstance(event, can.Message):
            return event, False
        if isinstance(event, dict) and event.get("type") == FILTERS_ANSWER:
            self.hub_filters_confirmed += 1
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the hub (``timeout`` is not used: sends block on the socket)."""
        self._check_open()
        try:
            self.remote_protocol.send_msg(msg)
        except OSError as exc:
            raise can.CanOperationError(f"cannot send to CAN hub {self.url}: {exc}") from exc

    def shutdown(self) -> None:
        """Close the connection (bounded by :attr:`CLOSE_TIMEOUT`); safe to call twice."""
        if self._is_shutdown:
            return
        try:
            with contextlib.suppress(OSError):
                self.remote_protocol.close()  # sends the close frame, half-closes the socket
            deadline = time.monotonic() + self.CLOSE_TIMEOUT
            if self._recv_lock.acquire(timeout=self.CLOSE_TIMEOUT):
                try:
                    # Drain until the server's close frame (or EOF) arrives.
                    while (left := deadline - time.monotonic()) > 0:
                        self.remote_protocol.recv(left)
                    logger.debug("CAN hub %s did not answer the close handshake", self.url)
                except (WebsocketClosed, OSError, ValueError, can.CanError):
                    pass
                finally:
                    self._recv_lock.release()
        finally:
            _close_quietly(self.socket)
            can.BusABC.shutdown(self)
            logger.debug("disconnected from CAN hub %s", self.url)

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"bus to CAN hub {self.url} is shut down")
        if self._websocket.closed:
            raise can.CanOperationError(f"connection to CAN hub {self.url} is closed")


def _hub_filters(filters: CanFilters | None, url: str) -> list[dict[str, Any]] | None:
    """``filters`` as the hub takes them; ``None`` (the hub relays every frame, python-can
    filters here) for filters a hub would refuse: more than it holds, or fields it does not
    take. So a refusal can never leave the hub with filters narrower than the client's."""
    try:
        return parse_filters([dict(f) for f in filters] if filters else None, MAX_FILTERS)
    except (BadMessage, TypeError, ValueError) as exc:
        logger.debug("CAN hub %s: receive filters kept here only: %s", url, exc)
        return None


def _close_quietly(sock: socket.socket | None) -> None:
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.close()


class ReconnectingHubBus(can.BusABC):
    """A CAN hub bus that outlives the hub: it reconnects, with backoff, when the hub goes away.

    The first connection is made at construction (a hub that is not there fails as for
    :class:`HubClientBus`). When the connection is lost afterwards (the hub stopped, was killed
    or cut this client), a background thread tries again after :attr:`BACKOFF_START` seconds,
    doubling the wait up to :attr:`BACKOFF_MAX`, until a hub answers at the same URL. Meanwhile
    :meth:`recv` waits quietly (no error per call: a python-can Notifier would log each one)
    and frames sent are dropped and counted (:attr:`frames_dropped`), as on a CAN bus with no
    one else on it. Each change of state is logged once: connection lost (WARNING),
    reconnected (WARNING), given up (ERROR).

    :param channel: hub URL, as for :class:`HubClientBus`.
    :param reconnect_timeout: give up after this many seconds without a connection:
        :attr:`gave_up` is set and :meth:`recv`/:meth:`send` raise
        :class:`can.CanOperationError` from then on. ``None`` (default): keep trying.
    :param can_filters: applied here and sent to every hub connected to.
    :param config: further bus options for :class:`HubClientBus`.
    """

    #: Seconds before the first reconnection attempt, and the cap of the doubling waits.
    BACKOFF_START = 0.1
    BACKOFF_MAX = 5.0

    def __init__(
        self,
        channel: str,
        *,
        reconnect_timeout: float | None = None,
        can_filters: CanFilters | None = None,
        **config: Any,
    ) -> None:
        if reconnect_timeout is not None and not reconnect_timeout >= 0:
            raise ValueError(f"reconnect_timeout must be >= 0 s, got {reconnect_timeout!r}")
        self.reconnect_timeout = reconnect_timeout
        # Each (re)connection opens with the filters in force then (set_filters() changes them).
        self._open = lambda: HubClientBus(channel, can_filters=self.filters, **config)
        self._filters = can_filters or None
        self._inner: HubClientBus | None = self._open()
        self.url = self._inner.url
        self.channel_info = self._inner.channel_info
        self._cond = threading.Condition()
        self._closing = False
        self._lost: list[HubClientBus] = []  # connections to shut down (reconnect thread)
        self._lost_at = 0.0
        self.gave_up = threading.Event()
        #: Frames sent while not connected, and reconnections made.
        self.frames_dropped = 0
        self.reconnects = 0
        self._opening = True  # the first connection opened with can_filters already
        super().__init__(channel, can_filters=can_filters)
        self._opening = False
        self._thread = threading.Thread(
            target=self._reconnect_loop, name=f"sva-hub reconnect {self.url}", daemon=True
        )
        self._thread.start()

    def _apply_filters(self, filters: CanFilters | None) -> None:
        """New filters to the live connection (and to every later one: :attr:`filters`)."""
        if self._opening:
            return
        inner = self._current(0.0)
        if inner is None:
            return  # the reconnection opens with them
        try:
            inner.set_filters(filters)
        except can.CanOperationError as exc:
            self._connection_lost(inner, exc)

    @property
    def connected(self) -> bool:
        """``True`` while a hub connection is up."""
        return self._inner is not None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        inner = self._current(timeout)
        if inner is None:
            return None, False
        try:
            return inner._recv_internal(timeout)
        except can.CanOperationError as exc:
            self._connection_lost(inner, exc)
        except RemoteError as exc:  # the hub refused one of our messages; the link is fine
            logger.warning("CAN hub %s: %s", self.url, exc)
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg``; dropped (and counted) while the hub connection is down."""
        inner = self._current(0.0)
        if inner is not None:
            try:
                inner.send(msg)
                return
            except can.CanOperationError as exc:
                self._connection_lost(inner, exc)
        with self._cond:
            self.frames_dropped += 1

    def shutdown(self) -> None:
        """Stop reconnecting and close the connection; safe to call twice."""
        if self._is_shutdown:
            return
        with self._cond:
            self._closing = True
            inner, self._inner = self._inner, None
            self._cond.notify_all()
        self._thread.join(HubClientBus.CLOSE_TIMEOUT + 1.0)
        if inner is not None:
            inner.shutdown()
        can.BusABC.shutdown(self)

    def _current(self, wait: float | None) -> HubClientBus | None:
        """The live connection; without one, wait up to ``wait`` s for a reconnection."""
        with self._cond:
            if self._closing:
                raise can.CanOperationError(f"bus to CAN hub {self.url} is shut down")
            if self._inner is None and not self.gave_up.is_set() and wait != 0.0:
                self._cond.wait(wait)
            if self.gave_up.is_set():
                raise can.CanOperationError(
                    f"gave up reconnecting to CAN hub {self.url} after {self.reconnect_timeout:g} s"
                )
            return self._inner

    def _connection_lost(self, inner: HubClientBus, exc: Exception) -> None:
        with self._cond:
            if self._inner is not inner or self._closing:
                return  # another thread noticed first, or we are closing
            self._inner = None
            self._lost.append(inner)
            self._lost_at = time.monotonic()
            self._cond.notify_all()
        limit = (
            "until shut down"
            if self.reconnect_timeout is None
            else f"for up to {self.reconnect_timeout:g} s"
        )
        logger.warning(
            "lost the connection to CAN hub %s (%s): reconnecting %s; frames sent meanwhile "
            "are dropped",
            self.url,
            exc,
            limit,
        )

    def _reconnect_loop(self) -> None:
        while True:
            with self._cond:
                while self._inner is not None and not self._closing:
                    self._cond.wait()
                if self._closing:
                    return
                lost, self._lost = self._lost, []
                lost_at = self._lost_at
            for old in lost:
                old.shutdown()
            if not self._reconnect(lost_at):
                return

    def _reconnect(self, lost_at: float) -> bool:
        """Try until connected (True), given up or closing (False)."""
        delay = self.BACKOFF_START
        attempts = 0
        while True:
            down = time.monotonic() - lost_at
            if self.reconnect_timeout is not None and down >= self.reconnect_timeout:
                # Logged before the event is set: whoever waits on gave_up (svanode's exit,
                # a test) finds the reason already written.
                logger.error(
                    "gave up reconnecting to CAN hub %s after %.1f s (%d attempts)",
                    self.url,
                    down,
                    attempts,
                )
                self.gave_up.set()
                with self._cond:
                    self._cond.notify_all()
                return False
            wait = delay
            if self.reconnect_timeout is not None:
                wait = min(wait, self.reconnect_timeout - down)
            with self._cond:
                if self._closing or self._cond.wait_for(lambda: self._closing, wait):
                    return False
            attempts += 1
            try:
                bus = self._open()
            except can.CanInitializationError as exc:
                logger.debug("CAN hub %s: attempt %d: %s", self.url, attempts, exc)
                delay = min(delay * 2, self.BACKOFF_MAX)
                continue
            with self._cond:
                if self._closing:
                    bus.shutdown()
                    return False
                self._inner = bus
                self.reconnects += 1
                dropped = self.frames_dropped
                self._cond.notify_all()
            if bus.filters != self.filters:  # set_filters() while this one was opening
                with contextlib.suppress(can.CanOperationError):
                    bus.set_filters(self.filters)
            logger.warning(
                "reconnected to CAN hub %s after %.1f s (%d attempts, %d frames dropped so far)",
                self.url,
                time.monotonic() - lost_at,
                attempts,
                dropped,
            )
            return True
