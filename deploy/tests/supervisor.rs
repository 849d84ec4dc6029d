//! Supervisor: every transition, every fault class → SAFE within a bounded number of
//! periods, the reset/re-arm fix, the shutdown status, and property tests of the outputs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use taps_deploy::codec::{crc8_autosar, CanFrame};
use taps_deploy::protocol::Protocol;
use taps_deploy::supervisor::{
    check_outputs, limit_command, Fault, Mode, Output, State, Supervisor,
};

const DT: f64 = 0.01;

struct Rig {
    p: Protocol,
    sup: Supervisor,
    t: f64,
    k: u64,
    outs: Vec<Output>,
}

impl Rig {
    fn new(operator_timeout: Option<f64>) -> Self {
        let p = Protocol::new().unwrap();
        let sup = Supervisor::new(p.supervisor_config(DT, 0.3, 20.0, operator_timeout)).unwrap();
        Self {
            p,
            sup,
            t: 0.0,
            k: 0,
            outs: Vec::new(),
        }
    }

    fn sensors(&self) -> [f64; 17] {
        let mut s = [0.0; 17];
        let k = self.k as f64;
        for (i, v) in s.iter_mut().enumerate() {
            // Moving values (never frozen), well inside the ranges.
            *v = 0.1 * ((k * 0.37 + i as f64).sin());
        }
        s
    }

    fn good_frames(&mut self) -> [CanFrame; 7] {
        let s = self.sensors();
        self.p.sensor_frames(&s, 15, [0; 4], true).unwrap()
    }

    fn feed(&mut self, f: &CanFrame) -> bool {
        match self.p.codec.decode(f) {
            Some(d) => self.sup.on_frame(&d, self.t),
            None => false,
        }
    }

    /// One period: the given frames, then the controller command, then time advances.
    fn period_with(&mut self, frames: &[CanFrame], cmd: Option<&[f64]>) -> Output {
        for f in frames {
            self.feed(f);
        }
        let out = self.sup.step(cmd, Some(self.t), self.t);
        self.outs.push(out);
        self.t += DT;
        self.k += 1;
        out
    }

    fn period(&mut self) -> Output {
        let frames = self.good_frames();
        self.period_with(&frames, Some(&[0.05, -0.05, 0.02, 0.0]))
    }

    fn operator(&mut self, request: u8, estop: bool) -> bool {
        let f = self.p.operator_frame(request, estop).unwrap();
        self.feed(&f)
    }

    fn go_active(&mut self) {
        for _ in 0..3 {
            self.period();
        }
        assert_eq!(self.sup.state(), State::Standby);
        self.operator(1, false);
        assert_eq!(self.sup.state(), State::Active);
        self.period();
        assert_eq!(self.sup.state(), State::Active);
    }

    /// Periods until the output is SAFE with a latched state, running `f` for each period.
    fn periods_to_safe(&mut self, max: usize, mut f: impl FnMut(&mut Self) -> Output) -> usize {
        for n in 1..=max {
            let out = f(self);
            if out.mode == Mode::Safe && out.state.latched() {
                assert_eq!(out.speeds, [0.0; 4]);
                return n;
            }
        }
        panic!("not SAFE within {max} periods: {:?}", self.sup.events());
    }
}

/// A frame with one signal forced to a raw value (any, even out of range) and a valid CRC.
fn forge(p: &Protocol, f: &CanFrame, sig_name: &str, raw: i64) -> CanFrame {
    let d = p.codec.decode(f).unwrap();
    let spec = p.codec.spec(d.msg).unwrap();
    let s = &spec.signals[spec.signal(sig_name).unwrap()];
    let mut w = u64::from_le_bytes(f.data);
    let mask = ((1u64 << s.size) - 1) << s.start;
    w = (w & !mask) | (((raw as u64) << s.start) & mask);
    let mut data = w.to_le_bytes();
    data[0] = 0;
    data[0] = crc8_autosar(&data);
    CanFrame::new(f.id, &data)
}

fn corrupt_crc(f: &CanFrame) -> CanFrame {
    let mut g = *f;
    g.data[0] ^= 0x5A;
    g
}

#[test]
fn init_standby_active_standby() {
    let mut r = Rig::new(None);
    assert_eq!(r.sup.state(), State::Init);
    // Arm refused in INIT.
    r.operator(1, false);
    assert_eq!(r.sup.state(), State::Init);
    let out = r.period();
    assert_eq!(out.state, State::Standby);
    assert_eq!(out.mode, Mode::Safe);
    assert_eq!(out.rx_valid_mask, 0x7F);
    r.operator(1, false);
    assert_eq!(r.sup.state(), State::Active);
    let out = r.period();
    assert_eq!(out.mode, Mode::Active);
    // First ACTIVE command is rate limited from zero: a_max·dt = 0.2 m/s ≥ 0.05.
    assert_eq!(out.speeds, [0.05, -0.05, 0.02, 0.0]);
    r.operator(2, false);
    assert_eq!(r.sup.state(), State::Standby);
    assert_eq!(r.period().speeds, [0.0; 4]);
    assert!(check_outputs(&r.outs, 0.3, 0.2).is_empty());
}

#[test]
fn disarm_and_rearm_within_one_tick_keeps_the_rate_limit() {
    // Found by the proptest below: arm used to restart the limiter from zero, so the car saw
    // 0.2 then -0.159 m/s in consecutive ACTIVE frames.
    let mut r = Rig::new(None);
    r.go_active();
    let fr = r.good_frames();
    let out = r.period_with(&fr, Some(&[0.3, 0.0, 0.0, 0.0]));
    assert_eq!(out.speeds[0], 0.25);
    r.operator(2, false);
    r.operator(1, false);
    assert_eq!(r.sup.state(), State::Active);
    let fr = r.good_frames();
    let out = r.period_with(&fr, Some(&[-0.3, 0.0, 0.0, 0.0]));
    assert!((out.speeds[0] - 0.05).abs() < 1e-12, "{:?}", out.speeds);
    assert!(check_outputs(&r.outs, 0.3, 0.2).is_empty());
}

#[test]
fn clamp_rate_limit_and_independent_check() {
    let mut r = Rig::new(None);
    r.go_active();
    let frames = r.good_frames();
    let out = r.period_with(&frames, Some(&[1.0, -1.0, 0.29, 0.0]));
    // From the previous command (0.05, -0.05, 0.02, 0) by at most 0.2 per period, within ±0.3.
    let want = limit_command(&[1.0, -1.0, 0.29, 0.0], &[0.05, -0.05, 0.02, 0.0], 0.3, 0.2);
    assert_eq!(out.speeds, want);
    assert!((out.speeds[0] - 0.25).abs() < 1e-12 && (out.speeds[1] + 0.25).abs() < 1e-12);
    assert!(out.limited);
    let frames = r.good_frames();
    let out = r.period_with(&frames, Some(&[1.0, -1.0, 0.29, 0.0]));
    assert_eq!(out.speeds[0], 0.3);
    assert!(r.sup.limited_count() >= 2);
    assert!(check_outputs(&r.outs, 0.3, 0.2).is_empty());
}

fn bound(name: &str, fault: Fault, max: usize, mut inject: impl FnMut(&mut Rig) -> Output) {
    let mut r = Rig::new(Some(0.05));
    // The operator heartbeat every period keeps ACTIVE alive.
    r.operator(0, false);
    r.go_active();
    let n = r.periods_to_safe(max, |r| {
        r.operator(0, false);
        inject(r)
    });
    assert_eq!(r.sup.fault(), fault, "{name}: {:?}", r.sup.events());
    assert!(n <= max, "{name}: {n} periods");
    assert!(check_outputs(&r.outs, 0.3, 0.2).is_empty(), "{name}");
}

#[test]
fn every_fault_class_gives_safe_within_its_bound() {
    // CRC: 3 bad frames (bad_frames_limit) of one input.
    bound("crc", Fault::BadFrames, 3, |r| {
        let mut fr = r.good_frames();
        fr[1] = corrupt_crc(&fr[1]);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    // Counter repeat: the same frame again.
    bound("counter repeat", Fault::BadFrames, 3, |r| {
        let fr = r.good_frames();
        let mut all = fr.to_vec();
        all.push(fr[2]);
        r.period_with(&all, Some(&[0.0; 4]))
    });
    // Counter jump: skip 3 counters of BODY_RATES each period.
    bound("counter jump", Fault::BadFrames, 3, |r| {
        for _ in 0..3 {
            r.p.codec.next_counter(r.p.sensor_msgs[1]);
        }
        let fr = r.good_frames();
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    // Silence: timeout 5 periods.
    bound("silence", Fault::Timeout, 7, |r| {
        r.period_with(&[], Some(&[0.0; 4]))
    });
    // Range one raw step beyond the edge, and QUALITY 0.
    bound("range", Fault::Range, 1, |r| {
        let mut fr = r.good_frames();
        fr[0] = forge(&r.p, &fr[0], "HEAVE", 30_001);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("range low", Fault::Range, 1, |r| {
        let mut fr = r.good_frames();
        fr[3] = forge(&r.p, &fr[3], "ACT_POS_1", -30_001);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("quality", Fault::Range, 1, |r| {
        let mut fr = r.good_frames();
        fr[0] = forge(&r.p, &fr[0], "QUALITY", 0);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("actuator fault bits", Fault::Actuator, 1, |r| {
        let mut fr = r.good_frames();
        fr[5] = forge(&r.p, &fr[5], "ACT_FAULTS_3", 4);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("frozen", Fault::Frozen, 10, |r| {
        let s = [1e-3; 17];
        let fr = r.p.sensor_frames(&s, 15, [0; 4], true).unwrap();
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("short frame", Fault::BadFrames, 3, |r| {
        let mut fr = r.good_frames();
        fr[4] = CanFrame::new(fr[4].id, &fr[4].data[..5]);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("foreign sender", Fault::ForeignSender, 1, |r| {
        let mut fr = r.good_frames().to_vec();
        let out = r.sup.step(Some(&[0.0; 4]), None, r.t);
        fr.push(r.p.command_frames(&out, 0.0, 0).unwrap()[0]);
        r.period_with(&fr, Some(&[0.0; 4]))
    });
    bound("controller error", Fault::ControllerError, 1, |r| {
        let fr = r.good_frames();
        r.period_with(&fr, None)
    });
    bound("nonfinite", Fault::OutputNonfinite, 1, |r| {
        let fr = r.good_frames();
        r.period_with(&fr, Some(&[0.0, f64::NAN, 0.0, 0.0]))
    });
    bound("shape", Fault::OutputShape, 1, |r| {
        let fr = r.good_frames();
        r.period_with(&fr, Some(&[0.0; 3]))
    });
    bound("late", Fault::OutputLate, 1, |r| {
        let fr = r.good_frames();
        for f in &fr {
            r.feed(f);
        }
        let out = r.sup.step(Some(&[0.0; 4]), Some(r.t - 2.0 * DT), r.t);
        r.outs.push(out);
        r.t += DT;
        r.k += 1;
        out
    });
    bound("operator e-stop", Fault::OperatorEstop, 1, |r| {
        r.operator(0, true);
        r.period()
    });
    bound("operator e-stop request", Fault::OperatorEstop, 1, |r| {
        r.operator(4, false);
        r.period()
    });
}

#[test]
fn operator_heartbeat_loss_and_bad_operator_frames() {
    // Heartbeat 0.05 s = 5 periods: the dead-man trips once no valid frame is that old.
    let mut r = Rig::new(Some(0.05));
    r.operator(0, false);
    r.go_active();
    let n = r.periods_to_safe(8, Rig::period);
    assert_eq!(r.sup.fault(), Fault::OperatorTimeout);
    assert!((5..=7).contains(&n), "{n}");
    // A bad-CRC OPERATOR_CMD is not dropped silently: it counts, and 3 of them invalidate.
    let mut r = Rig::new(Some(1.0));
    r.operator(0, false);
    r.go_active();
    let estop = r.p.operator_frame(0, true).unwrap();
    assert!(!r.feed(&corrupt_crc(&estop)));
    assert_eq!(r.sup.operator_frames_rejected(), 1);
    assert!(r
        .sup
        .events()
        .iter()
        .any(|e| e.reason.contains("operator frame rejected (CRC mismatch)")));
    assert_eq!(r.sup.state(), State::Active);
    for _ in 0..2 {
        let f = r.p.operator_frame(0, false).unwrap();
        r.feed(&corrupt_crc(&f));
    }
    assert_eq!(r.sup.state(), State::Fault);
    assert_eq!(r.sup.fault(), Fault::OperatorBadFrames);
    // With a heartbeat, arming needs a live operator input.
    let mut r = Rig::new(Some(0.05));
    for _ in 0..3 {
        r.period();
    }
    assert!(!r.sup.arm(r.t));
    assert_eq!(r.sup.state(), State::Standby);
}

#[test]
fn reset_and_rearm_then_a_second_fault_latches_again() {
    let mut r = Rig::new(None);
    r.go_active();
    r.operator(0, true); // e-stop level
    assert_eq!(r.sup.state(), State::Estop);
    assert_eq!(r.period().mode, Mode::Safe);
    r.operator(3, false); // reset
    assert_eq!(r.sup.state(), State::Init);
    assert_eq!(r.sup.fault(), Fault::None);
    r.period();
    assert_eq!(r.sup.state(), State::Standby);
    r.operator(1, false);
    assert_eq!(r.sup.state(), State::Active);
    let fr = r.good_frames();
    let out = r.period_with(&fr, None);
    assert_eq!(
        (out.state, out.fault),
        (State::Fault, Fault::ControllerError)
    );
    // FAULT keeps its first code; a later cause is one note.
    for _ in 0..2 {
        let out = r.sup.step(Some(&[0.0; 4]), None, r.t);
        let own = r.p.command_frames(&out, 0.0, 0).unwrap();
        r.period_with(&own, Some(&[0.0; 4]));
    }
    assert_eq!(r.sup.fault(), Fault::ControllerError);
    let notes = r
        .sup
        .events()
        .iter()
        .filter(|e| e.reason.starts_with("while latched"))
        .count();
    assert_eq!(notes, 1);
    r.operator(3, false);
    assert_eq!(r.sup.state(), State::Init);
}

#[test]
fn shutdown_carries_the_real_state() {
    let mut r = Rig::new(None);
    r.go_active();
    let out = r.sup.shutdown(r.t, "scenario done", true);
    assert_eq!(
        (out.state, out.fault, out.mode),
        (State::Standby, Fault::None, Mode::Safe)
    );
    let mut r = Rig::new(None);
    r.go_active();
    let fr = r.good_frames();
    r.period_with(&fr, None);
    let out = r.sup.shutdown(r.t, "latched", false);
    assert_eq!(
        (out.state, out.fault),
        (State::Fault, Fault::ControllerError)
    );
    let mut r = Rig::new(None);
    r.go_active();
    let out = r.sup.interrupt(r.t, "SIGTERM");
    assert_eq!((out.state, out.fault), (State::Estop, Fault::Interrupted));
}

#[test]
fn input_recovers_after_good_frames_in_init() {
    let mut r = Rig::new(None);
    for _ in 0..3 {
        let mut fr = r.good_frames();
        fr[2] = corrupt_crc(&fr[2]);
        r.period_with(&fr, Some(&[0.0; 4]));
    }
    assert_eq!(r.sup.state(), State::Init);
    for _ in 0..4 {
        r.period();
        assert_eq!(r.sup.state(), State::Init);
    }
    r.period();
    assert_eq!(r.sup.state(), State::Standby);
}

#[derive(Debug, Clone)]
enum Ev {
    Good,
    Silent,
    BadCrc(usize),
    Range,
    Operator(u8, bool),
    Cmd([f64; 4]),
    NanCmd,
}

fn ev() -> impl Strategy<Value = Ev> {
    prop_oneof![
        6 => Just(Ev::Good),
        1 => Just(Ev::Silent),
        1 => (0usize..7).prop_map(Ev::BadCrc),
        1 => Just(Ev::Range),
        2 => (0u8..5, proptest::bool::weighted(0.05)).prop_map(|(r, e)| Ev::Operator(r, e)),
        3 => proptest::array::uniform4(-2.0f64..2.0).prop_map(Ev::Cmd),
        1 => Just(Ev::NanCmd),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn outputs_always_safe_and_limited(evs in proptest::collection::vec(ev(), 1..300)) {
        let mut r = Rig::new(None);
        let mut cmd = [0.0; 4];
        for e in &evs {
            let before = r.sup.state();
            let out = match e {
                Ev::Good => {
                    let fr = r.good_frames();
                    r.period_with(&fr, Some(&cmd))
                }
                Ev::Silent => r.period_with(&[], Some(&cmd)),
                Ev::BadCrc(i) => {
                    let mut fr = r.good_frames();
                    fr[*i] = corrupt_crc(&fr[*i]);
                    r.period_with(&fr, Some(&cmd))
                }
                Ev::Range => {
                    let mut fr = r.good_frames();
                    fr[0] = forge(&r.p, &fr[0], "PITCH", 7000);
                    r.period_with(&fr, Some(&cmd))
                }
                Ev::Operator(req, estop) => {
                    r.operator(*req, *estop);
                    if *req != 3 && before.latched() {
                        prop_assert!(r.sup.state().latched());
                    }
                    continue;
                }
                Ev::Cmd(c) => {
                    cmd = *c;
                    continue;
                }
                Ev::NanCmd => {
                    let fr = r.good_frames();
                    r.period_with(&fr, Some(&[f64::NAN; 4]))
                }
            };
            // Outside ACTIVE exactly zero; ACTIVE only in ACTIVE.
            prop_assert_eq!(out.mode == Mode::Active, out.state == State::Active);
            // A latched state stays latched without an operator reset.
            if before.latched() { prop_assert!(out.state.latched()); }
        }
        let problems = check_outputs(&r.outs, 0.3, 0.2);
        prop_assert!(problems.is_empty(), "{:?}", problems);
    }
}

#[test]
fn a_flapping_input_keeps_a_bounded_history_and_the_first_latch() {
    use taps_deploy::supervisor::EVENTS_KEPT;
    let mut r = Rig::new(None);
    // While the car waits in INIT for its first input, another comes and goes: each gap times it
    // out, and each burst makes it valid again. Before, every one of those events was kept.
    let cmd = [0.0; 4];
    let mut cycles = 0;
    while r.sup.events_dropped() == 0 && cycles < 20_000 {
        for on in [true, false] {
            for _ in 0..8 {
                let frames = r.good_frames();
                let n = if on { 7 } else { 6 };
                r.period_with(&frames[1..n], Some(&cmd));
            }
        }
        cycles += 1;
    }
    assert_eq!(r.sup.state(), State::Init);
    assert!(
        r.sup.events_dropped() > 0,
        "{} events in {cycles} cycles",
        r.sup.events().len()
    );
    for _ in 0..100 {
        let frames = r.good_frames();
        r.period_with(&frames[1..], Some(&cmd));
    }
    let kept = r.sup.events().len();
    assert_eq!(kept, EVENTS_KEPT + 1);
    assert!(r.sup.events()[EVENTS_KEPT].reason.contains("history full"));
    // The state machine is the same without the history: it still arms, and a fault latches.
    r.go_active();
    let dropped = r.sup.events_dropped();
    assert!(dropped > 0);
    r.periods_to_safe(50, |r| r.period_with(&[], Some(&cmd)));
    let last = r.sup.events().last().unwrap();
    assert_eq!(
        (last.new, last.fault),
        (State::Fault, Fault::Timeout),
        "{last:?}"
    );
    assert_eq!(r.sup.events().len(), kept + 1); // the latch, and nothing else
}
