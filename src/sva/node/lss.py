"""LSS slave (CiA 305 layer setting services) of the device.

Frames come on 0x7E5 and are answered on 0x7E4, always 8 data bytes (other lengths are
ignored, as CANopenNode does). The LSS address is the identity object 0x1018 sub 1-4
(vendor-ID, product code, revision, serial number). Services:

* switch state global (0x04) and selective (0x40-0x43, in order, then 0x44) between the
  *waiting* and the *configuration* state;
* in the configuration state: configure node-ID (0x11: 1..127, or 0xFF to unconfigure;
  anything else gets error code 1), configure bit timing (0x13, the CiA 305 table; the
  indices this device supports are :data:`~sva.profile.lss.SUPPORTED_BIT_TIMINGS`, the others
  get error code 1), activate bit timing (0x15), store configuration (0x17: error 1 without a
  store, 2 when the file cannot be written), inquire identity (0x5A-0x5D) and node-ID (0x5E,
  the active one);
* in both states: identify remote slave (0x46-0x4B in order, revision and serial within the
  inclusive bounds: answer 0x4F) and identify non-configured slave (0x4C: answer 0x50 while
  the active and the pending node-ID are both 0xFF);
* in the waiting state, unconfigured nodes only: Fastscan (0x51).

Frames of a service in the wrong state are ignored without an answer (CiA 305).

Node-ID lifecycle: configure node-ID changes the *pending* node-ID only; it becomes the
active one at the next NMT reset communication (:meth:`LssSlave.reset_communication`). An
unconfigured node (active node-ID 0xFF) that gets a pending node-ID performs that reset by
itself when the master switches it back to the waiting state (CANopenNode does the same);
the device then boots with the new node-ID. NMT reset node first reloads the pending values
from the stored (or power-on) configuration, so a node-ID that was configured but not stored
is lost at reset node and kept at reset communication.

Bit timing: the virtual bus has no bit rate. The node accepts the supported table indices,
stores them and reports them (:attr:`LssSlave.active_bit_timing`); activate bit timing makes
the new index active and keeps the node silent for twice the switch delay (CiA 305: wait the
delay, switch, wait the delay again before transmitting). It keeps receiving meanwhile.

The stored configuration (node-ID and bit timing) is a small JSON file (:class:`LssStore`),
by default one per serial number in the state directory of the parameter files, so that it
does not depend on the node-ID it stores.
"""

from __future__ import annotations

import json
import logging
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from sva.node.od import DeviceDictionary
from sva.node.storage import MAX_FILE_BYTES, _write_atomically, default_parameter_file
from sva.profile import Cia301, cob
from sva.profile.lss import (
    BIT_TIMING_KBITS,
    DEFAULT_BIT_TIMING,
    FASTSCAN_RESET,
    FRAME_LENGTH,
    SUPPORTED_BIT_TIMINGS,
    UNCONFIGURED,
    LssCommand,
    LssError,
    LssState,
)

logger = logging.getLogger(__name__)

#: Sends one CAN frame: ``(can_id, data)``.
Send = Callable[[int, bytes], None]
#: (vendor-ID, product code, revision number, serial number): 0x1018 sub 1-4.
Identity = tuple[int, int, int, int]

FILE_FORMAT = "sva-lss-configuration"
FILE_VERSION = 1
_NODEID = re.compile(r"\+?\$NODEID\+?")
_SELECTIVE = (LssCommand.SWITCH_SELECTIVE_VENDOR, LssCommand.SWITCH_SELECTIVE_PRODUCT,
              LssCommand.SWITCH_SELECTIVE_REVISION, LssCommand.SWITCH_SELECTIVE_SERIAL)
_IDENTIFY = (LssCommand.IDENTIFY_VENDOR, LssCommand.IDENTIFY_PRODUCT,
             LssCommand.IDENTIFY_REVISION_LOW, LssCommand.IDENTIFY_REVISION_HIGH,
             LssCommand.IDENTIFY_SERIAL_LOW, LssCommand.IDENTIFY_SERIAL_HIGH)
_INQUIRE = {LssCommand.INQUIRE_VENDOR: 0, LssCommand.INQUIRE_PRODUCT: 1,
            LssCommand.INQUIRE_REVISION: 2, LssCommand.INQUIRE_SERIAL: 3}


def valid_node_id(node_id: int) -> bool:
    """What configure node-ID accepts: 1..127, or 0xFF (unconfigured)."""
    return 1 <= node_id <= 127 or node_id == UNCONFIGURED


# -- the stored configuration ------------------------------------------------------------------
@dataclass(frozen=True)
class LssConfig:
    """What store configuration keeps: the node-ID (0xFF: unconfigured) and the bit timing."""

    node_id: int
    bit_timing: int = DEFAULT_BIT_TIMING

    def __post_init__(self) -> None:
        if not valid_node_id(self.node_id):
            raise ValueError(f"node-ID must be 1..127 or 0xFF, not {self.node_id}")
        if self.bit_timing not in SUPPORTED_BIT_TIMINGS:
            raise ValueError(f"unsupported bit timing index {self.bit_timing}")


class LssStore:
    """The file that keeps the stored LSS configuration (JSON, written atomically)."""

    def __init__(self, path: str | PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> LssConfig | None:
        """The stored configuration; None if there is none or the file is not usable (it is
        then logged and ignored: the node starts as if nothing had been stored)."""
        try:
            with self.path.open(encoding="utf-8") as fp:
                text = fp.read(MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            return None
        except OSError as exc:
            logger.error("LSS store %s unreadable (%s): ignored", self.path, exc)
            return None
        try:
            if len(text) > MAX_FILE_BYTES:
                raise ValueError("file too large")
            data = json.loads(text)
            if not isinstance(data, dict) or data.get("format") != FILE_FORMAT \
                    or data.get("version") != FILE_VERSION:
                raise ValueError(f"not a {FILE_FORMAT} file of version {FILE_VERSION}")
            node_id, bit_timing = data["node_id"], data["bit_timing"]
            if not isinstance(node_id, int) or not isinstance(bit_timing, int) \
                    or isinstance(node_id, bool) or isinstance(bit_timing, bool):
                raise ValueError("node_id and bit_timing must be integers")
            return LssConfig(node_id, bit_timing)
        except (ValueError, KeyError) as exc:
            logger.error("LSS store %s ignored: %s", self.path, exc)
            return None

    def save(self, config: LssConfig) -> None:
        """Write ``config``; raises OSError (the previous file stays as it was)."""
        text = json.dumps({"format": FILE_FORMAT, "version": FILE_VERSION,
                           "node_id": config.node_id, "bit_timing": config.bit_timing},
                          indent=2) + "\n"
        _write_atomically(self.path, text)
        logger.info("LSS configuration stored in %s: node-ID 0x%02X, bit timing %d",
                    self.path, config.node_id, config.bit_timing)


def default_lss_file(serial_number: int, environ: Mapping[str, str] | None = None) -> Path:
    """svanode's LSS store: ``lss-sn-SSSSSSSS.json`` (the serial number, 0x1018 sub 4, in
    hex) in the directory of the default parameter files."""
    return default_parameter_file(1, environ).parent / f"lss-sn-{serial_number:08X}.json"


def default_serial_parameter_file(
    serial_number: int, environ: Mapping[str, str] | None = None
) -> Path:
    """svanode's parameter file for a node started without ``--node-id`` (its node-ID may
    change by LSS): ``node-sn-SSSSSSSS.json`` beside the per-node-ID ones."""
    return default_parameter_file(1, environ).parent / f"node-sn-{serial_number:08X}.json"


# -- the object dictionary ---------------------------------------------------------------------
def rebase_node_id(dictionary: DeviceDictionary, node_id: int) -> None:
    """Re-resolve the ``$NODEID`` defaults of the EDS (the pre-defined connection set: EMCY and
    PDO COB-IDs) for a new node-ID; the next reload of the communication objects uses them."""
    for entry in dictionary.entries():
        var = entry.var
        for raw_name, name in (("default_raw", "default"), ("value_raw", "value")):
            raw = getattr(var, raw_name, None)
            if isinstance(raw, str) and "$NODEID" in raw.upper():
                text = _NODEID.sub("", raw.replace(" ", "").upper())
                setattr(var, name, int(text, 0) + node_id)


def set_serial_number(dictionary: DeviceDictionary, serial_number: int) -> None:
    """Give the device its own serial number (0x1018 sub 4): it becomes the entry's power-on
    value (ParameterValue), which every reload of the communication objects keeps."""
    if not 0 <= serial_number <= 0xFFFFFFFF:
        raise ValueError(f"serial number must be 0..0xFFFFFFFF, not {serial_number}")
    obj = Cia301.SERIAL_NUMBER
    dictionary.entry(obj.index, obj.subindex).var.value = serial_number


# -- the slave ---------------------------------------------------------------------------------
class LssSlave:
    """The LSS slave state machine of one node (frames in through :meth:`on_request`).

    :param identity: the present LSS address (read from 0x1018 when needed).
    :param send: sends a frame (the device's sender, which honours :meth:`muted`).
    :param clock: monotonic seconds (the device's clock), for activate bit timing.
    :param node_id: the power-on node-ID (1..127, or 0xFF: unconfigured).
    :param bit_timing: the power-on bit timing index.
    :param store: where store configuration writes; None: the service answers error 1.
    :param on_configured: called when an unconfigured node leaves the configuration state
        with a pending node-ID: the device performs reset communication.
    """

    def __init__(self, identity: Callable[[], Identity], send: Send,
                 clock: Callable[[], float], *, node_id: int,
                 bit_timing: int = DEFAULT_BIT_TIMING, store: LssStore | None = None,
                 on_configured: Callable[[], None] = lambda: None) -> None:
        if not valid_node_id(node_id):
            raise ValueError(f"node-ID must be 1..127 or 0xFF, not {node_id}")
        if bit_timing not in SUPPORTED_BIT_TIMINGS:
            raise ValueError(f"unsupported bit timing index {bit_timing}")
        self._identity = identity
        self._send = send
        self._clock = clock
        self._store = store
        self._on_configured = on_configured
        self.state = LssState.WAITING
        self.active_node_id = self.pending_node_id = node_id
        self.active_bit_timing = self.pending_bit_timing = bit_timing
        #: What NMT reset node returns to: the power-on values, then the last stored ones.
        self._persistent = (node_id, bit_timing)
        self._selective = 0  # parts of the selective switch matched so far
        self._identify = 0  # parts of identify remote slave matched so far
        self._fastscan = 0  # the LSSSub the next Fastscan frame must have
        self._mute_until: float | None = None
        #: Frames that were not LSS (DLC), or not allowed in the state they came in.
        self.ignored = 0

    @property
    def configured(self) -> bool:
        return self.active_node_id != UNCONFIGURED

    def muted(self, now: float) -> bool:
        """Whether the node must not transmit (a bit-timing switch in progress)."""
        if self._mute_until is None:
            return False
        if now >= self._mute_until:
            self._mute_until = None
            logger.info("LSS: bit timing switch over, transmitting again")
            return False
        return True

    def reset_communication(self) -> int:
        """NMT reset communication: the pending node-ID becomes active; returns it."""
        if self.pending_node_id != self.active_node_id:
            logger.info("LSS: node-ID 0x%02X -> 0x%02X", self.active_node_id,
                        self.pending_node_id)
        self.active_node_id = self.pending_node_id
        return self.active_node_id

    def reset_node(self) -> None:
        """NMT reset node (before its reset communication): back to the stored values."""
        self.pending_node_id, self.pending_bit_timing = self._persistent
        self.state = LssState.WAITING
        self._selective = self._identify = self._fastscan = 0

    # -- frames --------------------------------------------------------------------------
    def on_request(self, can_id: int, data: bytes, timestamp: float) -> None:
        """A frame on 0x7E5."""
        if len(data) != FRAME_LENGTH:
            self.ignored += 1
            logger.debug("LSS frame with DLC %d ignored", len(data))
            return
        cs = data[0]
        if cs == LssCommand.SWITCH_GLOBAL:
            self._switch_global(data[1])
        elif cs in _SELECTIVE:
            self._switch_selective(_SELECTIVE.index(LssCommand(cs)), _u32(data))
        elif cs in _IDENTIFY:
            self._identify_remote(_IDENTIFY.index(LssCommand(cs)), _u32(data))
        elif cs == LssCommand.IDENTIFY_NON_CONFIGURED:
            if self.active_node_id == UNCONFIGURED == self.pending_node_id:
                self._answer(LssCommand.IDENTIFY_NON_CONFIGURED_SLAVE)
        elif cs == LssCommand.FASTSCAN:
            self._fastscan_step(data)
        elif self.state == LssState.CONFIGURATION:
            self._configuration_service(cs, data)
        else:
            self.ignored += 1
            logger.debug("LSS command 0x%02X ignored in the waiting state", cs)

    def _configuration_service(self, cs: int, data: bytes) -> None:
        if cs == LssCommand.CONFIGURE_NODE_ID:
            ok = valid_node_id(data[1])
            if ok:
                self.pending_node_id = data[1]
                logger.info("LSS: pending node-ID 0x%02X", data[1])
            self._answer(cs, LssError.OK if ok else LssError.NOT_SUPPORTED)
        elif cs == LssCommand.CONFIGURE_BIT_TIMING:
            ok = data[1] == 0 and data[2] in SUPPORTED_BIT_TIMINGS
            if ok:
                self.pending_bit_timing = data[2]
            self._answer(cs, LssError.OK if ok else LssError.NOT_SUPPORTED)
        elif cs == LssCommand.ACTIVATE_BIT_TIMING:
            delay = struct.unpack_from("<H", data, 1)[0] / 1000.0
            self.active_bit_timing = self.pending_bit_timing
            self._mute_until = self._clock() + 2 * delay
            logger.info("LSS: bit timing %d (%d kbit/s) active, silent for %.3f s",
                        self.active_bit_timing, BIT_TIMING_KBITS[self.active_bit_timing],
                        2 * delay)
        elif cs == LssCommand.STORE_CONFIGURATION:
            self._answer(cs, self._store_configuration())
        elif cs in _INQUIRE:
            self._answer(cs, payload=struct.pack("<I", self._identity()[_INQUIRE[LssCommand(cs)]]))
        elif cs == LssCommand.INQUIRE_NODE_ID:
            self._answer(cs, payload=bytes([self.active_node_id]))
        else:
            self.ignored += 1
            logger.debug("Unknown LSS command 0x%02X ignored", cs)

    def _switch_global(self, mode: int) -> None:
        if mode == LssState.CONFIGURATION:
            self._enter_configuration()
        elif mode == LssState.WAITING:
            leaving = self.state == LssState.CONFIGURATION
            self.state = LssState.WAITING
            self._selective = 0
            if leaving and self.active_node_id == UNCONFIGURED != self.pending_node_id:
                logger.info("LSS: unconfigured node got node-ID 0x%02X: reset communication",
                            self.pending_node_id)
                self._on_configured()
        else:
            self.ignored += 1

    def _enter_configuration(self) -> None:
        if self.state != LssState.CONFIGURATION:
            logger.info("LSS: configuration state")
        self.state = LssState.CONFIGURATION
        self._selective = self._fastscan = 0

    def _switch_selective(self, part: int, value: int) -> None:
        if self.state != LssState.WAITING:
            self.ignored += 1
            return
        # Parts must come in order 0x40..0x43; a mismatch or a part out of order starts over
        # (lely-core does the same).
        if part != self._selective or value != self._identity()[part]:
            self._selective = 0
            return
        self._selective += 1
        if self._selective == len(_SELECTIVE):
            self._enter_configuration()
            self._answer(LssCommand.SWITCH_SELECTIVE_RESPONSE)

    def _identify_remote(self, step: int, value: int) -> None:
        if step == 0:
            self._identify = 0
        if step != self._identify:
            self._identify = 0
            return
        vendor, product, revision, serial = self._identity()
        ok = (
            (step == 0 and value == vendor) or (step == 1 and value == product)
            or (step == 2 and revision >= value) or (step == 3 and revision <= value)
            or (step == 4 and serial >= value) or (step == 5 and serial <= value)
        )
        self._identify = step + 1 if ok else 0
        if ok and step == len(_IDENTIFY) - 1:
            self._identify = 0
            self._answer(LssCommand.IDENTIFY_SLAVE)

    def _fastscan_step(self, data: bytes) -> None:
        id_number, bit, sub, following = struct.unpack_from("<IBBB", data, 1)
        if self.state != LssState.WAITING or self.configured \
                or self.pending_node_id != UNCONFIGURED:
            self.ignored += 1  # only unconfigured nodes in the waiting state take part
            return
        if bit == FASTSCAN_RESET:
            self._fastscan = 0
            self._answer(LssCommand.IDENTIFY_SLAVE)
            return
        if bit > 31 or sub > 3 or following > 3:
            self.ignored += 1
            return
        if sub != self._fastscan:
            return
        mask = (0xFFFFFFFF << bit) & 0xFFFFFFFF
        if (self._identity()[sub] ^ id_number) & mask:
            return
        self._answer(LssCommand.IDENTIFY_SLAVE)
        self._fastscan = following
        if bit == 0 and following < sub:  # the whole 128-bit address matched
            self._enter_configuration()

    def _store_configuration(self) -> LssError:
        if self._store is None:
            return LssError.NOT_SUPPORTED
        config = LssConfig(self.pending_node_id, self.pending_bit_timing)
        try:
            self._store.save(config)
        except OSError as exc:
            logger.error("LSS store configuration failed: %s", exc)
            return LssError.STORAGE_ACCESS
        self._persistent = (config.node_id, config.bit_timing)
        return LssError.OK

    def _answer(self, cs: int, error: int | None = None, payload: bytes = b"") -> None:
        body = payload if error is None else bytes([error, 0])
        self._send(cob.LSS_SLAVE, (bytes([cs]) + body).ljust(FRAME_LENGTH, b"\0"))


def _u32(data: bytes) -> int:
    return int(struct.unpack_from("<I", data, 1)[0])
