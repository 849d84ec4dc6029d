//! Arbitrary bytes → a sequence of events fed to the safety supervisor the way the host
//! feeds it (`Host::on_frame`: `Codec::decode`, then `Supervisor::on_frame`; `Host::tick`:
//! `Supervisor::step`, then `Protocol::command_frames`), on a monotone injected clock.
//!
//! The first three bytes pick the configuration (`Protocol::supervisor_config`): period
//! 5/10/20 ms, v_max in (0, 0.5] m/s (the host refuses more than the DBC range), a_max
//! 1..=50 m/s², and no / a 50 ms / a 200 ms operator heartbeat. Then each event is an
//! opcode byte and its operands: a period of valid sensor frames (moving or fuzzed values,
//! fuzzed QUALITY and fault bits, optionally one frame corrupted) then a tick; a single
//! frame of any DBC message with fuzzed raw values and a valid CRC (own ids included);
//! an arbitrary frame (any id, length 0..=255, flags); an operator frame (request 0..=15,
//! e-stop, fresh or repeated counter); a clock advance; a tick with the current controller
//! command (finite, huge, NaN/inf, wrong length or none; inputs time late or not);
//! `check_timeouts`; the operator API (`reset`, `arm`, `disarm`, `estop`); `shutdown`.
//!
//! Invariants checked after every event (only what supervisor.rs guarantees):
//! * no panic (including no overflow panic: fuzz builds have debug assertions);
//! * every output: speeds finite and within ±v_max; SAFE ⇒ exactly zero; mode ACTIVE ⇔
//!   state ACTIVE; state and fault equal the supervisor's; consecutive outputs obey
//!   `check_outputs` (rate limit a_max·period, the first ACTIVE command from zero);
//! * the output always encodes (`command_frames` is Ok: the host would abort otherwise)
//!   and its HOST_STATUS carries the state and fault code;
//! * a latched state (FAULT/ESTOP) stays latched until a reset (`reset()` or an accepted
//!   OPERATOR_CMD with REQUEST=3); ESTOP stays ESTOP; the fault code does not change while
//!   the latched state does not; fault code ≠ NONE exactly when latched;
//! * ACTIVE is entered only from STANDBY by an arm (`arm()` or an accepted REQUEST=1);
//!   STANDBY is entered from INIT only by a tick with every input valid.
#![no_main]

mod reader;

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use reader::Reader;
use taps_deploy::codec::{crc8_autosar, CanFrame, Decoded, MAX_SIGNALS};
use taps_deploy::protocol::{Protocol, N_SENSORS};
use taps_deploy::supervisor::{check_outputs, Fault, Mode, Output, State, Supervisor, N_OUT};

const MAX_EVENTS: usize = 4000;

fn protocol() -> &'static Protocol {
    static P: OnceLock<Protocol> = OnceLock::new();
    P.get_or_init(|| match Protocol::new() {
        Ok(p) => p,
        Err(e) => panic!("the shipped DBC does not parse: {e}"),
    })
}

/// What an event was allowed to do to the state machine.
#[derive(Default, Clone, Copy)]
struct Allowed {
    reset: bool,
    arm: bool,
    tick: bool,
}

struct Rig {
    p: Protocol,
    sup: Supervisor,
    t: f64,
    k: u64,
    cmd: Option<Vec<f64>>,
    prev_out: Output,
    v_max: f64,
    max_step: f64,
    op_request: usize,
    op_estop: usize,
}

impl Rig {
    /// Host::on_frame: decode, then the supervisor's receive checks.
    fn feed(&mut self, f: &CanFrame) -> Allowed {
        let mut allowed = Allowed::default();
        let before = (self.sup.state(), self.sup.fault());
        let d: Option<Decoded> = self.p.codec.decode(f);
        if let Some(d) = d {
            let accepted = self.sup.on_frame(&d, self.t);
            if accepted && d.msg == self.p.operator {
                let estop = d.raw[self.op_estop] != 0;
                allowed.reset = !estop && d.raw[self.op_request] == 3;
                allowed.arm = !estop && d.raw[self.op_request] == 1;
            }
        }
        self.check_state(before, allowed);
        allowed
    }

    fn check_state(&self, (before, before_fault): (State, Fault), allowed: Allowed) {
        let now = self.sup.state();
        let fault = self.sup.fault();
        assert_eq!(
            now.latched(),
            fault != Fault::None,
            "state {} with fault code {}",
            now.name(),
            fault.name()
        );
        if before.latched() && !allowed.reset {
            assert!(
                now.latched(),
                "{} left without a reset, to {}",
                before.name(),
                now.name()
            );
            if before == State::Estop {
                assert_eq!(now, State::Estop, "ESTOP left without a reset");
            }
            if now == before {
                assert_eq!(fault, before_fault, "fault code changed while latched");
            }
        }
        if now == State::Active && before != State::Active {
            assert!(
                allowed.arm && before == State::Standby,
                "ACTIVE entered from {} without an arm",
                before.name()
            );
        }
        if now == State::Standby && before == State::Init {
            assert!(allowed.tick, "STANDBY entered from INIT outside a tick");
            assert!(
                self.sup.inputs_valid(self.t),
                "STANDBY with an invalid input"
            );
        }
    }

    fn check_output(&mut self, out: &Output) {
        assert_eq!(out.state, self.sup.state());
        assert_eq!(out.fault, self.sup.fault());
        for &v in &out.speeds {
            assert!(v.is_finite(), "non-finite speed in {out:?}");
            assert!(
                v.abs() <= self.v_max + 1e-9,
                "speed beyond v_max {} in {out:?}",
                self.v_max
            );
        }
        assert_eq!(
            out.mode == Mode::Active,
            out.state == State::Active,
            "{out:?}"
        );
        if out.mode == Mode::Safe {
            assert_eq!(out.speeds, [0.0; N_OUT], "nonzero SAFE speeds");
        }
        let problems = check_outputs(&[self.prev_out, *out], self.v_max, self.max_step);
        assert!(
            problems.is_empty(),
            "{problems:?}: {:?} then {out:?}",
            self.prev_out
        );
        self.prev_out = *out;
        // What the host sends next: it must encode (else Host::tick returns Err).
        match self.p.command_frames(out, 0.001, 0) {
            Ok(frames) => {
                let st = self.p.host_status_of(&frames[1]);
                assert_eq!(st, Some((out.state as u8, out.fault as u8)));
                let sent = self.p.sent_speeds(&frames[0]);
                assert!(sent.is_some_and(|(m, _)| m == out.mode as u8));
            }
            Err(e) => panic!("the supervised output does not encode: {e} ({out:?})"),
        }
    }

    fn step(&mut self, inputs_time: Option<f64>) {
        let before = (self.sup.state(), self.sup.fault());
        let cmd = self.cmd.clone();
        let out = self.sup.step(cmd.as_deref(), inputs_time, self.t);
        self.check_state(
            before,
            Allowed {
                tick: true,
                ..Allowed::default()
            },
        );
        self.check_output(&out);
    }

    fn moving_sensors(&self) -> [f64; N_SENSORS] {
        let mut s = [0.0; N_SENSORS];
        let k = self.k as f64;
        for (i, v) in s.iter_mut().enumerate() {
            *v = 0.1 * (k * 0.37 + i as f64).sin();
        }
        s
    }

    /// A frame of message `msg` with the given raw values (masked to each signal) and counter,
    /// with a valid CRC.
    fn forge(&self, msg: usize, raw: &[u32; MAX_SIGNALS], counter: u8) -> CanFrame {
        let Some(spec) = self.p.codec.spec(msg) else {
            return CanFrame::default();
        };
        let mut w = 0u64;
        for (i, s) in spec.signals.iter().enumerate() {
            let r = if i == spec.counter {
                u64::from(counter)
            } else if i == spec.crc {
                0
            } else {
                u64::from(raw[i])
            };
            w |= (r & ((1u64 << s.size) - 1)) << s.start;
        }
        let mut data = w.to_le_bytes();
        data[0] = crc8_autosar(&data);
        CanFrame::new(spec.id, &data)
    }
}

fn any_frame(r: &mut Reader, p: &Protocol) -> CanFrame {
    let flags = r.u8();
    let n = p.codec.messages().len();
    let id = match (flags >> 2) & 3 {
        0 | 1 => p.codec.messages()[usize::from(r.u8()) % n].id,
        2 => u32::from(r.u16() & 0x7FF),
        _ => r.u32(),
    };
    let len = r.u8();
    let len = if flags & 0x10 != 0 { 8 } else { len };
    let mut data = [0u8; 8];
    for d in &mut data {
        *d = r.u8();
    }
    CanFrame {
        id,
        len,
        data,
        extended: flags & 0x60 == 0x60,
        special: flags & 0x80 != 0 && flags & 0x40 == 0,
    }
}

fn command(r: &mut Reader) -> Option<Vec<f64>> {
    match r.u8() % 8 {
        0 => None,
        1 => Some(
            (0..usize::from(r.u8() % 8))
                .map(|_| f64::from(r.u8()) / 100.0)
                .collect(),
        ),
        2 => Some((0..N_OUT).map(|_| f64::from_bits(r.u64())).collect()),
        3 => Some(vec![f64::NAN, 0.0, f64::INFINITY, -f64::INFINITY]),
        4 => Some(
            (0..N_OUT)
                .map(|_| f64::from(r.u16() as i16) * 1e-2)
                .collect(),
        ),
        _ => Some(
            (0..N_OUT)
                .map(|_| f64::from(r.u16() as i16) * 1e-5)
                .collect(),
        ),
    }
}

fuzz_target!(|bytes: &[u8]| {
    let mut r = Reader(bytes);
    let p = protocol().clone();
    let period = [0.005, 0.01, 0.02][usize::from(r.u8() % 3)];
    let v_max = f64::from(1 + r.u8() % 100) * 0.005;
    let a_max = f64::from(1 + r.u8() % 50);
    let op_timeout = match r.u8() % 3 {
        0 => None,
        1 => Some(0.05),
        _ => Some(0.2),
    };
    let cfg = p.supervisor_config(period, v_max, a_max, op_timeout);
    let max_step = cfg.max_step();
    let sup = match Supervisor::new(cfg) {
        Ok(s) => s,
        Err(e) => panic!("the protocol's config is refused: {e}"),
    };
    let op_spec = p.codec.spec(p.operator).expect("OPERATOR_CMD in the codec");
    let op_request = op_spec.signal("REQUEST").expect("REQUEST");
    let op_estop = op_spec.signal("ESTOP").expect("ESTOP");
    let mut rig = Rig {
        p,
        sup,
        t: 0.0,
        k: 0,
        cmd: Some(vec![0.05, -0.05, 0.02, 0.0]),
        prev_out: Output {
            mode: Mode::Safe,
            speeds: [0.0; N_OUT],
            state: State::Init,
            fault: Fault::None,
            limited: false,
            rx_valid_mask: 0,
        },
        v_max,
        max_step,
        op_request,
        op_estop,
    };
    let mut last_op_frame: Option<CanFrame> = None;

    for _ in 0..MAX_EVENTS {
        if r.empty() {
            break;
        }
        match r.u8() % 14 {
            // A period of valid sensor frames, then a tick (the common case, twice the weight).
            0..=3 => {
                let op = r.u8();
                let mut s = rig.moving_sensors();
                let (mut quality, mut faults) = (15u8, [0u8; 4]);
                if op & 1 != 0 {
                    for v in &mut s {
                        *v = f64::from(r.u16() as i16) * 1e-3;
                    }
                }
                if op & 2 != 0 {
                    quality = r.u8() & 0x0F;
                    faults = [r.u8() & 0x0F, 0, 0, 0];
                }
                let frames = rig.p.sensor_frames(&s, quality, faults, true);
                let mut frames = frames.expect("clipped sensor frames encode");
                if op & 4 != 0 {
                    let i = usize::from(r.u8() % 7);
                    let bit = r.u8();
                    frames[i].data[usize::from(bit / 8 % 8)] ^= 1 << (bit % 8);
                }
                let skip = if op & 8 != 0 {
                    usize::from(r.u8() % 8)
                } else {
                    7
                };
                for (i, f) in frames.iter().enumerate() {
                    if i != skip {
                        rig.feed(f);
                    }
                }
                rig.step(Some(rig.t));
                rig.t += period;
                rig.k += 1;
            }
            // One frame of any DBC message, fuzzed raw values, valid CRC.
            4 => {
                let n = rig.p.codec.messages().len();
                let msg = usize::from(r.u8()) % n;
                let counter = r.u8() & 0x0F;
                let mut raw = [0u32; MAX_SIGNALS];
                for v in &mut raw {
                    *v = r.u32();
                }
                let f = rig.forge(msg, &raw, counter);
                rig.feed(&f);
            }
            // An arbitrary frame.
            5 => {
                let f = any_frame(&mut r, &rig.p);
                rig.feed(&f);
            }
            // An operator frame: fresh (next counter), repeated, or forged with any request.
            6 | 7 => {
                let b = r.u8();
                let request = b & 0x0F;
                let estop = b & 0x70 == 0x70;
                let f = if b & 0x80 != 0 {
                    last_op_frame
                } else if request <= 4 {
                    rig.p.operator_frame(request, estop).ok()
                } else {
                    let mut raw = [0u32; MAX_SIGNALS];
                    raw[rig.op_request] = u32::from(request);
                    raw[rig.op_estop] = u32::from(estop);
                    Some(rig.forge(rig.p.operator, &raw, r.u8() & 0x0F))
                };
                if let Some(f) = f {
                    rig.feed(&f);
                    last_op_frame = Some(f);
                }
            }
            // The clock advances (up to 6.5 s; often a fraction of a period).
            8 => {
                let b = r.u8();
                rig.t += if b & 1 == 0 {
                    f64::from(b >> 1) * period / 16.0
                } else {
                    f64::from(r.u16()) * 1e-4
                };
            }
            // A tick with a new controller command; inputs on time, late, or unknown.
            9 => {
                rig.cmd = command(&mut r);
                let b = r.u8();
                let inputs_time = match b % 4 {
                    0 => None,
                    1 => Some(rig.t - f64::from(b) * period / 64.0),
                    _ => Some(rig.t),
                };
                rig.step(inputs_time);
                rig.t += period;
                rig.k += 1;
            }
            10 => {
                let before = (rig.sup.state(), rig.sup.fault());
                rig.sup.check_timeouts(rig.t);
                rig.check_state(before, Allowed::default());
            }
            // The operator API called directly.
            11 => {
                let before = (rig.sup.state(), rig.sup.fault());
                let mut allowed = Allowed::default();
                match r.u8() % 4 {
                    0 => {
                        rig.sup.reset(rig.t);
                        allowed.reset = true;
                    }
                    1 => {
                        rig.sup.arm(rig.t);
                        allowed.arm = true;
                    }
                    2 => rig.sup.disarm(rig.t),
                    _ => rig.sup.estop(rig.t, "fuzz e-stop", Fault::OperatorEstop),
                }
                rig.check_state(before, allowed);
            }
            // Shutdown (clean or interrupted): SAFE, carrying the real state.
            12 => {
                let clean = r.u8() & 1 == 0;
                let before = (rig.sup.state(), rig.sup.fault());
                let out = rig.sup.shutdown(rig.t, "fuzz shutdown", clean);
                rig.check_state(before, Allowed::default());
                assert_eq!(out.mode, Mode::Safe);
                if before.0.latched() {
                    assert_eq!((out.state, out.fault), before);
                } else if !clean {
                    assert_eq!((out.state, out.fault), (State::Estop, Fault::Interrupted));
                }
                rig.check_output(&out);
            }
            // A tick without frames (silence), keeping the command.
            _ => {
                rig.step(Some(rig.t));
                rig.t += period;
                rig.k += 1;
            }
        }
    }
});
