"""The TAPS CAN message set (``taps.dbc``): encoding through cantools, decoding through the Rust runtime.

Every frame has an 11-bit id, 8 bytes, a 4-bit counter and a CRC-8/AUTOSAR
(poly 0x2F, init 0xFF, xorout 0xFF). The CRC is computed over the encoded
payload with the CRC signal zero and then set through cantools; nothing here
packs bytes by hand. Encoding is strict, so a value outside the DBC's signal
range raises instead of wrapping.

Received frames are decoded by the codec of ``taps-deploy`` (``_core.DeployCodec``), the
receive side the supervisor checks: one implementation of it for the binary and for Python.
The encoder stays cantools, written apart from it, so every sim-car frame cross-checks it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

from taps_gym import _core
from taps_gym.deploy.supervisor import Frame, Mode, Output

__all__ = [
    "DBC_PATH",
    "SENSOR_MESSAGES",
    "SENSOR_SIGNALS",
    "Codec",
    "crc8_autosar",
]

DBC_PATH = Path(__file__).with_name("taps.dbc")

#: The messages the car sends every period, in the order of the RX_VALID bits.
SENSOR_MESSAGES: tuple[str, ...] = (
    "BODY_ATTITUDE",
    "BODY_RATES",
    "BODY_ACCEL",
    "ACT_STATUS_1",
    "ACT_STATUS_2",
    "ACT_STATUS_3",
    "ACT_STATUS_4",
)
HOST_MESSAGES: tuple[str, ...] = ("SUSP_CMD", "HOST_STATUS")

#: Where each of the env's 17 sensor entries (obs_layout["sensors"]) travels: (message, signal).
SENSOR_SIGNALS: tuple[tuple[str, str], ...] = (
    ("BODY_ATTITUDE", "HEAVE"),
    ("BODY_ATTITUDE", "PITCH"),
    ("BODY_ATTITUDE", "ROLL"),
    ("BODY_RATES", "HEAVE_RATE"),
    ("BODY_RATES", "PITCH_RATE"),
    ("BODY_RATES", "ROLL_RATE"),
    ("BODY_ACCEL", "HEAVE_ACCEL"),
    ("BODY_ACCEL", "PITCH_ACCEL"),
    ("BODY_ACCEL", "ROLL_ACCEL"),
    *((f"ACT_STATUS_{i}", f"ACT_POS_{i}") for i in range(1, 5)),
    *((f"ACT_STATUS_{i}", f"ACT_SPEED_{i}") for i in range(1, 5)),
)


def crc8_autosar(data: bytes | bytearray) -> int:
    """CRC-8/AUTOSAR (SAE-J1850 0x2F variant): poly 0x2F, init 0xFF, no reflection, xorout 0xFF.

    The Rust deploy runtime's (``taps_gym._core.deploy_crc8_autosar``, the ``crc`` crate): one
    implementation for the Python tools and the ``taps-deploy`` binary.
    """
    return _core.deploy_crc8_autosar(bytes(data))


@dataclass(frozen=True)
class _Spec:
    name: str
    frame_id: int
    length: int
    crc: str
    counter: str
    message: Any


class Codec:
    """Encodes and decodes the message set; keeps one transmit counter per message."""

    def __init__(self) -> None:
        self.db = cantools.database.load_file(str(DBC_PATH))
        self._by_name: dict[str, _Spec] = {}
        self._by_id: dict[int, _Spec] = {}
        for m in self.db.messages:
            spec = _Spec(m.name, m.frame_id, m.length, f"{m.name}_CRC", f"{m.name}_COUNTER", m)
            self._by_name[m.name] = spec
            self._by_id[m.frame_id] = spec
        self._tx_counter = {name: 0 for name in self._by_name}
        # The receive side is the Rust runtime's codec (it embeds this same DBC file).
        self._rx = _core.DeployCodec()

    # -- metadata ----------------------------------------------------------------------------
    def frame_id(self, name: str) -> int:
        return self._by_name[name].frame_id

    def name_of(self, frame_id: int) -> str | None:
        spec = self._by_id.get(frame_id)
        return None if spec is None else spec.name

    @property
    def ids(self) -> dict[str, int]:
        """Every DBC message's id by name."""
        return {n: s.frame_id for n, s in self._by_name.items()}

    def lengths(self) -> dict[int, int]:
        return {s.frame_id: s.length for s in self._by_name.values()}

    def signal_ranges(self, name: str) -> dict[str, tuple[float, float]]:
        """[min, max] of every data signal of a message (not CRC or counter)."""
        spec = self._by_name[name]
        return {
            s.name: (float(s.minimum), float(s.maximum))
            for s in spec.message.signals
            if s.name not in (spec.crc, spec.counter)
        }

    def signal_scale(self, name: str, signal: str) -> float:
        return float(self._by_name[name].message.get_signal_by_name(signal).scale)

    # -- encode ------------------------------------------------------------------------------
    def payload(
        self, name: str, signals: Mapping[str, float], counter: int | None = None, *, strict: bool = True
    ) -> bytes:
        """The 8 data bytes of ``name``: encoded with the CRC zero, CRC computed, then encoded again."""
        spec = self._by_name[name]
        if counter is None:
            counter = self._tx_counter[name]
            self._tx_counter[name] = (counter + 1) % 16
        values = dict(signals)
        values[spec.counter] = int(counter) % 16
        values[spec.crc] = 0
        data = spec.message.encode(values, strict=strict)
        values[spec.crc] = crc8_autosar(data)
        return bytes(spec.message.encode(values, strict=strict))

    def encode(
        self, name: str, signals: Mapping[str, float], counter: int | None = None, *, strict: bool = True
    ) -> can.Message:
        """A ready-to-send frame of ``name`` (strict ranges; the next counter unless given)."""
        spec = self._by_name[name]
        return can.Message(
            arbitration_id=spec.frame_id,
            data=self.payload(name, signals, counter, strict=strict),
            is_extended_id=False,
        )

    def command_frames(self, out: Output, exec_time: float = 0.0, late_ticks: int = 0) -> list[can.Message]:
        """SUSP_CMD and HOST_STATUS for a supervised output."""
        v = np.asarray(out.speeds, dtype=np.float64)
        cmd = {"MODE": int(out.mode), **{f"V_CMD_{i + 1}": float(v[i]) for i in range(4)}}
        status = {
            "STATE": int(out.state),
            "FAULT_CODE": int(out.fault),
            "RX_VALID": int(out.rx_valid_mask) & 0xFF,
            "EXEC_TIME": float(min(max(exec_time, 0.0), 0.65535)),
            "LATE_TICKS": int(min(late_ticks, 255)),
        }
        return [self.encode("SUSP_CMD", cmd), self.encode("HOST_STATUS", status)]

    def safe_frame(self) -> can.Message:
        """A SUSP_CMD with MODE SAFE and zero speeds."""
        return self.encode("SUSP_CMD", {"MODE": int(Mode.SAFE), **{f"V_CMD_{i}": 0.0 for i in range(1, 5)}})

    def sensor_frames(
        self,
        sensors: np.ndarray,
        *,
        quality: int = 15,
        faults: Sequence[int] = (0, 0, 0, 0),
        clip: bool = True,
    ) -> list[can.Message]:
        """The 7 sensor frames of one period from the env's 17-entry sensor vector.

        With ``clip`` (a real sensor saturates) values are clamped into the DBC ranges first.
        """
        by_msg: dict[str, dict[str, float]] = {n: {} for n in SENSOR_MESSAGES}
        for (msg, sig), value in zip(SENSOR_SIGNALS, np.asarray(sensors, dtype=np.float64), strict=True):
            if clip:
                lo, hi = self._range(msg, sig)
                value = min(max(float(value), lo), hi)
            by_msg[msg][sig] = float(value)
        by_msg["BODY_ATTITUDE"]["QUALITY"] = int(quality)
        for i in range(4):
            by_msg[f"ACT_STATUS_{i + 1}"][f"ACT_FAULTS_{i + 1}"] = int(faults[i])
        return [self.encode(name, by_msg[name]) for name in SENSOR_MESSAGES]

    def _range(self, name: str, signal: str) -> tuple[float, float]:
        s = self._by_name[name].message.get_signal_by_name(signal)
        return float(s.minimum), float(s.maximum)

    # -- decode ------------------------------------------------------------------------------
    def decode(self, msg: can.Message, t: float) -> Frame | None:
        """The supervisor's view of a received frame (``None``: an id outside the DBC).

        Decoded by the Rust codec of the deploy runtime (length, counter and CRC checks in one
        implementation for the binary and for Python); the frame carries the raw integers too.
        """
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        d = self._rx.decode(int(msg.arbitration_id), bytes(msg.data))
        if d is None:
            return None
        name, raw, signals, counter, crc_ok, length_ok = d
        if not length_ok:
            return Frame(name, t, {}, None, False, False)
        return Frame(name, t, signals, counter, crc_ok, True, raw)

    def sensors_from(self, values: Mapping[str, Mapping[str, float]]) -> np.ndarray:
        """The 17-entry sensor vector from the latest signal values of each sensor message."""
        return np.array([values[m][s] for m, s in SENSOR_SIGNALS], dtype=np.float64)

    def sent_speeds(self, frame: can.Message) -> np.ndarray:
        """The speeds a SUSP_CMD frame carries after quantization (what the car will apply)."""
        spec = self._by_name["SUSP_CMD"]
        raw = spec.message.decode(bytes(frame.data), decode_choices=False, scaling=True)
        return np.array([float(raw[f"V_CMD_{i}"]) for i in range(1, 5)])


def sensor_resolution(codec: Codec) -> np.ndarray:
    """The quantization step of each of the 17 sensor entries in the DBC."""
    return np.array([codec.signal_scale(m, s) for m, s in SENSOR_SIGNALS])
