"""The deploy message set (taps.dbc): E2E protection, strict ranges, encode/decode through cantools."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pytest
from taps_gym.deploy.codec import (
    DBC_PATH,
    SENSOR_MESSAGES,
    SENSOR_SIGNALS,
    Codec,
    crc8_autosar,
    sensor_resolution,
)
from taps_gym.deploy.supervisor import Fault, Mode, Output, State

# AUTOSAR SWS CRC Library, CRC8H2F (0x2F) check values.
AUTOSAR_VECTORS = [
    (b"123456789", 0xDF),
    (bytes([0x00, 0x00, 0x00, 0x00]), 0x12),
    (bytes([0xF2, 0x01, 0x83]), 0xC2),
    (bytes([0x0F, 0xAA, 0x00, 0x55]), 0xC6),
    (bytes([0x00, 0xFF, 0x55, 0x11]), 0x77),
    (bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF]), 0x11),
    (bytes([0x92, 0x6B, 0x55]), 0x33),
    (bytes([0xFF, 0xFF, 0xFF, 0xFF]), 0x6C),
]


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.mark.parametrize(("data", "crc"), AUTOSAR_VECTORS)
def test_crc8_autosar_vectors(data, crc):
    assert crc8_autosar(data) == crc


def test_dbc_message_set():
    db = cantools.database.load_file(str(DBC_PATH))
    names = {m.name for m in db.messages}
    want = {"SUSP_CMD", "HOST_STATUS", "OPERATOR_CMD", *SENSOR_MESSAGES}
    assert names == want
    ids = [m.frame_id for m in db.messages]
    assert len(set(ids)) == len(ids)
    for m in db.messages:
        assert not m.is_extended_frame and m.frame_id < 0x800, m.name
        assert m.length == 8, m.name
        crc, counter = m.get_signal_by_name(f"{m.name}_CRC"), m.get_signal_by_name(f"{m.name}_COUNTER")
        assert (crc.length, counter.length) == (8, 4)
        assert sum(s.length for s in m.signals) <= 64
        for s in m.signals:  # every signal has a range that strict encoding enforces
            assert s.minimum is not None and s.maximum is not None and s.minimum < s.maximum, s.name
    susp = db.get_message_by_name("SUSP_CMD")
    assert {s.name for s in susp.signals} >= {"MODE", "V_CMD_1", "V_CMD_2", "V_CMD_3", "V_CMD_4"}
    for msg, sig in SENSOR_SIGNALS:
        db.get_message_by_name(msg).get_signal_by_name(sig)


def test_every_message_round_trips_with_a_valid_crc_and_counter(codec):
    db = codec.db
    for m in db.messages:
        values = {}
        for s in m.signals:
            if s.name.endswith(("_CRC", "_COUNTER")):
                continue
            raw = round((s.minimum + 0.3 * (s.maximum - s.minimum)) / s.scale)
            values[s.name] = raw * s.scale
        for k in range(20):
            msg = codec.encode(m.name, values)
            frame = codec.decode(msg, 0.0)
            assert frame is not None and frame.crc_ok and frame.length_ok and frame.name == m.name
            assert frame.counter == k % 16
            # The CRC is that of the payload with the CRC byte zero.
            data = bytearray(msg.data)
            crc = data[0]
            data[0] = 0
            assert crc8_autosar(data) == crc
            for key, v in values.items():
                assert frame.signals[key] == pytest.approx(v, abs=m.get_signal_by_name(key).scale)


def test_corruption_and_wrong_length_are_detected(codec):
    msg = codec.encode("BODY_RATES", {"HEAVE_RATE": 0.1, "PITCH_RATE": -0.2, "ROLL_RATE": 0.3})
    for i in range(8):  # every single-bit error
        for bit in range(8):
            bad = bytearray(msg.data)
            bad[i] ^= 1 << bit
            f = codec.decode(
                can.Message(arbitration_id=msg.arbitration_id, data=bad, is_extended_id=False), 0.0
            )
            assert f is not None and not f.crc_ok, (i, bit)
    short = codec.decode(
        can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:7], is_extended_id=False), 0.0
    )
    assert short is not None and not short.length_ok and not short.crc_ok
    assert codec.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), 0.0) is None
    assert codec.decode(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True), 0.0) is None


@pytest.mark.parametrize(
    ("name", "signal", "value"),
    [
        ("SUSP_CMD", "V_CMD_1", 0.51),
        ("SUSP_CMD", "V_CMD_4", -0.6),
        ("SUSP_CMD", "MODE", 2),
        ("BODY_ATTITUDE", "ROLL", 0.61),
        ("BODY_ATTITUDE", "HEAVE", -0.31),
        ("ACT_STATUS_3", "ACT_POS_3", 0.3001),
        ("HOST_STATUS", "STATE", 5),
    ],
)
def test_strict_encoding_enforces_signal_ranges(codec, name, signal, value):
    m = codec.db.get_message_by_name(name)
    values = {s.name: max(s.minimum, 0) for s in m.signals if not s.name.endswith(("_CRC", "_COUNTER"))}
    values[signal] = value
    with pytest.raises(cantools.database.EncodeError):
        codec.encode(name, values)


def test_non_strict_encoding_carries_an_out_of_range_value(codec):
    """How sim-car injects a range fault: the raw value fits, the DBC range does not."""
    msg = codec.encode(
        "BODY_ATTITUDE", {"QUALITY": 15, "ROLL": 0.7, "PITCH": 0.0, "HEAVE": 0.0}, strict=False
    )
    frame = codec.decode(msg, 0.0)
    assert frame is not None and frame.crc_ok and frame.signals["ROLL"] == pytest.approx(0.7)


def test_sensor_frames_carry_the_env_sensor_vector(codec):
    rng = np.random.default_rng(3)
    res = sensor_resolution(codec)
    for _ in range(20):
        y = rng.normal(0, 1, 17) * np.array(
            [0.02, 0.05, 0.05, 0.2, 0.5, 0.5, 3, 10, 10] + [0.05] * 4 + [0.2] * 4
        )
        frames = codec.sensor_frames(y)
        assert [codec.name_of(f.arbitration_id) for f in frames] == list(SENSOR_MESSAGES)
        latest = {}
        for f in frames:
            fr = codec.decode(f, 0.0)
            assert fr is not None and fr.crc_ok
            latest[fr.name] = fr.signals
        assert np.all(np.abs(codec.sensors_from(latest) - y) <= 0.5 * res + 1e-12)
    # Saturation into the DBC range.
    big = np.full(17, 1e3)
    latest = {codec.decode(f, 0.0).name: codec.decode(f, 0.0).signals for f in codec.sensor_frames(big)}
    assert codec.sensors_from(latest)[0] == pytest.approx(0.3)


def test_command_frames_and_quantized_speeds(codec):
    out = Output(Mode.ACTIVE, np.array([0.1234, -0.3, 0.0, 0.29999]), State.ACTIVE, Fault.NONE, False, 0x7F)
    cmd, status = codec.command_frames(out, exec_time=0.0012, late_ticks=300)
    assert (
        codec.name_of(cmd.arbitration_id) == "SUSP_CMD"
        and codec.name_of(status.arbitration_id) == "HOST_STATUS"
    )
    v = codec.sent_speeds(cmd)
    np.testing.assert_allclose(v, out.speeds, atol=0.000125 + 1e-12)
    s = codec.decode(status, 0.0)
    assert s is not None
    assert (
        s.signals["STATE"] == State.ACTIVE
        and s.signals["RX_VALID"] == 0x7F
        and s.signals["LATE_TICKS"] == 255
    )
    safe = codec.decode(codec.safe_frame(), 0.0)
    assert (
        safe is not None
        and safe.signals["MODE"] == 0
        and not any(safe.signals[f"V_CMD_{i}"] for i in range(1, 5))
    )
    assert set(codec.ids) >= {"SUSP_CMD", "HOST_STATUS"} and codec.frame_id("SUSP_CMD") == 0x100
