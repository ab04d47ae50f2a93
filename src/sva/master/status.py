"""The status snapshot: process values from the TPDOs, parameters by SDO.

Every process value comes from the newest TPDO sample. Objects that no enabled TPDO carries
(e.g. the twin values when TPDO3 is disabled) are read by SDO for that call; the master does
not change the device's PDO configuration on its own. Reported position and torque are the
exception: they stay ``None`` when unmapped (they are never polled). The error register and
the device's error history are parameters and always read by SDO (2 reads, plus one per
entry of the history); the twin's parameter estimates (9 objects) only when asked for, and
then from a TPDO where one carries them.

``svamaster status`` (see :meth:`StatusReader.status` with ``pdo_window``): the TPDOs that
come on their own within the window (counted from when the master started listening: an
event timer at most the window, TPDO1's 100 ms) are waited for; the others (at rest TPDO2,
state and flags, and TPDO3, the twin, come once a second) are asked for at once by a remote
request (CiA 301 RTR, one frame each, no SDO transfer), and so is one of the first kind that
has not come by the end of the window; each request is waited for up to :data:`RTR_WINDOW`.
Only the objects of those that still did not come (a device that does not answer remote
requests, a request inside the TPDO's inhibit time that ends too late) are read by SDO.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

from sva.master.pdo import ProcessImage, TpdoLayout, TpdoReceiver
from sva.master.records import (
    KEY_POSITION,
    KEY_POSITION_FLAGS,
    KEY_POSITION_STATUS,
    KEY_REFUSAL,
    KEY_STATE,
    KEY_TORQUE,
    KEY_TORQUE_FLAGS,
    KEY_TORQUE_STATUS,
    KEY_TWIN_POSITION,
    KEY_TWIN_TORQUE,
    EmcyRecord,
    Estimate,
    ObjectKey,
    ProcessData,
    Sample,
    Status,
    TwinEstimates,
)
from sva.master.sdo import SdoAccess
from sva.profile import Cia301, Obj, Sva

__all__ = ["RTR_WINDOW", "StatusReader"]

#: How long (s) the status waits for a TPDO it asked for by remote request (or to the end of
#: the PDO window, whichever is later): the node answers at once, or when the TPDO's inhibit
#: time ends (TPDO3's is 200 ms: a TPDO3 sent less than 100 ms before the request comes too
#: late and its 2 objects are read by SDO).
RTR_WINDOW = 0.1
#: Transmission types whose TPDO the event timer sends (CiA 301: event-driven).
_EVENT_DRIVEN = frozenset({254, 255})

#: What the status shows, and whether it may be read by SDO when unmapped.
_STATUS_KEYS: tuple[tuple[ObjectKey, bool], ...] = (
    (KEY_STATE, True),
    (KEY_REFUSAL, True),
    (KEY_POSITION, False),
    (KEY_POSITION_STATUS, True),
    (KEY_POSITION_FLAGS, True),
    (KEY_TORQUE, False),
    (KEY_TORQUE_STATUS, True),
    (KEY_TORQUE_FLAGS, True),
    (KEY_TWIN_POSITION, True),
    (KEY_TWIN_TORQUE, True),
)
_ESTIMATES = ((Sva.ETA_OPEN, Sva.ETA_OPEN_VAR), (Sva.ETA_CLOSE, Sva.ETA_CLOSE_VAR),
              (Sva.COULOMB, Sva.COULOMB_VAR), (Sva.PROCESS_TORQUE, Sva.PROCESS_TORQUE_VAR))


class StatusReader:
    """Builds :class:`~sva.master.records.Status` snapshots."""

    def __init__(self, sdo: SdoAccess, receiver: TpdoReceiver, image: ProcessImage) -> None:
        self._sdo = sdo
        self._receiver = receiver
        self._image = image

    def _value(self, obj: Obj, samples: Mapping[ObjectKey, Sample]) -> float | int:
        """``obj`` from a received TPDO if one carries it, else by SDO."""
        sample = samples.get(obj.key)
        if sample is not None and sample.seq > 0:
            return sample.value
        value: float | int = self._sdo.get(obj)
        return value

    def estimates(self) -> TwinEstimates:
        """The twin's parameter estimates (``Sva.ETA_OPEN`` ... ``Sva.ESTIMATOR_FLAGS``): by
        SDO, 9 reads, but from a TPDO for those an enabled TPDO carries (none by default)."""
        samples = self._image.snapshot().samples
        eta_open, eta_close, coulomb, process = (
            Estimate(float(self._value(value, samples)), float(self._value(var, samples)))
            for value, var in _ESTIMATES)
        return TwinEstimates(eta_open, eta_close, coulomb, process,
                             int(self._value(Sva.ESTIMATOR_FLAGS, samples)))

    def error_history(self) -> tuple[int, ...]:
        """The device's pre-defined error field (newest first; code in bits 0-15)."""
        index = Cia301.ERROR_HISTORY
        count = int(self._sdo.read(index, 0))
        return tuple(int(self._sdo.read(index, sub)) for sub in range(1, count + 1))

    def _parameters(self, estimates: bool
                    ) -> tuple[TwinEstimates | None, int, tuple[int, ...]]:
        """Estimates (if asked for), error register and error history, by SDO."""
        return (self.estimates() if estimates else None,
                int(self._sdo.get(Cia301.ERROR_REGISTER)), self.error_history())

    def _collect_pdos(self, window: float, rtr_window: float) -> None:
        """Every enabled TPDO once, or what of them comes in time (see the module's
        docstring): those :func:`_comes_within` the window are waited for until
        ``window`` s after the mapping was installed, the others are asked for by remote
        request at once, those of the first kind still missing then are asked for at the
        end of the window; a request is waited for until ``rtr_window`` s after it was sent
        or the end of the window, whichever is later (``rtr_window`` 0: no remote request).
        Ends as soon as every TPDO came, or when the frames show that the device does not
        have the mapping in use."""
        receiver = self._receiver
        if receiver.stale:
            return
        ask = receiver.remote_request if rtr_window > 0.0 else (lambda layouts: [])
        end = receiver.installed_at + window
        asked = ask([lay for lay in self._missing() if not _comes_within(lay, window)])
        asked_at = time.monotonic()
        self._wait([lay.cob_id for lay in receiver.layouts()], end - asked_at)
        late = ask([lay for lay in self._missing() if lay.cob_id not in asked])
        if late:
            asked_at = time.monotonic()
            asked += late
        if asked:
            self._wait(asked, asked_at + rtr_window - time.monotonic())

    def _missing(self) -> list[TpdoLayout]:
        """The enabled TPDOs not received since the mapping was installed."""
        return [lay for lay in self._receiver.layouts() if not self._image.frames(lay.cob_id)]

    def _wait(self, cob_ids: list[int], timeout: float) -> None:
        """Wait up to ``timeout`` s until a frame of each of ``cob_ids`` came, or until the
        frames showed that the device does not have the mapping in use."""
        receiver, image = self._receiver, self._image
        with image.cond:
            image.cond.wait_for(
                lambda: receiver.stale or all(image.frames(c) for c in cob_ids),
                max(0.0, timeout))

    def _merged(self, *, fill_missing: bool) -> tuple[ProcessData, list[ObjectKey]]:
        """The process image plus the unmapped status objects, read by SDO now; with
        ``fill_missing`` also the mapped ones whose TPDO has not come yet."""
        data = self._image.snapshot()
        mapped = self._receiver.mapped_objects()
        samples = dict(data.samples)
        by_sdo: list[ObjectKey] = []
        for key, may_read in _STATUS_KEYS:
            received = key in samples and samples[key].seq > 0
            if not may_read or (key in mapped and (received or not fill_missing)):
                continue
            samples[key] = Sample(self._sdo.read(*key), time.time(), time.monotonic(), 0, 0)
            by_sdo.append(key)
        return ProcessData(samples, data.seq, data.received), by_sdo

    def process_data(self, *, fill_missing: bool) -> ProcessData:
        """The process image plus the status objects read by SDO (see :meth:`_merged`)."""
        return self._merged(fill_missing=fill_missing)[0]

    def status(self, node_id: int, nmt_state: str | Callable[[], str],
               emcy: tuple[EmcyRecord, ...], *, parameters: bool = True,
               estimates: bool | None = None, pdo_window: float | None = None,
               rtr_window: float | None = None) -> Status:
        """A status snapshot (``nmt_state``: the state, or how to get it once the TPDOs
        came); with ``parameters=False`` nothing is read by SDO except
        unmapped status objects; ``estimates`` (default: as ``parameters``) adds the twin's
        estimates.

        With ``pdo_window`` (s), the parameters are read first (their SDO transfers take
        some of the time the TPDOs need to come), then the status collects the TPDOs as the
        module's docstring says: it waits up to ``pdo_window`` s from when the mapping was
        installed for those that come on their own within it (an event timer at most the
        window), asks at once by remote request for the others and at the end of the window
        for those still missing, waits up to ``rtr_window`` (default :data:`RTR_WINDOW`)
        for each request, and reads the objects of those still missing by SDO: a slow TPDO
        (TPDO2, 1 s at rest) does not set the time of the call, nor cost SDO reads. Should
        the frames show that the device has another mapping than the one in use (see
        :meth:`~sva.master.pdo.TpdoReceiver.assume_defaults`), the configuration is read
        from the device and the window starts again."""
        params = self._parameters(parameters if estimates is None else estimates) \
            if parameters else None
        if pdo_window is not None:
            rtr = RTR_WINDOW if rtr_window is None else rtr_window
            self._collect_pdos(pdo_window, rtr)
            if self._receiver.stale:
                self._receiver.read_configuration()
                self._collect_pdos(pdo_window, rtr)
        elif self._receiver.stale:
            self._receiver.read_configuration()
        merged, by_sdo = self._merged(fill_missing=pdo_window is not None)
        nmt = nmt_state if isinstance(nmt_state, str) else nmt_state()  # after the TPDOs came
        return _status(node_id, nmt, emcy, merged, by_sdo, params)


def _comes_within(layout: TpdoLayout, window: float) -> bool:
    """Whether the TPDO comes on its own within ``window`` s: an event-driven one whose event
    timer is at most the window. Waiting for any other (an event timer of 1 s at rest, a
    synchronous TPDO, an event-driven one with no timer that only a change sends) would take
    the whole window, and a remote request would follow nearly always: it is made at once."""
    timer = layout.event_timer
    return (layout.trans_type is None or layout.trans_type in _EVENT_DRIVEN) \
        and timer is not None and 0 < timer <= window * 1000


def _status(node_id: int, nmt_state: str, emcy: tuple[EmcyRecord, ...], merged: ProcessData,
            by_sdo: list[ObjectKey],
            params: tuple[TwinEstimates | None, int, tuple[int, ...]] | None) -> Status:
    twin_via: str | None = None
    if KEY_TWIN_POSITION in by_sdo or KEY_TWIN_TORQUE in by_sdo:
        twin_via = "sdo"
    elif merged.twin_position is not None:
        twin_via = "tpdo"
    received = merged.received
    return Status(
        node_id=node_id,
        nmt_state=nmt_state,
        state=merged.state,
        last_refusal=merged.last_refusal,
        position=merged.position,
        position_source=merged.position_source,
        position_status=merged.position_status,
        position_flags=merged.position_flags,
        torque=merged.torque,
        torque_source=merged.torque_source,
        torque_status=merged.torque_status,
        torque_flags=merged.torque_flags,
        twin_position=merged.twin_position,
        twin_torque=merged.twin_torque,
        twin_via=twin_via,
        estimates=None if params is None else params[0],
        error_register=None if params is None else params[1],
        error_history=() if params is None else params[2],
        emcy=emcy,
        pdo_age=None if received is None else time.monotonic() - received,
        read_by_sdo=tuple(by_sdo),
    )
