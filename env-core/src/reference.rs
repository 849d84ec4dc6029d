//! Attitude references y_d(t) = [z, z̈, θ, θ̈, φ, φ̈] (docs/design.md §4).
//!
//! Each reference carries the exact second derivatives of its position
//! references, so the acceleration terms of the cost track the motion the
//! position references imply rather than penalizing it.

use std::f64::consts::PI;
use std::sync::Arc;

use crate::error::{EnvError, Result};
use crate::model::NY;
use crate::nonlinear::MAX_ATTITUDE;

/// The largest heave a step or sine reference may ask for, m: four times the default
/// actuator travel (0.25 m), far beyond what a car can follow, so that only a typo or a unit
/// error (mm for m) is refused.
pub const MAX_HEAVE: f64 = 1.0;

/// The first of [z, θ, φ] that is not finite or lies beyond what a car can be asked for
/// (|z| ≤ [`MAX_HEAVE`], |θ|, |φ| ≤ [`MAX_ATTITUDE`], the nonlinear plant's validity
/// envelope): its name, its value and the allowed range.
fn out_of_range(zthetaphi: [f64; 3]) -> Option<(&'static str, f64, &'static str)> {
    const ATTITUDE: &str = "a finite number in [-π/4, π/4] rad (45°, the validity envelope)";
    let axes = [
        ("z", MAX_HEAVE, "a finite number in [-1, 1] m"),
        ("theta", MAX_ATTITUDE, ATTITUDE),
        ("phi", MAX_ATTITUDE, ATTITUDE),
    ];
    axes.into_iter()
        .zip(zthetaphi)
        .find(|((_, max, _), v)| !v.is_finite() || v.abs() > *max)
        .map(|((axis, _, allowed), v)| (axis, v, allowed))
}

/// A user-supplied reference sampled at the env's dt.
#[derive(Debug, Clone, PartialEq)]
pub struct CustomReference {
    /// Rows of [z, θ, φ] positions, one per step from t = 0.
    pub positions: Vec<[f64; 3]>,
    /// Rows of [z̈, θ̈, φ̈]; by default the central second difference of `positions`.
    pub accelerations: Vec<[f64; 3]>,
}

impl CustomReference {
    /// Builds a custom reference; accelerations default to second differences at `dt`.
    pub fn new(
        positions: Vec<[f64; 3]>,
        accelerations: Option<Vec<[f64; 3]>>,
        dt: f64,
    ) -> Result<Self> {
        if positions.is_empty() {
            return Err(EnvError::invalid(
                "reference.positions",
                "[]",
                "at least one row of [z, theta, phi]",
            ));
        }
        if let Some((i, (axis, v, allowed))) = positions
            .iter()
            .enumerate()
            .find_map(|(i, r)| out_of_range(*r).map(|e| (i, e)))
        {
            return Err(EnvError::invalid(
                format!("reference.positions[{i}].{axis}"),
                v,
                allowed,
            ));
        }
        let accelerations = match accelerations {
            Some(acc) => {
                if acc.len() != positions.len() {
                    return Err(EnvError::Shape {
                        field: "reference.accelerations",
                        expected: format!("({}, 3)", positions.len()),
                        got: format!("({}, 3)", acc.len()),
                    });
                }
                if acc.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(EnvError::invalid(
                        "reference.accelerations",
                        "non-finite",
                        "finite numbers",
                    ));
                }
                acc
            }
            None => {
                let n = positions.len();
                (0..n)
                    .map(|i| {
                        if n < 3 || i == 0 || i == n - 1 {
                            [0.0; 3]
                        } else {
                            let mut a = [0.0; 3];
                            for (j, aj) in a.iter_mut().enumerate() {
                                *aj = (positions[i + 1][j] - 2.0 * positions[i][j]
                                    + positions[i - 1][j])
                                    / (dt * dt);
                            }
                            a
                        }
                    })
                    .collect()
            }
        };
        Ok(Self {
            positions,
            accelerations,
        })
    }
}

/// The attitude reference of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// y_d = 0: hold the body level.
    Zero,
    /// Steps of the given heights at `t_step`.
    Step {
        z: f64,
        theta: f64,
        phi: f64,
        t_step: f64,
    },
    /// `z·sin(2πt/period)`, likewise θ and φ.
    Sine {
        z: f64,
        theta: f64,
        phi: f64,
        period: f64,
    },
    /// Given arrays, held at their last row after the end.
    Custom(Arc<CustomReference>),
    /// The sum of several references, e.g. `step+sine`: a sine about a stepped set point.
    Combined(Vec<Reference>),
}

/// Names accepted by [`Reference::parse`].
pub const REFERENCE_NAMES: &[&str] = &["zero", "step", "sine", "custom"];

impl Reference {
    /// The paper's step: 0.05 m heave, 0.1 rad pitch, 0.2 rad roll at t = 1 s.
    pub fn paper_step() -> Self {
        Self::Step {
            z: 0.05,
            theta: 0.1,
            phi: 0.2,
            t_step: 1.0,
        }
    }

    /// The paper's sine: amplitudes 0.05 m, 0.1 rad, 0.2 rad with a 2 s period.
    pub fn paper_sine() -> Self {
        Self::Sine {
            z: 0.05,
            theta: 0.1,
            phi: 0.2,
            period: 2.0,
        }
    }

    /// Parses a reference name with the paper's defaults (`custom` needs arrays, so it is built directly).
    /// Names joined by `+` (e.g. `step+sine`) give their sum.
    pub fn parse(name: &str) -> Result<Self> {
        if name.contains('+') {
            let parts = name
                .split('+')
                .map(|p| match p {
                    "custom" => Err(EnvError::invalid(
                        "reference",
                        name,
                        "a sum of zero, step and sine",
                    )),
                    other => Self::parse(other),
                })
                .collect::<Result<Vec<_>>>()?;
            return Ok(Self::Combined(parts));
        }
        match name {
            "zero" => Ok(Self::Zero),
            "step" => Ok(Self::paper_step()),
            "sine" => Ok(Self::paper_sine()),
            _ => Err(EnvError::UnknownName {
                kind: "reference",
                name: name.into(),
                valid: REFERENCE_NAMES.join(", "),
            }),
        }
    }

    /// The short name of this reference.
    pub fn name(&self) -> String {
        match self {
            Self::Zero => "zero".into(),
            Self::Step { .. } => "step".into(),
            Self::Sine { .. } => "sine".into(),
            Self::Custom(_) => "custom".into(),
            Self::Combined(parts) => parts.iter().map(Self::name).collect::<Vec<_>>().join("+"),
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        let amplitudes = |z: f64, theta: f64, phi: f64| match out_of_range([z, theta, phi]) {
            Some((axis, v, allowed)) => {
                Err(EnvError::invalid(format!("reference.{axis}"), v, allowed))
            }
            None => Ok(()),
        };
        match self {
            Self::Zero | Self::Custom(_) => Ok(()),
            Self::Combined(parts) => parts.iter().try_for_each(Self::validate),
            Self::Step {
                z,
                theta,
                phi,
                t_step,
            } => {
                amplitudes(*z, *theta, *phi)?;
                if !(t_step.is_finite() && *t_step >= 0.0) {
                    return Err(EnvError::invalid(
                        "reference.t_step",
                        t_step,
                        "a finite number >= 0",
                    ));
                }
                Ok(())
            }
            Self::Sine {
                z,
                theta,
                phi,
                period,
            } => {
                amplitudes(*z, *theta, *phi)?;
                if !(period.is_finite() && *period > 0.0) {
                    return Err(EnvError::invalid(
                        "reference.period",
                        period,
                        "a finite number > 0",
                    ));
                }
                Ok(())
            }
        }
    }

    /// y_d at step `k` of sample time `dt`.
    pub fn at(&self, k: usize, dt: f64) -> [f64; NY] {
        let t = k as f64 * dt;
        match self {
            Self::Zero => [0.0; NY],
            Self::Step {
                z,
                theta,
                phi,
                t_step,
            } => {
                if t >= *t_step {
                    [*z, 0.0, *theta, 0.0, *phi, 0.0]
                } else {
                    [0.0; NY]
                }
            }
            Self::Sine {
                z,
                theta,
                phi,
                period,
            } => {
                let w = 2.0 * PI / period;
                let s = (w * t).sin();
                let a = -w * w * s;
                [z * s, z * a, theta * s, theta * a, phi * s, phi * a]
            }
            Self::Custom(c) => {
                let i = k.min(c.positions.len() - 1);
                let (p, a) = (c.positions[i], c.accelerations[i]);
                [p[0], a[0], p[1], a[1], p[2], a[2]]
            }
            Self::Combined(parts) => {
                let mut y = [0.0; NY];
                for part in parts {
                    for (yi, v) in y.iter_mut().zip(part.at(k, dt)) {
                        *yi += v;
                    }
                }
                y
            }
        }
    }

    /// The reference for steps `0..len`, precomputed once per batch.
    pub fn table(&self, dt: f64, len: usize) -> Vec<[f64; NY]> {
        (0..len).map(|k| self.at(k, dt)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplitudes_beyond_the_envelope_are_refused_naming_the_field() {
        let step = |z, theta, phi| Reference::Step {
            z,
            theta,
            phi,
            t_step: 1.0,
        };
        let sine = |z, theta, phi| Reference::Sine {
            z,
            theta,
            phi,
            period: 2.0,
        };
        let field = |r: Reference| match r.validate() {
            Err(EnvError::InvalidParameter { field, allowed, .. }) => Some((field, allowed)),
            Ok(()) => None,
            Err(e) => Some((format!("another error: {e}"), String::new())),
        };
        // The bounds themselves are allowed.
        assert_eq!(field(step(MAX_HEAVE, MAX_ATTITUDE, -MAX_ATTITUDE)), None);
        assert_eq!(field(sine(-MAX_HEAVE, -MAX_ATTITUDE, MAX_ATTITUDE)), None);
        let refused = [
            (step(0.0, 1e9, 0.0), "reference.theta"),
            (step(0.0, 0.0, -0.8), "reference.phi"),
            (sine(1.0001, 0.0, 0.0), "reference.z"),
            (sine(0.0, MAX_ATTITUDE + 1e-12, 0.0), "reference.theta"),
            (sine(f64::NAN, 0.0, 0.0), "reference.z"),
        ];
        for (r, want) in refused {
            let got = field(r);
            assert_eq!(got.as_ref().map(|f| f.0.as_str()), Some(want));
            assert!(got.is_some_and(|f| f.1.contains('[')));
        }
        // A custom reference, row by row.
        let custom =
            CustomReference::new(vec![[0.0; 3], [0.0, 0.0, 0.0], [0.0, 2.0, 0.0]], None, 0.01);
        assert!(
            matches!(&custom, Err(EnvError::InvalidParameter { field, .. }) if field == "reference.positions[2].theta"),
            "{custom:?}"
        );
        assert!(
            CustomReference::new(vec![[MAX_HEAVE, MAX_ATTITUDE, -MAX_ATTITUDE]], None, 0.01)
                .is_ok()
        );
        // A sum of references is checked part by part.
        let sum = Reference::Combined(vec![step(0.0, 0.1, 0.0), sine(0.0, 0.0, 2.0)]);
        assert_eq!(field(sum).map(|f| f.0), Some("reference.phi".into()));
    }

    #[test]
    fn step_switches_at_t_step() {
        let r = Reference::paper_step();
        assert_eq!(r.at(99, 0.01), [0.0; NY]);
        assert_eq!(r.at(100, 0.01), [0.05, 0.0, 0.1, 0.0, 0.2, 0.0]);
    }

    #[test]
    fn sine_acceleration_is_the_second_derivative() {
        let r = Reference::paper_sine();
        let dt = 1e-3;
        for k in [10usize, 333, 1500] {
            let (a, b, c) = (r.at(k - 1, dt), r.at(k, dt), r.at(k + 1, dt));
            for (pos, acc) in [(0, 1), (2, 3), (4, 5)] {
                let fd = (a[pos] - 2.0 * b[pos] + c[pos]) / (dt * dt);
                assert!((fd - b[acc]).abs() < 1e-4, "{k} {pos}: {fd} vs {}", b[acc]);
            }
        }
    }

    #[test]
    fn combined_is_the_sum() {
        let c = Reference::parse("step+sine").ok();
        let (s, n) = (Reference::paper_step(), Reference::paper_sine());
        for k in [0usize, 50, 150, 333] {
            let want: Vec<f64> = s
                .at(k, 0.01)
                .iter()
                .zip(n.at(k, 0.01))
                .map(|(a, b)| a + b)
                .collect();
            assert_eq!(c.as_ref().map(|c| c.at(k, 0.01).to_vec()), Some(want));
        }
        assert_eq!(c.map(|c| c.name()).as_deref(), Some("step+sine"));
        assert!(Reference::parse("step+wiggle").is_err());
    }

    #[test]
    fn unknown_name_lists_valid() {
        match Reference::parse("ramp") {
            Err(EnvError::UnknownName { valid, .. }) => assert!(valid.contains("step")),
            other => unreachable!("{other:?}"),
        }
    }

    #[test]
    fn custom_second_difference() {
        let dt = 0.01;
        let pos: Vec<[f64; 3]> = (0..50)
            .map(|k| {
                let t = k as f64 * dt;
                [t * t, 0.0, 0.0]
            })
            .collect();
        let c = CustomReference::new(pos, None, dt);
        let c = match c {
            Ok(c) => c,
            Err(e) => unreachable!("{e}"),
        };
        assert!((c.accelerations[10][0] - 2.0).abs() < 1e-9);
    }
}
