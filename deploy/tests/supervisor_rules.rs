//! The supervisor's safety rules one by one, on a small synthetic message set with exact
//! binary times (period 0.125 s), so that every boundary (timeout, deadline, heartbeat,
//! counter step, range edge, frame counts) is hit exactly. Written to kill the mutants that
//! `cargo mutants` found alive in `deploy/src/supervisor.rs` (docs/mutation-testing.md):
//! each test states the rule a safety reviewer checks, and asserts the exact value.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use taps_deploy::codec::{Decoded, MAX_SIGNALS};
use taps_deploy::error::DeployError;
use taps_deploy::supervisor::{
    check_outputs, verify_command, Event, EventKind, Fault, InputSpec, Mode, OperatorSpec, Output,
    State, Supervisor, SupervisorConfig, FAULTS, N_OUT,
};

/// The control period and every input's period, s (exact in binary).
const P: f64 = 0.125;
/// The sensor timeout: `timeout_periods` (4) × P.
const TMO: f64 = 0.5;
/// a_max · P = 2 · 0.125.
const STEP: f64 = 0.25;
/// A time step far below any tolerance of interest but far above the 1e-9 slack.
const TINY: f64 = 1e-6;

const IMU: usize = 0;
const ACT: usize = 1;
const UNKNOWN: usize = 3;
const OWN: usize = 5;
const OPERATOR: usize = 6;

/// IMU: signal 0 in raw [-100, 100], frozen-checked. ACT: signal 0 in [-100, 100],
/// signal 1 fault bits. Operator: signal 0 ESTOP, signal 1 REQUEST.
fn cfg(operator_timeout: Option<f64>) -> SupervisorConfig {
    SupervisorConfig {
        inputs: vec![
            InputSpec {
                name: "IMU".into(),
                msg: IMU,
                period: P,
                ranges: vec![(0, -100, 100, "A".into())],
                zero_signals: vec![],
                frozen_signals: vec![0],
            },
            InputSpec {
                name: "ACT".into(),
                msg: ACT,
                period: P,
                ranges: vec![(0, -100, 100, "B".into())],
                zero_signals: vec![(1, "FAULTS".into())],
                frozen_signals: vec![],
            },
        ],
        period: P,
        v_max: 1.0,
        a_max: 2.0,
        timeout_periods: 4.0,
        bad_frames_limit: 3,
        recover_frames: 5,
        frozen_frames: 4,
        max_counter_delta: 2,
        counter_modulo: 16,
        deadline: None,
        own_messages: vec![(OWN, "SUSP_CMD".into())],
        operator: Some(OperatorSpec {
            msg: OPERATOR,
            estop: 0,
            request: 1,
            timeout: operator_timeout,
        }),
    }
}

fn frame(msg: usize, counter: u8, raw0: i64, raw1: i64) -> Decoded {
    let mut raw = [0; MAX_SIGNALS];
    raw[0] = raw0;
    raw[1] = raw1;
    Decoded {
        msg,
        raw,
        counter: Some(counter),
        crc_ok: true,
        length_ok: true,
    }
}

fn bad_crc(mut d: Decoded) -> Decoded {
    d.crc_ok = false;
    d
}

struct R {
    sup: Supervisor,
    t: f64,
    ctr: [u8; 8],
    val: i64,
}

impl R {
    fn new(operator_timeout: Option<f64>) -> Self {
        Self::with(cfg(operator_timeout))
    }

    fn with(c: SupervisorConfig) -> Self {
        Self {
            sup: Supervisor::new(c).unwrap(),
            t: 0.0,
            ctr: [0; 8],
            val: 0,
        }
    }

    /// The next frame of `msg` (its counter advanced by one).
    fn next(&mut self, msg: usize, raw0: i64, raw1: i64) -> Decoded {
        let c = self.ctr[msg];
        self.ctr[msg] = (c + 1) % 16;
        frame(msg, c, raw0, raw1)
    }

    fn feed(&mut self, d: Decoded) -> bool {
        self.sup.on_frame(&d, self.t)
    }

    /// A good frame with a changing value (never frozen, in range).
    fn good(&mut self, msg: usize) -> bool {
        self.val += 1;
        let d = self.next(msg, self.val % 50, 0);
        self.feed(d)
    }

    fn op(&mut self, request: i64, estop: i64) -> bool {
        let d = self.next(OPERATOR, estop, request);
        self.feed(d)
    }

    fn tick(&mut self, cmd: Option<&[f64]>) -> Output {
        let out = self.sup.step(cmd, Some(self.t), self.t);
        self.t += P;
        out
    }

    /// One period: both inputs and an operator heartbeat, then the command.
    fn period_cmd(&mut self, cmd: &[f64]) -> Output {
        self.good(IMU);
        self.good(ACT);
        self.op(0, 0);
        self.tick(Some(cmd))
    }

    fn period(&mut self) -> Output {
        self.period_cmd(&[0.0; N_OUT])
    }

    fn standby(mut self) -> Self {
        self.period();
        assert_eq!(self.sup.state(), State::Standby);
        self
    }

    fn active(mut self) -> Self {
        self = self.standby();
        self.good(IMU);
        self.good(ACT);
        assert!(self.op(1, 0));
        assert_eq!(self.sup.state(), State::Active);
        self
    }

    fn faults(&self, kind: EventKind, fault: Fault) -> usize {
        self.sup
            .events()
            .iter()
            .filter(|e| e.kind == kind && e.fault == fault)
            .count()
    }

    fn transitions(&self) -> usize {
        self.sup
            .events()
            .iter()
            .filter(|e| e.kind == EventKind::Transition)
            .count()
    }
}

fn invalid_field(c: SupervisorConfig) -> String {
    match Supervisor::new(c) {
        Err(DeployError::Invalid { field, .. }) => field,
        Err(e) => panic!("not an Invalid error: {e}"),
        Ok(_) => panic!("accepted"),
    }
}

// ------------------------------------------------------------------------- codes and names

#[test]
fn state_and_fault_codes_round_trip_and_names_match_the_dbc() {
    // HOST_STATUS carries these codes; the Python enums and the DBC value tables use the names.
    let states = [
        State::Init,
        State::Standby,
        State::Active,
        State::Fault,
        State::Estop,
    ];
    for (c, s) in states.iter().enumerate() {
        assert_eq!(*s as u8, c as u8);
        assert_eq!(State::from_code(c as u8), Some(*s));
    }
    assert_eq!(State::from_code(5), None);
    assert_eq!(State::from_code(255), None);
    assert_eq!(
        states.map(State::name),
        ["INIT", "STANDBY", "ACTIVE", "FAULT", "ESTOP"]
    );
    // Only FAULT and ESTOP latch.
    assert_eq!(
        states.map(State::latched),
        [false, false, false, true, true]
    );

    let names = [
        "NONE",
        "TIMEOUT",
        "BAD_FRAMES",
        "RANGE",
        "FROZEN",
        "ACTUATOR",
        "OUTPUT_NONFINITE",
        "OUTPUT_SHAPE",
        "OUTPUT_LATE",
        "CONTROLLER_ERROR",
        "FOREIGN_SENDER",
        "LIMIT_CHECK",
        "OPERATOR_ESTOP",
        "INTERRUPTED",
        "OPERATOR_TIMEOUT",
        "OPERATOR_BAD_FRAMES",
    ];
    for (c, f) in FAULTS.iter().enumerate() {
        assert_eq!(*f as u8 as usize, c);
        assert_eq!(Fault::from_code(c as u8), Some(*f));
        assert_eq!(f.name(), names[c]);
    }
    assert_eq!(Fault::from_code(16), None);
    assert_eq!(
        [
            EventKind::Transition,
            EventKind::Input,
            EventKind::Operator,
            EventKind::Note
        ]
        .map(EventKind::name),
        ["transition", "input", "operator", "note"]
    );
}

#[test]
fn event_message_names_the_change_and_the_fault() {
    let mut e = Event {
        t: 1.0,
        kind: EventKind::Transition,
        old: State::Active,
        new: State::Fault,
        fault: Fault::Timeout,
        reason: "IMU: silent".into(),
    };
    assert_eq!(
        e.message(),
        "[transition] ACTIVE->FAULT: IMU: silent (fault TIMEOUT)"
    );
    e.kind = EventKind::Note;
    e.old = State::Fault;
    e.fault = Fault::None;
    assert_eq!(e.message(), "[note] FAULT: IMU: silent");
}

// ------------------------------------------------------------------------- configuration

#[test]
fn config_validation_names_the_field_at_each_edge() {
    type Edit = fn(&mut SupervisorConfig);
    let bad: &[(&str, Edit)] = &[
        ("period", |c| c.period = 0.0),
        ("period", |c| c.period = -0.125),
        ("period", |c| c.period = f64::NAN),
        ("period", |c| c.period = f64::INFINITY),
        ("v_max", |c| c.v_max = 0.0),
        ("v_max", |c| c.v_max = -1.0),
        ("a_max", |c| c.a_max = f64::INFINITY),
        ("timeout_periods", |c| c.timeout_periods = 0.0),
        ("bad_frames_limit", |c| c.bad_frames_limit = 0),
        ("recover_frames", |c| c.recover_frames = 0),
        ("frozen_frames", |c| c.frozen_frames = 1),
        ("counter_modulo", |c| c.counter_modulo = 1),
        ("max_counter_delta", |c| c.max_counter_delta = 0),
        ("max_counter_delta", |c| c.max_counter_delta = 16),
        ("max_counter_delta", |c| c.max_counter_delta = 17),
        ("deadline", |c| c.deadline = Some(0.0)),
        ("deadline", |c| c.deadline = Some(f64::NAN)),
        ("input period", |c| c.inputs[1].period = 0.0),
        ("operator_timeout", |c| {
            c.operator.as_mut().unwrap().timeout = Some(-1.0)
        }),
        ("operator_timeout", |c| {
            c.operator.as_mut().unwrap().timeout = Some(f64::INFINITY)
        }),
        ("inputs", |c| {
            let one = c.inputs[0].clone();
            c.inputs = vec![one; 33];
        }),
    ];
    for (field, edit) in bad {
        let mut c = cfg(None);
        edit(&mut c);
        assert_eq!(invalid_field(c.clone()), *field, "{c:?}");
        // The error message names the field too.
        let msg = Supervisor::new(c).unwrap_err().to_string();
        assert!(msg.contains(&format!("`{field}`")), "{msg}");
    }
    // The smallest allowed values are accepted.
    let good: &[Edit] = &[
        |c| c.bad_frames_limit = 1,
        |c| c.recover_frames = 1,
        |c| c.frozen_frames = 2,
        |c| {
            c.counter_modulo = 2;
            c.max_counter_delta = 1;
        },
        |c| c.max_counter_delta = 15,
        |c| c.deadline = Some(1e-3),
        |c| c.operator.as_mut().unwrap().timeout = Some(1e-3),
        |c| c.period = 1e-300,
        |c| {
            let one = c.inputs[0].clone();
            c.inputs = vec![one; 32];
        },
    ];
    for edit in good {
        let mut c = cfg(None);
        edit(&mut c);
        assert!(Supervisor::new(c.clone()).is_ok(), "{c:?}");
    }
    let c = cfg(None);
    assert_eq!(c.max_step(), STEP);
    let sup = Supervisor::new(c.clone()).unwrap();
    assert_eq!(sup.config(), &c);
    assert_eq!((sup.state(), sup.fault()), (State::Init, Fault::None));
}

// ------------------------------------------------------------------------- receive checks

#[test]
fn a_gap_of_exactly_the_timeout_is_valid_and_one_beyond_is_a_single_timeout() {
    let mut r = R::new(None);
    r.t = 1.0; // not at zero, so that `now - t` and `now + t` differ
    r.good(IMU);
    r.good(ACT);
    assert!(r.sup.inputs_valid(1.0 + TMO));
    assert_eq!(r.sup.rx_valid_mask(1.0 + TMO), 0b11);
    assert!(!r.sup.inputs_valid(1.0 + TMO + TINY));
    assert_eq!(r.sup.rx_valid_mask(1.0 + TMO + TINY), 0);
    r.sup.check_timeouts(1.0 + TMO);
    assert_eq!(r.faults(EventKind::Input, Fault::Timeout), 0);
    r.sup.check_timeouts(1.0 + TMO + TINY);
    // In INIT a lost input is logged (one event per input), not latched.
    assert_eq!(r.faults(EventKind::Input, Fault::Timeout), 2);
    assert_eq!(r.sup.state(), State::Init);
    // Still silent later: no second event per input.
    r.sup.check_timeouts(3.0);
    assert_eq!(r.faults(EventKind::Input, Fault::Timeout), 2);
    // A good frame ends the timeout of that input only.
    r.t = 3.0;
    assert!(r.good(ACT));
    assert_eq!(r.sup.rx_valid_mask(3.0), 0b10);
    let stats = r.sup.input_stats(3.0);
    assert_eq!(
        stats
            .iter()
            .map(|s| (s.name.as_str(), s.accepted, s.valid))
            .collect::<Vec<_>>(),
        [
            ("IMU", 1, false),
            ("ACT", 2, true),
            ("OPERATOR_CMD", 0, true)
        ]
    );
}

#[test]
fn a_timeout_in_standby_latches_fault() {
    let mut r = R::new(None).standby();
    let last = r.t - P; // the frames of the standby period
    r.sup.check_timeouts(last + TMO);
    assert_eq!(r.sup.state(), State::Standby);
    r.sup.check_timeouts(last + TMO + TINY);
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Fault, Fault::Timeout)
    );
}

#[test]
fn counter_steps_of_one_and_two_pass_wrap_around_and_a_jump_resynchronises() {
    let mut r = R::new(None);
    let seq: [(u8, bool); 9] = [
        (14, true),  // the first frame sets the counter
        (15, true),  // +1
        (0, true),   // +1 across the wrap
        (2, true),   // +2 = max_counter_delta
        (5, false),  // +3: jumped
        (6, true),   // +1 from the jumped frame (resynchronised)
        (6, false),  // repeated
        (8, true),   // +2
        (11, false), // +3: the third bad frame
    ];
    for (k, &(c, ok)) in seq.iter().enumerate() {
        let d = frame(IMU, c, k as i64, 0);
        assert_eq!(r.feed(d), ok, "frame {k} counter {c}");
        let bad_frames = r.faults(EventKind::Input, Fault::BadFrames);
        assert_eq!(bad_frames, usize::from(k == 8), "frame {k}");
    }
    let s = &r.sup.input_stats(r.t)[0];
    assert_eq!((s.accepted, s.rejected, s.valid), (6, 3, false));
    // Jumps also wrap: 14 -> 1 is +3.
    let mut r = R::new(None);
    assert!(r.feed(frame(IMU, 14, 1, 0)));
    assert!(!r.feed(frame(IMU, 1, 2, 0)));
    assert!(r.feed(frame(IMU, 2, 3, 0)));
}

#[test]
fn counter_steps_are_taken_modulo_counter_modulo_for_any_modulo() {
    // A counter wider than the modulo is reduced first: with modulo 8, 15 -> 8 is 7 -> 0 (+1).
    let mut c = cfg(None);
    c.counter_modulo = 8;
    let mut r = R::with(c);
    for (k, &(ctr, ok)) in [(6, true), (15, true), (8, true), (10, true), (13, false)]
        .iter()
        .enumerate()
    {
        assert_eq!(r.feed(frame(IMU, ctr, k as i64, 0)), ok, "counter {ctr}");
    }
    // An 8-bit counter with modulo 255 (E2E profiles with 8-bit counters): the step across
    // the wrap is +1, and the arithmetic must not overflow u8 (it used to: c % m + m > 255).
    let mut c = cfg(None);
    c.counter_modulo = 255;
    c.max_counter_delta = 2;
    let mut r = R::with(c);
    for (k, &(ctr, ok)) in [
        (200, true),
        (201, true),
        (254, false),
        (0, true),
        (2, true),
        (5, false),
    ]
    .iter()
    .enumerate()
    {
        assert_eq!(r.feed(frame(IMU, ctr, k as i64, 0)), ok, "counter {ctr}");
    }
    // A repeat is told apart from a jump (the reason in the bad-frames event).
    let mut r = R::new(None);
    for k in 0..4 {
        r.feed(frame(IMU, 3, k, 0));
    }
    let ev = r.sup.events().last().unwrap();
    assert_eq!(ev.fault, Fault::BadFrames);
    assert!(
        ev.reason.ends_with("last: counter repeated (3)"),
        "{}",
        ev.reason
    );
}

#[test]
fn bad_frames_count_until_recover_frames_good_ones_in_a_row() {
    // bad, 4 good, bad, 4 good, bad: three bad frames without a clean run of 5 → lost.
    let mut r = R::new(None);
    for round in 0..3 {
        let d = r.next(IMU, 1, 0);
        assert!(!r.feed(bad_crc(d)));
        let lost = r.faults(EventKind::Input, Fault::BadFrames);
        assert_eq!(lost, usize::from(round == 2), "round {round}");
        if round < 2 {
            for _ in 0..4 {
                assert!(r.good(IMU));
            }
        }
    }
    assert!(!r.sup.input_stats(r.t)[0].valid);
    // While lost, good frames are accepted but their values may not be used, until the
    // fifth in a row brings the input back ("recovered").
    for k in 1..=5 {
        assert_eq!(r.good(IMU), k == 5, "good frame {k}");
    }
    let rec: Vec<&Event> = r
        .sup
        .events()
        .iter()
        .filter(|e| e.reason.contains("recovered"))
        .collect();
    assert_eq!(rec.len(), 1);
    assert_eq!((rec[0].kind, rec[0].fault), (EventKind::Input, Fault::None));
    assert!(rec[0].reason.starts_with("IMU"));
    assert!(r.sup.input_stats(r.t)[0].valid);
    let s = &r.sup.input_stats(r.t)[0];
    assert_eq!((s.accepted, s.rejected), (13, 3));

    // bad, bad, 5 good, bad, bad: the run of 5 cleared the count → still valid.
    let mut r = R::new(None);
    for k in 0..9 {
        let d = r.next(IMU, k, 0);
        let bad = !(2..7).contains(&k);
        assert_eq!(r.feed(if bad { bad_crc(d) } else { d }), !bad, "frame {k}");
    }
    assert_eq!(r.faults(EventKind::Input, Fault::BadFrames), 0);
    assert!(r.sup.input_stats(r.t)[0].valid);
    // A wrong length counts like a bad CRC.
    let mut d = r.next(IMU, 3, 0);
    d.length_ok = false;
    assert!(!r.feed(d));
    assert_eq!(r.faults(EventKind::Input, Fault::BadFrames), 1);
}

#[test]
fn range_edges_fault_bits_and_frozen_values() {
    let mut r = R::new(None);
    // Raw ranges are inclusive.
    for (v, ok) in [
        (100, true),
        (-100, true),
        (101, false),
        (0, true),
        (-101, false),
    ] {
        let d = r.next(ACT, v, 0);
        assert_eq!(r.feed(d), ok, "raw {v}");
        // A bad value makes the input invalid now; the next good frame makes it valid.
        assert_eq!(r.sup.input_stats(r.t)[1].valid, ok, "raw {v}");
    }
    assert_eq!(r.faults(EventKind::Input, Fault::Range), 2);
    let d = r.next(ACT, 0, 0);
    assert!(r.feed(d));
    // Fault bits: one event per condition, however many frames repeat it.
    for _ in 0..3 {
        let d = r.next(ACT, 0, 4);
        assert!(!r.feed(d));
    }
    assert_eq!(r.faults(EventKind::Input, Fault::Actuator), 1);
    let s = &r.sup.input_stats(r.t)[1];
    assert_eq!((s.accepted, s.rejected, s.valid), (4, 5, false));
    assert_eq!(r.sup.state(), State::Init);

    // Frozen: frozen_frames (4) identical values; the first three pass.
    let mut r = R::new(None);
    for k in 1..=4 {
        let d = r.next(IMU, 7, 0);
        assert_eq!(r.feed(d), k < 4, "identical frame {k}");
    }
    assert_eq!(r.faults(EventKind::Input, Fault::Frozen), 1);
    // A new value restarts the count.
    for (k, v) in [8, 8, 8, 9].into_iter().enumerate() {
        let d = r.next(IMU, v, 0);
        assert!(r.feed(d), "frame {k}");
    }
    // A frozen value latches FAULT once the supervisor is in STANDBY.
    let mut r = R::new(None).standby();
    for _ in 0..4 {
        let d = r.next(IMU, 7, 0);
        r.feed(d);
    }
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Fault, Fault::Frozen)
    );
}

#[test]
fn frames_of_our_own_ids_latch_and_are_counted_unknown_ids_are_ignored() {
    let mut r = R::new(None);
    assert!(!r.feed(frame(UNKNOWN, 0, 0, 0)));
    assert!(r.sup.events().is_empty());
    assert_eq!(r.sup.foreign_frames(), 0);
    for k in 0..3 {
        assert!(!r.feed(frame(OWN, k, 0, 0)));
    }
    assert_eq!(r.sup.foreign_frames(), 3);
    // Even in INIT a foreign sender on our ids latches FAULT; the later frames are one note.
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Fault, Fault::ForeignSender)
    );
    assert_eq!(r.faults(EventKind::Transition, Fault::ForeignSender), 1);
    assert_eq!(r.faults(EventKind::Note, Fault::ForeignSender), 1);
}

#[test]
fn init_needs_every_input_valid_and_the_mask_has_one_bit_per_input() {
    let mut r = R::new(None);
    r.good(ACT);
    assert_eq!(r.sup.rx_valid_mask(r.t), 0b10);
    assert_eq!(r.tick(None).state, State::Init);
    let mut r = R::new(None);
    r.good(IMU);
    assert_eq!(r.sup.rx_valid_mask(r.t), 0b01);
    let out = r.tick(Some(&[0.0; N_OUT]));
    assert_eq!((out.state, out.rx_valid_mask), (State::Init, 0b01));
    r.good(IMU);
    r.good(ACT);
    let out = r.tick(Some(&[0.0; N_OUT]));
    assert_eq!((out.state, out.rx_valid_mask), (State::Standby, 0b11));
}

// ------------------------------------------------------------------------- operator rules

#[test]
fn arming_needs_standby_fresh_inputs_and_a_live_operator() {
    // Refused in INIT, and the reason is the state even when the operator input is stale too.
    let mut r = R::new(None);
    assert!(!r.sup.arm(0.0));
    assert_eq!(r.sup.state(), State::Init);
    assert_eq!(r.sup.events()[0].reason, "arm refused in INIT");
    let mut r = R::new(Some(0.25));
    assert!(!r.sup.arm(0.0));
    assert_eq!(r.sup.events()[0].reason, "arm refused in INIT");
    // Refused in STANDBY once the inputs are stale, even before a tick notices.
    let mut r = R::new(None).standby();
    let last = r.t - P;
    assert!(!r.sup.arm(last + TMO + TINY));
    assert_eq!(r.sup.state(), State::Standby);
    assert!(r.sup.arm(last + TMO));
    assert_eq!(r.sup.state(), State::Active);
    // Refused in ACTIVE (nothing changes), FAULT and ESTOP.
    let n = r.transitions();
    assert!(!r.sup.arm(last + TMO));
    assert_eq!((r.sup.state(), r.transitions()), (State::Active, n));
    r.tick(None);
    assert_eq!(r.sup.state(), State::Fault);
    assert!(!r.sup.arm(r.t));
    assert_eq!(r.sup.state(), State::Fault);
    r.sup.estop(r.t, "test", Fault::OperatorEstop);
    assert!(!r.sup.arm(r.t));
    assert_eq!(r.sup.state(), State::Estop);

    // With a heartbeat of 0.25 s: an operator frame exactly that old still arms ...
    let mut r = R::new(Some(0.25)).standby();
    let op_t = r.t - P;
    assert!(r.sup.arm(op_t + 0.25));
    // ... one a little older does not, and says why.
    let mut r = R::new(Some(0.25)).standby();
    let op_t = r.t - P;
    assert!(!r.sup.arm(op_t + 0.25 + TINY));
    assert_eq!(r.sup.state(), State::Standby);
    let why = &r.sup.events().last().unwrap().reason;
    assert_eq!(why, "arm refused: operator input not valid");
    // No operator frame at all: not valid.
    let mut r = R::new(Some(0.25));
    r.good(IMU);
    r.good(ACT);
    r.tick(None);
    assert_eq!(r.sup.state(), State::Standby);
    assert!(!r.sup.operator_valid(r.t));
    assert!(!r.sup.arm(r.t));
}

#[test]
fn bad_operator_frames_block_arming_until_it_recovers() {
    let mut r = R::new(None).standby();
    for k in 0..3 {
        let d = r.next(OPERATOR, 0, 1); // an arm request, but a bad CRC
        assert!(!r.feed(bad_crc(d)));
        assert_eq!(r.sup.operator_valid(r.t), k < 2, "bad frame {k}");
    }
    // Outside ACTIVE a bad operator link does not latch, but nobody can arm.
    assert_eq!(r.sup.state(), State::Standby);
    assert_eq!(r.sup.operator_frames_rejected(), 3);
    for k in 1..=4 {
        assert!(r.op(1, 0), "operator frame {k}"); // accepted, arm refused
        assert_eq!(r.sup.state(), State::Standby, "operator frame {k}");
    }
    assert!(r.op(1, 0)); // the fifth good frame in a row: valid again, and arms
    assert_eq!(r.sup.state(), State::Active);
    // A repeated operator counter is rejected (and counted).
    let d = r.next(OPERATOR, 0, 2);
    assert!(r.feed(d));
    assert_eq!(r.sup.state(), State::Standby);
    assert!(!r.feed(d));
    assert_eq!(r.sup.operator_frames_rejected(), 4);
    assert!(r
        .sup
        .events()
        .last()
        .unwrap()
        .reason
        .contains("counter repeated"));
    // A short operator frame too.
    let mut d = r.next(OPERATOR, 0, 0);
    d.length_ok = false;
    assert!(!r.feed(d));
    assert_eq!(r.sup.operator_frames_rejected(), 5);
    // The report's input statistics carry the operator input too.
    let op = r.sup.input_stats(r.t).pop().unwrap();
    assert_eq!((op.name.as_str(), op.rejected), ("OPERATOR_CMD", 5));
    // Accepted: the standby period's heartbeat, five arm requests and the disarm.
    assert_eq!(op.accepted, 7);

    // In ACTIVE the third bad operator frame latches OPERATOR_BAD_FRAMES.
    let mut r = R::new(None).active();
    for k in 0..3 {
        let d = r.next(OPERATOR, 0, 0);
        r.feed(bad_crc(d));
        assert_eq!(r.sup.state() == State::Active, k < 2, "bad frame {k}");
    }
    assert_eq!(r.sup.fault(), Fault::OperatorBadFrames);
}

#[test]
fn operator_requests_and_the_estop_level() {
    // The e-stop level wins over an arm request in the same frame.
    let mut r = R::new(None).standby();
    assert!(r.op(1, 1));
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Estop, Fault::OperatorEstop)
    );
    // 3: reset.
    assert!(r.op(3, 0));
    assert_eq!((r.sup.state(), r.sup.fault()), (State::Init, Fault::None));
    // 4: e-stop from INIT.
    assert!(r.op(4, 0));
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Estop, Fault::OperatorEstop)
    );
    // 2: disarm from ACTIVE; 0 and unknown requests change nothing.
    let mut r = R::new(None).active();
    for req in [0, 5, 7] {
        assert!(r.op(req, 0));
        assert_eq!(r.sup.state(), State::Active, "request {req}");
    }
    assert!(r.op(2, 0));
    assert_eq!(r.sup.state(), State::Standby);
    // Without an operator input configured, its id is just unknown and arming needs none.
    let mut c = cfg(None);
    c.operator = None;
    let mut r = R::with(c).standby();
    assert!(!r.feed(frame(OPERATOR, 0, 1, 1)));
    assert_eq!(r.sup.state(), State::Standby);
    assert!(r.sup.operator_valid(r.t));
    assert!(r.sup.arm(r.t));
}

#[test]
fn the_heartbeat_trips_active_one_step_after_its_timeout() {
    let mut r = R::new(Some(0.25)).active();
    let op_t = r.t; // the arm frame's time
    r.sup.check_timeouts(op_t + 0.25);
    assert_eq!(r.sup.state(), State::Active);
    r.sup.check_timeouts(op_t + 0.25 + TINY);
    assert_eq!(
        (r.sup.state(), r.sup.fault()),
        (State::Fault, Fault::OperatorTimeout)
    );
    let ev = r.sup.events().last().unwrap();
    assert!(
        ev.reason.contains("heartbeat lost (0.2500 s)"),
        "{}",
        ev.reason
    );
    // Outside ACTIVE the heartbeat is not needed.
    let mut r = R::new(Some(0.25)).standby();
    r.sup.check_timeouts(r.t + 0.3);
    assert_eq!(r.sup.state(), State::Standby);
}

#[test]
fn disarm_only_leaves_active() {
    let mut r = R::new(None);
    r.sup.disarm(0.0);
    assert_eq!((r.sup.state(), r.transitions()), (State::Init, 0));
    let mut r = R::new(None).standby();
    let n = r.transitions();
    r.sup.disarm(r.t);
    assert_eq!((r.sup.state(), r.transitions()), (State::Standby, n));
    // A latched FAULT or ESTOP is not left by a disarm.
    let mut r = R::new(None).active();
    r.tick(None);
    let n = r.transitions();
    r.sup.disarm(r.t);
    assert_eq!((r.sup.state(), r.transitions()), (State::Fault, n));
    r.sup.estop(r.t, "test", Fault::OperatorEstop);
    r.sup.disarm(r.t);
    assert_eq!(r.sup.state(), State::Estop);
}

#[test]
fn estop_from_any_state_keeps_its_first_code_and_only_reset_leaves_it() {
    for start in [State::Init, State::Standby, State::Active, State::Fault] {
        let mut r = R::new(None);
        match start {
            State::Init => {}
            State::Standby => r = r.standby(),
            State::Active => r = r.active(),
            _ => {
                r = r.active();
                r.tick(None);
            }
        }
        assert_eq!(r.sup.state(), start);
        r.sup.estop(r.t, "button", Fault::OperatorEstop);
        assert_eq!(
            (r.sup.state(), r.sup.fault()),
            (State::Estop, Fault::OperatorEstop),
            "{start:?}"
        );
        let n = r.sup.events().len();
        r.sup.estop(r.t, "again", Fault::Interrupted);
        assert_eq!(r.sup.fault(), Fault::OperatorEstop);
        assert_eq!(r.sup.events().len(), n);
        // Good inputs, arm and disarm do not leave ESTOP.
        for _ in 0..3 {
            let out = r.period_cmd(&[0.5; N_OUT]);
            assert_eq!(
                (out.state, out.mode, out.speeds),
                (State::Estop, Mode::Safe, [0.0; 4])
            );
            assert_eq!(out.fault, Fault::OperatorEstop);
        }
        assert!(!r.sup.arm(r.t));
        r.sup.disarm(r.t);
        assert_eq!(r.sup.state(), State::Estop);
        r.sup.reset(r.t);
        assert_eq!((r.sup.state(), r.sup.fault()), (State::Init, Fault::None));
        // After the reset: STANDBY on the next valid tick, never ACTIVE without a new arm.
        assert_eq!(r.period().state, State::Standby);
        assert_eq!(r.period().state, State::Standby);
    }
}

#[test]
fn reset_does_nothing_outside_a_latched_state() {
    let mut r = R::new(None).active();
    let n = r.transitions();
    r.sup.reset(r.t);
    assert_eq!((r.sup.state(), r.transitions()), (State::Active, n));
    let mut r = R::new(None).standby();
    r.sup.reset(r.t);
    assert_eq!(r.sup.state(), State::Standby);
    let mut r = R::new(None);
    r.sup.reset(0.0);
    assert!(r.sup.events().is_empty());
}

#[test]
fn reset_clears_the_value_condition_and_the_noted_causes() {
    // A range fault latches; reset clears the condition, so the input (whose last good frame
    // is recent) is valid again at once.
    let mut r = R::new(None).standby();
    let d = r.next(ACT, 500, 0);
    r.feed(d);
    assert_eq!((r.sup.state(), r.sup.fault()), (State::Fault, Fault::Range));
    r.sup.reset(r.t);
    assert!(r.sup.inputs_valid(r.t));
    assert_eq!(r.tick(None).state, State::Standby);

    // One note per further cause while latched, and again after a reset and a new latch.
    let mut r = R::new(None).active();
    r.tick(None); // controller error
    for _ in 0..2 {
        r.feed(frame(OWN, 0, 0, 0));
    }
    assert_eq!(r.faults(EventKind::Note, Fault::ForeignSender), 1);
    assert_eq!(r.sup.fault(), Fault::ControllerError);
    r.sup.reset(r.t);
    r = r.active();
    r.tick(None);
    r.feed(frame(OWN, 0, 0, 0));
    assert_eq!(r.faults(EventKind::Note, Fault::ForeignSender), 2);
}

// ------------------------------------------------------------------------- controller output

#[test]
fn the_controller_is_checked_only_in_standby_and_active() {
    // In INIT a missing or NaN command is no fault: the controller has no valid inputs yet.
    let mut r = R::new(None);
    assert_eq!(r.tick(None).state, State::Init);
    assert_eq!(r.tick(Some(&[f64::NAN; 4])).state, State::Init);
    assert_eq!(r.sup.fault(), Fault::None);
    // In STANDBY it is: the output of an armed-next controller must be sane too.
    let mut r = R::new(None).standby();
    let out = r.tick(Some(&[0.0, 0.0, f64::INFINITY, 0.0]));
    assert_eq!(
        (out.state, out.fault),
        (State::Fault, Fault::OutputNonfinite)
    );
    let mut r = R::new(None).standby();
    let out = r.tick(Some(&[0.0; 5]));
    assert_eq!((out.state, out.fault), (State::Fault, Fault::OutputShape));
    // A latched state logs no note for later bad commands.
    let n = r.sup.events().len();
    r.tick(None);
    assert_eq!(r.sup.events().len(), n);
}

#[test]
fn an_output_exactly_one_deadline_after_its_inputs_is_on_time() {
    let mut r = R::new(None).active();
    let t = r.t;
    let out = r.sup.step(Some(&[0.0; 4]), Some(t - P), t);
    assert_eq!(out.state, State::Active);
    let out = r.sup.step(Some(&[0.0; 4]), None, t + P); // no input time: no deadline check
    assert_eq!(out.state, State::Active);
    let out = r.sup.step(Some(&[0.0; 4]), Some(t + P - P - TINY), t + P);
    assert_eq!((out.state, out.fault), (State::Fault, Fault::OutputLate));
    // A configured deadline replaces the period.
    let mut c = cfg(None);
    c.deadline = Some(P / 2.0);
    let mut r = R::with(c).active();
    let t = r.t;
    assert_eq!(
        r.sup.step(Some(&[0.0; 4]), Some(t - P / 2.0), t).state,
        State::Active
    );
    let out = r.sup.step(Some(&[0.0; 4]), Some(t - P / 2.0 - TINY), t);
    assert_eq!(out.fault, Fault::OutputLate);
}

#[test]
fn the_limiter_reaches_v_max_in_exact_steps_and_counts_what_it_changed() {
    let mut r = R::new(None).active();
    // Within the limits: passed through unchanged, not counted.
    let out = r.period_cmd(&[0.125, -0.125, 0.0, 0.25]);
    assert_eq!(out.mode, Mode::Active);
    assert_eq!(out.speeds, [0.125, -0.125, 0.0, 0.25]);
    assert!(!out.limited);
    assert_eq!(r.sup.limited_count(), 0);
    // Far beyond: a_max·dt = 0.25 per period up to v_max = 1 (the last step is 0.125).
    let want = [0.375, 0.625, 0.875, 1.0, 1.0];
    for (k, w) in want.iter().enumerate() {
        let out = r.period_cmd(&[2.0, -2.0, 1.0, 0.25]);
        assert_eq!(out.speeds[0], *w, "period {k}");
        assert_eq!(out.speeds[1], -*w, "period {k}");
        assert_eq!(out.speeds[3], 0.25, "period {k}");
        assert!(out.limited);
    }
    assert_eq!(r.sup.limited_count(), 5);
    // Exactly v_max is not limited.
    let out = r.period_cmd(&[1.0, -1.0, 1.0, 0.25]);
    assert!(!out.limited);
    assert_eq!(out.speeds, [1.0, -1.0, 1.0, 0.25]);
    assert_eq!(r.sup.limited_count(), 5);
    // And down again from the last sent command.
    let out = r.period_cmd(&[-1.0, -1.0, 1.0, 0.25]);
    assert_eq!(out.speeds[0], 0.75);
    assert_eq!(r.sup.limited_count(), 6);
    assert_eq!(r.sup.state(), State::Active);
    // SAFE outputs carry zero speeds whatever the controller asked.
    r.sup.disarm(r.t);
    let out = r.period_cmd(&[1.0; 4]);
    assert_eq!(
        (out.mode, out.speeds, out.limited),
        (Mode::Safe, [0.0; 4], false)
    );
    assert!(check_outputs(&[out], 1.0, STEP).is_empty());
}

#[test]
fn shutdown_and_interrupt() {
    // A clean end from STANDBY stays STANDBY; an interruption in INIT latches ESTOP.
    let mut r = R::new(None).standby();
    let out = r.sup.shutdown(r.t, "done", true);
    assert_eq!(
        (out.state, out.mode, out.fault),
        (State::Standby, Mode::Safe, Fault::None)
    );
    let mut r = R::new(None);
    let out = r.sup.interrupt(0.0, "SIGINT");
    assert_eq!((out.state, out.fault), (State::Estop, Fault::Interrupted));
    // A latched ESTOP keeps its code on a clean end.
    let out = r.sup.shutdown(0.0, "done", true);
    assert_eq!((out.state, out.fault), (State::Estop, Fault::Interrupted));
    // After a clean end in ACTIVE at full speed, a re-arm starts from zero.
    let mut r = R::new(None).active();
    for _ in 0..4 {
        r.period_cmd(&[1.0; 4]);
    }
    let out = r.sup.shutdown(r.t, "done", true);
    assert_eq!((out.state, out.speeds), (State::Standby, [0.0; 4]));
    assert!(r.sup.arm(r.t));
    let out = r.sup.step(Some(&[1.0; 4]), Some(r.t), r.t);
    assert_eq!(out.speeds, [STEP; 4]);
}

#[test]
fn drain_events_takes_them_once() {
    let mut r = R::new(None).active();
    let n = r.sup.events().len();
    assert!(n >= 2);
    let all = r.sup.events().to_vec();
    let drained = r.sup.drain_events();
    assert_eq!(drained, all);
    assert!(r.sup.events().is_empty());
    assert!(r.sup.drain_events().is_empty());
    r.sup.disarm(r.t);
    let d = r.sup.drain_events();
    assert_eq!(d.len(), 1);
    assert_eq!((d[0].old, d[0].new), (State::Active, State::Standby));
}

// ------------------------------------------------------------------------- the test oracle

fn out(mode: Mode, state: State, speeds: [f64; 4]) -> Output {
    Output {
        mode,
        speeds,
        state,
        fault: Fault::None,
        limited: false,
        rx_valid_mask: 0,
    }
}

#[test]
fn check_outputs_finds_each_kind_of_violation() {
    // The property tests rely on this oracle; it must see every violation and nothing else.
    let safe = out(Mode::Safe, State::Standby, [0.0; 4]);
    let act = |v: [f64; 4]| out(Mode::Active, State::Active, v);
    let ok = [
        safe,
        act([0.25, -0.25, 0.0, 0.125]),
        act([0.5, -0.5, 0.25, 0.375]),
        act([0.75, -0.75, 0.5, 0.625]),
        act([1.0, -1.0, 0.75, 0.875]),
        safe,
        act([-0.25, 0.0, 0.0, 0.0]),
    ];
    assert_eq!(check_outputs(&ok, 1.0, STEP), Vec::<String>::new());
    let one = |seq: &[Output], needle: &str| {
        let p = check_outputs(seq, 1.0, STEP);
        assert_eq!(p.len(), 1, "{needle}: {p:?}");
        assert!(p[0].contains(needle), "{needle}: {p:?}");
    };
    // Beyond v_max (checked with a step from the same value, so only the range fails).
    one(
        &[act([1.0, 0.0, 0.0, 1.0]), act([1.0, 0.0, 0.0, 1.125])],
        "outside ±1",
    );
    one(&[act([0.0, 0.0, -1.125, 0.0])], "outside ±1");
    one(&[act([0.0, f64::NAN, 0.0, 0.0])], "outside ±1");
    // Nonzero in SAFE.
    one(
        &[out(Mode::Safe, State::Fault, [0.0, 0.0, 0.0, 1e-9])],
        "nonzero",
    );
    // ACTIVE mode outside ACTIVE.
    one(
        &[out(Mode::Active, State::Standby, [0.0; 4])],
        "mode ACTIVE in STANDBY",
    );
    // A step beyond max_step between ACTIVE outputs, down or up.
    one(
        &[act([0.5, 0.0, 0.0, 0.0]), act([0.125, 0.0, 0.0, 0.0])],
        "speed step 0.375",
    );
    one(&[act([0.0; 4]), act([0.0, 0.0, 0.0, 0.375])], "speed step");
    // The first ACTIVE command after SAFE, beyond max_step.
    one(&[safe, act([0.0, -0.375, 0.0, 0.0])], "first ACTIVE");
    // A jump from SAFE to a large ACTIVE command is one problem, not a speed step.
    let p = check_outputs(&[safe, act([0.5; 4])], 1.0, STEP);
    assert_eq!(p.len(), 1, "{p:?}");
}

/// The limiter's independent re-check catches every way a broken limiter could be wrong: no
/// clamp, a rate limit exceeded, a non-finite entry; each at 1e-9 beyond its bound, not at it.
#[test]
fn the_independent_check_catches_a_broken_limiter() {
    let (vmax, step) = (0.3, 0.2);
    let prev = [0.1, -0.1, 0.0, 0.0];
    assert_eq!(
        verify_command(&[0.3, -0.1, 0.2, -0.2], &prev, vmax, step),
        None
    );
    assert_eq!(verify_command(&prev, &prev, vmax, step), None);
    let bad: [([f64; N_OUT], &str); 5] = [
        ([0.3 + 2e-9, 0.0, 0.0, 0.0], "outside"),  // not clamped
        ([0.0, -0.3 - 2e-9, 0.0, 0.0], "outside"), // not clamped, negative side
        ([0.1, -0.1, 0.0, 0.2 + 2e-9], "moved"),   // rate limit broken within v_max
        ([0.1, -0.1, -0.2 - 2e-9, 0.0], "moved"),
        ([0.1, -0.1, f64::NAN, 0.0], "outside"), // non-finite
    ];
    for (v, why) in bad {
        let got = verify_command(&v, &prev, vmax, step);
        assert!(
            got.as_deref().is_some_and(|m| m.contains(why)),
            "{v:?}: {got:?}"
        );
    }
    let at_edge = [0.3, -0.3 + 1e-12, 0.2, -0.2];
    assert_eq!(
        verify_command(&at_edge, &[0.1, -0.1, 0.0, 0.0], vmax, step),
        None
    );
    // Exactly at the slack (the same float expressions as the check): still allowed.
    let at_slack = [vmax + 1e-9, 0.0, step + 1e-9, 0.0];
    assert_eq!(
        verify_command(&at_slack, &[0.3, 0.0, 0.0, 0.0], vmax, step),
        None
    );
}
