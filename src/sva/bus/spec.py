"""Bus specifications: turn ``--bus`` strings and python-can style options into open buses.

A *bus spec* is one short string that names a CAN bus:

==============================  ==============================================================
``vcan0``, ``can1``             SocketCAN interface (``interface="socketcan"``)
``virtual``, ``virtual:NAME``   python-can's in-process ``virtual`` interface (one process only;
                                plain ``virtual`` means ``virtual:sva``)
``ws://127.0.0.1:PORT/``        loopback CAN hub (``svahub``), reached with python-can-remote's
``hub://127.0.0.1:PORT``        ``remote`` client; ``hub`` alone means ``hub://127.0.0.1:54701``
``INTERFACE:CHANNEL``           any other python-can interface, e.g. ``pcan:PCAN_USBBUS1``
==============================  ==============================================================

Which bus, first match wins (the same for every tool, svanode, svamaster and the library's
:func:`open_bus`):

1. an explicit spec (``--bus``), or python-can's ``interface``/``channel`` arguments
   (``-i/-c`` on the command line);
2. the ``SVA_BUS`` environment variable (:data:`BUS_ENV_VAR`), a bus spec;
3. python-can's own configuration (:func:`can.util.load_config`: ``can.rc``,
   ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``/``CAN_CONFIG`` environment variables,
   ``~/.canrc``, ``~/can.conf``, ``/etc/can.conf``, ``can.ini`` on Windows), when it names an
   interface;
4. the embedded default :data:`DEFAULT_BUS_SPEC` (``source == "default"``: a tool that needs
   another process on the bus refuses it rather than wait on an empty in-process bus).

Hub hosts must be loopback addresses unless ``allow_remote_host`` is set: the hub relays raw CAN
frames without authentication and is meant for processes on one machine.
"""

from __future__ import annotations

import dataclasses
import errno
import ipaddress
import logging
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import can
from can.typechecking import Channel

logger = logging.getLogger(__name__)

__all__ = [
    "BUS_ENV_VAR",
    "DEFAULT_BITRATE",
    "DEFAULT_BUS_SPEC",
    "DEFAULT_HUB_HOST",
    "DEFAULT_HUB_PORT",
    "DEFAULT_VIRTUAL_CHANNEL",
    "BusSpec",
    "BusSpecError",
    "hub_url",
    "is_loopback_host",
    "open_bus",
    "parse_bus_spec",
    "resolve_bus_spec",
]

#: SIIS Level 2 default bit rate (bit/s), used where the interface takes one.
DEFAULT_BITRATE = 50_000
#: Channel of ``virtual`` when none is named, and of the embedded default bus.
DEFAULT_VIRTUAL_CHANNEL = "sva"
#: The bus used when neither a spec, arguments nor python-can's configuration name one.
DEFAULT_BUS_SPEC = f"virtual:{DEFAULT_VIRTUAL_CHANNEL}"
#: Where the CAN hub listens by default (python-can-remote's default port).
DEFAULT_HUB_HOST = "127.0.0.1"
DEFAULT_HUB_PORT = 54701
#: Environment variable naming the bus (a bus spec) when no ``--bus``/``-i``/``-c`` is given.
BUS_ENV_VAR = "SVA_BUS"

#: Interfaces whose bit rate is not chosen by the opener: ``virtual`` has none, SocketCAN's is
#: set with ``ip link`` and the UDP/socketcand bridges carry whatever the far end runs at.
#: ``remote`` is *not* here: python-can-remote forwards the client's bit rate to its server.
_NO_BITRATE_INTERFACES = frozenset({"virtual", "socketcan", "udp_multicast", "socketcand"})
_HUB_SCHEMES = frozenset({"ws", "wss", "hub"})
# Linux network interface names: at most 15 characters, no '/', ':' or white space.
_IFNAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_.\-]{0,14}")


class BusSpecError(ValueError):
    """A bus spec or bus option is malformed, contradictory or not allowed."""


#: :attr:`BusSpec.source` -> how a message names it.
_ORIGINS = {
    "spec": "--bus",
    "arguments": "-i/-c",
    "SVA_BUS": f"${BUS_ENV_VAR}",
    "config": "python-can's configuration",
    "default": "the default: no --bus, -i/-c, $SVA_BUS or python-can configuration named one",
}


@dataclass(frozen=True)
class BusSpec:
    """A resolved description of a CAN bus, ready to be opened with :meth:`open`.

    :ivar interface: python-can interface name (``socketcan``, ``virtual``, ``remote``, ...).
    :ivar channel: backend channel; for ``remote`` the hub URL ``ws://HOST:PORT/``.
    :ivar bitrate: bit rate passed to the interface, or ``None`` where it takes none.
    :ivar options: further keyword arguments for the bus (from python-can's configuration).
    :ivar source: where the spec came from: ``spec``, ``arguments``, ``SVA_BUS``, ``config``
        or ``default``.
    """

    interface: str
    channel: Channel | None
    bitrate: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict, hash=False)
    source: str = "spec"

    @property
    def is_hub(self) -> bool:
        """``True`` when the bus is reached through a CAN hub (python-can-remote client)."""
        return self.interface == "remote"

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`can.Bus` (with ``ignore_config=True``)."""
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        kwargs.update(self.options)
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        return kwargs

    def with_bitrate(self, bitrate: int | None) -> BusSpec:
        """This spec with another bit rate (``None`` keeps the current one)."""
        if bitrate is None:
            return self
        return dataclasses.replace(self, bitrate=_check_bitrate(bitrate))

    def open(
        self,
        *,
        receive_own_messages: bool = False,
        reconnect: bool = False,
        reconnect_timeout: float | None = None,
        **kwargs: Any,
    ) -> can.BusABC:
        """Open the bus. Extra keyword arguments go to the python-can interface.

        With ``reconnect``, a hub bus is a :class:`~sva.bus.remote.ReconnectingHubBus`: it
        reconnects when the hub goes away, and gives up after ``reconnect_timeout`` seconds
        (``None``: never). Other buses ignore both.

        :raises can.CanInitializationError: if the bus cannot be opened (an ``OSError`` from
            the backend, e.g. a missing SocketCAN interface, is turned into this).
        :raises can.CanInterfaceNotImplementedError: if the interface cannot be loaded.
        """
        bus_kwargs = self.bus_kwargs()
        bus_kwargs.update(kwargs)
        if receive_own_messages:
            bus_kwargs["receive_own_messages"] = True
        interface = bus_kwargs.pop("interface")
        channel = bus_kwargs.pop("channel")
        logger.debug("opening CAN bus %s (from %s) with %r", self, self.source, bus_kwargs)
        try:
            if interface == "remote":
                # Our subclass of python-can-remote's client; see sva.bus.remote for why.
                # Imported here: python-can-remote's package imports its server too
                # (http.server, ...), about 40 ms that a bus other than a hub does not need.
                from .remote import HubClientBus, ReconnectingHubBus

                if reconnect:
                    return ReconnectingHubBus(
                        channel, reconnect_timeout=reconnect_timeout, **bus_kwargs
                    )
                return HubClientBus(channel, **bus_kwargs)
            return can.Bus(channel=channel, interface=interface, ignore_config=True, **bus_kwargs)
        except OSError as exc:
            raise can.CanInitializationError(
                f"cannot open CAN bus {self}: {exc}{self._open_hint(exc)}") from exc

    @property
    def origin(self) -> str:
        """Where this bus was named, for messages: ``--bus``, ``SVA_BUS``, ..."""
        return _ORIGINS.get(self.source, self.source)

    def _open_hint(self, exc: BaseException) -> str:
        """What a person can do about a bus that did not open (empty if nothing to say)."""
        if self.interface == "socketcan" and isinstance(exc, OSError):
            if exc.errno == errno.EAFNOSUPPORT:
                return ("; this kernel has no SocketCAN. Where the vcan module exists, "
                        "scripts/setup-vcan.sh creates vcan0 (needs root); otherwise run a "
                        "loopback hub (svahub) and use --bus hub")
            if exc.errno in (errno.ENODEV, errno.ENXIO):
                return (f"; no network interface {self.channel}: scripts/setup-vcan.sh "
                        "creates vcan0, or run a loopback hub (svahub) and use --bus hub")
        return ""  # the hub client's own message already asks "is svahub running there?"

    def __str__(self) -> str:
        if self.interface == "remote":
            return str(self.channel)
        if (
            self.interface == "socketcan"
            and isinstance(self.channel, str)
            and _IFNAME_RE.fullmatch(self.channel)
            and not _is_reserved_word(self.channel)
        ):
            return self.channel
        if self.channel is None:
            return self.interface
        return f"{self.interface}:{self.channel}"


def is_loopback_host(host: str) -> bool:
    """``True`` for ``localhost`` and loopback addresses (127.0.0.0/8, ``::1``)."""
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def hub_url(host: str = DEFAULT_HUB_HOST, port: int = DEFAULT_HUB_PORT) -> str:
    """The client URL of a CAN hub: ``ws://HOST:PORT/`` (IPv6 hosts in brackets)."""
    host = host.strip("[]")
    if ":" in host:
        host = f"[{host}]"
    return f"ws://{host}:{port}/"


def parse_bus_spec(
    spec: str, *, bitrate: int | None = None, allow_remote_host: bool = False
) -> BusSpec:
    """Parse a bus spec string (see the module documentation for the forms).

    :param bitrate: bit rate for interfaces that take one (default :data:`DEFAULT_BITRATE`).
    :param allow_remote_host: accept hub URLs whose host is not a loopback address.
    :raises BusSpecError: naming what is wrong with ``spec``.
    """
    if bitrate is not None:
        bitrate = _check_bitrate(bitrate)
    text = spec.strip()
    if not text:
        raise BusSpecError("empty bus spec")
    if "://" in text:
        url = _parse_hub_url(text, allow_remote_host=allow_remote_host)
        return BusSpec("remote", url, _effective_bitrate("remote", bitrate))
    if ":" in text:
        interface, _, channel_text = text.partition(":")
        interface = interface.strip().lower()
        channel_text = channel_text.strip()
        if interface not in can.VALID_INTERFACES:
            raise BusSpecError(
                f"unknown python-can interface {interface!r} in bus spec {spec!r} "
                f"(known: {', '.join(sorted(can.VALID_INTERFACES))})"
            )
        if not channel_text:
            raise BusSpecError(f"bus spec {spec!r} names no channel after {interface!r}:")
        return _spec_for(interface, channel_text, bitrate, allow_remote_host, spec)
    word = text.lower()
    if word == "virtual":
        return BusSpec("virtual", DEFAULT_VIRTUAL_CHANNEL)
    if word == "hub":
        return BusSpec(
            "remote",
            hub_url(DEFAULT_HUB_HOST, DEFAULT_HUB_PORT),
            _effective_bitrate("remote", bitrate),
        )
    if word in can.VALID_INTERFACES:
        raise BusSpecError(
            f"{text!r} names a python-can interface, not a bus: write '{word}:CHANNEL' "
            f"or use -i {word} -c CHANNEL"
        )
    if _IFNAME_RE.fullmatch(text):
        return BusSpec("socketcan", text, _effective_bitrate("socketcan", bitrate))
    raise BusSpecError(
        f"not a bus spec: {spec!r} (expected a SocketCAN interface name such as vcan0, "
        f"virtual[:CHANNEL], ws://127.0.0.1:PORT/, hub://127.0.0.1:PORT or INTERFACE:CHANNEL)"
    )


def resolve_bus_spec(
    spec: str | BusSpec | None = None,
    *,
    interface: str | None = None,
    channel: Channel | None = None,
    bitrate: int | None = None,
    config_context: str | None = None,
    allow_remote_host: bool = False,
) -> BusSpec:
    """Work out which bus to open, following python-can's conventions.

    In order: an explicit ``spec``; else ``interface`` (with ``channel``); else ``channel``
    alone (with the interface from python-can's configuration if it names one, otherwise
    ``channel`` is read as a bus spec, so ``-c vcan0`` works); else the ``SVA_BUS``
    environment variable; else python-can's configuration if it names an interface; else
    :data:`DEFAULT_BUS_SPEC`. ``bitrate`` overrides the bit rate in every case.

    :param config_context: section/context for python-can's configuration (its
        ``config_context``: a ``[section]`` of the config file, ``CAN_*_CONTEXT`` variables).
    :raises BusSpecError: if the options are malformed or contradict each other.
    """
    if bitrate is not None:
        bitrate = _check_bitrate(bitrate)
    if spec is not None and (interface is not None or channel is not None):
        raise BusSpecError(
            "give either a bus spec (--bus) or an interface/channel (-i/-c), not both"
        )
    if isinstance(spec, BusSpec):
        return spec.with_bitrate(bitrate)
    if spec is not None:
        return parse_bus_spec(spec, bitrate=bitrate, allow_remote_host=allow_remote_host)

    if interface is not None:
        name = interface.strip().lower()
        if name not in can.VALID_INTERFACES:
            raise BusSpecError(
                f"unknown python-can interface {interface!r} "
                f"(known: {', '.join(sorted(can.VALID_INTERFACES))})"
            )
        if channel is None:
            if name == "virtual":
                channel = DEFAULT_VIRTUAL_CHANNEL
            elif name in ("remote", "socketcan"):
                raise BusSpecError(f"interface {name!r} needs a channel (-c)")
            return BusSpec(name, channel, _effective_bitrate(name, bitrate), source="arguments")
        result = _spec_for(name, channel, bitrate, allow_remote_host, f"{name}:{channel}")
        return dataclasses.replace(result, source="arguments")

    if channel is not None:
        if _configured_interface(config_context):
            config = _load_python_can_config({"channel": channel}, config_context)
            return _spec_from_config(config, bitrate, allow_remote_host)
        if not isinstance(channel, str):
            raise BusSpecError(f"channel {channel!r} needs an interface (-i)")
        result = parse_bus_spec(channel, bitrate=bitrate, allow_remote_host=allow_remote_host)
        return dataclasses.replace(result, source="arguments")

    env_spec = os.environ.get(BUS_ENV_VAR, "").strip()
    if env_spec:
        try:
            result = parse_bus_spec(env_spec, bitrate=bitrate,
                                    allow_remote_host=allow_remote_host)
        except BusSpecError as exc:
            raise BusSpecError(f"${BUS_ENV_VAR}={env_spec!r}: {exc}") from None
        return dataclasses.replace(result, source=BUS_ENV_VAR)

    if _configured_interface(config_context):
        config = _load_python_can_config({}, config_context)
        return _spec_from_config(config, bitrate, allow_remote_host)

    logger.debug("no CAN bus configured; using the default %s", DEFAULT_BUS_SPEC)
    result = parse_bus_spec(DEFAULT_BUS_SPEC, bitrate=bitrate)
    return dataclasses.replace(result, source="default")


def open_bus(
    spec: str | BusSpec | None = None,
    *,
    interface: str | None = None,
    channel: Channel | None = None,
    bitrate: int | None = None,
    config_context: str | None = None,
    receive_own_messages: bool = False,
    allow_remote_host: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open a CAN bus from a bus spec or python-can style options.

    See :func:`resolve_bus_spec` for how the bus is chosen and the module documentation for
    the spec forms. Extra keyword arguments (``can_filters``, ``fd``, ...) go to the python-can
    interface. The caller owns the bus and must :meth:`~can.BusABC.shutdown` it (or use it as
    a context manager).

    :raises BusSpecError: if the spec or options are malformed or contradictory.
    :raises can.CanInitializationError: if the bus cannot be opened.
    :raises can.CanInterfaceNotImplementedError: if the interface cannot be loaded.
    """
    bus_spec = resolve_bus_spec(
        spec,
        interface=interface,
        channel=channel,
        bitrate=bitrate,
        config_context=config_context,
        allow_remote_host=allow_remote_host,
    )
    return bus_spec.open(receive_own_messages=receive_own_messages, **kwargs)


# --------------------------------------------------------------------------------------------
# helpers


def _is_reserved_word(text: str) -> bool:
    word = text.lower()
    return word in ("virtual", "hub") or word in can.VALID_INTERFACES


def _check_bitrate(bitrate: object) -> int:
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise BusSpecError(f"bit rate must be a positive integer (bit/s), got {bitrate!r}")
    return bitrate


def _effective_bitrate(interface: str, bitrate: int | None) -> int | None:
    if bitrate is not None:
        if interface in _NO_BITRATE_INTERFACES:
            logger.debug(
                "interface %s takes no bit rate; %d bit/s only recorded", interface, bitrate
            )
        return bitrate
    return None if interface in _NO_BITRATE_INTERFACES else DEFAULT_BITRATE


def _spec_for(
    interface: str,
    channel: Channel,
    bitrate: int | None,
    allow_remote_host: bool,
    spec_text: str,
) -> BusSpec:
    """A spec for ``interface`` on ``channel`` (validated per interface)."""
    if interface == "remote":
        url = str(channel)
        if "://" not in url:
            url = "ws://" + url
        return BusSpec(
            "remote",
            _parse_hub_url(url, allow_remote_host=allow_remote_host),
            _effective_bitrate("remote", bitrate),
        )
    if interface == "socketcan":
        if not isinstance(channel, str) or not _IFNAME_RE.fullmatch(channel):
            raise BusSpecError(
                f"not a SocketCAN interface name: {channel!r} in {spec_text!r} "
                "(a letter, then up to 14 letters, digits, '_', '.' or '-')"
            )
        return BusSpec("socketcan", channel, _effective_bitrate("socketcan", bitrate))
    if interface == "virtual" or not isinstance(channel, str):
        return BusSpec(interface, channel, _effective_bitrate(interface, bitrate))
    # python-can's own convention for channels given as text (config files, CAN_CHANNEL):
    # "0" -> 0 for the interfaces that number their channels.
    value = can.util.cast_from_string(channel)
    if isinstance(value, float):
        value = channel
    return BusSpec(interface, value, _effective_bitrate(interface, bitrate))


def _parse_hub_url(text: str, *, allow_remote_host: bool) -> str:
    """Check a hub URL and return it as ``ws[s]://HOST:PORT/PATH``."""
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError as exc:
        raise BusSpecError(f"malformed CAN hub URL {text!r}: {exc}") from exc
    scheme = parts.scheme.lower()
    if scheme not in _HUB_SCHEMES:
        raise BusSpecError(
            f"unsupported URL scheme {parts.scheme!r} in bus spec {text!r} "
            "(use ws://HOST:PORT/ or hub://HOST:PORT)"
        )
    host = parts.hostname
    if not host:
        raise BusSpecError(f"CAN hub URL {text!r} names no host")
    if parts.username is not None or parts.password is not None:
        raise BusSpecError(f"CAN hub URL {text!r} must not carry a user name or password")
    if parts.query or parts.fragment:
        raise BusSpecError(f"CAN hub URL {text!r} must not have a query or fragment")
    if port is None:
        port = DEFAULT_HUB_PORT
    elif port == 0:
        raise BusSpecError(f"CAN hub URL {text!r} has port 0; give the port the hub listens on")
    if not allow_remote_host and not is_loopback_host(host):
        raise BusSpecError(
            f"refusing CAN hub host {host!r} in {text!r}: it is not a loopback address. "
            "The hub relays CAN frames without authentication and is meant for processes on "
            "this machine; pass --allow-remote-host (allow_remote_host=True) to connect anyway"
        )
    url = hub_url(host, port)
    if scheme == "wss":
        url = "wss" + url[2:]
    path = parts.path or "/"
    return url[:-1] + path


def _config_sources(context: str | None) -> list[Mapping[str, Any]]:
    # The same sources, in the same order, as can.util.load_config().
    return [
        can.rc,
        can.util.load_environment_config(context),
        can.util.load_environment_config(),
        can.util.load_file_config(None, context) if context else {},
        can.util.load_file_config(),
    ]


def _configured_interface(context: str | None) -> bool:
    """Whether python-can's configuration names an interface (without raising on bad ones)."""
    try:
        sources = _config_sources(context)
    except (ValueError, OSError) as exc:  # e.g. malformed CAN_CONFIG JSON, unreadable file
        raise BusSpecError(f"cannot read python-can configuration: {exc}") from exc
    return any(src.get("interface") or src.get("bustype") for src in sources)


def _load_python_can_config(given: dict[str, Any], context: str | None) -> dict[str, Any]:
    try:
        return dict(can.util.load_config(config=given, context=context))
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as exc:
        where = f" (context {context!r})" if context else ""
        raise BusSpecError(f"bad python-can configuration{where}: {exc}") from exc


def _spec_from_config(
    config: dict[str, Any], bitrate: int | None, allow_remote_host: bool
) -> BusSpec:
    interface = str(config.pop("interface"))
    channel = config.pop("channel", None)
    config_bitrate = config.pop("bitrate", None)
    if bitrate is None and config_bitrate is not None:
        try:
            bitrate = _check_bitrate(config_bitrate)
        except BusSpecError as exc:
            raise BusSpecError(f"bad bit rate in python-can configuration: {exc}") from exc
    options = {key: value for key, value in config.items() if value is not None}
    if channel is None:
        if interface == "virtual":
            channel = DEFAULT_VIRTUAL_CHANNEL
        elif interface in ("remote", "socketcan"):
            raise BusSpecError(
                f"python-can configuration names interface {interface!r} but no channel"
            )
    if channel is None:
        result = BusSpec(interface, None, _effective_bitrate(interface, bitrate))
    else:
        result = _spec_for(interface, channel, bitrate, allow_remote_host, f"{interface}:{channel}")
    logger.debug("CAN bus from python-can configuration: %s %r", result, options)
    return dataclasses.replace(result, options=options, source="config")
