//! The one error type of `taps-env-core`.
//!
//! Every variant names the offending field and, where there is one, the allowed
//! range, so the Python layer can map it to a precise exception unchanged.

use thiserror::Error;

/// Errors raised while building or stepping the TAPS model.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// A numeric parameter is outside its allowed range.
    #[error("invalid value for `{field}`: {value} (allowed: {allowed})")]
    InvalidParameter {
        field: String,
        value: String,
        allowed: String,
    },
    /// An unknown road, reference, scenario or option name.
    #[error("unknown {kind} `{name}`; valid: {valid}")]
    UnknownName {
        kind: &'static str,
        name: String,
        valid: String,
    },
    /// A road profile CSV that cannot be read.
    #[error("road profile `{path}` line {line}: {message}")]
    ProfileParse {
        path: String,
        line: usize,
        message: String,
    },
    /// An input array of the wrong length or shape.
    #[error("`{field}` has the wrong shape: expected {expected}, got {got}")]
    Shape {
        field: &'static str,
        expected: String,
        got: String,
    },
    /// A NaN or infinite entry in an action.
    #[error("`action` holds a non-finite value {value} for car {car}, actuator {actuator} (allowed: finite numbers; [-1, 1] is the range, larger magnitudes are clipped)")]
    NonFiniteAction {
        car: usize,
        actuator: usize,
        value: f64,
    },
    /// `step` called on a car that was never reset.
    #[error("step() called before reset(): call reset() first")]
    NotReset,
    /// A configuration whose memory would exceed the limit (or that the allocator refused).
    #[error("the configuration needs about {} of memory for {what}, more than the limit of {} (allowed: lower num_envs, preview_steps or the delays, or raise `memory_limit`)", gib(*estimate), if *limit == 0 { "what the allocator could give".to_string() } else { gib(*limit) })]
    MemoryLimit {
        what: String,
        estimate: u64,
        limit: u64,
    },
    /// A numerical failure, e.g. a discretization that is not finite.
    #[error("numerical failure in {what}: {detail}")]
    Numerical { what: &'static str, detail: String },
}

impl EnvError {
    /// Shorthand for [`EnvError::InvalidParameter`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        Self::InvalidParameter {
            field: field.into(),
            value: shown_value(&value.to_string()),
            allowed: allowed.into(),
        }
    }
}

/// A value as an error message of any crate shows it: a long number in exponent form (`1e300`,
/// not its 301 digits), any other text cut to [`SHOWN_CHARS`] characters (a whole path fits)
/// with its length.
pub fn shown_value(text: &str) -> String {
    if text.len() <= 24 {
        return text.to_string();
    }
    if let Ok(v) = text.parse::<f64>() {
        return format!("{v:e}");
    }
    match text.char_indices().nth(SHOWN_CHARS) {
        Some((at, _)) => format!("{}… ({} characters)", &text[..at], text.chars().count()),
        None => text.to_string(),
    }
}

/// The most characters of a value an error message repeats.
pub const SHOWN_CHARS: usize = 256;

/// Bytes as GiB for messages.
fn gib(bytes: u64) -> String {
    format!(
        "{:.3} GiB ({bytes} bytes)",
        bytes as f64 / (1u64 << 30) as f64
    )
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, EnvError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_values_are_shown_short_and_short_ones_unchanged() {
        let e = EnvError::invalid("duration", 1e300, "(0, 3600] s");
        assert_eq!(
            e.to_string(),
            "invalid value for `duration`: 1e300 (allowed: (0, 3600] s)"
        );
        assert_eq!(shown_value(&1.5e-310f64.to_string()), "1.5e-310");
        assert_eq!(shown_value(&(-2.5e40f64).to_string()), "-2.5e40");
        for short in ["86400", "0.001", "NaN", "inf", "-0", "lqr", "1e-9"] {
            assert_eq!(shown_value(short), short);
        }
        let long = "é".repeat(500);
        let shown = shown_value(&long);
        assert_eq!(
            shown.chars().count(),
            SHOWN_CHARS + "… (500 characters)".len() - 2
        );
        assert!(shown.ends_with("… (500 characters)"), "{shown}");
        // A long text that is not one number stays text.
        let digits = "1,2,3,4,5,6,7,8,9,10,11,12,13";
        assert_eq!(shown_value(digits), digits);
    }
}
