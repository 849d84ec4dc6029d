//! The controllers' internal model and the cost weights as matrices.
//!
//! By default the model is the paper's eq. 9, the road held constant over a
//! sample: `x⁺ = A_d x + B_d u + D_d w_k` ([`RoadHold::Zoh`]). With
//! [`RoadHold::Foh`] the road is taken as piecewise linear between samples, as
//! the env's plant integrates it: `x⁺ = A_d x + B_d u + D_k w_k + D_{k+1} w_{k+1}`
//! with `D_k = D_d − Γ₁`, `D_{k+1} = Γ₁` ([`DiscreteModel::road_weights`]).

use nalgebra::DMatrix;
use taps_env_core::model::{NU, NW, NX, NY};
use taps_env_core::{CostWeights, DiscreteModel, RoadHold, VehicleParams};

use crate::error::{AgentError, Result};

/// What every model-based agent is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlModel {
    /// The discrete model; the agents use `ad`, `bd`, `dd` (ZOH road), `gamma1`
    /// (FOH road only) and `c`.
    pub model: DiscreteModel,
    /// The cost weights (the env reward's by default).
    pub weights: CostWeights,
    /// Actuator travel limit, m: the action is `u / travel_limit`.
    pub travel_limit: f64,
    /// Actuator speed limit, m/s, if any.
    pub speed_limit: Option<f64>,
    /// How the internal model holds the road over a sample: [`RoadHold::Zoh`]
    /// (the paper's eq. 9, the default of every constructor) or [`RoadHold::Foh`]
    /// (the plant's piecewise-linear road; needs the next road sample w(k+1)).
    pub road_hold: RoadHold,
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
            ("model.dd", model.dd.shape(), (NX, NW)),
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
            road_hold: RoadHold::Zoh,
        })
    }

    /// The same model with the road held by `hold` over a sample. FOH needs
    /// `model.gamma1` (22 × 4).
    pub fn with_road_hold(mut self, hold: RoadHold) -> Result<Self> {
        let (got, want) = (self.model.gamma1.shape(), (NX, NW));
        if hold == RoadHold::Foh && got != want {
            return Err(AgentError::shape(
                "model.gamma1",
                format!("{} × {}", want.0, want.1),
                format!("{} × {}", got.0, got.1),
            ));
        }
        self.road_hold = hold;
        Ok(self)
    }

    /// The road weights `(D_k, D_{k+1})` of the internal model,
    /// `x⁺ = A_d x + B_d u + D_k w_k + D_{k+1} w_{k+1}`: `(D_d, 0)` for ZOH,
    /// `(D_d − Γ₁, Γ₁)` for FOH.
    pub fn road_weights(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        self.model.road_weights(self.road_hold)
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
