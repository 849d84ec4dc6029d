//! Integration tests of the continuous model and its discretization:
//! signs of the static equilibrium, fixed points of the discrete plant, energy,
//! natural frequencies, and ZOH/FOH against an RK4 reference integration.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{DMatrix, DVector};
use taps_env_core::model::{NU, NW, NX, PH, PHD, TH, THD, UP, UPD, Z, ZD, ZW, ZWD};
use taps_env_core::{ContinuousModel, DiscreteModel, RoadHold, VehicleParams};

const DT: f64 = 0.01;

/// A tiny deterministic generator (64-bit LCG, top bits), uniform in [-1, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

fn rel_err(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.15e}, want {want:.15e} (tol {tol:e})"
    );
}

fn model() -> (VehicleParams, ContinuousModel) {
    let p = VehicleParams::default();
    let m = ContinuousModel::new(&p).unwrap();
    (p, m)
}

// ---------------------------------------------------------------------------
// 1. Signs of the static equilibrium.
// ---------------------------------------------------------------------------

#[test]
fn equilibrium_level_rise_lifts_body_and_wheels_by_h() {
    let (_, m) = model();
    let h = 0.07;
    let x = m.equilibrium(&[0.0; NU], &[h; NW]).unwrap();
    assert_close("z", x[Z], h, 1e-9);
    assert_close("theta", x[TH], 0.0, 1e-9);
    assert_close("phi", x[PH], 0.0, 1e-9);
    for i in 0..4 {
        assert_close(&format!("z_w{}", i + 1), x[ZW + i], h, 1e-9);
        assert_close(&format!("u'_{}", i + 1), x[UP + i], 0.0, 1e-9);
    }
    for j in [ZD, THD, PHD] {
        assert_close("rate", x[j], 0.0, 1e-9);
    }
    for i in 0..4 {
        assert_close("wheel rate", x[ZWD + i], 0.0, 1e-9);
        assert_close("actuator rate", x[UPD + i], 0.0, 1e-9);
    }
}

#[test]
fn equilibrium_left_rise_rolls_positive() {
    let (p, m) = model();
    let h = 0.05;
    // Corners 1 (front-left) and 3 (rear-left) rise.
    let x = m.equilibrium(&[0.0; NU], &[h, 0.0, h, 0.0]).unwrap();
    let phi = h / p.b_f;
    assert!(x[PH] > 0.0, "a left rise must give phi > 0, got {}", x[PH]);
    assert_close("phi", x[PH], phi, 1e-9);
    assert_close("z", x[Z], h / 2.0, 1e-9);
    assert_close("theta", x[TH], 0.0, 1e-9);
    // A rigid tilt of the body: no spring is loaded, the wheels sit on the road.
    for (i, w) in [h, 0.0, h, 0.0].iter().enumerate() {
        assert_close(&format!("z_w{}", i + 1), x[ZW + i], *w, 1e-9);
    }
}

#[test]
fn equilibrium_front_rise_pitches_negative() {
    let (p, m) = model();
    let h = 0.05;
    let x = m.equilibrium(&[0.0; NU], &[h, h, 0.0, 0.0]).unwrap();
    let theta = -h / p.wheelbase();
    assert!(
        x[TH] < 0.0,
        "a front rise lifts the front, so theta < 0 (theta > 0 lowers the front), got {}",
        x[TH]
    );
    assert_close("theta", x[TH], theta, 1e-9);
    assert_close("z", x[Z], h / 2.0, 1e-9);
    assert_close("phi", x[PH], 0.0, 1e-9);
    for (i, w) in [h, h, 0.0, 0.0].iter().enumerate() {
        assert_close(&format!("z_w{}", i + 1), x[ZW + i], *w, 1e-9);
    }
}

#[test]
fn equilibrium_actuator_demand_has_unity_dc_gain() {
    let (_, m) = model();
    let d = 0.1;
    let x = m.equilibrium(&[d; NU], &[0.0; NW]).unwrap();
    assert_close("z", x[Z], d, 1e-9);
    assert_close("theta", x[TH], 0.0, 1e-9);
    assert_close("phi", x[PH], 0.0, 1e-9);
    for i in 0..4 {
        assert_close(&format!("u'_{}", i + 1), x[UP + i], d, 1e-9);
        assert_close(&format!("z_w{}", i + 1), x[ZW + i], 0.0, 1e-9);
    }
}

// ---------------------------------------------------------------------------
// 2. The static equilibrium is a fixed point of the discrete plant.
// ---------------------------------------------------------------------------

#[test]
fn equilibrium_is_a_fixed_point_of_the_discrete_plant() {
    let (p, m) = model();
    let dm = DiscreteModel::new(&p, DT).unwrap();
    let mut rng = Lcg(7);
    for _ in 0..5 {
        let u: [f64; NU] = std::array::from_fn(|_| 0.1 * rng.next());
        let w: [f64; NW] = std::array::from_fn(|_| 0.05 * rng.next());
        let x_eq = m.equilibrium(&u, &w).unwrap();
        let (uv, wv) = (
            DVector::from_column_slice(&u),
            DVector::from_column_slice(&w),
        );
        for hold in [RoadHold::Foh, RoadHold::Zoh] {
            let (dk, dk1) = dm.road_weights(hold);
            let next = &dm.ad * &x_eq + &dm.bd * &uv + (&dk + &dk1) * &wv;
            let err = (&next - &x_eq).amax();
            assert!(err < 1e-10, "{hold:?}: |x+ - x_eq|_max = {err:e}");
        }
    }
}

// ---------------------------------------------------------------------------
// 3. Energy.
// ---------------------------------------------------------------------------

/// A displaced state: body and wheels off equilibrium, actuators at rest.
fn displaced_state() -> DVector<f64> {
    let mut x = DVector::zeros(NX);
    x[Z] = 0.03;
    x[TH] = -0.02;
    x[PH] = 0.015;
    x[ZD] = 0.1;
    for (i, v) in [0.01, -0.005, 0.004, -0.012].iter().enumerate() {
        x[ZW + i] = *v;
        x[ZWD + i] = -10.0 * v;
    }
    x
}

#[test]
fn energy_is_conserved_without_damping() {
    let p = VehicleParams {
        c_s: 0.0,
        ..VehicleParams::default()
    };
    let m = ContinuousModel::new(&p).unwrap();
    let dm = DiscreteModel::new(&p, DT).unwrap();
    let w = [0.0; NW];
    let mut x = displaced_state();
    let e0 = m.mechanical_energy(&p, x.as_slice(), &w);
    assert!(e0 > 0.0);
    let mut worst: f64 = 0.0;
    for _ in 0..2000 {
        x = &dm.ad * &x;
        for i in 0..4 {
            assert!(x[UP + i].abs() < 1e-15 && x[UPD + i].abs() < 1e-15);
        }
        let e = m.mechanical_energy(&p, x.as_slice(), &w);
        worst = worst.max(((e - e0) / e0).abs());
    }
    assert!(
        worst < 1e-6,
        "undamped energy drifted by a relative {worst:e}"
    );
}

#[test]
fn energy_never_rises_with_damping_and_decays() {
    let (p, m) = model();
    let dm = DiscreteModel::new(&p, DT).unwrap();
    let w = [0.0; NW];
    let mut x = displaced_state();
    let e0 = m.mechanical_energy(&p, x.as_slice(), &w);
    let mut prev = e0;
    for k in 0..2000 {
        x = &dm.ad * &x;
        let e = m.mechanical_energy(&p, x.as_slice(), &w);
        assert!(
            e <= prev * (1.0 + 1e-12),
            "step {k}: energy rose from {prev:e} to {e:e}"
        );
        prev = e;
    }
    assert!(
        prev < 1e-6 * e0,
        "energy after 20 s is {prev:e}, start {e0:e}"
    );
}

// ---------------------------------------------------------------------------
// 4. Natural frequencies (undamped, actuator locked).
// ---------------------------------------------------------------------------

/// Positions and velocities of the 7 mechanical DOFs (z, θ, φ, z_w1..4).
const POS: [usize; 7] = [Z, TH, PH, ZW, ZW + 1, ZW + 2, ZW + 3];
const VEL: [usize; 7] = [ZD, THD, PHD, ZWD, ZWD + 1, ZWD + 2, ZWD + 3];

fn undamped() -> (VehicleParams, ContinuousModel) {
    let p = VehicleParams {
        c_s: 0.0,
        ..VehicleParams::default()
    };
    let m = ContinuousModel::new(&p).unwrap();
    (p, m)
}

#[test]
fn natural_frequencies_from_complex_eigenvalues() {
    let (_, m) = undamped();
    // The mechanical states are the first 14; drop the 8 actuator states.
    let a14 = m.a.view((0, 0), (14, 14)).into_owned();
    let eig = a14.complex_eigenvalues();
    let mut freqs: Vec<f64> = eig
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| {
            assert!(
                l.re.abs() < 1e-6 * l.norm(),
                "undamped eigenvalue {l} has a real part"
            );
            l.im / (2.0 * std::f64::consts::PI)
        })
        .collect();
    freqs.sort_by(f64::total_cmp);
    println!("undamped natural frequencies (Hz): {freqs:.3?}");
    assert_eq!(freqs.len(), 7, "7 oscillatory modes expected: {freqs:?}");
    let body: Vec<f64> = freqs.iter().copied().filter(|f| *f < 10.0).collect();
    let hop: Vec<f64> = freqs.iter().copied().filter(|f| *f >= 10.0).collect();
    assert_eq!(body.len(), 3, "{freqs:?}");
    assert_eq!(hop.len(), 4, "{freqs:?}");
    for (f, want) in body.iter().zip([3.9, 6.7, 7.0]) {
        assert!(
            (f - want).abs() <= 0.05 * want,
            "body mode {f:.3} Hz, want {want} Hz ± 5%"
        );
    }
    for f in &hop {
        assert!((f - 19.0).abs() <= 0.05 * 19.0, "wheel hop {f:.3} Hz");
    }
}

#[test]
fn natural_frequencies_by_mode_shape() {
    let (p, m) = undamped();
    let mass = [p.m_b, p.i_p, p.i_r, p.m_w, p.m_w, p.m_w, p.m_w];
    // Velocity rows of A are −M⁻¹K on the positions, and zero on the velocities (c_s = 0).
    let mut k = DMatrix::<f64>::zeros(7, 7);
    for (i, &vi) in VEL.iter().enumerate() {
        for (j, &pj) in POS.iter().enumerate() {
            k[(i, j)] = -mass[i] * m.a[(vi, pj)];
        }
        for &vj in &VEL {
            assert_eq!(m.a[(vi, vj)], 0.0, "damping term with c_s = 0");
        }
    }
    let asym = (&k - k.transpose()).amax() / k.amax();
    assert!(asym < 1e-12, "stiffness matrix is not symmetric: {asym:e}");
    // Mass-normalized S = M^{-1/2} K M^{-1/2}.
    let s = DMatrix::from_fn(7, 7, |i, j| k[(i, j)] / (mass[i] * mass[j]).sqrt());
    let eig = s.symmetric_eigen();
    let mut heave = Vec::new();
    let mut pitch = Vec::new();
    let mut roll = Vec::new();
    let mut hop = Vec::new();
    for mode in 0..7 {
        let w2 = eig.eigenvalues[mode];
        assert!(w2 > 0.0);
        let f = w2.sqrt() / (2.0 * std::f64::consts::PI);
        let v = eig.eigenvectors.column(mode);
        // Share of the modal kinetic energy in each coordinate.
        let share: Vec<f64> = v.iter().map(|c| c * c).collect();
        let dominant = (0..7)
            .max_by(|&a, &b| share[a].total_cmp(&share[b]))
            .unwrap();
        match dominant {
            0 => heave.push(f),
            1 => pitch.push(f),
            2 => roll.push(f),
            _ => hop.push(f),
        }
    }
    println!("heave {heave:.3?} Hz, pitch {pitch:.3?} Hz, roll {roll:.3?} Hz, hop {hop:.3?} Hz");
    for (name, got, want) in [
        ("heave", &heave, 3.9),
        ("pitch", &pitch, 6.7),
        ("roll", &roll, 7.0),
    ] {
        assert_eq!(got.len(), 1, "{name}: {got:?}");
        assert!(
            (got[0] - want).abs() <= 0.05 * want,
            "{name}: {:.3} Hz, want {want} Hz ± 5%",
            got[0]
        );
    }
    assert_eq!(hop.len(), 4, "{hop:?}");
    for f in &hop {
        assert!((f - 19.0).abs() <= 0.05 * 19.0, "wheel hop {f:.3} Hz");
    }
}

// ---------------------------------------------------------------------------
// 5–6. ZOH and FOH against RK4.
// ---------------------------------------------------------------------------

/// RK4 of ẋ = A x + B u + D w(t) over [0, T] with `n` substeps.
fn rk4(
    m: &ContinuousModel,
    x0: &DVector<f64>,
    u: &DVector<f64>,
    w: impl Fn(f64) -> DVector<f64>,
    t_end: f64,
    n: usize,
) -> DVector<f64> {
    let bu = &m.b * u;
    let f = |x: &DVector<f64>, t: f64| &m.a * x + &bu + &m.d * w(t);
    let h = t_end / n as f64;
    let mut x = x0.clone();
    for i in 0..n {
        let t = i as f64 * h;
        let k1 = f(&x, t);
        let k2 = f(&(&x + &k1 * (h / 2.0)), t + h / 2.0);
        let k3 = f(&(&x + &k2 * (h / 2.0)), t + h / 2.0);
        let k4 = f(&(&x + &k3 * h), t + h);
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    x
}

fn random_state(rng: &mut Lcg) -> DVector<f64> {
    DVector::from_fn(NX, |i, _| {
        let scale = match i {
            Z | TH | PH => 0.05,
            i if (ZW..ZW + 4).contains(&i) || (UP..UP + 4).contains(&i) => 0.05,
            _ => 0.5,
        };
        scale * rng.next()
    })
}

#[test]
fn zoh_matches_rk4_for_constant_inputs() {
    let (p, m) = model();
    let dm = DiscreteModel::new(&p, DT).unwrap();
    let mut rng = Lcg(12345);
    for _ in 0..3 {
        let x = random_state(&mut rng);
        let u = DVector::from_fn(NU, |_, _| 0.2 * rng.next());
        let w = DVector::from_fn(NW, |_, _| 0.05 * rng.next());
        let exact = rk4(&m, &x, &u, |_| w.clone(), DT, 1000);
        let zoh = &dm.ad * &x + &dm.bd * &u + &dm.dd * &w;
        let err = rel_err(&zoh, &exact);
        assert!(err < 1e-9, "ZOH vs RK4: relative error {err:e}");
        // The FOH weights of a constant road add up to the ZOH ones.
        let (dk, dk1) = dm.road_weights(RoadHold::Foh);
        let foh = &dm.ad * &x + &dm.bd * &u + &dk * &w + &dk1 * &w;
        let err = rel_err(&foh, &exact);
        assert!(
            err < 1e-9,
            "FOH (constant road) vs RK4: relative error {err:e}"
        );
    }
}

#[test]
fn foh_is_exact_for_a_road_ramp_and_zoh_is_not() {
    let (p, m) = model();
    let dm = DiscreteModel::new(&p, DT).unwrap();
    let mut rng = Lcg(99);
    for _ in 0..3 {
        let x = random_state(&mut rng);
        let u = DVector::from_fn(NU, |_, _| 0.2 * rng.next());
        let w0 = DVector::from_fn(NW, |_, _| 0.05 * rng.next());
        // Road slopes of up to 0.5 m/s: up to 5 mm of change over the sample.
        let slope = DVector::from_fn(NW, |_, _| 0.5 * rng.next());
        let w_at = |t: f64| &w0 + &slope * t;
        let exact = rk4(&m, &x, &u, w_at, DT, 1000);
        let w1 = w_at(DT);
        let step = |hold| {
            let (dk, dk1) = dm.road_weights(hold);
            &dm.ad * &x + &dm.bd * &u + &dk * &w0 + &dk1 * &w1
        };
        let foh_err = rel_err(&step(RoadHold::Foh), &exact);
        let zoh_err = rel_err(&step(RoadHold::Zoh), &exact);
        println!("ramp: FOH error {foh_err:e}, ZOH error {zoh_err:e}");
        assert!(foh_err < 1e-9, "FOH vs RK4 on a ramp: {foh_err:e}");
        assert!(
            zoh_err > 1e-6,
            "ZOH should not match a ramp road, error only {zoh_err:e}"
        );
    }
}
