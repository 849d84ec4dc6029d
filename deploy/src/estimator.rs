//! State estimation and the speed-command mapping of the deploy path.
//!
//! - [`SteadyStateKalman`]: the steady-state Kalman filter of `estimator.py` on
//!   the discrete model at the deploy dt, with the road under the four wheels as
//!   a first-order Gauss–Markov state. The gain comes from the dual DARE
//!   (`taps_agents::solve_dare`). Update and predict work in preallocated
//!   buffers (no allocation per tick).
//! - [`ActuatorLpf`]: the per-corner actuator LPF over one period. The host
//!   sends the speed u̇' the LPF reaches at the end of the period under the
//!   agent's demand u; the car's servo takes that speed.

use nalgebra::{DMatrix, DVector};
use taps_env_core::model::{NU, NX};
use taps_env_core::DiscreteModel;

use crate::error::{DeployError, Result};
use crate::protocol::N_SENSORS;

/// Number of road states (one per wheel).
pub const NW: usize = 4;

/// Default one-sigma sensor noise (IMU and encoders), SI, sensor order.
pub const DEFAULT_SENSOR_NOISE: [f64; N_SENSORS] = [
    2e-5, 2e-4, 2e-4, 1e-3, 2e-3, 2e-3, 0.02, 0.05, 0.05, 1e-5, 1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4,
    1e-4,
];

/// State index of each sensor entry that picks out a state (the accelerations are model rows).
const PICK: [(usize, usize); 14] = [
    (0, 0),
    (1, 2),
    (2, 4),
    (3, 1),
    (4, 3),
    (5, 5),
    (9, 14),
    (10, 15),
    (11, 16),
    (12, 17),
    (13, 18),
    (14, 19),
    (15, 20),
    (16, 21),
];
/// Output rows of C for z̈, θ̈, φ̈ (sensor entries 6, 7, 8).
const ACCEL_ROWS: [(usize, usize); 3] = [(6, 1), (7, 3), (8, 5)];

/// C_s (17 × 22): the sensor entries as functions of the state.
pub fn sensor_matrix(model: &DiscreteModel) -> DMatrix<f64> {
    let mut c = DMatrix::zeros(N_SENSORS, NX);
    for (row, col) in PICK {
        c[(row, col)] = 1.0;
    }
    for (row, out) in ACCEL_ROWS {
        if out < model.c.nrows() {
            for j in 0..NX.min(model.c.ncols()) {
                c[(row, j)] = model.c[(out, j)];
            }
        }
    }
    c
}

/// Estimator tuning (the Python defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanOptions {
    /// One-sigma noise of the 17 sensor entries.
    pub sensor_noise: [f64; N_SENSORS],
    /// One-sigma change of the road height per period, m.
    pub road_step_sigma: f64,
    /// ρ of the road model.
    pub road_rho: f64,
    /// Extra white noise on every car state.
    pub process_sigma: f64,
    /// Quantization steps of the sensors (variance step²/12 added to R).
    pub resolution: Option<[f64; N_SENSORS]>,
}

impl Default for KalmanOptions {
    fn default() -> Self {
        Self {
            sensor_noise: DEFAULT_SENSOR_NOISE,
            road_step_sigma: 0.005,
            road_rho: 0.995,
            process_sigma: 1e-5,
            resolution: None,
        }
    }
}

/// The current-estimate steady-state Kalman filter `x̂(k|k)` with the road states.
#[derive(Debug, Clone)]
pub struct SteadyStateKalman {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    l: DMatrix<f64>,
    z_pred: DVector<f64>,
    z: DVector<f64>,
    innov: DVector<f64>,
    y: DVector<f64>,
    u: DVector<f64>,
    /// The spectral radius of the error dynamics A − A L C.
    pub spectral_radius: f64,
    /// Measurement updates done.
    pub updates: u64,
    /// Periods with no complete sensor set (predict only).
    pub skipped: u64,
}

impl SteadyStateKalman {
    /// The filter of a discrete model.
    pub fn new(model: &DiscreteModel, opts: &KalmanOptions) -> Result<Self> {
        let n = NX + NW;
        if !(opts.road_rho.is_finite() && opts.road_rho > 0.0 && opts.road_rho < 1.0) {
            return Err(DeployError::invalid(
                "road_rho",
                opts.road_rho,
                "0 < rho < 1",
            ));
        }
        for (field, v) in [
            ("road_step_sigma", opts.road_step_sigma),
            ("process_sigma", opts.process_sigma),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DeployError::invalid(field, v, "a finite number >= 0"));
            }
        }
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (NX, NX)).copy_from(&model.ad);
        a.view_mut((0, NX), (NX, NW)).copy_from(&model.dd);
        for i in 0..NW {
            a[(NX + i, NX + i)] = opts.road_rho;
        }
        let mut b = DMatrix::zeros(n, NU);
        b.view_mut((0, 0), (NX, NU)).copy_from(&model.bd);
        let cx = sensor_matrix(model);
        let mut c = DMatrix::zeros(N_SENSORS, n);
        c.view_mut((0, 0), (N_SENSORS, NX)).copy_from(&cx);
        let mut r = DMatrix::zeros(N_SENSORS, N_SENSORS);
        for i in 0..N_SENSORS {
            let mut var = opts.sensor_noise[i].powi(2);
            if let Some(res) = &opts.resolution {
                var += res[i].powi(2) / 12.0;
            }
            if !var.is_finite() {
                return Err(DeployError::invalid(
                    "sensor_noise",
                    opts.sensor_noise[i],
                    "finite numbers",
                ));
            }
            r[(i, i)] = var.max(1e-14);
        }
        let mut q = DMatrix::zeros(n, n);
        for i in 0..n {
            q[(i, i)] = if i < NX {
                opts.process_sigma.powi(2)
            } else {
                opts.road_step_sigma.powi(2)
            };
        }
        // The filter DARE is the dual of the control DARE: (Aᵀ, Cᵀ, Q, R).
        let sol = taps_agents::solve_dare(&a.transpose(), &c.transpose(), &q, &r)?;
        let p = &sol.p;
        let s = &c * p * c.transpose() + &r;
        let cp = &c * p;
        let chol = s.cholesky().ok_or_else(|| {
            DeployError::Numerical("Kalman innovation covariance is not positive definite".into())
        })?;
        let l = chol.solve(&cp).transpose();
        let err = &a - &a * &l * &c;
        let spectral_radius = taps_agents::spectral_radius(&err)?;
        Ok(Self {
            a,
            b,
            c,
            l,
            z_pred: DVector::zeros(n),
            z: DVector::zeros(n),
            innov: DVector::zeros(N_SENSORS),
            y: DVector::zeros(N_SENSORS),
            u: DVector::zeros(NU),
            spectral_radius,
            updates: 0,
            skipped: 0,
        })
    }

    /// The gain L (26 × 17).
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.l
    }

    /// The current state estimate (22).
    pub fn x(&self) -> &[f64] {
        &self.z.as_slice()[..NX]
    }

    /// The current road estimate (4).
    pub fn road(&self) -> &[f64] {
        &self.z.as_slice()[NX..]
    }

    /// Back to zero (or `x0`).
    pub fn reset(&mut self, x0: Option<&[f64]>) {
        self.z_pred.fill(0.0);
        if let Some(x) = x0 {
            for (d, &v) in self.z_pred.iter_mut().zip(x.iter()).take(NX) {
                *d = v;
            }
        }
        self.z.copy_from(&self.z_pred);
    }

    /// The measurement update with this period's sensors (None: predict only).
    pub fn update(&mut self, y: Option<&[f64; N_SENSORS]>) {
        match y {
            None => {
                self.z.copy_from(&self.z_pred);
                self.skipped += 1;
            }
            Some(y) => {
                self.y.copy_from_slice(y);
                // innov = y − C z_pred; z = z_pred + L innov.
                self.innov.copy_from(&self.y);
                self.innov.gemv(-1.0, &self.c, &self.z_pred, 1.0);
                self.z.copy_from(&self.z_pred);
                self.z.gemv(1.0, &self.l, &self.innov, 1.0);
                self.updates += 1;
            }
        }
    }

    /// The time update with demand `u` applied over the period.
    pub fn predict(&mut self, u: &[f64; NU]) {
        self.u.copy_from_slice(u);
        self.z_pred.gemv(1.0, &self.a, &self.z, 0.0);
        self.z_pred.gemv(1.0, &self.b, &self.u, 1.0);
    }
}

/// The per-corner actuator LPF over one period: [u', u̇']⁺ = Φ [u', u̇'] + Γ u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLpf {
    /// Φ₀₀.
    pub a00: f64,
    /// Φ₀₁.
    pub a01: f64,
    /// Φ₁₀.
    pub a10: f64,
    /// Φ₁₁.
    pub a11: f64,
    /// Γ₀.
    pub b0: f64,
    /// Γ₁.
    pub b1: f64,
}

impl ActuatorLpf {
    /// From the discrete model (corner 1's entries; the corners are identical).
    pub fn from_model(m: &DiscreteModel) -> Result<Self> {
        let lpf = Self {
            a00: m.ad[(14, 14)],
            a01: m.ad[(14, 18)],
            a10: m.ad[(18, 14)],
            a11: m.ad[(18, 18)],
            b0: m.bd[(14, 0)],
            b1: m.bd[(18, 0)],
        };
        if !(lpf.b1.is_finite() && lpf.b1.abs() > 1e-15) {
            return Err(DeployError::Numerical(
                "actuator LPF: the demand does not reach the speed in one period".into(),
            ));
        }
        Ok(lpf)
    }

    /// The actuator speed at the end of the period under demand u (what the host sends).
    pub fn speed_for_demand(&self, pos: f64, vel: f64, u: f64) -> f64 {
        self.a10 * pos + self.a11 * vel + self.b1 * u
    }

    /// The demand u that brings the actuator speed to v at the end of the period.
    pub fn demand_for_speed(&self, pos: f64, vel: f64, v: f64) -> f64 {
        (v - self.a10 * pos - self.a11 * vel) / self.b1
    }

    /// One period: the new (position, speed).
    pub fn step(&self, pos: f64, vel: f64, u: f64) -> (f64, f64) {
        (
            self.a00 * pos + self.a01 * vel + self.b0 * u,
            self.a10 * pos + self.a11 * vel + self.b1 * u,
        )
    }
}
