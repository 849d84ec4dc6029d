//! A minimal car for tests and `--interface virtual`: the linear discrete model
//! on a flat road with the speed-commanded actuator (the servo picks the demand
//! that brings its LPF to the commanded speed, as `taps sim-car` does), sending
//! the 7 sensor frames per period. The full HIL car is `taps sim-car` (Python).

use nalgebra::{DMatrix, DVector};
use taps_env_core::model::{NU, NX, NY};
use taps_env_core::{DiscreteModel, VehicleParams};

use crate::codec::CanFrame;
use crate::error::Result;
use crate::estimator::{sensor_matrix, ActuatorLpf};
use crate::protocol::{Protocol, N_SENSORS};
use crate::supervisor::Mode;

/// The car's view of the host's commands, and its plant.
#[derive(Debug, Clone)]
pub struct SimCar {
    /// The message set (the car's own transmit counters).
    pub proto: Protocol,
    ad: DMatrix<f64>,
    bd: DMatrix<f64>,
    cs: DMatrix<f64>,
    c: DMatrix<f64>,
    lpf: ActuatorLpf,
    travel: f64,
    speed_limit: Option<f64>,
    dt: f64,
    x: DVector<f64>,
    u: DVector<f64>,
    tmp: DVector<f64>,
    /// The latest command speeds and mode.
    pub v: [f64; NU],
    /// The latest SUSP_CMD mode.
    pub mode: Mode,
    last_cmd_t: Option<f64>,
    last_counter: Option<u8>,
    /// SUSP_CMD frames taken.
    pub commands: u64,
    /// Rejected SUSP_CMD frames (CRC, length, repeated counter).
    pub bad_commands: u64,
    /// The latest HOST_STATUS (state, fault code).
    pub host_status: Option<(u8, u8)>,
    /// Whether the plant runs (held at rest until the first ACTIVE command).
    pub started: bool,
    /// Steps taken.
    pub k: u64,
    /// Sensor noise, × the default IMU/encoder noise (the IMU is never bit-frozen with noise).
    pub noise: f64,
    rng: u64,
}

impl SimCar {
    /// The car of `params` at `dt`.
    pub fn new(params: &VehicleParams, dt: f64) -> Result<Self> {
        let m = DiscreteModel::new(params, dt)?;
        Ok(Self {
            proto: Protocol::new()?,
            cs: sensor_matrix(&m),
            c: m.c.clone(),
            lpf: ActuatorLpf::from_model(&m)?,
            ad: m.ad,
            bd: m.bd,
            travel: params.travel_limit,
            speed_limit: params.speed_limit,
            dt,
            x: DVector::zeros(NX),
            u: DVector::zeros(NU),
            tmp: DVector::zeros(NX),
            v: [0.0; NU],
            mode: Mode::Safe,
            last_cmd_t: None,
            last_counter: None,
            commands: 0,
            bad_commands: 0,
            host_status: None,
            started: false,
            k: 0,
            noise: 1.0,
            rng: 0x9E37_79B9_7F4A_7C15,
        })
    }

    /// The true state.
    pub fn x(&self) -> &[f64] {
        self.x.as_slice()
    }

    /// The outputs y = C x (z, ż.., as the env's y).
    pub fn y(&self) -> [f64; NY] {
        let mut y = [0.0; NY];
        for (i, v) in y.iter_mut().enumerate() {
            *v = (0..NX).map(|j| self.c[(i, j)] * self.x[j]).sum();
        }
        y
    }

    /// Takes a SUSP_CMD (CRC and counter checked) or HOST_STATUS.
    pub fn on_frame(&mut self, f: &CanFrame, t: f64) {
        let Some(d) = self.proto.codec.decode(f) else {
            return;
        };
        if d.msg == self.proto.host_status {
            if d.crc_ok && d.length_ok {
                self.host_status = self.proto.host_status_of(f);
            }
            return;
        }
        if d.msg != self.proto.susp_cmd {
            return;
        }
        if !(d.crc_ok && d.length_ok) || d.counter == self.last_counter {
            self.bad_commands += 1;
            return;
        }
        self.last_counter = d.counter;
        if let Some((mode, v)) = self.proto.sent_speeds(f) {
            self.mode = if mode == 1 { Mode::Active } else { Mode::Safe };
            self.v = v;
            self.last_cmd_t = Some(t);
            self.commands += 1;
            if self.mode == Mode::Active {
                self.started = true;
            }
        }
    }

    /// The speeds the servo applies at `t`: the latest ACTIVE command, zero when SAFE
    /// or older than 5 periods.
    pub fn command_speeds(&self, t: f64) -> [f64; NU] {
        let fresh = self
            .last_cmd_t
            .is_some_and(|c| t - c <= 5.0 * self.dt + 1e-9);
        if fresh && self.mode == Mode::Active {
            self.v
        } else {
            [0.0; NU]
        }
    }

    /// One period with actuator speed command `v` (clipped to the speed limit).
    pub fn step(&mut self, v: &[f64; NU]) {
        if !self.started {
            return;
        }
        for i in 0..NU {
            let vi = match self.speed_limit {
                Some(l) => v[i].clamp(-l, l),
                None => v[i],
            };
            let u = self
                .lpf
                .demand_for_speed(self.x[14 + i], self.x[18 + i], vi);
            self.u[i] = u.clamp(-self.travel, self.travel);
        }
        self.tmp.gemv(1.0, &self.ad, &self.x, 0.0);
        self.tmp.gemv(1.0, &self.bd, &self.u, 1.0);
        self.x.copy_from(&self.tmp);
        self.k += 1;
    }

    /// The true sensor vector C_s x.
    pub fn sensors(&self) -> [f64; N_SENSORS] {
        let mut s = [0.0; N_SENSORS];
        for (i, v) in s.iter_mut().enumerate() {
            *v = (0..NX).map(|j| self.cs[(i, j)] * self.x[j]).sum();
        }
        s
    }

    fn normal(&mut self) -> f64 {
        // xorshift64* and Box–Muller: a small deterministic noise source.
        let mut next = || {
            self.rng ^= self.rng >> 12;
            self.rng ^= self.rng << 25;
            self.rng ^= self.rng >> 27;
            let r = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D);
            ((r >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u1, u2) = (next(), next());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Seeds the noise.
    pub fn seed(&mut self, seed: u64) {
        self.rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    }

    /// The measured sensors: C_s x plus the default noise × `noise`.
    pub fn measured(&mut self) -> [f64; N_SENSORS] {
        let mut s = self.sensors();
        for (i, v) in s.iter_mut().enumerate() {
            *v += self.noise * crate::estimator::DEFAULT_SENSOR_NOISE[i] * self.normal();
        }
        s
    }

    /// The 7 sensor frames of this period (measured, clipped into the DBC ranges).
    pub fn frames(&mut self) -> Result<[CanFrame; 7]> {
        let s = self.measured();
        self.proto.sensor_frames(&s, 15, [0; 4], true)
    }
}
