"""CAN bus access for sva: bus specs (``--bus``), opening buses and the loopback CAN hub.

* :func:`open_bus` / :class:`BusSpec`: SocketCAN (``vcan0``), python-can ``virtual``,
  a loopback hub (``ws://127.0.0.1:PORT/``) or any python-can interface, with python-can's
  configuration as the fallback (see :mod:`sva.bus.spec`).
* :class:`Hub`: a CAN hub on 127.0.0.1 relaying frames between processes (see
  :mod:`sva.bus.hub`); ``svahub`` runs one in the foreground.
"""

from .hub import DEFAULT_HUB_CHANNEL, Hub, HubError, HubStats, wait_for_hub
from .remote import HubClientBus, ReconnectingHubBus
from .spec import (
    DEFAULT_BITRATE,
    DEFAULT_BUS_SPEC,
    DEFAULT_HUB_HOST,
    DEFAULT_HUB_PORT,
    DEFAULT_VIRTUAL_CHANNEL,
    BusSpec,
    BusSpecError,
    hub_url,
    is_loopback_host,
    open_bus,
    parse_bus_spec,
    resolve_bus_spec,
)
from .wire import HubLimits

__all__ = [
    "DEFAULT_BITRATE",
    "DEFAULT_BUS_SPEC",
    "DEFAULT_HUB_CHANNEL",
    "DEFAULT_HUB_HOST",
    "DEFAULT_HUB_PORT",
    "DEFAULT_VIRTUAL_CHANNEL",
    "BusSpec",
    "BusSpecError",
    "Hub",
    "HubClientBus",
    "HubError",
    "HubLimits",
    "HubStats",
    "ReconnectingHubBus",
    "hub_url",
    "is_loopback_host",
    "open_bus",
    "parse_bus_spec",
    "resolve_bus_spec",
    "wait_for_hub",
]
