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
* A lost connection surfaces as ``WebsocketClosed`` (not a ``CanError``), sends after the server
  closed are silently dropped, and ``shutdown()`` can loop forever or raise ``OSError`` when the
  server is gone: here these become :class:`can.CanOperationError`, and ``shutdown()`` is
  bounded (:attr:`HubClientBus.CLOSE_TIMEOUT`) and never raises for network errors.
* Connection failures raise ``ConnectionRefusedError``/``AssertionError`` and leak the socket:
  here they raise :class:`can.CanInitializationError` naming the URL.
* Nagle's algorithm is switched off on the client socket (the server does so on its side), so
  back-to-back frames are not held back waiting for ACKs.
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

logger = logging.getLogger(__name__)

__all__ = ["HubClientBus"]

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
            config["can_filters"] = [dict(f) for f in can_filters]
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
        can.BusABC.__init__(self, channel, can_filters=can_filters)
        logger.debug("connected to %s", self.channel_info)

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


def _close_quietly(sock: socket.socket | None) -> None:
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.close()
