"""The deploy path's safety supervisor (docs/design.md §9), on a fake clock.

``test_supervisor_line_coverage_is_100_percent`` re-runs this file under ``coverage``
in a subprocess and asserts 100 % line coverage of ``taps_gym/deploy/supervisor.py``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from taps_gym.deploy.codec import SENSOR_MESSAGES, Codec
from taps_gym.deploy.supervisor import (
    Event,
    Fault,
    Frame,
    Mode,
    Output,
    State,
    Supervisor,
    SupervisorConfig,
    check_outputs,
)
from taps_gym.errors import ConfigError

DT = 0.01
V_MAX = 0.3
A_MAX = 20.0
STEP = A_MAX * DT
EXAMPLES = int(os.environ.get("TAPS_HYPOTHESIS_EXAMPLES", "150"))
CODEC = Codec()


class FakeClock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float = DT) -> None:
        self.t += dt


def make(**kw) -> tuple[Supervisor, FakeClock, list[Event]]:
    clock = FakeClock()
    events: list[Event] = []
    cfg = SupervisorConfig(period=DT, v_max=V_MAX, a_max=A_MAX, **kw)
    return Supervisor(cfg, clock, events.append), clock, events


class Car:
    """Good sensor frames with running counters and dithered values."""

    def __init__(self, sup: Supervisor, clock: FakeClock):
        self.sup, self.clock = sup, clock
        self.counter = dict.fromkeys(SENSOR_MESSAGES, 0)
        self.k = 0

    def signals(self, name: str) -> dict[str, float]:
        d = 1e-4 * ((self.k * 7919) % 13 - 6)  # varies every frame: never frozen
        if name == "BODY_ATTITUDE":
            return {"QUALITY": 15.0, "ROLL": d, "PITCH": -d, "HEAVE": d / 10}
        if name == "BODY_RATES":
            return {"HEAVE_RATE": d, "PITCH_RATE": d, "ROLL_RATE": -d}
        if name == "BODY_ACCEL":
            a = 100 * d  # the accelerations' DBC step is 1e-2: a visible change in raw units
            return {"HEAVE_ACCEL": a, "PITCH_ACCEL": a, "ROLL_ACCEL": -a}
        i = name[-1]
        return {f"ACT_FAULTS_{i}": 0.0, f"ACT_POS_{i}": d, f"ACT_SPEED_{i}": d}

    def frame(self, name: str, **kw) -> Frame:
        c = kw.pop("counter", self.counter[name])
        self.counter[name] = (c + 1) % 16
        signals = {**self.signals(name), **kw.pop("signals", {})}
        return Frame(name, self.clock(), signals, c, **kw)

    def send_all(self, skip: tuple[str, ...] = ()) -> None:
        for name in SENSOR_MESSAGES:
            if name not in skip:
                assert self.sup.on_frame(self.frame(name)) in (True, False)
        self.k += 1

    def tick(self, command=None, skip: tuple[str, ...] = (), late: float = 0.0) -> Output:
        self.send_all(skip)
        t_in = self.clock()
        self.clock.advance(late)
        out = self.sup.step(np.zeros(4) if command is None else command, t_in)
        self.clock.advance(DT - late)
        return out


def to_active(sup: Supervisor, car: Car) -> None:
    car.tick()
    assert sup.state == State.STANDBY
    assert sup.arm()
    assert sup.state == State.ACTIVE


def test_default_state_sends_only_safe_frames_until_armed():
    sup, clock, _ = make()
    car = Car(sup, clock)
    assert sup.state == State.INIT
    outs = [car.tick(np.full(4, 0.25)) for _ in range(30)]
    assert all(o.mode == Mode.SAFE and not o.speeds.any() for o in outs)
    assert outs[0].state == State.STANDBY and outs[-1].state == State.STANDBY
    assert sup.arm()
    active = [car.tick(np.full(4, 0.25)) for _ in range(5)]
    assert all(o.mode == Mode.ACTIVE for o in active)
    # Rate-limited from zero: 0.2, then clamped to v_max.
    np.testing.assert_allclose(active[0].speeds, STEP)
    np.testing.assert_allclose(active[-1].speeds, 0.25)
    assert check_outputs(outs + active, V_MAX, STEP) == []


def test_only_dbc_ids_and_lengths_are_sent():
    sup, clock, _ = make()
    car = Car(sup, clock)
    outs = [car.tick(np.full(4, 0.1 * ((-1) ** k))) for k in range(5)]
    sup.arm()
    outs += [car.tick(np.array([0.5, -0.5, 0.3, 0.0])) for _ in range(10)]
    outs += [car.tick(np.array([np.nan] * 4))]
    outs.append(sup.interrupt("test"))
    lengths = CODEC.lengths()
    allowed = {CODEC.frame_id("SUSP_CMD"), CODEC.frame_id("HOST_STATUS")}
    for out in outs:
        for msg in [*CODEC.command_frames(out), CODEC.safe_frame()]:
            assert msg.arbitration_id in allowed and not msg.is_extended_id
            assert len(msg.data) == lengths[msg.arbitration_id] == 8
            frame = CODEC.decode(msg, 0.0)
            assert frame is not None and frame.crc_ok


def test_arm_refused_outside_standby_and_with_invalid_inputs():
    sup, clock, events = make()
    car = Car(sup, clock)
    assert not sup.arm()  # INIT
    car.tick()
    sup.disarm()  # not ACTIVE: nothing happens
    assert sup.state == State.STANDBY
    clock.advance(0.2)  # inputs stale but the timeout check has not run yet
    assert not sup.arm()
    assert any("arm refused" in e.reason for e in events)


def test_disarm_returns_to_standby_and_safe_frames():
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    assert car.tick(np.full(4, 0.1)).mode == Mode.ACTIVE
    sup.disarm()
    out = car.tick(np.full(4, 0.1))
    assert sup.state == State.STANDBY and out.mode == Mode.SAFE and not out.speeds.any()


@pytest.mark.parametrize(
    ("command", "fault"),
    [
        (np.array([0.1, np.nan, 0.0, 0.0]), Fault.OUTPUT_NONFINITE),
        (np.array([0.1, np.inf, 0.0, 0.0]), Fault.OUTPUT_NONFINITE),
        (np.array([-np.inf, 0.0, 0.0, 0.0]), Fault.OUTPUT_NONFINITE),
        (np.zeros(3), Fault.OUTPUT_SHAPE),
        (np.zeros((1, 4)), Fault.OUTPUT_SHAPE),
        ([[0.1, 0.2], [0.3]], Fault.OUTPUT_SHAPE),
        (object(), Fault.OUTPUT_SHAPE),
        (None, Fault.CONTROLLER_ERROR),
    ],
    ids=["nan", "inf", "-inf", "short", "2d", "ragged", "object", "none"],
)
@pytest.mark.parametrize("start", [State.STANDBY, State.ACTIVE])
def test_bad_controller_output_faults_and_sends_zero(command, fault, start):
    sup, clock, _ = make()
    car = Car(sup, clock)
    car.tick()
    if start == State.ACTIVE:
        sup.arm()
        car.tick(np.full(4, 0.2))
    car.send_all()
    out = sup.step(command, clock())
    assert out.state == State.FAULT and out.fault == fault and out.mode == Mode.SAFE
    assert not out.speeds.any()
    # Latched: a good output afterwards still sends zero.
    assert not car.tick(np.full(4, 0.1)).speeds.any()
    assert sup.state == State.FAULT


def test_late_output_faults():
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    assert car.tick(np.full(4, 0.1), late=0.9 * DT).state == State.ACTIVE
    out = car.tick(np.full(4, 0.1), late=1.5 * DT)
    assert out.state == State.FAULT and out.fault == Fault.OUTPUT_LATE and not out.speeds.any()


def test_output_without_inputs_time_is_not_late():
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    car.send_all()
    assert sup.step(np.zeros(4)).state == State.ACTIVE


@pytest.mark.parametrize("kind", ["crc", "counter-repeat", "counter-jump", "length"])
def test_bad_frames_are_rejected_then_invalidate_then_recover(kind):
    sup, clock, events = make(bad_frames_limit=3, recover_frames=4)
    car = Car(sup, clock)
    name = "BODY_RATES"

    def bad() -> Frame:
        if kind == "crc":  # a corrupted frame: its counter does not advance the sequence
            return Frame(name, clock(), car.signals(name), car.counter[name], crc_ok=False)
        if kind == "length":
            return Frame(name, clock(), {}, None, False, False)
        last = (car.counter[name] - 1) % 16
        return car.frame(name, counter=last if kind == "counter-repeat" else (last + 5) % 16)

    # INIT (ACT_STATUS_1 not yet heard): bad frames are rejected; after 3 the input is invalid.
    assert sup.on_frame(car.frame(name))  # the first frame sets the counter reference
    for _ in range(3):
        car.send_all(skip=(name, "ACT_STATUS_1"))
        assert sup.on_frame(bad()) is False
        sup.step(np.zeros(4), clock())
        clock.advance()
    assert sup.state == State.INIT
    assert not sup.input_stats()[name]["valid"]
    assert any("bad frames" in e.reason for e in events)
    for _ in range(4):
        car.tick()
    assert sup.state == State.STANDBY, [e.message() for e in events]
    assert any("recovered" in e.reason for e in events)
    # ACTIVE: fewer than 3 bad frames are tolerated, and good frames reset the count.
    sup.arm()
    for _ in range(3):
        for _ in range(2):
            assert sup.on_frame(bad()) is False
        for _ in range(4):
            assert car.tick(np.zeros(4)).state == State.ACTIVE
    # Three in a row: FAULT.
    for _ in range(3):
        sup.on_frame(bad())
    assert sup.state == State.FAULT and sup.fault == Fault.BAD_FRAMES


def test_counter_resynchronises_after_a_jump():
    sup, clock, _ = make(max_counter_delta=2)
    car = Car(sup, clock)
    car.tick()
    name = "BODY_ACCEL"
    nxt = car.counter[name]
    assert sup.on_frame(car.frame(name, counter=(nxt + 1) % 16))  # one lost frame: fine
    assert not sup.on_frame(car.frame(name, counter=(nxt + 9) % 16))  # a jump: rejected
    assert sup.on_frame(car.frame(name))  # the next in sequence after the jump: accepted


def test_sensor_silence_faults_within_the_timeout():
    sup, clock, events = make(timeout_periods=5)
    car = Car(sup, clock)
    to_active(sup, car)
    ticks = 0
    while sup.state == State.ACTIVE:
        car.tick(np.zeros(4), skip=("ACT_STATUS_3",))
        ticks += 1
        assert ticks <= 6
    assert sup.fault == Fault.TIMEOUT and ticks >= 5
    assert "ACT_STATUS_3" in events[-1].reason


def test_slow_rate_faults():
    sup, clock, _ = make(timeout_periods=5)
    car = Car(sup, clock)
    to_active(sup, car)
    # Every 7th period: a 70 ms gap against a 50 ms timeout. (A 50 ms gap is within it.)
    for k in range(40):
        out = car.tick(np.zeros(4), skip=() if k % 7 == 0 else ("BODY_ATTITUDE",))
        if out.state == State.FAULT:
            break
    assert sup.fault == Fault.TIMEOUT and k == 6


def test_silence_in_init_only_delays_standby():
    sup, clock, events = make(timeout_periods=5)
    car = Car(sup, clock)
    car.send_all()
    clock.advance(0.1)
    sup.step(np.zeros(4), clock())
    assert sup.state == State.INIT
    assert any(e.kind == "input" and e.fault == Fault.TIMEOUT for e in events)
    car.tick()
    assert sup.state == State.STANDBY


def test_an_input_that_comes_and_goes_in_init_keeps_a_bounded_history():
    """One input flaps while another never came: INIT for ever, an event a loss. The history
    stops at 4096 (one note says so) and counts the rest; a fault afterwards is still kept."""
    sup, clock, events = make(timeout_periods=5)
    car = Car(sup, clock)
    never, flapping = SENSOR_MESSAGES[0], SENSOR_MESSAGES[-1]
    cycles = 0
    while sup.events_dropped == 0 and cycles < 10_000:
        for _ in range(8):
            car.tick(skip=(never,))
        for _ in range(8):
            car.tick(skip=(never, flapping))
        cycles += 1
    assert sup.state == State.INIT and sup.events_dropped > 0, (cycles, len(sup.events))
    assert len(sup.events) == len(events) == 4097
    assert "history full" in sup.events[-1].reason
    car.tick()
    to_active(sup, car)
    assert len(sup.events) == 4097 and sup.events_dropped > 1  # STANDBY and ACTIVE not kept
    for _ in range(10):
        car.tick(skip=(flapping,))
    assert sup.state == State.FAULT
    assert (sup.events[-1].new, sup.events[-1].fault) == (State.FAULT, Fault.TIMEOUT)


def test_frozen_value_faults():
    sup, clock, _ = make(frozen_frames=5)
    car = Car(sup, clock)
    to_active(sup, car)
    stuck = {"ROLL": 0.01, "PITCH": 0.02, "HEAVE": 0.001, "QUALITY": 15.0}
    frames = 0
    while sup.state == State.ACTIVE and frames < 10:
        car.send_all(skip=("BODY_ATTITUDE",))
        sup.on_frame(car.frame("BODY_ATTITUDE", signals=stuck))
        frames += 1
        sup.step(np.zeros(4), clock())
        clock.advance()
    assert sup.fault == Fault.FROZEN and frames == 5


@pytest.mark.parametrize(
    ("name", "signals", "fault"),
    [
        ("BODY_ATTITUDE", {"ROLL": 0.7}, Fault.RANGE),
        ("BODY_ATTITUDE", {"QUALITY": 0.0}, Fault.RANGE),
        ("BODY_ACCEL", {"PITCH_ACCEL": math.nan}, Fault.RANGE),
        ("ACT_STATUS_2", {"ACT_POS_2": -0.31}, Fault.RANGE),
        ("ACT_STATUS_4", {"ACT_FAULTS_4": 2.0}, Fault.ACTUATOR),
    ],
)
def test_out_of_range_or_fault_bits_fault_at_once(name, signals, fault):
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    assert sup.on_frame(car.frame(name, signals=signals)) is False
    assert sup.state == State.FAULT and sup.fault == fault


def test_range_violation_in_init_clears_with_a_good_frame():
    sup, clock, _ = make()
    car = Car(sup, clock)
    assert not sup.on_frame(car.frame("BODY_RATES", signals={"ROLL_RATE": 99.0}))
    assert not sup.on_frame(car.frame("BODY_RATES", signals={"ROLL_RATE": 99.0}))  # still one event
    car.tick()
    assert sup.state == State.STANDBY


@pytest.mark.parametrize("start", [State.INIT, State.STANDBY, State.ACTIVE, State.ESTOP])
def test_foreign_sender_on_our_id_faults(start):
    sup, clock, _ = make()
    car = Car(sup, clock)
    if start != State.INIT:
        car.tick()
    if start == State.ACTIVE:
        sup.arm()
    if start == State.ESTOP:
        sup.estop()
    foreign = CODEC.decode(CODEC.safe_frame(), clock())
    assert foreign is not None and foreign.name == "SUSP_CMD"
    assert sup.on_frame(foreign) is False
    want = State.ESTOP if start == State.ESTOP else State.FAULT
    assert sup.state == want and sup.foreign_frames == 1
    if start != State.ESTOP:
        assert sup.fault == Fault.FOREIGN_SENDER
    assert not car.tick(np.full(4, 0.1)).speeds.any()


def test_estop_latches_until_operator_reset():
    sup, clock, events = make()
    car = Car(sup, clock)
    to_active(sup, car)
    car.tick(np.full(4, 0.1))
    sup.estop()
    sup.estop()  # idempotent
    for _ in range(5):
        out = car.tick(np.full(4, 0.1))
        assert out.state == State.ESTOP and out.mode == Mode.SAFE and not out.speeds.any()
    assert not sup.arm()
    sup.disarm()
    assert sup.state == State.ESTOP and sup.fault == Fault.OPERATOR_ESTOP
    sup.reset()
    assert sup.state == State.INIT and sup.fault == Fault.NONE
    car.tick()
    assert sup.state == State.STANDBY and sup.arm()
    assert [e.new for e in events if e.kind == "transition"] == [
        State.STANDBY, State.ACTIVE, State.ESTOP, State.INIT, State.STANDBY, State.ACTIVE,
    ]  # fmt: skip


def test_fault_latches_until_reset_and_reset_elsewhere_is_a_no_op():
    sup, clock, _ = make()
    car = Car(sup, clock)
    sup.reset()  # INIT: nothing
    assert sup.state == State.INIT
    to_active(sup, car)
    sup.reset()  # ACTIVE: nothing
    assert sup.state == State.ACTIVE
    car.tick(np.array([np.nan] * 4))
    assert sup.state == State.FAULT
    for _ in range(3):
        car.tick()
    assert sup.state == State.FAULT and not sup.arm()
    sup.reset()
    car.tick()
    assert sup.state == State.STANDBY


def test_one_note_per_fault_kind_while_latched():
    sup, clock, events = make()
    car = Car(sup, clock)
    to_active(sup, car)
    foreign = CODEC.decode(CODEC.safe_frame(), clock())
    for _ in range(5):
        sup.on_frame(foreign)
    notes = [e for e in events if e.kind == "note"]
    assert len(notes) == 1 and "while latched" in notes[0].reason
    sup.estop()
    sup.on_frame(foreign)
    assert len([e for e in events if e.kind == "note"]) == 1


_OPERATOR_COUNTER = itertools.count()


def _operator(sup: Supervisor, clock: FakeClock, request: int, estop: int = 0, crc_ok: bool = True) -> bool:
    """One OPERATOR_CMD frame (running counter: a repeated one is rejected like any bad frame)."""
    counter = next(_OPERATOR_COUNTER) % 16
    return sup.on_frame(
        Frame("OPERATOR_CMD", clock(), {"REQUEST": float(request), "ESTOP": float(estop)}, counter, crc_ok)
    )


def test_operator_frames_arm_disarm_reset_estop():
    sup, clock, events = make()
    car = Car(sup, clock)
    car.tick()
    assert _operator(sup, clock, 0)  # NONE
    assert sup.state == State.STANDBY
    assert not _operator(sup, clock, 1, crc_ok=False)
    assert sup.state == State.STANDBY and "rejected" in events[-1].reason
    assert _operator(sup, clock, 1)
    assert sup.state == State.ACTIVE
    assert _operator(sup, clock, 2)
    assert sup.state == State.STANDBY
    assert _operator(sup, clock, 4)
    assert sup.state == State.ESTOP
    assert _operator(sup, clock, 3)
    assert sup.state == State.INIT
    car.tick()
    assert _operator(sup, clock, 0, estop=1)
    assert sup.state == State.ESTOP


def test_unknown_frames_are_ignored():
    sup, _, events = make()
    assert sup.on_frame(Frame("SOMETHING_ELSE", 0.0, {})) is False
    assert sup.state == State.INIT and not events


def test_the_limiter_clamps_then_rate_limits():
    """±v_max first, then at most a_max·dt from the previous command, per actuator."""
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    out = car.tick(np.array([1.0, -1.0, 0.1, 0.0]))
    np.testing.assert_allclose(out.speeds, [STEP, -STEP, 0.1, 0.0])
    assert out.limited
    out = car.tick(np.array([1.0, -1.0, 0.1, 0.0]))
    np.testing.assert_allclose(out.speeds, [V_MAX, -V_MAX, 0.1, 0.0])
    out = car.tick(np.array([-1.0, 0.25, 0.1, 0.05]))
    np.testing.assert_allclose(out.speeds, [V_MAX - STEP, -V_MAX + STEP, 0.1, 0.05])
    assert out.limited and sup.limited_count == 3
    out = car.tick(np.array([0.1, -0.1, 0.1, 0.05]))  # reachable: sent as asked
    np.testing.assert_allclose(out.speeds, [0.1, -0.1, 0.1, 0.05])
    assert not out.limited and sup.limited_count == 3


def test_interrupt_latches_estop_and_returns_safe():
    sup, clock, _ = make()
    car = Car(sup, clock)
    to_active(sup, car)
    car.tick(np.full(4, 0.1))
    out = sup.interrupt("Ctrl-C")
    assert out.state == State.ESTOP and out.fault == Fault.INTERRUPTED and out.mode == Mode.SAFE
    assert not out.speeds.any()


def test_events_carry_reasons_and_messages():
    sup, clock, events = make()
    car = Car(sup, clock)
    to_active(sup, car)
    car.tick(np.array([np.inf] * 4))
    transitions = [e for e in events if e.old != e.new]
    assert all(e.reason for e in transitions)
    assert (
        events[-1].message().startswith("[transition] ACTIVE->FAULT")
        and "OUTPUT_NONFINITE" in events[-1].message()
    )
    same = Event(0.0, "input", State.INIT, State.INIT, Fault.NONE, "x")
    assert same.message() == "[input] INIT: x"


def test_queries():
    sup, clock, _ = make()
    car = Car(sup, clock)
    assert sup.rx_valid_mask() == 0 and not sup.inputs_valid()
    car.tick()
    assert sup.rx_valid_mask() == 0x7F and sup.inputs_valid()
    stats = sup.input_stats()
    # The sensors, and the operator input (no frame yet; valid: no heartbeat configured).
    assert set(stats) == {*SENSOR_MESSAGES, "OPERATOR_CMD"}
    assert all(stats[m]["valid"] and stats[m]["accepted"] == 1 for m in SENSOR_MESSAGES)
    assert stats["OPERATOR_CMD"] == {"accepted": 0, "rejected": 0, "valid": True}


@pytest.mark.parametrize(
    "kw",
    [
        {"period": 0.0},
        {"v_max": -1.0},
        {"a_max": math.inf},
        {"timeout_periods": 0},
        {"bad_frames_limit": 0},
        {"recover_frames": 0},
        {"frozen_frames": 1},
        {"max_counter_delta": 16},
        {"deadline": -1.0},
        {"bad_frames_limit": 2.5},
        {"recover_frames": True},
        {"max_counter_delta": 300},
        {"frozen_frames": -1},
    ],
)
def test_config_validation(kw):
    with pytest.raises(ConfigError, match=next(iter(kw))):
        SupervisorConfig(**kw)


def test_timeouts_are_flagged_without_a_tick_and_shutdown_reports_the_real_state():
    sup, clock, events = make()
    car = Car(sup, clock)
    to_active(sup, car)
    clock.advance(5 * DT + 1e-6)
    sup.check_timeouts()
    assert sup.state == State.FAULT and sup.fault == Fault.TIMEOUT and "no valid frame" in events[-1].reason
    out = sup.shutdown("end", clean=True)  # a latched fault stays what the car is told
    assert (out.mode, out.state, out.fault) == (Mode.SAFE, State.FAULT, Fault.TIMEOUT)
    sup2, clock2, _ = make()
    car2 = Car(sup2, clock2)
    to_active(sup2, car2)
    out = sup2.shutdown("scenario done", clean=True)
    assert (out.mode, out.state, out.fault) == (Mode.SAFE, State.STANDBY, Fault.NONE) and not out.speeds.any()
    out = sup2.shutdown("signal", clean=False)
    assert (out.state, out.fault) == (State.ESTOP, Fault.INTERRUPTED)


def test_max_step():
    assert SupervisorConfig(period=0.02, a_max=10.0).max_step == pytest.approx(0.2)


def test_check_outputs_finds_every_kind_of_violation():
    z = np.zeros(4)

    def o(mode, state, v):
        return Output(mode, np.asarray(v, dtype=float), state, Fault.NONE, False, 0)

    bad = [
        o(Mode.SAFE, State.STANDBY, [0.1, 0, 0, 0]),  # nonzero while SAFE
        o(Mode.ACTIVE, State.ACTIVE, [0.5, 0, 0, 0]),  # above v_max, and first step too big
        o(Mode.ACTIVE, State.ACTIVE, [-0.2, 0, 0, 0]),  # step > max_step
        o(Mode.ACTIVE, State.FAULT, z),  # ACTIVE mode in FAULT
        o(Mode.ACTIVE, State.ACTIVE, [np.nan, 0, 0, 0]),  # non-finite
    ]
    problems = check_outputs(bad, V_MAX, STEP)
    assert len(problems) >= 5
    assert (
        check_outputs(
            [o(Mode.SAFE, State.INIT, z), o(Mode.ACTIVE, State.ACTIVE, [0.1, 0, 0, 0])], V_MAX, STEP
        )
        == []
    )


# --------------------------------------------------------------------------- Hypothesis sweeps

_EPS = st.sampled_from([0.0, 1e-12, 1e-9, 1e-6, 1e-3, 0.01])
_SIGN = st.sampled_from([-1.0, 1.0])
_NEAR = st.one_of(
    st.builds(lambda e, s: s * (V_MAX + e), _EPS, _SIGN),
    st.builds(lambda e, s: s * (V_MAX - e), _EPS, _SIGN),
    st.builds(lambda e, s: s * e, _EPS, _SIGN),
    st.floats(-2.0, 2.0, allow_nan=False),
    st.sampled_from([1e3, -1e3, 1e300, -1e300, 5e-324]),
)
_COMMANDS = st.lists(st.lists(_NEAR, min_size=4, max_size=4), min_size=1, max_size=40)
_OPS = st.lists(
    st.sampled_from(
        ["tick", "tick", "tick", "arm", "disarm", "estop", "reset", "bad-crc", "silence", "foreign"]
    ),
    min_size=1,
    max_size=40,
)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(start=st.sampled_from(list(State)), commands=_COMMANDS)
def test_boundary_sweep_outputs_finite_within_limits_and_rate_limited(start, commands):
    sup, clock, _ = make()
    car = Car(sup, clock)
    outs: list[Output] = []
    if start != State.INIT:
        outs.append(car.tick())
    if start == State.ACTIVE:
        sup.arm()
    elif start == State.FAULT:
        outs.append(car.tick(np.array([np.nan] * 4)))
    elif start == State.ESTOP:
        sup.estop()
    assert sup.state == start or start == State.INIT
    for cmd in commands:
        outs.append(car.tick(np.array(cmd)))
    assert check_outputs(outs, V_MAX, STEP) == []
    for out in outs:
        assert np.isfinite(out.speeds).all() and np.abs(out.speeds).max() <= V_MAX
        assert (out.mode == Mode.ACTIVE) == (out.state == State.ACTIVE)
    if start == State.ACTIVE:
        # The clamp holds exactly: a command beyond v_max ends at ±v_max once the ramp is done.
        last = np.clip(np.array(commands[-1]), -V_MAX, V_MAX)
        if len(commands) >= 4 and all(
            np.array_equal(np.array(c), np.array(commands[-1])) for c in commands[-4:]
        ):
            np.testing.assert_allclose(outs[-1].speeds, last, atol=1e-12)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=_OPS, commands=_COMMANDS)
def test_random_operator_and_bus_events_keep_the_invariants(ops, commands):
    sup, clock, events = make()
    car = Car(sup, clock)
    outs: list[Output] = []
    foreign = CODEC.decode(CODEC.safe_frame(), 0.0)
    for i, op in enumerate(ops):
        cmd = np.array(commands[i % len(commands)])
        if op == "tick":
            outs.append(car.tick(cmd))
        elif op == "arm":
            was = sup.state
            armed = sup.arm()
            assert armed == (was == State.STANDBY and sup.state == State.ACTIVE)
        elif op == "disarm":
            sup.disarm()
        elif op == "estop":
            sup.estop()
            assert sup.state == State.ESTOP
        elif op == "reset":
            sup.reset()
        elif op == "bad-crc":
            sup.on_frame(car.frame("BODY_RATES", crc_ok=False))
        elif op == "silence":
            clock.advance(0.2)
            outs.append(sup.step(cmd, clock()))
        else:
            assert foreign is not None
            sup.on_frame(foreign)
            assert sup.state in (State.FAULT, State.ESTOP)
    assert check_outputs(outs, V_MAX, STEP) == []
    # ESTOP is only left by an operator reset.
    for a, b in itertools.pairwise(events):
        if a.new == State.ESTOP and b.old == State.ESTOP and b.new != State.ESTOP:
            assert b.reason == "operator reset"


# --------------------------------------------------------------------------- measured coverage


@pytest.mark.skipif(os.environ.get("TAPS_SUPERVISOR_COVERAGE_RUN") == "1", reason="inside the coverage run")
def test_supervisor_line_coverage_is_100_percent(tmp_path: Path):
    """Runs this file under coverage (line coverage of supervisor.py) and asserts 100 %."""
    pytest.importorskip("coverage")
    root = Path(__file__).resolve().parents[1]
    data = tmp_path / ".coverage"
    env = {
        **os.environ,
        "TAPS_SUPERVISOR_COVERAGE_RUN": "1",
        "TAPS_HYPOTHESIS_EXAMPLES": "25",
        "COVERAGE_FILE": str(data),
    }
    run = subprocess.run(
        [
            sys.executable, "-m", "coverage", "run", "--include=*/taps_gym/deploy/supervisor.py",
            "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", str(Path(__file__)),
        ],
        cwd=root, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = tmp_path / "cov.json"
    rep = subprocess.run(
        [sys.executable, "-m", "coverage", "json", "-o", str(out)],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    files = json.loads(out.read_text())["files"]
    (name,) = [f for f in files if f.endswith("supervisor.py")]
    summary = files[name]["summary"]
    missing = files[name]["missing_lines"]
    print(
        f"\nsupervisor.py line coverage: {summary['percent_covered']:.1f} % of {summary['num_statements']} statements"
    )
    assert summary["percent_covered"] == 100.0, f"lines not covered: {missing}"
