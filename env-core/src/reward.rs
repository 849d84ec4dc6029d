//! The paper's cost (eq. 12) as the env's reward: `r = −(eᵀQe + uᵀRu)`, `e = y_d − y`.

use crate::error::{EnvError, Result};
use crate::model::{NU, NY};

/// Diagonal weights Q on `e = y_d − y` (order [z, z̈, θ, θ̈, φ, φ̈]) and R on u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    /// Diagonal of Q.
    pub q: [f64; NY],
    /// Diagonal of R.
    pub r: [f64; NU],
}

impl Default for CostWeights {
    /// Bryson's rule: 5 mm, 5 mrad and 5 units/s² of error, 0.1 m of actuator demand.
    fn default() -> Self {
        Self {
            q: [4e4, 0.04, 4e4, 0.04, 4e4, 0.04],
            r: [100.0; NU],
        }
    }
}

impl CostWeights {
    /// Checks that Q ≥ 0 and R > 0 element-wise.
    pub fn validate(&self) -> Result<()> {
        for (i, q) in self.q.iter().enumerate() {
            if !(q.is_finite() && *q >= 0.0) {
                return Err(EnvError::invalid(
                    format!("q[{i}]"),
                    q,
                    "a finite number >= 0",
                ));
            }
        }
        for (i, r) in self.r.iter().enumerate() {
            if !(r.is_finite() && *r > 0.0) {
                return Err(EnvError::invalid(
                    format!("r[{i}]"),
                    r,
                    "a finite number > 0",
                ));
            }
        }
        Ok(())
    }

    /// The tracking term `eᵀQe` and the control term `uᵀRu`.
    #[inline]
    pub fn terms(&self, y_ref: &[f64; NY], y: &[f64; NY], u: &[f64; NU]) -> (f64, f64) {
        let mut tracking = 0.0;
        for i in 0..NY {
            let e = y_ref[i] - y[i];
            tracking += self.q[i] * e * e;
        }
        let mut control = 0.0;
        for i in 0..NU {
            control += self.r[i] * u[i] * u[i];
        }
        (tracking, control)
    }
}
