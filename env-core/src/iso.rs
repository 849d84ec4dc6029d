//! ISO 8608 random road profiles, streamed one spatial sample at a time.
//!
//! A track's height `q(x)` is filtered white noise in space,
//! `dq/dx = -2π N00 q + β ξ(x)` with `β = π N0 sqrt(2 Gq(n0))` and `ξ` unit-intensity
//! white noise. Its one-sided PSD is `Gq(n0) (n / N0)^-2` for `n ≫ N00` and its
//! variance is `β² / (4π N00)` (σ ≈ 0.019 m for class C). The process is
//! discretized exactly per step `dx` (an Ornstein–Uhlenbeck / AR(1) update) and then
//! low-passed by a 4th-order Butterworth at [`BUTTERWORTH_CUTOFF`], the upper end of
//! the ISO 8608 band, so no content sits near the sampling Nyquist frequency.
//!
//! Start-up: a road must not begin with the ~15 m transient of the slow OU process,
//! nor with a height step. So `q` is drawn from its stationary distribution, the
//! filter is primed at the DC steady state for that `q` and then run for
//! 4096 discarded samples so its state is stationary as well, and the output is
//! multiplied by a raised-cosine fade-in over the first 1 m of `x`. The profile
//! therefore starts at exactly 0 at `x = 0` and is statistically stationary after 1 m.

use std::f64::consts::PI;

use crate::error::{EnvError, Result};
use crate::rng::Rng;

/// Reference spatial frequency, 1/m.
pub const N0: f64 = 0.1;
/// Low cut-off of the filtered white noise, 1/m.
pub const N00: f64 = 0.011;
/// Cut-off of the 4th-order Butterworth low-pass, 1/m.
pub const BUTTERWORTH_CUTOFF: f64 = 2.83;

/// Discarded samples that bring the filter state to stationarity.
const WARMUP_SAMPLES: usize = 4096;
/// Length of the raised-cosine fade-in, m.
const FADE_IN_LENGTH: f64 = 1.0;
/// The cutoff must stay below this fraction of the sampling frequency `1/dx`.
const MAX_CUTOFF_FRACTION: f64 = 0.45;

/// ISO 8608 road class A..H.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IsoClass {
    A,
    B,
    C,
    D,
    E,
    F,
    G,
    H,
}

impl IsoClass {
    /// The class for a letter `'a'..='h'` or `'A'..='H'`.
    pub fn from_letter(c: char) -> Option<IsoClass> {
        match c.to_ascii_uppercase() {
            'A' => Some(IsoClass::A),
            'B' => Some(IsoClass::B),
            'C' => Some(IsoClass::C),
            'D' => Some(IsoClass::D),
            'E' => Some(IsoClass::E),
            'F' => Some(IsoClass::F),
            'G' => Some(IsoClass::G),
            'H' => Some(IsoClass::H),
            _ => None,
        }
    }

    /// The uppercase letter of the class.
    pub fn letter(self) -> char {
        match self {
            IsoClass::A => 'A',
            IsoClass::B => 'B',
            IsoClass::C => 'C',
            IsoClass::D => 'D',
            IsoClass::E => 'E',
            IsoClass::F => 'F',
            IsoClass::G => 'G',
            IsoClass::H => 'H',
        }
    }

    /// Geometric mean of `Gq(n0)` in m³ at `n0 = N0`: A 16e-6, B 64e-6, C 256e-6, … (×4 per class).
    pub fn gq_n0(self) -> f64 {
        match self {
            IsoClass::A => 16e-6,
            IsoClass::B => 64e-6,
            IsoClass::C => 256e-6,
            IsoClass::D => 1024e-6,
            IsoClass::E => 4096e-6,
            IsoClass::F => 16384e-6,
            IsoClass::G => 65536e-6,
            IsoClass::H => 262144e-6,
        }
    }

    /// Lower and upper class bounds of `Gq(n0)` in m³: half and twice the mean.
    ///
    /// ISO 8608 gives 0 as the lower bound of class A; half its mean (8e-6) is used
    /// instead so every class has a finite log-width band.
    pub fn gq_bounds(self) -> (f64, f64) {
        let mean = self.gq_n0();
        (mean / 2.0, mean * 2.0)
    }
}

/// One second-order section, direct form II transposed.
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
    z1: f64,
    z2: f64,
}

impl Biquad {
    /// Bilinear low-pass section of quality `q`, with `k = tan(π fc dx)` (pre-warped).
    fn lowpass(k: f64, q: f64) -> Self {
        let k2 = k * k;
        let norm = 1.0 / (1.0 + k / q + k2);
        let b0 = k2 * norm;
        Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k2 - 1.0) * norm,
            a2: (1.0 - k / q + k2) * norm,
            z1: 0.0,
            z2: 0.0,
        }
    }

    /// Sets the state to the steady state for a constant input `x` (output `x`, unity DC gain).
    fn prime(&mut self, x: f64) {
        self.z1 = x - self.b0 * x;
        self.z2 = (self.b2 - self.a2) * x;
    }

    #[inline]
    fn step(&mut self, x: f64) -> f64 {
        let y = self.b0 * x + self.z1;
        self.z1 = self.b1 * x - self.a1 * y + self.z2;
        self.z2 = self.b2 * x - self.a2 * y;
        y
    }
}

/// One track's profile generator: call [`IsoTrack::next`] once per spatial sample of length `dx`.
#[derive(Debug, Clone)]
pub struct IsoTrack {
    rng: Rng,
    dx: f64,
    /// OU decay per step, `e^{-a dx}`.
    phi: f64,
    /// Standard deviation of the OU increment per step.
    noise_gain: f64,
    /// OU state (unfiltered height), m.
    q: f64,
    stages: [Biquad; 2],
    /// Samples returned so far, counted only during the fade-in.
    returned: u64,
    fading: bool,
}

impl IsoTrack {
    /// A generator for `class` sampled every `dx` metres (= vehicle speed × dt).
    ///
    /// `dx` must be finite, positive, and small enough that the Butterworth cutoff is
    /// below `0.45 / dx`; otherwise the error names the field `"dx"`.
    pub fn new(class: IsoClass, dx: f64, seed: u64) -> Result<IsoTrack> {
        let dx_max = MAX_CUTOFF_FRACTION / BUTTERWORTH_CUTOFF;
        // Written so that NaN fails too.
        if !(dx.is_finite() && dx > 0.0 && BUTTERWORTH_CUTOFF * dx < MAX_CUTOFF_FRACTION) {
            return Err(EnvError::invalid(
                "dx",
                dx,
                format!(
                    "finite, 0 < dx < {dx_max:.5} m (the {BUTTERWORTH_CUTOFF} 1/m Butterworth cutoff must stay below {MAX_CUTOFF_FRACTION}/dx)"
                ),
            ));
        }

        let a = 2.0 * PI * N00;
        let beta = PI * N0 * (2.0 * class.gq_n0()).sqrt();
        let phi = (-a * dx).exp();
        // expm1 keeps the increment variance accurate for very small a*dx.
        let noise_gain = beta * (-(-2.0 * a * dx).exp_m1() / (2.0 * a)).sqrt();
        let sigma_stationary = beta / (2.0 * a).sqrt();

        let k = (PI * BUTTERWORTH_CUTOFF * dx).tan();
        // Pole-pair qualities of the 4th-order Butterworth: 1 / (2 cos(π/8)), 1 / (2 cos(3π/8)).
        let stages = [
            Biquad::lowpass(k, 1.0 / (2.0 * (PI / 8.0).cos())),
            Biquad::lowpass(k, 1.0 / (2.0 * (3.0 * PI / 8.0).cos())),
        ];

        let mut rng = Rng::new(seed);
        let q = sigma_stationary * rng.normal();
        let mut track = IsoTrack {
            rng,
            dx,
            phi,
            noise_gain,
            q,
            stages,
            returned: 0,
            fading: true,
        };
        // Priming removes the step response to q; the warm-up then makes the
        // high-frequency part of the filter state stationary.
        for stage in &mut track.stages {
            stage.prime(q);
        }
        for _ in 0..WARMUP_SAMPLES {
            track.advance();
        }
        Ok(track)
    }

    /// The height of the next sample in metres (the first call gives x = 0, then dx, 2dx, ...).
    #[allow(clippy::should_implement_trait)] // an endless stream of f64, not an Option-returning iterator
    pub fn next(&mut self) -> f64 {
        let y = self.advance();
        if self.fading {
            let x = self.returned as f64 * self.dx;
            if x < FADE_IN_LENGTH {
                self.returned += 1;
                // Exactly +0.0 at x = 0 (0 * negative y would give -0.0).
                if x == 0.0 {
                    return 0.0;
                }
                return 0.5 * (1.0 - (PI * x / FADE_IN_LENGTH).cos()) * y;
            }
            self.fading = false;
        }
        y
    }

    /// One OU step and the two biquads; returns the filtered height.
    #[inline]
    fn advance(&mut self) -> f64 {
        self.q = self.phi * self.q + self.noise_gain * self.rng.normal();
        let y = self.stages[0].step(self.q);
        self.stages[1].step(y)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rustfft::num_complex::Complex;
    use rustfft::FftPlanner;

    const SEGMENT: usize = 1 << 14;

    fn samples(class: IsoClass, dx: f64, seed: u64, n: usize) -> Vec<f64> {
        let mut t = IsoTrack::new(class, dx, seed).unwrap();
        (0..n).map(|_| t.next()).collect()
    }

    /// One-sided PSD (m³) by Welch averaging: Hann window, `SEGMENT` samples, 50 % overlap.
    /// Index `k` is the spatial frequency `k / (SEGMENT dx)`.
    fn welch(x: &[f64], dx: f64) -> Vec<f64> {
        let fft = FftPlanner::<f64>::new().plan_fft_forward(SEGMENT);
        let window: Vec<f64> = (0..SEGMENT)
            .map(|j| 0.5 * (1.0 - (2.0 * PI * j as f64 / SEGMENT as f64).cos()))
            .collect();
        let w2: f64 = window.iter().map(|w| w * w).sum();
        let mut acc = vec![0.0; SEGMENT / 2 + 1];
        let mut buf = vec![Complex::new(0.0, 0.0); SEGMENT];
        let mut segments = 0;
        let mut start = 0;
        while start + SEGMENT <= x.len() {
            let seg = &x[start..start + SEGMENT];
            let mean = seg.iter().sum::<f64>() / SEGMENT as f64;
            for ((b, &v), &w) in buf.iter_mut().zip(seg).zip(&window) {
                *b = Complex::new((v - mean) * w, 0.0);
            }
            fft.process(&mut buf);
            for (a, b) in acc.iter_mut().zip(&buf) {
                *a += b.norm_sqr();
            }
            segments += 1;
            start += SEGMENT / 2;
        }
        assert!(segments > 10);
        let scale = 2.0 * dx / (w2 * segments as f64);
        acc.iter().map(|a| a * scale).collect()
    }

    /// Mean of `G(n) (n / N0)^2` over the bins in `[lo, hi)`.
    fn band_level(psd: &[f64], dx: f64, lo: f64, hi: f64) -> f64 {
        let dn = 1.0 / (SEGMENT as f64 * dx);
        let (mut sum, mut count) = (0.0, 0);
        for (k, g) in psd.iter().enumerate().skip(1) {
            let n = k as f64 * dn;
            if n >= lo && n < hi {
                sum += g * (n / N0).powi(2);
                count += 1;
            }
        }
        assert!(count > 0, "no bins in [{lo}, {hi})");
        sum / count as f64
    }

    /// Ten log-spaced bands over 0.05..2.0 1/m: (centre, level).
    fn bands(class: IsoClass, seed: u64) -> Vec<(f64, f64)> {
        let dx = 0.01;
        let x = samples(class, dx, seed, 1 << 20);
        let psd = welch(&x[1000..], dx);
        let (lo, hi, nb) = (0.05_f64, 2.0_f64, 10);
        (0..nb)
            .map(|i| {
                let e0 = lo * (hi / lo).powf(i as f64 / nb as f64);
                let e1 = lo * (hi / lo).powf((i + 1) as f64 / nb as f64);
                ((e0 * e1).sqrt(), band_level(&psd, dx, e0, e1))
            })
            .collect()
    }

    fn assert_bands_in_class(class: IsoClass, seed: u64) {
        let (lower, upper) = class.gq_bounds();
        for (n, level) in bands(class, seed) {
            eprintln!(
                "class {} n = {n:.3} 1/m: G(n)(n/N0)^2 = {level:.4e} m^3",
                class.letter()
            );
            assert!(
                level > lower && level < upper,
                "class {} band {n:.3} 1/m: {level:e} outside ({lower:e}, {upper:e})",
                class.letter()
            );
        }
    }

    #[test]
    fn psd_class_c_within_class_bounds() {
        assert_bands_in_class(IsoClass::C, 11);
    }

    #[test]
    fn psd_class_a_and_e_within_class_bounds() {
        assert_bands_in_class(IsoClass::A, 12);
        assert_bands_in_class(IsoClass::E, 13);
    }

    #[test]
    fn psd_falls_below_iso_line_above_cutoff() {
        let dx = 0.01;
        let class = IsoClass::C;
        let x = samples(class, dx, 21, 1 << 20);
        let psd = welch(&x[1000..], dx);
        // G(n) / (Gq(n0) (n/N0)^-2): 1 on the ISO line.
        let ratio = |lo: f64, hi: f64| band_level(&psd, dx, lo, hi) / class.gq_n0();
        let at_1 = ratio(0.9, 1.1);
        let at_5 = ratio(4.5, 5.5);
        let at_8 = ratio(7.5, 8.5);
        eprintln!("ratio to ISO line: n=1 {at_1:.3e}, n=5 {at_5:.3e}, n=8 {at_8:.3e}");
        assert!(at_1 > 0.5, "passband ratio {at_1}");
        assert!(at_5 < 0.1, "n = 5 1/m ratio {at_5}");
        assert!(at_8 < 0.1 * 0.1, "n = 8 1/m ratio {at_8}");
    }

    /// Stationary variance of the sampled OU process after the Butterworth, from
    /// the AR(1) spectrum and the filter's actual frequency response.
    fn expected_sigma(class: IsoClass, dx: f64) -> f64 {
        let t = IsoTrack::new(class, dx, 0).unwrap();
        let beta = PI * N0 * (2.0 * class.gq_n0()).sqrt();
        let var_ou = beta * beta / (4.0 * PI * N00);
        // The exact discretization keeps the continuous stationary variance.
        assert!((var_ou - t.noise_gain.powi(2) / (1.0 - t.phi.powi(2))).abs() < 1e-12);
        let h2 = |w: f64| {
            let z1 = Complex::new(0.0, -w).exp();
            let z2 = z1 * z1;
            t.stages
                .iter()
                .map(|s| {
                    ((s.b0 + s.b1 * z1 + s.b2 * z2) / (1.0 + s.a1 * z1 + s.a2 * z2)).norm_sqr()
                })
                .product::<f64>()
        };
        // var = var_ou - (1/π) ∫_0^π S_AR(ω) (1 - |H|²) dω; the integrand is smooth.
        let m = 200_000;
        let dw = PI / m as f64;
        let mut loss = 0.0;
        for i in 0..=m {
            let w = i as f64 * dw;
            let s_ar = t.noise_gain.powi(2) / (1.0 - 2.0 * t.phi * w.cos() + t.phi * t.phi);
            let f = s_ar * (1.0 - h2(w));
            loss += if i == 0 || i == m { 0.5 * f } else { f };
        }
        (var_ou - loss * dw / PI).sqrt()
    }

    #[test]
    fn sigma_class_c_matches_formula() {
        let class = IsoClass::C;
        let beta = PI * N0 * (2.0 * class.gq_n0()).sqrt();
        let sigma_ou = (beta * beta / (4.0 * PI * N00)).sqrt();
        assert!((sigma_ou - 0.0191).abs() < 2e-4, "sigma_ou {sigma_ou}");
        let dx = 0.05;
        let expected = expected_sigma(class, dx);
        assert!(expected < sigma_ou && expected > 0.99 * sigma_ou);
        let x = samples(class, dx, 5, 1 << 20);
        let body = &x[100..];
        let mean = body.iter().sum::<f64>() / body.len() as f64;
        let var = body.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / body.len() as f64;
        let sigma = var.sqrt();
        eprintln!("sigma: measured {sigma:.5} m, expected {expected:.5} m, OU {sigma_ou:.5} m");
        assert!(
            (sigma / expected - 1.0).abs() < 0.10,
            "sigma {sigma} vs {expected}"
        );
    }

    #[test]
    fn same_seed_same_sequence_different_seed_differs() {
        let a = samples(IsoClass::D, 0.02, 99, 5000);
        let b = samples(IsoClass::D, 0.02, 99, 5000);
        let c = samples(IsoClass::D, 0.02, 100, 5000);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(a.iter().zip(&c).skip(1).any(|(x, y)| x != y));
        let mut cloned = IsoTrack::new(IsoClass::D, 0.02, 99).unwrap();
        let mut copy = cloned.clone();
        for _ in 0..100 {
            assert_eq!(cloned.next().to_bits(), copy.next().to_bits());
        }
    }

    #[test]
    fn first_sample_zero_fade_in_and_finite() {
        let dx = 0.01;
        let x = samples(IsoClass::C, dx, 3, 100_000);
        assert_eq!(x[0].to_bits(), 0.0_f64.to_bits());
        assert!(x.iter().all(|v| v.is_finite()));
        // The fade-in keeps the start small and ends after 1 m.
        assert!(x[1].abs() < 1e-3 * 0.1, "x[1] = {}", x[1]);
        assert!(x[1..100].iter().all(|v| *v != 0.0));
        let sigma = (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
        assert!(sigma > 1e-3);
    }

    #[test]
    fn fade_in_is_raised_cosine_of_unfaded_stream() {
        let dx = 0.1;
        let mut faded = IsoTrack::new(IsoClass::B, dx, 8).unwrap();
        let mut raw = faded.clone();
        for k in 0..30 {
            let xk = k as f64 * dx;
            let y = raw.advance();
            let f = faded.next();
            let fade = if xk < 1.0 {
                0.5 * (1.0 - (PI * xk).cos())
            } else {
                1.0
            };
            assert!(
                (f - fade * y).abs() <= 1e-15,
                "k = {k}: {f} vs {}",
                fade * y
            );
        }
    }

    #[test]
    fn new_rejects_bad_dx() {
        for dx in [
            0.0,
            -0.01,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.2,
            0.16,
        ] {
            match IsoTrack::new(IsoClass::C, dx, 1) {
                Err(EnvError::InvalidParameter { field, allowed, .. }) => {
                    assert_eq!(field, "dx");
                    assert!(allowed.contains("0.159"), "{allowed}");
                }
                other => panic!("dx = {dx}: expected InvalidParameter, got {other:?}"),
            }
        }
        assert!(IsoTrack::new(IsoClass::C, 0.15, 1).is_ok());
        assert!(IsoTrack::new(IsoClass::H, 1e-4, 1).is_ok());
    }

    #[test]
    fn class_letters_and_levels() {
        let all = [
            IsoClass::A,
            IsoClass::B,
            IsoClass::C,
            IsoClass::D,
            IsoClass::E,
            IsoClass::F,
            IsoClass::G,
            IsoClass::H,
        ];
        for (i, c) in all.iter().enumerate() {
            assert_eq!(IsoClass::from_letter(c.letter()), Some(*c));
            assert_eq!(
                IsoClass::from_letter(c.letter().to_ascii_lowercase()),
                Some(*c)
            );
            let expected = 16e-6 * 4f64.powi(i as i32);
            assert!((c.gq_n0() / expected - 1.0).abs() < 1e-12);
            let (lo, hi) = c.gq_bounds();
            assert!((lo - c.gq_n0() / 2.0).abs() < 1e-18 && (hi - 2.0 * c.gq_n0()).abs() < 1e-15);
        }
        assert_eq!(IsoClass::A.gq_bounds().0, 8e-6);
        assert_eq!(IsoClass::C.gq_bounds(), (128e-6, 512e-6));
        assert_eq!(IsoClass::from_letter('i'), None);
        assert_eq!(IsoClass::from_letter('1'), None);
    }

    proptest! {
        #[test]
        fn any_seed_and_dx_gives_finite_samples(seed in any::<u64>(), dx in 0.001f64..0.1) {
            let mut t = IsoTrack::new(IsoClass::E, dx, seed).unwrap();
            prop_assert_eq!(t.next(), 0.0);
            for _ in 0..1000 {
                prop_assert!(t.next().is_finite());
            }
        }
    }
}
