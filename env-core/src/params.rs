//! Vehicle parameters of the TAPS full car, validated once at construction.
//!
//! Defaults follow docs/design.md §2: Table 1 of the paper where it gives a value, the
//! Table 6 calibration of the passive response for the suspension, and stated
//! choices for the rest (see `docs/model.md`).

use crate::error::{EnvError, Result};

/// Physical parameters of the 11-DOF TAPS model and its actuator limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Sprung (body) mass m_b, kg.
    pub m_b: f64,
    /// Unsprung (wheel) mass m_w per corner, kg.
    pub m_w: f64,
    /// Pitch inertia I_p, kg·m².
    pub i_p: f64,
    /// Roll inertia I_r, kg·m².
    pub i_r: f64,
    /// Distance from the centre of mass to the front axle, m.
    pub a: f64,
    /// Distance from the centre of mass to the rear axle, m.
    pub b: f64,
    /// Front track width B_f, m.
    pub b_f: f64,
    /// Rear track width B_r, m.
    pub b_r: f64,
    /// Suspension spring stiffness k_s, N/m.
    pub k_s: f64,
    /// Suspension damping c_s, N·s/m (zero allowed: the undamped car).
    pub c_s: f64,
    /// Tyre stiffness k_t, N/m.
    pub k_t: f64,
    /// Actuator low-pass cut-off ω_c, rad/s.
    pub omega_c: f64,
    /// Actuator low-pass damping ratio ζ.
    pub zeta: f64,
    /// Actuator travel limit |u'| ≤ travel_limit, m.
    pub travel_limit: f64,
    /// Optional actuator speed limit |u̇'| ≤ speed_limit, m/s.
    pub speed_limit: Option<f64>,
    /// Vehicle forward speed, m/s (sets the rear-wheel delay and road sampling).
    pub speed: f64,
}

/// The actuator speed limit of the vehicle preset (docs/design.md §2), m/s.
pub const VEHICLE_SPEED_LIMIT: f64 = 0.3;

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            m_b: 150.0,
            m_w: 10.0,
            i_p: 20.29,
            i_r: 16.2,
            a: 0.65,
            b: 0.65,
            b_f: 1.2,
            b_r: 1.2,
            k_s: 27_300.0,
            c_s: 1_000.0,
            k_t: 120_000.0,
            omega_c: 40.0,
            zeta: 0.7,
            travel_limit: 0.25,
            speed_limit: None,
            speed: 1.0,
        }
    }
}

/// Names of the parameters settable by name, in a stable order (for error messages and overrides).
pub const PARAM_NAMES: &[&str] = &[
    "m_b",
    "m_w",
    "i_p",
    "i_r",
    "a",
    "b",
    "b_f",
    "b_r",
    "k_s",
    "c_s",
    "k_t",
    "omega_c",
    "zeta",
    "travel_limit",
    "speed_limit",
    "speed",
];

fn require_positive(field: &str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(EnvError::invalid(field, value, "a finite number > 0"))
    }
}

impl VehicleParams {
    /// The vehicle preset: defaults plus the real car's actuator speed limit.
    pub fn vehicle() -> Self {
        Self {
            speed_limit: Some(VEHICLE_SPEED_LIMIT),
            ..Self::default()
        }
    }

    /// Wheelbase L = a + b, m.
    pub fn wheelbase(&self) -> f64 {
        self.a + self.b
    }

    /// Longitudinal lever arm l_i of each corner (FL, FR, RL, RR): θ > 0 lowers the front.
    pub fn lever_pitch(&self) -> [f64; 4] {
        [-self.a, -self.a, self.b, self.b]
    }

    /// Lateral lever arm s_i of each corner (FL, FR, RL, RR): φ > 0 lifts the left side.
    pub fn lever_roll(&self) -> [f64; 4] {
        [
            0.5 * self.b_f,
            -0.5 * self.b_f,
            0.5 * self.b_r,
            -0.5 * self.b_r,
        ]
    }

    /// Checks every field; the error names the first bad one and its allowed range.
    pub fn validate(&self) -> Result<()> {
        require_positive("m_b", self.m_b)?;
        require_positive("m_w", self.m_w)?;
        require_positive("i_p", self.i_p)?;
        require_positive("i_r", self.i_r)?;
        require_positive("a", self.a)?;
        require_positive("b", self.b)?;
        require_positive("b_f", self.b_f)?;
        require_positive("b_r", self.b_r)?;
        require_positive("k_s", self.k_s)?;
        if !(self.c_s.is_finite() && self.c_s >= 0.0) {
            return Err(EnvError::invalid("c_s", self.c_s, "a finite number >= 0"));
        }
        require_positive("k_t", self.k_t)?;
        require_positive("omega_c", self.omega_c)?;
        require_positive("zeta", self.zeta)?;
        require_positive("travel_limit", self.travel_limit)?;
        if let Some(v) = self.speed_limit {
            require_positive("speed_limit", v)?;
        }
        require_positive("speed", self.speed)?;
        Ok(())
    }

    /// Sets one parameter by name (used by scenario overrides and the Python API).
    /// A rejected value leaves the parameters unchanged.
    pub fn set(&mut self, name: &str, value: f64) -> Result<()> {
        // Work on a copy so a rejected value leaves `self` unchanged.
        let mut next = *self;
        let slot = match name {
            "m_b" => &mut next.m_b,
            "m_w" => &mut next.m_w,
            "i_p" => &mut next.i_p,
            "i_r" => &mut next.i_r,
            "a" => &mut next.a,
            "b" => &mut next.b,
            "b_f" => &mut next.b_f,
            "b_r" => &mut next.b_r,
            "k_s" => &mut next.k_s,
            "c_s" => &mut next.c_s,
            "k_t" => &mut next.k_t,
            "omega_c" => &mut next.omega_c,
            "zeta" => &mut next.zeta,
            "travel_limit" => &mut next.travel_limit,
            "speed" => &mut next.speed,
            "speed_limit" => {
                next.speed_limit = Some(value);
                next.validate()?;
                *self = next;
                return Ok(());
            }
            _ => {
                return Err(EnvError::UnknownName {
                    kind: "vehicle parameter",
                    name: name.to_string(),
                    valid: PARAM_NAMES.join(", "),
                })
            }
        };
        *slot = value;
        next.validate()?;
        *self = next;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert!(VehicleParams::default().validate().is_ok());
        assert!(VehicleParams::vehicle().validate().is_ok());
    }

    #[test]
    fn non_positive_values_name_the_field() {
        for name in ["m_b", "m_w", "i_p", "i_r", "k_s", "k_t", "omega_c", "speed"] {
            let mut p = VehicleParams::default();
            let err = p.set(name, 0.0).err();
            match err {
                Some(EnvError::InvalidParameter { field, .. }) => assert_eq!(field, name),
                other => unreachable!("{name}: expected InvalidParameter, got {other:?}"),
            }
        }
        let mut p = VehicleParams::default();
        assert!(p.set("c_s", 0.0).is_ok());
        assert!(p.set("c_s", -1.0).is_err());
        assert!(p.set("m_b", f64::NAN).is_err());
    }

    #[test]
    fn unknown_name_lists_valid_ones() {
        let mut p = VehicleParams::default();
        match p.set("mass", 1.0) {
            Err(EnvError::UnknownName { valid, .. }) => assert!(valid.contains("m_b")),
            other => unreachable!("{other:?}"),
        }
    }
}
