"""CAN bus access for sva: bus specs (``--bus``), opening buses and the loopback CAN hub.

* :func:`open_bus` / :class:`BusSpec`: SocketCAN (``vcan0``), python-can ``virtual``,
  a loopback hub (``ws://127.0.0.1:PORT/``) or any python-can interface, with python-can's
  configuration as the fallback (see :mod:`sva.bus.spec`).
* :class:`Hub`: a CAN hub on 127.0.0.1 relaying frames between processes (see
  :mod:`sva.bus.hub`); ``svahub`` runs one in the foreground.

The names are imported on first use (PEP 562 ``__getattr__``): a client that only opens a
bus (``svamaster status``) does not pay for the hub itself (:mod:`sva.bus.hub` and the
wire-time model :mod:`sva.bus.wiretime`: about 25 ms of imports at every start of a command).
The hub's client, :mod:`sva.bus.remote`, is imported only when a hub bus is opened: it brings
python-can-remote, whose package imports its server side too (:mod:`http.server`), and the
frame checks of :mod:`sva.bus.wire` (about 40 ms more) that a SocketCAN or ``virtual`` bus
does not need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the same names for type checkers, imported eagerly there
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

#: exported name -> the submodule that defines it
_SOURCES: dict[str, str] = {
    **dict.fromkeys(("DEFAULT_HUB_CHANNEL", "Hub", "HubError", "HubStats", "wait_for_hub"),
                    "hub"),
    **dict.fromkeys(("HubClientBus", "ReconnectingHubBus"), "remote"),
    **dict.fromkeys(("DEFAULT_BITRATE", "DEFAULT_BUS_SPEC", "DEFAULT_HUB_HOST",
                     "DEFAULT_HUB_PORT", "DEFAULT_VIRTUAL_CHANNEL", "BusSpec", "BusSpecError",
                     "hub_url", "is_loopback_host", "open_bus", "parse_bus_spec",
                     "resolve_bus_spec"), "spec"),
    "HubLimits": "wire",
}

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


def __getattr__(name: str) -> Any:
    module = _SOURCES.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_SOURCES})
