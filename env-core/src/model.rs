//! The continuous-time linear TAPS full-car model (paper eqs. 1–8).
//!
//! `ẋ = A x + B u + D w`, `y = C x`, with the state in the paper's order (eq. 7):
//! `x = [z, ż, θ, θ̇, φ, φ̇, z_w1..4, ż_w1..4, u'_1..4, u̇'_1..4]`. All signals are
//! deviations from static equilibrium.

use nalgebra::{DMatrix, DVector};

use crate::error::{EnvError, Result};
use crate::params::VehicleParams;

/// Number of states.
pub const NX: usize = 22;
/// Number of actuator demands u.
pub const NU: usize = 4;
/// Number of road inputs w (one per contact point).
pub const NW: usize = 4;
/// Number of outputs y = [z, z̈, θ, θ̈, φ, φ̈].
pub const NY: usize = 6;

/// Index of the body heave z.
pub const Z: usize = 0;
/// Index of the heave rate ż.
pub const ZD: usize = 1;
/// Index of the pitch θ.
pub const TH: usize = 2;
/// Index of the pitch rate θ̇.
pub const THD: usize = 3;
/// Index of the roll φ.
pub const PH: usize = 4;
/// Index of the roll rate φ̇.
pub const PHD: usize = 5;
/// First index of the wheel heights z_w1..4.
pub const ZW: usize = 6;
/// First index of the wheel speeds ż_w1..4.
pub const ZWD: usize = 10;
/// First index of the actuator extensions u'_1..4.
pub const UP: usize = 14;
/// First index of the actuator speeds u̇'_1..4.
pub const UPD: usize = 18;

/// Names of the states, in order.
pub const STATE_NAMES: [&str; NX] = [
    "z",
    "z_dot",
    "theta",
    "theta_dot",
    "phi",
    "phi_dot",
    "z_w1",
    "z_w2",
    "z_w3",
    "z_w4",
    "z_w1_dot",
    "z_w2_dot",
    "z_w3_dot",
    "z_w4_dot",
    "u_act1",
    "u_act2",
    "u_act3",
    "u_act4",
    "u_act1_dot",
    "u_act2_dot",
    "u_act3_dot",
    "u_act4_dot",
];
/// Names of the outputs, in order.
pub const OUTPUT_NAMES: [&str; NY] = ["z", "z_ddot", "theta", "theta_ddot", "phi", "phi_ddot"];

/// The continuous model matrices.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousModel {
    /// State matrix, NX × NX.
    pub a: DMatrix<f64>,
    /// Actuator-demand input matrix, NX × NU.
    pub b: DMatrix<f64>,
    /// Road input matrix, NX × NW.
    pub d: DMatrix<f64>,
    /// Output matrix, NY × NX (no feedthrough: body accelerations do not depend on u or w).
    pub c: DMatrix<f64>,
}

/// Row vector of the suspension force F_i on the body as a function of x (eqs. 4–5).
///
/// `F_i = k_s (z_wi − z_bi + u'_i) + c_s (ż_wi − ż_bi + u̇'_i)`, `z_bi = z + l_i θ + s_i φ`.
fn suspension_force_row(p: &VehicleParams, corner: usize) -> [f64; NX] {
    let l = p.lever_pitch()[corner];
    let s = p.lever_roll()[corner];
    let mut f = [0.0; NX];
    f[ZW + corner] += p.k_s;
    f[Z] -= p.k_s;
    f[TH] -= p.k_s * l;
    f[PH] -= p.k_s * s;
    f[UP + corner] += p.k_s;
    f[ZWD + corner] += p.c_s;
    f[ZD] -= p.c_s;
    f[THD] -= p.c_s * l;
    f[PHD] -= p.c_s * s;
    f[UPD + corner] += p.c_s;
    f
}

impl ContinuousModel {
    /// Builds A, B, D and C from validated parameters.
    pub fn new(p: &VehicleParams) -> Result<Self> {
        p.validate()?;
        let mut a = DMatrix::zeros(NX, NX);
        let mut b = DMatrix::zeros(NX, NU);
        let mut d = DMatrix::zeros(NX, NW);
        let l = p.lever_pitch();
        let s = p.lever_roll();
        // Kinematics: position derivatives are the velocities.
        a[(Z, ZD)] = 1.0;
        a[(TH, THD)] = 1.0;
        a[(PH, PHD)] = 1.0;
        for i in 0..4 {
            a[(ZW + i, ZWD + i)] = 1.0;
            a[(UP + i, UPD + i)] = 1.0;
        }
        for i in 0..4 {
            let f = suspension_force_row(p, i);
            for (j, fj) in f.iter().enumerate() {
                a[(ZD, j)] += fj / p.m_b;
                a[(THD, j)] += l[i] * fj / p.i_p;
                a[(PHD, j)] += s[i] * fj / p.i_r;
                a[(ZWD + i, j)] -= fj / p.m_w;
            }
            a[(ZWD + i, ZW + i)] -= p.k_t / p.m_w;
            d[(ZWD + i, i)] = p.k_t / p.m_w;
            // Unity-DC-gain second-order LPF (eq. 6 read so u is the demanded extension).
            a[(UPD + i, UP + i)] = -p.omega_c * p.omega_c;
            a[(UPD + i, UPD + i)] = -2.0 * p.zeta * p.omega_c;
            b[(UPD + i, i)] = p.omega_c * p.omega_c;
        }
        let mut c = DMatrix::zeros(NY, NX);
        c[(0, Z)] = 1.0;
        c[(2, TH)] = 1.0;
        c[(4, PH)] = 1.0;
        for j in 0..NX {
            c[(1, j)] = a[(ZD, j)];
            c[(3, j)] = a[(THD, j)];
            c[(5, j)] = a[(PHD, j)];
        }
        Ok(Self { a, b, d, c })
    }

    /// The static equilibrium state for constant u and w: solves `A x + B u + D w = 0`.
    pub fn equilibrium(&self, u: &[f64; NU], w: &[f64; NW]) -> Result<DVector<f64>> {
        let rhs =
            -(&self.b * DVector::from_column_slice(u) + &self.d * DVector::from_column_slice(w));
        self.a
            .clone()
            .lu()
            .solve(&rhs)
            .ok_or_else(|| EnvError::Numerical {
                what: "equilibrium",
                detail: "the state matrix is singular".into(),
            })
    }

    /// Total mechanical energy (kinetic + spring + tyre) at x with the road at w.
    ///
    /// The actuator is treated as an ideal displacement source, so this is the
    /// energy stored in the body, wheels and springs only.
    pub fn mechanical_energy(&self, p: &VehicleParams, x: &[f64], w: &[f64; NW]) -> f64 {
        let l = p.lever_pitch();
        let s = p.lever_roll();
        let mut e = 0.5 * p.m_b * x[ZD] * x[ZD]
            + 0.5 * p.i_p * x[THD] * x[THD]
            + 0.5 * p.i_r * x[PHD] * x[PHD];
        for i in 0..4 {
            let z_b = x[Z] + l[i] * x[TH] + s[i] * x[PH];
            let spring = x[ZW + i] - z_b + x[UP + i];
            let tyre = w[i] - x[ZW + i];
            e += 0.5 * p.m_w * x[ZWD + i] * x[ZWD + i]
                + 0.5 * p.k_s * spring * spring
                + 0.5 * p.k_t * tyre * tyre;
        }
        e
    }
}
