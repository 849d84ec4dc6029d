//! Per-car parameter randomization: each car of a batch draws its own
//! parameters at every reset from seeded distributions (domain randomization).
//!
//! The draw depends only on the car's episode seed, so a randomized batch is
//! deterministic and each car equals a single env built with its drawn
//! parameters. The plant of each drawn set is discretized once, at reset.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::discretize::validate_dt;
use crate::error::{EnvError, Result};
use crate::nonlinear::MAX_ACTUATOR_DELAY;
use crate::params::{VehicleParams, PARAM_NAMES};
use crate::rng::Rng;

/// The randomizable parameter of the nonlinear plant (a pure dead time on the demand, s).
pub const ACTUATOR_DELAY: &str = "actuator_delay";
/// A factor on every road height of the car. ISO 8608 classes are a factor 2 apart in height
/// (4 in Gq), so `("uniform", 0.5, 2.0)` on an `iso-c` road spans classes B to D.
pub const ROAD_SCALE: &str = "road_scale";

/// One car's draw: its parameters, and the extras that are not vehicle parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Draw {
    /// The vehicle parameters.
    pub params: VehicleParams,
    /// The nonlinear plant's actuator dead time, s, when randomized.
    pub actuator_delay: Option<f64>,
    /// The factor on the road heights, when randomized.
    pub road_scale: Option<f64>,
}

/// How one parameter is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distribution {
    /// Uniform in [low, high] (absolute value).
    Uniform { low: f64, high: f64 },
    /// The nominal value times a factor uniform in [low, high].
    Scale { low: f64, high: f64 },
}

impl Distribution {
    /// Parses `("uniform", low, high)` or `("scale", low, high)`.
    pub fn parse(kind: &str, low: f64, high: f64, field: &str) -> Result<Self> {
        if !(low.is_finite() && high.is_finite() && low <= high) {
            return Err(EnvError::invalid(
                format!("randomize.{field}"),
                format!("({kind}, {low}, {high})"),
                "finite low <= high",
            ));
        }
        match kind {
            "uniform" => Ok(Self::Uniform { low, high }),
            "scale" => Ok(Self::Scale { low, high }),
            _ => Err(EnvError::UnknownName {
                kind: "distribution",
                name: kind.into(),
                valid: "uniform, scale".into(),
            }),
        }
    }

    fn bounds(&self, nominal: f64) -> (f64, f64) {
        match *self {
            Self::Uniform { low, high } => (low, high),
            Self::Scale { low, high } => (nominal * low, nominal * high),
        }
    }

    fn draw(&self, nominal: f64, rng: &mut Rng) -> f64 {
        let (lo, hi) = self.bounds(nominal);
        lo + (hi - lo) * rng.uniform_open()
    }
}

fn nominal_value(p: &VehicleParams, name: &str) -> f64 {
    match name {
        "m_b" => p.m_b,
        "m_w" => p.m_w,
        "i_p" => p.i_p,
        "i_r" => p.i_r,
        "a" => p.a,
        "b" => p.b,
        "b_f" => p.b_f,
        "b_r" => p.b_r,
        "k_s" => p.k_s,
        "c_s" => p.c_s,
        "k_t" => p.k_t,
        "omega_c" => p.omega_c,
        "zeta" => p.zeta,
        "travel_limit" => p.travel_limit,
        "speed_limit" => p.speed_limit.unwrap_or(crate::params::VEHICLE_SPEED_LIMIT),
        _ => p.speed,
    }
}

/// The parameters to draw, in a fixed order (the order of the draws).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Randomization {
    /// (parameter name, distribution).
    pub params: Vec<(String, Distribution)>,
}

impl Randomization {
    /// Whether nothing is randomized.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Checks names, and that both ends of every range give a valid car at `dt`.
    /// `actuator_delay` (a nonlinear-plant parameter) is allowed only when `nonlinear`.
    pub fn validate(&self, nominal: &VehicleParams, dt: f64, nonlinear: bool) -> Result<()> {
        for (name, dist) in &self.params {
            if name == ROAD_SCALE {
                let (lo, hi) = dist.bounds(1.0);
                if !(lo > 0.0 && hi.is_finite()) {
                    return Err(EnvError::invalid(
                        "randomize.road_scale",
                        format!("[{lo}, {hi}]"),
                        "a range of factors > 0",
                    ));
                }
                continue;
            }
            if name == ACTUATOR_DELAY {
                if !nonlinear {
                    return Err(EnvError::invalid(
                        "randomize.actuator_delay",
                        "with plant=linear",
                        "only with plant=\"nonlinear\" (the linear plant has no dead time)",
                    ));
                }
                let (lo, hi) = dist.bounds(0.0);
                if !(lo >= 0.0 && hi <= MAX_ACTUATOR_DELAY) {
                    return Err(EnvError::invalid(
                        "randomize.actuator_delay",
                        format!("[{lo}, {hi}] s"),
                        format!("a range within 0..={MAX_ACTUATOR_DELAY} s (uniform; the delay buffer holds at most {MAX_ACTUATOR_DELAY} s)"),
                    ));
                }
                continue;
            }
            if !PARAM_NAMES.contains(&name.as_str()) {
                return Err(EnvError::UnknownName {
                    kind: "randomized parameter",
                    name: name.clone(),
                    valid: format!(
                        "{}, {ACTUATOR_DELAY} (nonlinear plant)",
                        PARAM_NAMES.join(", ")
                    ),
                });
            }
            let (lo, hi) = dist.bounds(nominal_value(nominal, name));
            for v in [lo, hi] {
                let mut p = *nominal;
                p.set(name, v).map_err(|e| match e {
                    EnvError::InvalidParameter {
                        field,
                        value,
                        allowed,
                    } => EnvError::InvalidParameter {
                        field: format!("randomize.{field}"),
                        value,
                        allowed: format!("a range whose ends are valid: {allowed}"),
                    },
                    other => other,
                })?;
                validate_dt(&p, dt)?;
            }
        }
        Ok(())
    }

    /// The draw of one episode, from the seed's own stream.
    pub fn sample(&self, nominal: &VehicleParams, seed: u64) -> Result<Draw> {
        let mut rng = Rng::derive(seed, 3);
        let mut draw = Draw {
            params: *nominal,
            actuator_delay: None,
            road_scale: None,
        };
        for (name, dist) in &self.params {
            match name.as_str() {
                ACTUATOR_DELAY => draw.actuator_delay = Some(dist.draw(0.0, &mut rng)),
                ROAD_SCALE => draw.road_scale = Some(dist.draw(1.0, &mut rng)),
                _ => {
                    let v = dist.draw(nominal_value(nominal, name), &mut rng);
                    draw.params.set(name, v)?;
                }
            }
        }
        Ok(draw)
    }
}

/// Bit pattern of a parameter set: the key of the model cache.
pub(crate) fn param_key(p: &VehicleParams) -> [u64; 16] {
    [
        p.m_b.to_bits(),
        p.m_w.to_bits(),
        p.i_p.to_bits(),
        p.i_r.to_bits(),
        p.a.to_bits(),
        p.b.to_bits(),
        p.b_f.to_bits(),
        p.b_r.to_bits(),
        p.k_s.to_bits(),
        p.c_s.to_bits(),
        p.k_t.to_bits(),
        p.omega_c.to_bits(),
        p.zeta.to_bits(),
        p.travel_limit.to_bits(),
        p.speed_limit.map_or(u64::MAX, f64::to_bits),
        p.speed.to_bits(),
    ]
}

/// A bounded cache of built models by parameter set, shared by the threads of a batch.
#[derive(Debug)]
pub(crate) struct ModelCache<M> {
    map: Mutex<HashMap<[u64; 16], Arc<M>>>,
    capacity: usize,
}

impl<M> ModelCache<M> {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            map: Mutex::new(HashMap::new()),
            capacity,
        }
    }

    /// The cached model of `p`, or the one `build` makes (then cached).
    pub(crate) fn get_or_build(
        &self,
        p: &VehicleParams,
        build: impl FnOnce() -> Result<M>,
    ) -> Result<Arc<M>> {
        let key = param_key(p);
        if let Ok(map) = self.map.lock() {
            if let Some(m) = map.get(&key) {
                return Ok(Arc::clone(m));
            }
        }
        let m = Arc::new(build()?);
        if let Ok(mut map) = self.map.lock() {
            if map.len() >= self.capacity {
                map.clear();
            }
            map.insert(key, Arc::clone(&m));
        }
        Ok(m)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn r(list: &[(&str, Distribution)]) -> Randomization {
        Randomization {
            params: list.iter().map(|(n, d)| (n.to_string(), *d)).collect(),
        }
    }

    #[test]
    fn draws_are_in_range_and_deterministic() {
        let nominal = VehicleParams::default();
        let rz = r(&[
            (
                "m_b",
                Distribution::Uniform {
                    low: 130.0,
                    high: 190.0,
                },
            ),
            (
                "k_s",
                Distribution::Scale {
                    low: 0.8,
                    high: 1.2,
                },
            ),
        ]);
        rz.validate(&nominal, 0.01, false).unwrap();
        for seed in 0..200 {
            let p = rz.sample(&nominal, seed).unwrap().params;
            assert!((130.0..=190.0).contains(&p.m_b));
            assert!((0.8 * 27_300.0..=1.2 * 27_300.0).contains(&p.k_s));
            assert_eq!(p, rz.sample(&nominal, seed).unwrap().params);
        }
        assert_ne!(
            rz.sample(&nominal, 1).unwrap(),
            rz.sample(&nominal, 2).unwrap()
        );
    }

    #[test]
    fn bad_ranges_are_named() {
        let nominal = VehicleParams::default();
        let bad_mass = r(&[(
            "m_b",
            Distribution::Uniform {
                low: -1.0,
                high: 10.0,
            },
        )]);
        assert!(
            matches!(bad_mass.validate(&nominal, 0.01, false), Err(EnvError::InvalidParameter { field, .. }) if field == "randomize.m_b")
        );
        let unknown = r(&[(
            "mass",
            Distribution::Scale {
                low: 0.9,
                high: 1.1,
            },
        )]);
        assert!(matches!(
            unknown.validate(&nominal, 0.01, false),
            Err(EnvError::UnknownName { .. })
        ));
        assert!(Distribution::parse("uniform", 2.0, 1.0, "m_b").is_err());
        assert!(Distribution::parse("gauss", 1.0, 2.0, "m_b").is_err());
        let fast = r(&[(
            "omega_c",
            Distribution::Uniform {
                low: 40.0,
                high: 200.0,
            },
        )]);
        assert!(
            matches!(fast.validate(&nominal, 0.01, false), Err(EnvError::InvalidParameter { field, .. }) if field == "dt")
        );
    }
}
