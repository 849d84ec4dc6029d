//! Zero-order-hold discretization (paper eqs. 9–10) and the first-order-hold road.
//!
//! One matrix exponential of the augmented matrix
//! `[[A, B, D, 0], [0, 0, 0, 0], [0, 0, 0, I/T], [0, 0, 0, 0]]·T` gives at once
//! `A_d = e^{AT}`, `B_d`, `D_d = ∫e^{At}dt·D` (ZOH) and the road-slope term `Γ₁`,
//! so that a road taken as piecewise linear between samples is integrated exactly:
//! `x⁺ = A_d x + B_d u + (D_d − Γ₁) w_k + Γ₁ w_{k+1}`.

use nalgebra::DMatrix;

use crate::error::{EnvError, Result};
use crate::model::{ContinuousModel, NU, NW, NX};
use crate::params::VehicleParams;

/// How the plant holds the road between samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RoadHold {
    /// Piecewise-linear road (first-order hold): exact for a sampled continuous road.
    #[default]
    Foh,
    /// Piecewise-constant road (zero-order hold): the paper-literal eq. 9.
    Zoh,
}

impl RoadHold {
    /// Parses `"foh"` or `"zoh"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "foh" => Ok(Self::Foh),
            "zoh" => Ok(Self::Zoh),
            _ => Err(EnvError::UnknownName {
                kind: "road_hold",
                name: name.into(),
                valid: "foh, zoh".into(),
            }),
        }
    }
}

/// The largest allowed `ω_c·dt`: the actuator LPF must be resolved by the sampling.
pub const MAX_OMEGA_C_DT: f64 = 1.0;

/// The discrete model of eq. 9 plus the first-order-hold road terms.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteModel {
    /// Sample time T, s.
    pub dt: f64,
    /// `A_d = e^{AT}`.
    pub ad: DMatrix<f64>,
    /// `B_d = ∫₀ᵀ e^{At} dt · B`.
    pub bd: DMatrix<f64>,
    /// `D_d = ∫₀ᵀ e^{At} dt · D` (road held constant: eq. 10).
    pub dd: DMatrix<f64>,
    /// `Γ₁ = ∫₀ᵀ e^{Aτ} (T − τ)/T dτ · D`, the weight of the road's change over a sample.
    pub gamma1: DMatrix<f64>,
    /// `C_d = C`.
    pub c: DMatrix<f64>,
}

/// Checks the sample time against the actuator bandwidth.
pub fn validate_dt(p: &VehicleParams, dt: f64) -> Result<()> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(EnvError::invalid("dt", dt, "a finite number > 0"));
    }
    let max_dt = MAX_OMEGA_C_DT / p.omega_c;
    if dt > max_dt {
        return Err(EnvError::invalid(
            "dt",
            dt,
            format!("0 < dt <= 1/omega_c = {max_dt:.6} s (the actuator LPF must be resolved: omega_c*dt <= {MAX_OMEGA_C_DT})"),
        ));
    }
    Ok(())
}

impl DiscreteModel {
    /// Discretizes the model of `p` with sample time `dt`.
    pub fn new(p: &VehicleParams, dt: f64) -> Result<Self> {
        validate_dt(p, dt)?;
        Self::from_continuous(&ContinuousModel::new(p)?, dt)
    }

    /// Discretizes given continuous matrices (ZOH on u, ZOH and FOH on w).
    pub fn from_continuous(m: &ContinuousModel, dt: f64) -> Result<Self> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(EnvError::invalid("dt", dt, "a finite number > 0"));
        }
        let n = NX + NU + 2 * NW;
        let (cu, cw, cv) = (NX, NX + NU, NX + NU + NW);
        let mut aug = DMatrix::<f64>::zeros(n, n);
        aug.view_mut((0, 0), (NX, NX)).copy_from(&(&m.a * dt));
        aug.view_mut((0, cu), (NX, NU)).copy_from(&(&m.b * dt));
        aug.view_mut((0, cw), (NX, NW)).copy_from(&(&m.d * dt));
        for i in 0..NW {
            aug[(cw + i, cv + i)] = 1.0;
        }
        let e = aug.exp();
        if e.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::Numerical {
                what: "discretization",
                detail: format!("the matrix exponential is not finite for dt = {dt}"),
            });
        }
        Ok(Self {
            dt,
            ad: e.view((0, 0), (NX, NX)).into_owned(),
            bd: e.view((0, cu), (NX, NU)).into_owned(),
            dd: e.view((0, cw), (NX, NW)).into_owned(),
            gamma1: e.view((0, cv), (NX, NW)).into_owned(),
            c: m.c.clone(),
        })
    }

    /// The road weights `(D_k, D_{k+1})` of `x⁺ = A_d x + B_d u + D_k w_k + D_{k+1} w_{k+1}`.
    pub fn road_weights(&self, hold: RoadHold) -> (DMatrix<f64>, DMatrix<f64>) {
        match hold {
            RoadHold::Foh => (&self.dd - &self.gamma1, self.gamma1.clone()),
            RoadHold::Zoh => (self.dd.clone(), DMatrix::zeros(NX, NW)),
        }
    }
}
