//! Tests of the nonlinear plant: agreement with the linear plant at small
//! amplitude, tyre lift-off, lateral acceleration, limits, dead time, validation
//! and determinism.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::DVector;
use taps_env_core::model::{NX, PH, TH, UP, UPD, Z, ZW};
use taps_env_core::nonlinear::{NonlinearCar, NonlinearParams, NonlinearReport};
use taps_env_core::rng::Rng;
use taps_env_core::{DiscreteModel, EnvError, RoadHold};

const DT: f64 = 0.01;

/// Road heights under the four wheels at time t. `left` and `right` map a
/// longitudinal road position to a height; the front axle is at `v t`, the rear
/// one a wheelbase behind.
fn contact(
    p: &NonlinearParams,
    t: f64,
    left: &dyn Fn(f64) -> f64,
    right: &dyn Fn(f64) -> f64,
) -> [f64; 4] {
    let v = p.base.speed;
    let sf = v * t;
    let sr = sf - p.base.wheelbase();
    [left(sf), right(sf), left(sr), right(sr)]
}

/// A raised-cosine bump of height `h` and length `len` starting at `s0`.
fn bump(h: f64, len: f64, s0: f64) -> impl Fn(f64) -> f64 {
    move |s| {
        let r = s - s0;
        if (0.0..=len).contains(&r) {
            0.5 * h * (1.0 - (std::f64::consts::TAU * r / len).cos())
        } else {
            0.0
        }
    }
}

/// The linear plant `x⁺ = A_d x + B_d u + D_k w_k + D_{k+1} w_{k+1}` (FOH road).
struct Linear {
    m: DiscreteModel,
    dk: nalgebra::DMatrix<f64>,
    dk1: nalgebra::DMatrix<f64>,
    x: DVector<f64>,
}

impl Linear {
    fn new(p: &NonlinearParams) -> Self {
        let m = DiscreteModel::new(&p.base, DT).unwrap();
        let (dk, dk1) = m.road_weights(RoadHold::Foh);
        Self {
            m,
            dk,
            dk1,
            x: DVector::zeros(NX),
        }
    }

    fn step(&mut self, u: [f64; 4], wk: [f64; 4], wk1: [f64; 4]) {
        let u = DVector::from_column_slice(&u);
        let wk = DVector::from_column_slice(&wk);
        let wk1 = DVector::from_column_slice(&wk1);
        self.x = &self.m.ad * &self.x + &self.m.bd * u + &self.dk * wk + &self.dk1 * wk1;
    }

    fn outputs(&self) -> DVector<f64> {
        &self.m.c * &self.x
    }
}

fn params_with_speed(speed: f64) -> NonlinearParams {
    let mut p = NonlinearParams::default();
    p.base.speed = speed;
    p
}

#[test]
fn small_amplitude_agrees_with_linear_plant() {
    // Tolerance: every state and output within 2% of that signal's peak over the run.
    const TOL: f64 = 0.02;
    let p = NonlinearParams::default();
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    car.reset([0.0; 4], 1);
    let mut lin = Linear::new(&p);
    let amp = 0.001;
    let sine = move |s: f64| {
        if s > 0.0 {
            amp * (std::f64::consts::TAU * s / 1.0).sin()
        } else {
            0.0
        }
    };
    let flat = |_: f64| 0.0;
    let mut rng = Rng::new(7);
    let (mut u, mut target) = ([0.0; 4], [0.0; 4]);
    let steps = 500;
    let mut peak = [0.0f64; NX];
    let mut err = [0.0f64; NX];
    let mut ypeak = [0.0f64; 6];
    let mut yerr = [0.0f64; 6];
    for k in 0..steps {
        // Random targets in ±2 mm, redrawn every 0.25 s and approached smoothly.
        if k % 25 == 0 {
            for t in &mut target {
                *t = 0.002 * (2.0 * rng.uniform_open() - 1.0);
            }
        }
        for j in 0..4 {
            u[j] += 0.2 * (target[j] - u[j]);
        }
        let wk = contact(&p, k as f64 * DT, &sine, &flat);
        let wk1 = contact(&p, (k + 1) as f64 * DT, &sine, &flat);
        let rep = car.step(u, wk, wk1);
        lin.step(u, wk, wk1);
        assert_eq!(rep.lift_off, [false; 4], "step {k}");
        assert_eq!(rep.end_stop, [false; 4], "step {k}");
        assert_eq!(
            rep.actuator_limited, [false; 4],
            "step {k}: limits must not be hit"
        );
        let xs = car.state();
        for i in 0..NX {
            peak[i] = peak[i].max(lin.x[i].abs());
            err[i] = err[i].max((xs[i] - lin.x[i]).abs());
        }
        let (yn, yl) = (car.outputs(), lin.outputs());
        for i in 0..6 {
            ypeak[i] = ypeak[i].max(yl[i].abs());
            yerr[i] = yerr[i].max((yn[i] - yl[i]).abs());
        }
    }
    let mut worst = 0.0f64;
    for i in 0..NX {
        assert!(peak[i] > 0.0, "state {i} never moved");
        let rel = err[i] / peak[i];
        worst = worst.max(rel);
        assert!(
            rel < TOL,
            "state {i}: max error {:.3e} vs peak {:.3e} ({rel:.2e})",
            err[i],
            peak[i]
        );
    }
    for i in 0..6 {
        let rel = yerr[i] / ypeak[i];
        worst = worst.max(rel);
        assert!(rel < TOL, "output {i}: relative error {rel:.2e}");
    }
    println!("small-amplitude agreement: worst relative error {worst:.3e} (tolerance {TOL})");
}

/// Runs a bump over both tracks; returns the reports and states after each step.
fn run_bump(
    p: &NonlinearParams,
    h: f64,
    len: f64,
    steps: usize,
) -> (Vec<NonlinearReport>, Vec<[f64; NX]>, Vec<[f64; 4]>) {
    let mut car = NonlinearCar::new(p, DT).unwrap();
    car.reset([0.0; 4], 0);
    let road = bump(h, len, 0.1);
    let mut reps = Vec::new();
    let mut xs = Vec::new();
    let mut ws = Vec::new();
    for k in 0..steps {
        let wk = contact(p, k as f64 * DT, &road, &road);
        let wk1 = contact(p, (k + 1) as f64 * DT, &road, &road);
        reps.push(car.step([0.0; 4], wk, wk1));
        xs.push(car.state());
        ws.push(wk1);
    }
    (reps, xs, ws)
}

/// The linear plant on the same bump: the first step at which its tyre force
/// deviation goes below −F0, and the highest front wheel.
fn linear_bump(
    p: &NonlinearParams,
    h: f64,
    len: f64,
    steps: usize,
    f0: f64,
) -> (Option<usize>, f64) {
    let mut lin = Linear::new(p);
    let road = bump(h, len, 0.1);
    let (mut first, mut top) = (None, f64::NEG_INFINITY);
    for k in 0..steps {
        let wk = contact(p, k as f64 * DT, &road, &road);
        let wk1 = contact(p, (k + 1) as f64 * DT, &road, &road);
        lin.step([0.0; 4], wk, wk1);
        if first.is_none() && (0..4).any(|i| p.base.k_t * (wk1[i] - lin.x[ZW + i]) < -f0) {
            first = Some(k);
        }
        top = top.max(lin.x[ZW]);
    }
    (first, top)
}

#[test]
fn lift_off_where_the_physics_says() {
    let p = params_with_speed(3.0);
    let g = p.gravity;
    let f0 = p.base.m_b * g / 4.0 + p.base.m_w * g;
    assert!((p.static_tyre_loads()[0] - f0).abs() < 1e-12);
    // At rest the tyre carries exactly the static load.
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    let rep = car.step([0.0; 4], [0.0; 4], [0.0; 4]);
    for i in 0..4 {
        assert!(
            (rep.tyre_load[i] - f0).abs() < 1e-9,
            "static load {}",
            rep.tyre_load[i]
        );
    }
    let steps = 100;

    // A large bump (0.15 m over 0.3 m at 3 m/s): the wheels leave the ground.
    let (reps, xs, ws) = run_bump(&p, 0.15, 0.3, steps);
    let mut first = None;
    for (k, ((rep, x), w)) in reps.iter().zip(&xs).zip(&ws).enumerate() {
        for i in 0..4 {
            let dev = p.base.k_t * (w[i] - x[ZW + i]);
            // Load is the clipped linear tyre force plus the static load.
            assert!((rep.tyre_load[i] - (f0 + dev).max(0.0)).abs() < 1e-9);
            // Unloaded at the end of a step ⇔ the deviation is below −F0 ⇒ reported.
            if dev <= -f0 {
                assert_eq!(rep.tyre_load[i], 0.0);
                assert!(
                    rep.lift_off[i],
                    "step {k} corner {i}: unloaded but not reported"
                );
            }
            if rep.lift_off[i] {
                // Reported only within a step whose start or end is (nearly) unloaded.
                let prev = if k == 0 { f0 } else { reps[k - 1].tyre_load[i] };
                let low = prev.min(rep.tyre_load[i]);
                assert!(
                    low < 0.05 * f0,
                    "step {k} corner {i}: lift-off reported at load {low}"
                );
                first.get_or_insert(k);
            }
        }
    }
    let first = first.expect("a 0.15 m bump at 3 m/s must lift the wheels");
    assert!(reps.iter().any(|r| r.tyre_load.contains(&0.0)));
    println!("large bump: first lift-off at step {first}");

    // A moderate bump (no end stop before lift-off): the nonlinear plant lifts
    // off when the linear plant says the tyre would have to pull.
    let (h, len) = (0.04, 0.3);
    let (reps, xs, _) = run_bump(&p, h, len, steps);
    let nl = reps.iter().position(|r| r.lift_off.iter().any(|&b| b));
    let nl = nl.expect("a 0.04 m bump at 3 m/s must lift the wheels");
    assert!(reps[..=nl].iter().all(|r| r.end_stop == [false; 4]));
    let (lin, lin_top) = linear_bump(&p, h, len, steps, f0);
    let lin = lin.expect("the linear plant must predict it");
    println!("moderate bump: nonlinear lift-off at step {nl}, linear prediction at step {lin}");
    assert!(nl.abs_diff(lin) <= 1, "nonlinear {nl} vs linear {lin}");
    // Airborne, the wheel is not pulled back by the tyre: it flies above the linear wheel.
    let nl_top = xs.iter().map(|x| x[ZW]).fold(f64::NEG_INFINITY, f64::max);
    println!("moderate bump: highest front wheel {nl_top:.4} m (linear {lin_top:.4} m)");
    assert!(
        nl_top > lin_top + 0.005,
        "nonlinear {nl_top} vs linear {lin_top}"
    );

    // A small bump: no lift-off, and the linear plant agrees.
    let (h, len) = (0.005, 0.3);
    let (reps, _, _) = run_bump(&p, h, len, steps);
    assert!(reps.iter().all(|r| r.lift_off == [false; 4]));
    let min_load = reps
        .iter()
        .flat_map(|r| r.tyre_load)
        .fold(f64::INFINITY, f64::min);
    assert!(min_load > 0.1 * f0, "small bump min load {min_load}");
    assert_eq!(linear_bump(&p, h, len, steps, f0).0, None);
}

#[test]
fn lateral_acceleration_zero_on_symmetric_road_and_signed_on_one_side() {
    let p = NonlinearParams::default();
    // The Table 11 road: 0.05 m amplitude, 1 m wavelength, at 1 m/s.
    let sine = |s: f64| {
        if s > 0.0 {
            0.05 * (std::f64::consts::TAU * s).sin()
        } else {
            0.0
        }
    };
    let flat = |_: f64| 0.0;
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    car.reset([0.0; 4], 0);
    let mut max_ay: f64 = 0.0;
    let mut max_th: f64 = 0.0;
    for k in 0..500 {
        // Left/right-symmetric demands too: front and rear pairs equal.
        let t = k as f64 * DT;
        let uf = 0.01 * (3.0 * t).sin();
        let ur = -0.01 * (2.0 * t).cos();
        let wk = contact(&p, t, &sine, &sine);
        let wk1 = contact(&p, t + DT, &sine, &sine);
        let rep = car.step([uf, uf, ur, ur], wk, wk1);
        let x = car.state();
        assert!(
            rep.lateral_acc.abs() <= 1e-12,
            "step {k}: a_y = {}",
            rep.lateral_acc
        );
        assert!(x[PH].abs() <= 1e-12, "step {k}: phi = {}", x[PH]);
        max_ay = max_ay.max(rep.lateral_acc.abs());
        max_th = max_th.max(x[TH].abs());
    }
    assert!(
        max_th > 1e-3,
        "the symmetric road must still pitch the car ({max_th})"
    );
    println!("symmetric road: max |a_y| = {max_ay:e}, max |theta| = {max_th:.4}");

    // One side raised: (1 − cos)/2, 0.05 m, 1 m wavelength, on the left or right track.
    let raised = |s: f64| {
        if s > 0.0 {
            0.025 * (1.0 - (std::f64::consts::TAU * s).cos())
        } else {
            0.0
        }
    };
    for (side, sign) in [("left", 1.0), ("right", -1.0)] {
        let mut car = NonlinearCar::new(&p, DT).unwrap();
        let (mut sum_ay, mut sum_phi, mut peak_ay) = (0.0, 0.0, 0.0f64);
        let n = 500;
        for k in 0..n {
            let t = k as f64 * DT;
            let (wk, wk1) = if sign > 0.0 {
                (
                    contact(&p, t, &raised, &flat),
                    contact(&p, t + DT, &raised, &flat),
                )
            } else {
                (
                    contact(&p, t, &flat, &raised),
                    contact(&p, t + DT, &flat, &raised),
                )
            };
            let rep = car.step([0.0; 4], wk, wk1);
            let x = car.state();
            let y = car.outputs();
            // The stated formula: a_y = (g + z̈) cosθ sinφ.
            let formula = (p.gravity + y[1]) * x[TH].cos() * x[PH].sin();
            assert!((rep.lateral_acc - formula).abs() <= 1e-12);
            assert!((car.lateral_acc() - formula).abs() <= 1e-12);
            sum_ay += rep.lateral_acc;
            sum_phi += x[PH];
            peak_ay = peak_ay.max(rep.lateral_acc.abs());
        }
        let (mean_ay, mean_phi) = (sum_ay / n as f64, sum_phi / n as f64);
        println!("{side} road: mean phi {mean_phi:.4e} rad, mean a_y {mean_ay:.4e} m/s^2, peak |a_y| {peak_ay:.3}");
        assert!(mean_phi * sign > 1e-3, "{side}: mean phi {mean_phi}");
        assert!(mean_ay * sign > 0.0, "{side}: mean a_y {mean_ay}");
        assert_eq!(mean_ay.signum(), mean_phi.signum());
        // a_y ≈ g φ to first order in the mean (z̈ averages out).
        assert!((mean_ay / (p.gravity * mean_phi) - 1.0).abs() < 0.1);
    }
}

/// Spring deflections δ_i = z_wi − z_bi + u'_i from the state (exact geometry).
fn deflections(p: &NonlinearParams, x: &[f64; NX]) -> [f64; 4] {
    let (l, s) = (p.base.lever_pitch(), p.base.lever_roll());
    std::array::from_fn(|i| {
        let zb = x[Z] + l[i] * x[TH].sin() + s[i] * x[TH].cos() * x[PH].sin();
        x[ZW + i] - zb + x[UP + i]
    })
}

#[test]
fn end_stops_bound_the_deflection_and_are_reported() {
    // A 0.25 m bump over 0.3 m at 2 m/s drives the springs well past the 0.08 m stroke.
    let p = params_with_speed(2.0);
    let mut soft = p;
    soft.end_stop_stiffness = 0.0;
    let over = |p: &NonlinearParams| {
        let (reps, xs, _) = run_bump(p, 0.25, 0.3, 150);
        let mut worst = 0.0f64;
        let mut flagged = false;
        for (rep, x) in reps.iter().zip(&xs) {
            let d = deflections(p, x);
            for i in 0..4 {
                if d[i].abs() > p.suspension_stroke {
                    assert!(rep.end_stop[i], "beyond the stroke but not reported");
                }
                flagged |= rep.end_stop[i];
                worst = worst.max(d[i].abs() - p.suspension_stroke);
            }
        }
        (worst, flagged)
    };
    let (with, flagged) = over(&p);
    let (without, _) = over(&soft);
    println!("overshoot beyond the stroke: {with:.4} m with end stops, {without:.4} m without");
    assert!(flagged);
    assert!(
        without > 0.0 && with < 0.5 * without,
        "with {with} without {without}"
    );
}

#[test]
fn actuator_limits_are_respected_and_reported() {
    let p = NonlinearParams::default();
    let (travel, v_max, a_max) = (
        p.base.travel_limit,
        p.base.speed_limit.unwrap(),
        p.actuator_accel_limit.unwrap(),
    );
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    // Corners 0 and 3 demand beyond the travel; corner 1 a small, unlimited move.
    let u = [0.4, 0.001, 0.0, -0.4];
    let mut prev = car.state();
    let (mut max_v, mut stopped) = (0.0f64, [false; 4]);
    for k in 0..150 {
        let rep = car.step(u, [0.0; 4], [0.0; 4]);
        let x = car.state();
        for i in 0..4 {
            let (pos, vel) = (x[UP + i], x[UPD + i]);
            assert!(pos.abs() <= travel, "step {k} corner {i}: u' = {pos}");
            assert!(vel.abs() <= v_max, "step {k} corner {i}: u'dot = {vel}");
            let at_stop = pos.abs() == travel && prev[UP + i].abs() < travel;
            if !at_stop {
                let acc = (vel - prev[UPD + i]) / DT;
                assert!(
                    acc.abs() <= a_max * (1.0 + 1e-9),
                    "step {k} corner {i}: u'ddot = {acc}"
                );
            }
            if pos.abs() == travel {
                stopped[i] = true;
                assert_eq!(vel, 0.0, "speed zeroed at the stop");
                assert!(rep.actuator_limited[i]);
            }
            max_v = max_v.max(vel.abs());
        }
        if k == 0 {
            // The acceleration limit acts at once on the big demands.
            assert!(rep.actuator_limited[0] && rep.actuator_limited[3]);
        }
        assert!(
            !rep.actuator_limited[1] && !rep.actuator_limited[2],
            "step {k}"
        );
        prev = x;
    }
    assert_eq!(stopped, [true, false, false, true]);
    assert_eq!(max_v, v_max, "the speed limit is reached");
    let x = car.state();
    assert_eq!(x[UP], travel);
    assert_eq!(x[UP + 3], -travel);
    assert!(
        (x[UP + 1] - 0.001).abs() < 1e-6,
        "the small demand settles: {}",
        x[UP + 1]
    );
}

fn step_response(delay: f64, demand: f64, steps: usize) -> Vec<[f64; NX]> {
    let p = NonlinearParams {
        actuator_delay: delay,
        ..NonlinearParams::default()
    };
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    assert!((car.effective_delay() - delay).abs() < 1e-12);
    (0..steps)
        .map(|_| {
            car.step([demand, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4]);
            car.state()
        })
        .collect()
}

#[test]
fn dead_time_delays_the_response_by_whole_and_fractional_samples() {
    let n = 60;
    let base = step_response(0.0, 0.002, n);
    let delayed = step_response(0.05, 0.002, n);
    let scale = base
        .iter()
        .flat_map(|x| x.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    for k in 0..n {
        if k < 5 {
            assert!(
                delayed[k].iter().all(|&v| v == 0.0),
                "step {k}: moved before the dead time"
            );
        } else {
            for i in 0..NX {
                let d = (delayed[k][i] - base[k - 5][i]).abs();
                assert!(d <= 1e-12 * scale, "step {k} state {i}: {d:e}");
            }
        }
    }
    assert!(delayed[5][UP] > 0.0);
    // 1.5 samples: still at rest after the first sample, moving during the second,
    // and lagging the 1-sample response but leading the 2-sample one while it rises.
    let half = step_response(0.015, 0.002, 12);
    assert!(half[0].iter().all(|&v| v == 0.0));
    assert!(half[1][UP] > 0.0);
    for k in 2..10 {
        assert!(
            half[k][UP] < base[k - 1][UP] && half[k][UP] > base[k - 2][UP],
            "step {k}"
        );
    }
}

fn field_of(r: Result<(), EnvError>) -> (String, String) {
    match r {
        Err(EnvError::InvalidParameter { field, allowed, .. }) => (field, allowed),
        other => panic!("expected InvalidParameter, got {other:?}"),
    }
}

#[test]
fn validate_names_the_field_and_range() {
    let ok = NonlinearParams::default();
    assert!(ok.validate(DT).is_ok());
    let at_max = NonlinearParams {
        actuator_delay: 0.2,
        ..ok
    };
    assert!(at_max.validate(DT).is_ok());

    let p = NonlinearParams {
        actuator_delay: 0.25,
        ..ok
    };
    let (field, allowed) = field_of(p.validate(DT));
    assert_eq!(field, "actuator_delay");
    assert!(allowed.contains("0.2"), "{allowed}");
    let err = NonlinearCar::new(&p, DT).err().unwrap();
    assert!(err.to_string().contains("actuator_delay") && err.to_string().contains("0.2"));

    let p = NonlinearParams {
        suspension_stroke: -0.01,
        ..ok
    };
    assert_eq!(field_of(p.validate(DT)).0, "suspension_stroke");

    let p = NonlinearParams { substeps: 0, ..ok };
    assert_eq!(field_of(p.validate(DT)).0, "substeps");
    // One substep of 10 ms cannot resolve the end-stop wheel mode: the error says how many.
    let p = NonlinearParams { substeps: 1, ..ok };
    let (field, allowed) = field_of(p.validate(DT));
    assert_eq!(field, "substeps");
    assert!(allowed.contains(">="), "{allowed}");

    let p = NonlinearParams {
        actuator_accel_limit: Some(0.0),
        ..ok
    };
    assert_eq!(field_of(p.validate(DT)).0, "actuator_accel_limit");
    let p = NonlinearParams {
        imu_noise: [0.0, -1.0, 0.0],
        ..ok
    };
    assert_eq!(field_of(p.validate(DT)).0, "imu_noise");
    let mut p = ok;
    p.base.m_b = 0.0;
    assert_eq!(field_of(p.validate(DT)).0, "m_b");
    assert_eq!(field_of(ok.validate(0.0)).0, "dt");
}

#[test]
fn deterministic_noise_and_exact_rest() {
    let p = NonlinearParams {
        imu_noise: [1e-3, 1e-2, 0.1],
        imu_bias: [0.01, 0.02, 0.03],
        ..NonlinearParams::default()
    };
    let road = bump(0.02, 0.5, 0.2);
    let run = |seed: u64| {
        let mut car = NonlinearCar::new(&p, DT).unwrap();
        car.reset([0.0; 4], seed);
        (0..100)
            .map(|k| {
                let wk = contact(&p, k as f64 * DT, &road, &|_| 0.0);
                let wk1 = contact(&p, (k + 1) as f64 * DT, &road, &|_| 0.0);
                car.step([0.001, 0.0, -0.001, 0.0], wk, wk1);
                car.imu()
            })
            .collect::<Vec<_>>()
    };
    let (a, b, c) = (run(3), run(3), run(4));
    let bits = |v: &Vec<[f64; 9]>| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b), "same seed, same IMU stream");
    assert_ne!(bits(&a), bits(&c), "another seed, another stream");

    // Noise-free IMU: the truth plus the biases.
    let clean = NonlinearParams {
        imu_noise: [0.0; 3],
        ..p
    };
    let mut car = NonlinearCar::new(&clean, DT).unwrap();
    for k in 0..50 {
        let wk = contact(&clean, k as f64 * DT, &road, &road);
        let wk1 = contact(&clean, (k + 1) as f64 * DT, &road, &road);
        car.step([0.0; 4], wk, wk1);
    }
    let (m, x, y) = (car.imu(), car.state(), car.outputs());
    let truth = [
        x[Z] + 0.01,
        x[TH] + 0.02,
        x[PH] + 0.03,
        x[1],
        x[3],
        x[5],
        y[1],
        y[3],
        y[5],
    ];
    assert_eq!(m, truth);

    // At rest on flat ground the state is exactly zero, and stays so.
    car.reset([0.0; 4], 9);
    assert_eq!(car.state(), [0.0; NX]);
    for _ in 0..100 {
        let rep = car.step([0.0; 4], [0.0; 4], [0.0; 4]);
        assert_eq!(rep.lateral_acc, 0.0);
    }
    assert_eq!(car.state(), [0.0; NX]);
    assert_eq!(car.outputs(), [0.0; 6]);

    // On a level road raised by c, the rest state is lifted by c; on an uneven one
    // it matches the linear equilibrium to first order.
    car.reset([0.03; 4], 0);
    let x = car.state();
    assert!((x[Z] - 0.03).abs() < 1e-12 && x[TH].abs() < 1e-12 && x[PH].abs() < 1e-12);
    let w = [0.004, -0.002, 0.001, 0.003];
    car.reset(w, 0);
    let lin = taps_env_core::ContinuousModel::new(&clean.base)
        .unwrap()
        .equilibrium(&[0.0; 4], &w)
        .unwrap();
    let x = car.state();
    for i in 0..NX {
        assert!(
            (x[i] - lin[i]).abs() <= 1e-4 * 0.004 + 1e-12,
            "state {i}: {} vs {}",
            x[i],
            lin[i]
        );
    }
    // And it is an equilibrium: stepping on that road does not move it.
    car.step([0.0; 4], w, w);
    let x2 = car.state();
    for i in 0..NX {
        assert!((x2[i] - x[i]).abs() < 1e-12, "state {i} drifted");
    }
}

#[test]
fn exact_geometry_at_large_roll() {
    // Left track raised by h: at rest every spring and tyre carries its static load
    // again, so the mounts sit exactly h higher on the left:
    // s_i cosθ sinφ = ±h/2 ⇒ φ = asin(h / B), not the linear h / B.
    let p = NonlinearParams::default();
    let h = 0.3;
    let w = [h, 0.0, h, 0.0];
    let mut car = NonlinearCar::new(&p, DT).unwrap();
    car.reset(w, 0);
    let x = car.state();
    let exact = (h / p.base.b_f).asin();
    assert!(
        (x[PH] - exact).abs() < 1e-9,
        "phi {} vs asin {exact}",
        x[PH]
    );
    assert!(
        (x[PH] - h / p.base.b_f).abs() > 1e-3,
        "the linear roll would be {}",
        h / p.base.b_f
    );
    assert!(x[TH].abs() < 1e-12 && (x[Z] - h / 2.0).abs() < 1e-9);
    // It is a rest state, and the IMU-frame lateral acceleration there is g sinφ.
    let rep = car.step([0.0; 4], w, w);
    let x2 = car.state();
    for i in 0..NX {
        assert!((x2[i] - x[i]).abs() < 1e-9, "state {i} moved");
    }
    assert!(
        (rep.lateral_acc - p.gravity * exact.sin()).abs() < 1e-6,
        "a_y {}",
        rep.lateral_acc
    );
    for i in 0..4 {
        assert!((rep.tyre_load[i] - p.static_tyre_loads()[i]).abs() < 1e-6);
    }
}
