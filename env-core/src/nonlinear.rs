//! A nonlinear plant of the TAPS full car, stepped like the linear one.
//!
//! It has the same 22 states as the linear model (docs/design.md §2), in the same order
//! and the same deviation coordinates. One [`NonlinearCar::step`] takes the
//! demand u held over `dt` and the road w_k → w_{k+1}, linear over the sample
//! (FOH). What it adds to the linear model, and the choices made:
//!
//! * **Frames and rotation (eq. 11, yaw held at ψ = 0).** World axes: X forward,
//!   Y left, Z up. The paper prints world→body matrices; with ψ = 0 their product
//!   is `Rᵀ = R_x(φ)ᵀ R_y(θ)ᵀ`. So body→world is `R = R_y(θ) R_x(φ)`:
//!   `R = [[cθ, sθ sφ, sθ cφ], [0, cφ, −sφ], [−sθ, cθ sφ, cθ cφ]]`. Here R_y and
//!   R_x are the active right-handed rotations. These are the linear model's
//!   signs: θ > 0 lowers the front and φ > 0 lifts the left side.
//! * **Corner heights.** A mount sits at body coordinates `(x_i, y_i, 0)`, with
//!   `x_i = −l_i`, `y_i = s_i`, `l = (−a, −a, b, b)` and
//!   `s = (B_f/2, −B_f/2, B_r/2, −B_r/2)`. The mounts are taken to lie in the
//!   CoM's horizontal plane, since the paper gives no CoM height. The exact height
//!   is then `z_bi = z + l_i sin θ + s_i cos θ sin φ`, which tends to
//!   `z + l_i θ + s_i φ` at small angles. The mounts' horizontal drift is
//!   ignored: each wheel stays on its own road point and moves vertically.
//! * **Body, 3 DOF.** Heave z, pitch θ and roll φ. There is no longitudinal or
//!   lateral translation: the car runs at constant forward speed. The suspension
//!   forces act vertically in the world frame at the mounts. Their generalized
//!   forces (virtual work) are exact: `Q_z = ΣF_i`,
//!   `Q_θ = ΣF_i ∂z_bi/∂θ = ΣF_i (l_i cθ − s_i sθ sφ)` and
//!   `Q_φ = ΣF_i s_i cθ cφ`. The inertia uses the small-rate approximation of
//!   Euler's equations: `m_b z̈ = Q_z`, `I_p θ̈ = Q_θ`, `I_r φ̈ = Q_φ`. This drops
//!   the gyroscopic products of rates and the φ-dependence of the pitch inertia
//!   about the world y-axis. The paper gives no yaw inertia, which those terms
//!   would need. The system stays Lagrangian with kinetic energy
//!   `½(m_b ż² + I_p θ̇² + I_r φ̇²)`.
//! * **Gravity and static preloads.** The static suspension loads
//!   `F⁰_i = m_b g · share_i` are `m_b g b / (2L)` at each front corner and
//!   `m_b g a / (2L)` at each rear one. They carry the body, and their moments
//!   about the CoM vanish identically. Gravity acts at the CoM and has no moment.
//!   So the body equations hold the deviations `ΔF_i` only, and the state is zero
//!   at rest on flat ground.
//! * **Suspension.** The spring deflection from static is
//!   `δ_i = z_wi − z_bi + u'_i`, and
//!   `ΔF_i = k_s δ_i + c_s δ̇_i + F_stop(δ_i)`. The end stop is a one-sided
//!   spring, `F_stop = k_stop (δ − stroke)` beyond +stroke and
//!   `k_stop (δ + stroke)` beyond −stroke, with no extra damping.
//! * **Tyre, unilateral.** The tyre force is
//!   `F_t,i = max(0, F⁰_i + m_w g + k_t (z_ri − z_wi))`: a tyre cannot pull. The
//!   wheel obeys `m_w z̈_wi = −ΔF_i + (F_t,i − F⁰_i − m_w g)`, which in contact
//!   is the linear model's `−ΔF_i + k_t (z_ri − z_wi)`. `lift_off[i]` is set when
//!   the unclipped load `F⁰_i + m_w g + k_t (z_ri − z_wi)` is ≤ 0 at any
//!   evaluation within the step.
//! * **Actuator.** It uses the linear model's unity-DC-gain LPF,
//!   `ü' = ω_c² (u_d − u') − 2ζω_c u̇'`, on the delayed demand
//!   `u_d(t) = u(t − delay)`. u is held over each sample. The delay is quantized
//!   to the substep `h = dt / substeps` and served from a ring buffer of demands.
//!   There are three limits:
//!   - `|ü'| ≤ a_max`, by clipping.
//!   - `|u̇'| ≤ v_max`: the acceleration is zeroed while at the limit and pushing
//!     outwards, and the speed is clamped after each substep.
//!   - Hard stops at ±travel: the extension is clamped and the outward speed
//!     zeroed.
//!
//!   Any active limit sets `actuator_limited[i]`. An actuator at its speed limit or its hard
//!   stop at the end of a substep (after the projection) sets `speed_limited[i]` or
//!   `travel_limited[i]` (the batch's `SAT_SPEED` and `SAT_TRAVEL`).
//! * **Validity envelope.** A step that ends with |θ| or |φ| > [`MAX_ATTITUDE`] (45°), or with
//!   a state that is not finite (the car then keeps its last finite state), sets
//!   `left_envelope`: the batch terminates that car's episode.
//! * **Lateral acceleration.** This is the specific force (what an accelerometer
//!   at the CoM reads), expressed in the vehicle frame: `f_b = Rᵀ (a_CoM − g⃗)`,
//!   with `g⃗ = (0, 0, −g)`. The CoM accelerates only vertically, so
//!   `a_CoM − g⃗ = (0, 0, g + z̈)` and
//!   **`a_y = (g + z̈) cos θ sin φ`**. The sign is positive towards the vehicle's
//!   left (+y), so φ > 0 (left side up) gives a_y > 0. It is exactly 0 whenever
//!   φ ≡ 0. [`NonlinearCar::lateral_acc_kinematic`] gives the gravity-free
//!   alternative: the time derivative of eq. 11's lateral velocity
//!   `v_yb = V sθ sφ + ż cθ sφ`.
//! * **Integration.** Classic RK4 runs `substeps` times per sample. The road is
//!   interpolated at each stage time. The actuator limits are applied in the
//!   derivative and as a projection after each substep. `step` allocates nothing.
//! * **IMU.** The measurement is `[z, θ, φ, ż, θ̇, φ̇, z̈, θ̈, φ̈]`. Constant biases are
//!   added to the first three, and white Gaussian noise is added with one std per
//!   group (attitude, rate, acceleration). The noise comes from the crate's
//!   version-stable [`Rng`], seeded at reset.

use nalgebra::{SMatrix, SVector};

use crate::error::{EnvError, Result};
use crate::model::{NW, NX, NY, PH, PHD, TH, THD, UP, UPD, Z, ZD, ZW, ZWD};
use crate::params::VehicleParams;
use crate::rng::Rng;

/// The longest allowed actuator dead time, s.
pub const MAX_ACTUATOR_DELAY: f64 = 0.2;
/// Most RK4 substeps per sample.
pub const MAX_SUBSTEPS: usize = 1000;
/// Most samples of the actuator dead-time buffer.
pub const MAX_DELAY_SAMPLES: usize = 1 << 20;
/// The largest allowed `ω_max · h` of an RK4 substep: the fastest mode must be resolved.
pub const MAX_OMEGA_H: f64 = 1.0;
/// The validity envelope's attitude bound, rad (45°): a car whose pitch or roll goes beyond
/// it has rolled or pitched over, where the model's assumptions (wheels that stay vertical
/// under their mounts, no gyroscopic terms) no longer hold. Its episode terminates.
pub const MAX_ATTITUDE: f64 = std::f64::consts::FRAC_PI_4;
/// Names of the IMU channels, in order.
pub const IMU_NAMES: [&str; 9] = [
    "z",
    "theta",
    "phi",
    "z_dot",
    "theta_dot",
    "phi_dot",
    "z_ddot",
    "theta_ddot",
    "phi_ddot",
];

/// Parameters of the nonlinear plant: the linear model's plus its nonlinearities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NonlinearParams {
    /// Masses, geometry, suspension, actuator LPF, travel and speed limits, forward speed.
    pub base: VehicleParams,
    /// Gravitational acceleration, m/s².
    pub gravity: f64,
    /// End stops at |δ_i| = stroke, where δ_i is the spring deflection from static, m.
    pub suspension_stroke: f64,
    /// Stiffness of the one-sided end-stop spring beyond the stroke, N/m (0 disables them).
    pub end_stop_stiffness: f64,
    /// Actuator acceleration limit |ü'| ≤ a_max, m/s² (`None`: unlimited).
    pub actuator_accel_limit: Option<f64>,
    /// Pure dead time on the demand u, s, in [0, [`MAX_ACTUATOR_DELAY`]].
    pub actuator_delay: f64,
    /// IMU noise std: [attitude (m, rad), rate (m/s, rad/s), acceleration (m/s², rad/s²)].
    pub imu_noise: [f64; 3],
    /// Constant biases added to the z, θ and φ measurements (m, rad, rad).
    pub imu_bias: [f64; 3],
    /// RK4 substeps per sample.
    pub substeps: usize,
}

impl Default for NonlinearParams {
    fn default() -> Self {
        let base = VehicleParams::vehicle();
        Self {
            base,
            gravity: 9.81,
            suspension_stroke: 0.08,
            end_stop_stiffness: 10.0 * base.k_s,
            actuator_accel_limit: Some(5.0),
            actuator_delay: 0.0,
            imu_noise: [0.0; 3],
            imu_bias: [0.0; 3],
            substeps: 10,
        }
    }
}

fn finite_at_least(field: &str, value: f64, min: f64, allowed: &str) -> Result<()> {
    if value.is_finite() && value >= min {
        Ok(())
    } else {
        Err(EnvError::invalid(field, value, allowed))
    }
}

impl NonlinearParams {
    /// Checks every field and the substep against `dt`.
    /// The error names the first bad field and its allowed range.
    pub fn validate(&self, dt: f64) -> Result<()> {
        self.base.validate()?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(EnvError::invalid("dt", dt, "a finite number > 0"));
        }
        if !(self.gravity.is_finite() && self.gravity > 0.0) {
            return Err(EnvError::invalid(
                "gravity",
                self.gravity,
                "a finite number > 0",
            ));
        }
        if !(self.suspension_stroke.is_finite() && self.suspension_stroke > 0.0) {
            return Err(EnvError::invalid(
                "suspension_stroke",
                self.suspension_stroke,
                "a finite number > 0 (m)",
            ));
        }
        finite_at_least(
            "end_stop_stiffness",
            self.end_stop_stiffness,
            0.0,
            "a finite number >= 0 (N/m)",
        )?;
        if let Some(a) = self.actuator_accel_limit {
            if !(a.is_finite() && a > 0.0) {
                return Err(EnvError::invalid(
                    "actuator_accel_limit",
                    a,
                    "a finite number > 0 (m/s^2), or None",
                ));
            }
        }
        if !(self.actuator_delay.is_finite()
            && (0.0..=MAX_ACTUATOR_DELAY).contains(&self.actuator_delay))
        {
            return Err(EnvError::invalid(
                "actuator_delay",
                self.actuator_delay,
                format!("0 <= actuator_delay <= {MAX_ACTUATOR_DELAY} s (the max dead time)"),
            ));
        }
        for v in self.imu_noise {
            finite_at_least("imu_noise", v, 0.0, "finite standard deviations >= 0")?;
        }
        for v in self.imu_bias {
            if !v.is_finite() {
                return Err(EnvError::invalid("imu_bias", v, "finite numbers"));
            }
        }
        if self.substeps == 0 || self.substeps > MAX_SUBSTEPS {
            return Err(EnvError::invalid(
                "substeps",
                self.substeps,
                format!("an integer in 1..={MAX_SUBSTEPS}"),
            ));
        }
        let rate = self.fastest_rate();
        let min_sub = (rate * dt / MAX_OMEGA_H).ceil().max(1.0);
        if rate * dt / self.substeps as f64 > MAX_OMEGA_H {
            return Err(EnvError::invalid(
                "substeps",
                self.substeps,
                format!(
                    "an integer >= {min_sub} for dt = {dt} s (RK4 substep h must satisfy omega_max*h <= {MAX_OMEGA_H}, omega_max = {rate:.1} rad/s)"
                ),
            ));
        }
        Ok(())
    }

    /// Static suspension load on each corner (FL, FR, RL, RR), N: `m_b g · share_i`.
    pub fn static_suspension_loads(&self) -> [f64; 4] {
        let p = &self.base;
        let l = p.wheelbase();
        let front = 0.5 * p.m_b * self.gravity * p.b / l;
        let rear = 0.5 * p.m_b * self.gravity * p.a / l;
        [front, front, rear, rear]
    }

    /// Static tyre load on each corner, N: the suspension load plus the wheel's weight.
    pub fn static_tyre_loads(&self) -> [f64; 4] {
        let s = self.static_suspension_loads();
        let w = self.base.m_w * self.gravity;
        [s[0] + w, s[1] + w, s[2] + w, s[3] + w]
    }

    /// A bound on the fastest rate of the plant (rad/s), end stops engaged.
    fn fastest_rate(&self) -> f64 {
        let p = &self.base;
        let k = p.k_s + self.end_stop_stiffness;
        let wheel = ((k + p.k_t) / p.m_w).sqrt() + p.c_s / p.m_w;
        let arm = p.a.max(p.b);
        let track = p.b_f.max(p.b_r);
        let body_gain = (4.0 / p.m_b)
            .max(4.0 * arm * arm / p.i_p)
            .max(track * track / p.i_r);
        let body = (k * body_gain).sqrt() + p.c_s * body_gain;
        let actuator = p.omega_c * (1.0 + 2.0 * p.zeta);
        wheel.max(body).max(actuator)
    }
}

/// What one step did, per corner (FL, FR, RL, RR).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NonlinearReport {
    /// The tyre lost contact (its load reached 0) at some point in the step.
    pub lift_off: [bool; 4],
    /// The spring deflection went beyond the stroke at some point in the step.
    pub end_stop: [bool; 4],
    /// An actuator acceleration, speed or travel limit acted in the step.
    pub actuator_limited: [bool; 4],
    /// The actuator was held at its speed limit |u̇'| = v_max at the end of a substep.
    pub speed_limited: [bool; 4],
    /// The actuator was held at its hard stop |u'| = travel at the end of a substep.
    pub travel_limited: [bool; 4],
    /// Vehicle-frame lateral specific force at the end of the step, m/s²: `(g + z̈) cosθ sinφ`.
    pub lateral_acc: f64,
    /// Total vertical tyre force at the end of the step, static load included, N.
    pub tyre_load: [f64; 4],
    /// The car left the validity envelope in this step: |θ| or |φ| > [`MAX_ATTITUDE`], or a
    /// state that is not finite (the car then keeps its last finite state).
    pub left_envelope: bool,
}

/// Limit flags gathered over the derivative evaluations of one step.
#[derive(Debug, Clone, Copy, Default)]
struct Flags {
    lift: [bool; 4],
    stop: [bool; 4],
    act: [bool; 4],
    speed: [bool; 4],
    travel: [bool; 4],
}

/// The plant's constants and its right-hand side.
#[derive(Debug, Clone)]
struct Plant {
    m_b: f64,
    m_w: f64,
    i_p: f64,
    i_r: f64,
    k_s: f64,
    c_s: f64,
    k_t: f64,
    wc2: f64,
    two_zeta_wc: f64,
    stroke: f64,
    k_stop: f64,
    a_max: Option<f64>,
    v_max: Option<f64>,
    travel: f64,
    gravity: f64,
    l: [f64; 4],
    s: [f64; 4],
    tyre0: [f64; 4],
}

/// Exact mount heights and their partial derivatives at attitude (θ, φ).
struct Geometry {
    zb: [f64; 4],
    dth: [f64; 4],
    dph: [f64; 4],
}

impl Plant {
    fn new(p: &NonlinearParams) -> Self {
        let b = &p.base;
        Self {
            m_b: b.m_b,
            m_w: b.m_w,
            i_p: b.i_p,
            i_r: b.i_r,
            k_s: b.k_s,
            c_s: b.c_s,
            k_t: b.k_t,
            wc2: b.omega_c * b.omega_c,
            two_zeta_wc: 2.0 * b.zeta * b.omega_c,
            stroke: p.suspension_stroke,
            k_stop: p.end_stop_stiffness,
            a_max: p.actuator_accel_limit,
            v_max: b.speed_limit,
            travel: b.travel_limit,
            gravity: p.gravity,
            l: b.lever_pitch(),
            s: b.lever_roll(),
            tyre0: p.static_tyre_loads(),
        }
    }

    fn geometry(&self, x: &[f64; NX]) -> Geometry {
        let (sth, cth) = x[TH].sin_cos();
        let (sph, cph) = x[PH].sin_cos();
        let mut g = Geometry {
            zb: [0.0; 4],
            dth: [0.0; 4],
            dph: [0.0; 4],
        };
        for i in 0..4 {
            g.zb[i] = x[Z] + self.l[i] * sth + self.s[i] * cth * sph;
            g.dth[i] = self.l[i] * cth - self.s[i] * sth * sph;
            g.dph[i] = self.s[i] * cth * cph;
        }
        g
    }

    /// Spring deflection δ_i from static and its rate.
    fn deflection(&self, x: &[f64; NX], g: &Geometry, i: usize) -> (f64, f64) {
        let zb_dot = x[ZD] + g.dth[i] * x[THD] + g.dph[i] * x[PHD];
        (
            x[ZW + i] - g.zb[i] + x[UP + i],
            x[ZWD + i] - zb_dot + x[UPD + i],
        )
    }

    fn end_stop(&self, delta: f64) -> f64 {
        if delta > self.stroke {
            self.k_stop * (delta - self.stroke)
        } else if delta < -self.stroke {
            self.k_stop * (delta + self.stroke)
        } else {
            0.0
        }
    }

    /// The unclipped total tyre load `F⁰ + m_w g + k_t (z_r − z_w)`.
    fn raw_tyre_load(&self, x: &[f64; NX], w: &[f64; NW], i: usize) -> f64 {
        self.tyre0[i] + self.k_t * (w[i] - x[ZW + i])
    }

    /// Body accelerations (z̈, θ̈, φ̈) and the suspension force deviations ΔF_i.
    fn body(&self, x: &[f64; NX], flags: &mut Flags) -> ([f64; 3], [f64; 4]) {
        let g = self.geometry(x);
        let mut df = [0.0; 4];
        let (mut fz, mut qth, mut qph) = (0.0, 0.0, 0.0);
        for i in 0..4 {
            let (d, dd) = self.deflection(x, &g, i);
            if d.abs() > self.stroke {
                flags.stop[i] = true;
            }
            df[i] = self.k_s * d + self.c_s * dd + self.end_stop(d);
            fz += df[i];
            qth += df[i] * g.dth[i];
            qph += df[i] * g.dph[i];
        }
        ([fz / self.m_b, qth / self.i_p, qph / self.i_r], df)
    }

    /// ẋ at state x, road w and (delayed) demand ud.
    fn deriv(&self, x: &[f64; NX], w: &[f64; NW], ud: &[f64; 4], flags: &mut Flags) -> [f64; NX] {
        let mut dx = [0.0; NX];
        let (acc, df) = self.body(x, flags);
        dx[Z] = x[ZD];
        dx[ZD] = acc[0];
        dx[TH] = x[THD];
        dx[THD] = acc[1];
        dx[PH] = x[PHD];
        dx[PHD] = acc[2];
        for i in 0..4 {
            let raw = self.raw_tyre_load(x, w, i);
            if raw <= 0.0 {
                flags.lift[i] = true;
            }
            let tyre_dev = raw.max(0.0) - self.tyre0[i];
            dx[ZW + i] = x[ZWD + i];
            dx[ZWD + i] = (tyre_dev - df[i]) / self.m_w;
            let (pos, vel) = (x[UP + i], x[UPD + i]);
            let mut a = self.wc2 * (ud[i] - pos) - self.two_zeta_wc * vel;
            let mut v = vel;
            if let Some(a_max) = self.a_max {
                if a.abs() > a_max {
                    a = a.clamp(-a_max, a_max);
                    flags.act[i] = true;
                }
            }
            if let Some(v_max) = self.v_max {
                if (vel >= v_max && a > 0.0) || (vel <= -v_max && a < 0.0) {
                    a = 0.0;
                    flags.act[i] = true;
                }
                v = v.clamp(-v_max, v_max);
            }
            if (pos >= self.travel && v >= 0.0) || (pos <= -self.travel && v <= 0.0) {
                if v != 0.0 || a * pos > 0.0 {
                    flags.act[i] = true;
                }
                v = 0.0;
                if a * pos > 0.0 {
                    a = 0.0;
                }
            }
            dx[UP + i] = v;
            dx[UPD + i] = a;
        }
        dx
    }

    /// Applies the actuator's speed limit and hard stops to the state after a substep.
    fn project(&self, x: &mut [f64; NX], flags: &mut Flags) {
        for i in 0..4 {
            let (mut pos, mut vel) = (x[UP + i], x[UPD + i]);
            if let Some(v_max) = self.v_max {
                if vel.abs() > v_max {
                    vel = vel.clamp(-v_max, v_max);
                    flags.act[i] = true;
                }
                // Held at the speed limit at the end of the substep (clamped, or its
                // acceleration zeroed at the limit by `deriv`).
                if vel.abs() >= v_max {
                    flags.speed[i] = true;
                }
            }
            if pos.abs() > self.travel {
                pos = pos.clamp(-self.travel, self.travel);
                flags.act[i] = true;
            }
            if pos.abs() >= self.travel {
                // Held at the hard stop at the end of the substep.
                flags.travel[i] = true;
                if vel * pos > 0.0 {
                    vel = 0.0;
                    flags.act[i] = true;
                }
            }
            x[UP + i] = pos;
            x[UPD + i] = vel;
        }
    }
}

fn lerp(a: &[f64; NW], b: &[f64; NW], t: f64) -> [f64; NW] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * t)
}

fn axpy(x: &[f64; NX], h: f64, k: &[f64; NX]) -> [f64; NX] {
    std::array::from_fn(|i| x[i] + h * k[i])
}

/// One car on the nonlinear plant.
#[derive(Debug, Clone)]
pub struct NonlinearCar {
    params: NonlinearParams,
    plant: Plant,
    dt: f64,
    substeps: usize,
    /// The dead time in substeps is `delay_q · substeps + delay_r`.
    delay_q: usize,
    delay_r: usize,
    /// Demands by sample index modulo its length (`delay_q + 2`).
    demands: Vec<[f64; 4]>,
    k: usize,
    x: [f64; NX],
    w: [f64; NW],
    rng: Rng,
}

impl NonlinearCar {
    /// Builds a car at rest on flat ground (as after `reset([0; 4], 0)`).
    pub fn new(p: &NonlinearParams, dt: f64) -> Result<Self> {
        p.validate(dt)?;
        let h = dt / p.substeps as f64;
        let delay_sub = (p.actuator_delay / h).round() as usize;
        let delay_q = delay_sub / p.substeps;
        let delay_r = delay_sub % p.substeps;
        if delay_q > MAX_DELAY_SAMPLES {
            return Err(EnvError::invalid(
                "dt",
                dt,
                format!(
                    "actuator_delay / dt <= {MAX_DELAY_SAMPLES} samples (actuator_delay = {} s)",
                    p.actuator_delay
                ),
            ));
        }
        let mut car = Self {
            params: *p,
            plant: Plant::new(p),
            dt,
            substeps: p.substeps,
            delay_q,
            delay_r,
            demands: vec![[0.0; 4]; delay_q + 2],
            k: 0,
            x: [0.0; NX],
            w: [0.0; NW],
            rng: Rng::new(0),
        };
        car.reset([0.0; NW], 0);
        Ok(car)
    }

    /// Heap bytes this car holds (its delay buffer).
    pub fn heap_bytes(&self) -> usize {
        self.demands.len() * 32
    }

    /// The parameters.
    pub fn params(&self) -> &NonlinearParams {
        &self.params
    }

    /// The sample time, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The dead time actually applied, s (the requested one rounded to a substep).
    pub fn effective_delay(&self) -> f64 {
        (self.delay_q * self.substeps + self.delay_r) as f64 * self.dt / self.substeps as f64
    }

    /// Static equilibrium on road heights w (4) with u = 0; seeds the IMU noise stream.
    ///
    /// Newton's method on (z, θ, φ, z_w1..4) from the flat-ground rest state. On
    /// flat ground that state is already the equilibrium, so it is exactly zero.
    pub fn reset(&mut self, w: [f64; 4], seed: u64) {
        self.x = self.equilibrium(&w);
        self.w = w;
        self.k = 0;
        self.demands.iter_mut().for_each(|d| *d = [0.0; 4]);
        self.rng = Rng::new(seed);
    }

    /// Static residual (accelerations) of the 7 position unknowns.
    fn residual(&self, v: &SVector<f64, 7>, w: &[f64; NW]) -> SVector<f64, 7> {
        let mut x = [0.0; NX];
        x[Z] = v[0];
        x[TH] = v[1];
        x[PH] = v[2];
        for i in 0..4 {
            x[ZW + i] = v[3 + i];
        }
        let mut flags = Flags::default();
        let dx = self.plant.deriv(&x, w, &[0.0; 4], &mut flags);
        SVector::<f64, 7>::from_fn(|r, _| match r {
            0 => dx[ZD],
            1 => dx[THD],
            2 => dx[PHD],
            r => dx[ZWD + r - 3],
        })
    }

    fn equilibrium(&self, w: &[f64; NW]) -> [f64; NX] {
        let mut v = SVector::<f64, 7>::zeros();
        for _ in 0..50 {
            let r = self.residual(&v, w);
            if r.amax() <= 1e-12 {
                break;
            }
            let mut jac = SMatrix::<f64, 7, 7>::zeros();
            for j in 0..7 {
                let eps = 1e-7 * (1.0 + v[j].abs());
                let mut vp = v;
                vp[j] += eps;
                let col = (self.residual(&vp, w) - r) / eps;
                jac.set_column(j, &col);
            }
            let Some(step) = jac.lu().solve(&(-r)) else {
                break;
            };
            v += step;
            if step.amax() <= 1e-15 {
                break;
            }
        }
        let mut x = [0.0; NX];
        x[Z] = v[0];
        x[TH] = v[1];
        x[PH] = v[2];
        for i in 0..4 {
            x[ZW + i] = v[3 + i];
        }
        x
    }

    /// The demand of sample `k − d` (zero before the first step after reset).
    fn demand(&self, d: usize) -> [f64; 4] {
        if d > self.k {
            [0.0; 4]
        } else {
            self.demands[(self.k - d) % self.demands.len()]
        }
    }

    /// One sample: demand u (m, 4) held over dt (after the dead time), road w_k → w_{k1}
    /// linear over the sample (FOH, like the linear plant).
    pub fn step(&mut self, u: [f64; 4], w_k: [f64; 4], w_k1: [f64; 4]) -> NonlinearReport {
        let cap = self.demands.len();
        self.demands[self.k % cap] = u;
        let u_new = self.demand(self.delay_q);
        let u_old = self.demand(self.delay_q + 1);
        let n = self.substeps;
        let h = self.dt / n as f64;
        let mut flags = Flags::default();
        let mut x = self.x;
        for j in 0..n {
            let ud = if j >= self.delay_r { u_new } else { u_old };
            let t0 = j as f64 / n as f64;
            let t1 = (j + 1) as f64 / n as f64;
            let wa = lerp(&w_k, &w_k1, t0);
            let wm = lerp(&w_k, &w_k1, 0.5 * (t0 + t1));
            let wb = lerp(&w_k, &w_k1, t1);
            let p = &self.plant;
            let k1 = p.deriv(&x, &wa, &ud, &mut flags);
            let k2 = p.deriv(&axpy(&x, 0.5 * h, &k1), &wm, &ud, &mut flags);
            let k3 = p.deriv(&axpy(&x, 0.5 * h, &k2), &wm, &ud, &mut flags);
            let k4 = p.deriv(&axpy(&x, h, &k3), &wb, &ud, &mut flags);
            for i in 0..NX {
                x[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
            }
            p.project(&mut x, &mut flags);
        }
        let finite = x.iter().all(|v| v.is_finite());
        if finite {
            self.x = x;
        }
        let left_envelope = !finite || self.outside_envelope();
        self.w = w_k1;
        self.k += 1;
        let (acc, _) = self.plant.body(&x, &mut flags);
        let mut tyre_load = [0.0; 4];
        for i in 0..4 {
            let raw = self.plant.raw_tyre_load(&x, &w_k1, i);
            if raw <= 0.0 {
                flags.lift[i] = true;
            }
            tyre_load[i] = raw.max(0.0);
        }
        NonlinearReport {
            lift_off: flags.lift,
            end_stop: flags.stop,
            actuator_limited: flags.act,
            speed_limited: flags.speed,
            travel_limited: flags.travel,
            lateral_acc: self.lateral_from(acc[0]),
            tyre_load,
            left_envelope,
        }
    }

    /// Whether the state is outside the validity envelope: |θ| or |φ| > [`MAX_ATTITUDE`].
    pub fn outside_envelope(&self) -> bool {
        self.x[TH].abs() > MAX_ATTITUDE || self.x[PH].abs() > MAX_ATTITUDE
    }

    fn lateral_from(&self, z_ddot: f64) -> f64 {
        (self.plant.gravity + z_ddot) * self.x[TH].cos() * self.x[PH].sin()
    }

    /// The linear model's 22-state in deviation coordinates (z, ż, θ, θ̇, φ, φ̇, z_w, ż_w, u', u̇').
    pub fn state(&self) -> [f64; 22] {
        self.x
    }

    /// y = [z, z̈, θ, θ̈, φ, φ̈] (true, noise-free).
    pub fn outputs(&self) -> [f64; 6] {
        let (acc, _) = self.plant.body(&self.x, &mut Flags::default());
        let y: [f64; NY] = [self.x[Z], acc[0], self.x[TH], acc[1], self.x[PH], acc[2]];
        y
    }

    /// The vehicle-frame lateral specific force now, m/s²: `(g + z̈) cosθ sinφ`.
    pub fn lateral_acc(&self) -> f64 {
        let (acc, _) = self.plant.body(&self.x, &mut Flags::default());
        self.lateral_from(acc[0])
    }

    /// The time derivative of eq. 11's lateral velocity, m/s². It is gravity-free:
    /// `d/dt (V sθ sφ + ż cθ sφ)` at forward speed `V = base.speed`.
    pub fn lateral_acc_kinematic(&self) -> f64 {
        let (acc, _) = self.plant.body(&self.x, &mut Flags::default());
        let x = &self.x;
        let (sth, cth) = x[TH].sin_cos();
        let (sph, cph) = x[PH].sin_cos();
        let v = self.params.base.speed;
        v * (cth * sph * x[THD] + sth * cph * x[PHD])
            + acc[0] * cth * sph
            + x[ZD] * (cth * cph * x[PHD] - sth * sph * x[THD])
    }

    /// IMU measurement [z, θ, φ, ż, θ̇, φ̇, z̈, θ̈, φ̈] with noise and bias (advances the noise stream).
    pub fn imu(&mut self) -> [f64; 9] {
        let y = self.outputs();
        let x = &self.x;
        let truth = [x[Z], x[TH], x[PH], x[ZD], x[THD], x[PHD], y[1], y[3], y[5]];
        let p = &self.params;
        let mut m = [0.0; 9];
        for (i, (mi, t)) in m.iter_mut().zip(truth).enumerate() {
            let group = i / 3;
            let bias = if group == 0 { p.imu_bias[i] } else { 0.0 };
            *mi = t + bias + p.imu_noise[group] * self.rng.normal();
        }
        m
    }
}
