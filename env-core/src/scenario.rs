//! Scenarios: a road × a reference × a duration, named `"{road}/{reference}"`.

use crate::error::{EnvError, Result};
use crate::reference::{Reference, REFERENCE_NAMES};
use crate::road::{Road, ROAD_NAMES};

/// Default episode length of a scenario, s (docs/design.md §5: a road case lasts 15 s).
pub const DEFAULT_DURATION: f64 = 15.0;

/// The 11 simulated cases of the paper (§4.1.1–4.1.4).
pub const PAPER_SCENARIOS: [&str; 11] = [
    "flat/step",
    "flat/sine",
    "sine/zero",
    "sine/step",
    "sine/sine",
    "single-side/zero",
    "single-side/step",
    "single-side/sine",
    "iso-c/zero",
    "iso-c/step",
    "iso-c/sine",
];

/// One scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The road.
    pub road: Road,
    /// The attitude reference.
    pub reference: Reference,
    /// Episode length, s.
    pub duration: f64,
}

impl Scenario {
    /// Parses `"{road}/{reference}"` with the defaults of each part.
    pub fn parse(name: &str) -> Result<Self> {
        let Some((road, reference)) = name.split_once('/') else {
            return Err(EnvError::UnknownName {
                kind: "scenario",
                name: name.into(),
                valid: format!(
                    "\"{{road}}/{{reference}}\" with road in [{}] and reference in [{}], e.g. {}",
                    ROAD_NAMES.join(", "),
                    REFERENCE_NAMES.join(", "),
                    PAPER_SCENARIOS.join(", ")
                ),
            });
        };
        Ok(Self {
            road: Road::parse(road)?,
            reference: Reference::parse(reference)?,
            duration: DEFAULT_DURATION,
        })
    }

    /// The scenario's name.
    pub fn name(&self) -> String {
        format!("{}/{}", self.road.name(), self.reference.name())
    }

    /// Checks the parts.
    pub fn validate(&self) -> Result<()> {
        self.road.validate()?;
        self.reference.validate()?;
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(EnvError::invalid(
                "duration",
                self.duration,
                "a finite number of seconds > 0",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_scenarios_parse() {
        for name in PAPER_SCENARIOS {
            let s = Scenario::parse(name);
            assert_eq!(s.map(|s| s.name()).ok().as_deref(), Some(name));
        }
    }

    #[test]
    fn bad_names_are_named() {
        assert!(matches!(
            Scenario::parse("iso-c"),
            Err(EnvError::UnknownName {
                kind: "scenario",
                ..
            })
        ));
        assert!(matches!(
            Scenario::parse("moon/zero"),
            Err(EnvError::UnknownName { kind: "road", .. })
        ));
        assert!(matches!(
            Scenario::parse("flat/wiggle"),
            Err(EnvError::UnknownName {
                kind: "reference",
                ..
            })
        ));
    }
}
