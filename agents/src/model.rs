//! The controllers' internal model: the paper's eq. 9 (road held constant over a
//! sample, `x⁺ = A_d x + B_d u + D_d w_k`) and the cost weights as matrices.

use nalgebra::DMatrix;
use taps_env_core::model::{NU, NX, NY};
use taps_env_core::{CostWeights, DiscreteModel, VehicleParams};

use crate::error::{AgentError, Result};

/// What every model-based agent is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlModel {
    /// The discrete model; the agents use `ad`, `bd`, `dd` (ZOH road) and `c`.
    pub model: DiscreteModel,
    /// The cost weights (the env reward's by default).
    pub weights: CostWeights,
    /// Actuator travel limit, m: the action is `u / travel_limit`.
    pub travel_limit: f64,
    /// Actuator speed limit, m/s, if any.
    pub speed_limit: Option<f64>,
}

impl ControlModel {
    /// Discretizes `params` at `dt` and takes the limits from `params`.
    pub fn new(params: &VehicleParams, dt: f64, weights: &CostWeights) -> Result<Self> {
        params.validate()?;
        weights.validate()?;
        let model = DiscreteModel::new(params, dt)?;
        Self::from_model(model, weights, params.travel_limit, params.speed_limit)
    }

    /// From a given discrete model and limits.
    pub fn from_model(
        model: DiscreteModel,
        weights: &CostWeights,
        travel_limit: f64,
        speed_limit: Option<f64>,
    ) -> Result<Self> {
        weights.validate()?;
        if !(travel_limit.is_finite() && travel_limit > 0.0) {
            return Err(AgentError::invalid(
                "travel_limit",
                travel_limit,
                "a finite number > 0 (m)",
            ));
        }
        if let Some(v) = speed_limit {
            if !(v.is_finite() && v > 0.0) {
                return Err(AgentError::invalid(
                    "speed_limit",
                    v,
                    "a finite number > 0 (m/s)",
                ));
            }
        }
        let shapes = [
            ("model.ad", model.ad.shape(), (NX, NX)),
            ("model.bd", model.bd.shape(), (NX, NU)),
            ("model.dd", model.dd.shape(), (NX, taps_env_core::model::NW)),
            ("model.c", model.c.shape(), (NY, NX)),
        ];
        for (field, got, want) in shapes {
            if got != want {
                return Err(AgentError::shape(
                    field,
                    format!("{} × {}", want.0, want.1),
                    format!("{} × {}", got.0, got.1),
                ));
            }
        }
        Ok(Self {
            model,
            weights: *weights,
            travel_limit,
            speed_limit,
        })
    }

    /// `Q_y = diag(q)`, 6 × 6.
    pub fn q_output(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&self.weights.q))
    }

    /// `R = diag(r)`, 4 × 4.
    pub fn r_input(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&self.weights.r))
    }

    /// The state weight `Cᵀ Q_y C`, 22 × 22 (positive semidefinite).
    pub fn q_state(&self) -> DMatrix<f64> {
        let c = &self.model.c;
        let mut q = c.transpose() * self.q_output() * c;
        // Exact symmetry for the DARE's checks.
        for i in 0..NX {
            for j in (i + 1)..NX {
                let v = 0.5 * (q[(i, j)] + q[(j, i)]);
                q[(i, j)] = v;
                q[(j, i)] = v;
            }
        }
        q
    }
}
