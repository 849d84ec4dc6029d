"""The Rust deploy codec and supervisor through ``taps_gym._core``: the codec cross-checked against
the cantools encoder frame by frame, and the edge-value defect the supervisor's raw-unit ranges fix."""

from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from taps_gym import _core
from taps_gym.deploy.codec import SENSOR_MESSAGES, Codec, crc8_autosar
from taps_gym.deploy.supervisor import Fault, Mode, State, Supervisor, SupervisorConfig
from taps_gym.errors import ConfigError

PY = Codec()
RS = _core.DeployCodec()


def _bitwise_crc(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@given(st.binary(min_size=0, max_size=16))
def test_crc_against_an_independent_bitwise_crc(data: bytes):
    assert _core.deploy_crc8_autosar(data) == crc8_autosar(data) == _bitwise_crc(data)
    assert crc8_autosar(b"123456789") == 0xDF  # the catalogue check value


def _random_values(rng: np.random.Generator, name: str) -> dict[str, float]:
    spec = PY._by_name[name]
    out = {}
    for s in spec.message.signals:
        if s.name in (spec.crc, spec.counter):
            continue
        lo, hi = float(s.minimum), float(s.maximum)
        out[s.name] = (
            float(rng.uniform(lo, hi)) if s.scale != 1 else float(rng.integers(int(lo), int(hi) + 1))
        )
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 15))
def test_rust_and_python_codecs_agree_bit_for_bit(seed: int, counter: int):
    rng = np.random.default_rng(seed)
    for name, frame_id in RS.messages():
        values = _random_values(rng, name)
        data = RS.encode(name, values, counter)
        assert data == PY.payload(name, values, counter)
        got = RS.decode(frame_id, data)
        assert got is not None
        rname, raw, phys, c, crc_ok, length_ok = got
        assert set(raw) == set(phys)
        assert (rname, c, crc_ok, length_ok) == (name, counter, True, True)
        frame = PY.decode(PY.encode(name, values, counter), 0.0)
        for k, v in frame.signals.items():
            assert phys[k] == pytest.approx(v, abs=1e-12)


def test_strict_encoding_and_unknown_names():
    with pytest.raises(ConfigError):
        RS.encode("BODY_ATTITUDE", {"HEAVE": 0.31, "QUALITY": 15}, 0)
    with pytest.raises(Exception, match="unknown"):
        RS.encode("NOPE", {}, 0)
    assert RS.decode(0x7FF, b"\0" * 8) is None
    assert RS.decode(0x110, b"\0" * 3)[5] is False
    assert RS.raw_range("BODY_ATTITUDE", "HEAVE") == (-30000, 30000)


def _edge_frames(k: int) -> list:
    edge = 0.3 if k % 2 == 0 else -0.3
    s = np.full(17, 1e-3 * (k % 7 + 1))
    s[0] = edge
    s[9:13] = edge
    return PY.sensor_frames(s, clip=True)


def test_the_supervisor_accepts_the_dbc_edges_from_bytes_and_from_decoded_frames():
    """HEAVE and ACT_POS at exactly ±0.3 m (the sensor's own saturation clip), fed as bytes to the
    binding and as decoded frames to the Python face of the same supervisor."""
    rust = _core.DeploySupervisor(0.01, 0.3, 20.0)
    t = [0.0]
    python = Supervisor(SupervisorConfig(), lambda: t[0])
    for k in range(20):
        for msg in _edge_frames(k):
            rust.on_frame(msg.arbitration_id, bytes(msg.data), t[0])
            python.on_frame(PY.decode(msg, t[0]))
        out = rust.step([0.0] * 4, t[0], t[0])
        python.step(np.zeros(4), t[0])
        t[0] += 0.01
    assert State(rust.state) == State.STANDBY and Fault(out[3]) == Fault.NONE
    assert python.state == State.STANDBY and not any(e.fault == Fault.RANGE for e in python.events)


def test_rust_supervisor_arm_fault_reset_and_shutdown_status():
    sup = _core.DeploySupervisor(0.01, 0.3, 20.0, operator_timeout=None)
    t = 0.0
    for k in range(3):
        for msg in PY.sensor_frames(np.full(17, 1e-3 * (k + 1))):
            assert sup.on_frame(msg.arbitration_id, bytes(msg.data), t)
        sup.step([0.0] * 4, t, t)
        t += 0.01
    assert State(sup.state) == State.STANDBY and sup.arm(t)
    mode, speeds, state, fault, limited, mask = sup.step([1.0, -1.0, 0.1, 0.0], t, t)
    assert Fault(fault) == Fault.NONE
    assert (Mode(mode), State(state), mask) == (Mode.ACTIVE, State.ACTIVE, 0x7F)
    assert speeds == pytest.approx((0.2, -0.2, 0.1, 0.0)) and limited
    out = sup.step(None, t, t)
    assert (State(out[2]), Fault(out[3]), list(out[1])) == (State.FAULT, Fault.CONTROLLER_ERROR, [0.0] * 4)
    frames = sup.command_frames(sup.shutdown(t, "end", True), 0.0, 0)
    status = PY.decode(_msg(*frames[1]), 0.0)
    assert status.crc_ok and status.signals["STATE"] == State.FAULT and status.signals["FAULT_CODE"] == 9
    assert [e[1] for e in sup.events()].count("transition") >= 3
    sup.reset(t)
    assert State(sup.state) == State.INIT
    with pytest.raises(ConfigError, match="period"):
        _core.DeploySupervisor(0.0)


def _msg(frame_id: int, data: bytes):
    import can

    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def test_sensor_messages_are_in_the_rust_dbc():
    names = {n for n, _ in RS.messages()}
    assert set(SENSOR_MESSAGES) <= names and {"SUSP_CMD", "HOST_STATUS", "OPERATOR_CMD"} <= names


def test_a_hand_built_frame_one_raw_step_beyond_the_edge_is_refused():
    t = [0.0]
    sup = Supervisor(SupervisorConfig(), lambda: t[0])
    frame = PY.decode(_edge_frames(0)[0], 0.0)
    beyond = type(frame)(frame.name, 0.0, {**frame.signals, "HEAVE": 0.30001}, (frame.counter + 1) % 16)
    assert sup.on_frame(frame) is True
    assert sup.on_frame(beyond) is False
    assert any(e.fault == Fault.RANGE for e in sup.events)


@pytest.mark.parametrize("field", ["rate", "max_wait", "fault_exit", "arm_delay"])
@pytest.mark.parametrize("value", [0.0, float("nan"), float("inf"), -1.0])
def test_python_loop_config_refuses_non_finite_and_out_of_range(field: str, value: float):
    from taps_gym.deploy.loop import DeployConfig

    if value == 0.0 and field != "rate":
        DeployConfig(**{field: value})  # 0 is allowed for the delays
        return
    with pytest.raises(ConfigError, match=field):
        DeployConfig(**{field: value})


@pytest.mark.parametrize("rate", [1e-3, 30.0, 39.9])
def test_python_loop_names_a_rate_too_slow_for_the_actuator_model(rate: float):
    """1/rate must resolve the actuator LPF (omega_c = 40 rad/s): the error names `rate`, not the model's `dt`."""
    from taps_gym.deploy.loop import DeployConfig, DeployLoop

    with can.Bus(interface="virtual", channel="too-slow") as bus:
        with pytest.raises(ConfigError, match=r"invalid value for `rate`: .*1/omega_c") as caught:
            DeployLoop(DeployConfig(rate=rate, interface="virtual"), bus=bus)
        assert "`dt`" not in str(caught.value)
        assert DeployLoop(DeployConfig(rate=40.0, interface="virtual"), bus=bus).host.dt == 1 / 40.0
