"""SDO access of the master: objects by :class:`sva.profile.Obj` or by number, decoded with the
EDS data types, canopen's errors mapped to :class:`~sva.master.errors.SdoError`.

Transfers are serialised by one lock (canopen's SDO client is not made for concurrent
transfers to one server), so the master may be shared between threads.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable

from sva.master.connection import Connection
from sva.master.errors import SdoError
from sva.profile import Obj

logger = logging.getLogger(__name__)

__all__ = ["SdoAccess", "key_text"]

Value = int | float | str | bytes


def key_text(key: tuple[int, int]) -> str:
    return f"0x{key[0]:04X}:{key[1]:02X}"


class SdoAccess:
    """Typed SDO uploads and downloads to the connection's node."""

    def __init__(self, connection: Connection) -> None:
        self._connection = connection
        self._lock = threading.RLock()

    @contextmanager
    def mapped_errors(self, what: str, index: int, subindex: int = 0) -> Iterator[None]:
        """Hold the SDO lock and turn canopen's SDO errors into :class:`SdoError` (also for
        canopen calls that run several transfers, e.g. ``node.tpdo.read()``)."""
        where = key_text((index, subindex))
        with self._lock:
            try:
                yield
            except SdoAbortedError as exc:
                raise SdoError(f"SDO {what} {where} aborted: {exc}", int(exc.code), index,
                               subindex) from exc
            except SdoCommunicationError as exc:
                raise SdoError(f"SDO {what} {where}: {exc} from node "
                               f"0x{self._connection.node_id:02X}", None, index,
                               subindex) from exc

    def _variable(self, index: int, subindex: int) -> SdoVariable:
        node = self._connection.node
        try:
            obj = node.sdo[index]
            return obj if isinstance(obj, SdoVariable) else obj[subindex]
        except KeyError:
            raise SdoError(f"{key_text((index, subindex))} is not in the EDS", None, index,
                           subindex) from None

    def read(self, index: int, subindex: int = 0) -> Any:
        """Upload one object, decoded with the EDS data type."""
        var = self._variable(index, subindex)
        with self.mapped_errors("upload", index, subindex):
            return var.raw

    def write(self, index: int, subindex: int, value: Value) -> None:
        """Download one object, encoded with the EDS data type."""
        var = self._variable(index, subindex)
        with self.mapped_errors("download", index, subindex):
            var.raw = value

    def get(self, obj: Obj) -> Any:
        """Upload a profile object."""
        return self.read(obj.index, obj.subindex)

    def set(self, obj: Obj, value: Value) -> None:
        """Download a profile object."""
        self.write(obj.index, obj.subindex, value)
