//! `taps-agents`: reference controllers for the TAPS full car.
