//! Road profiles and the per-car road stream (docs/design.md §3).
//!
//! Every road is a profile of the two tracks (left, right) along the path x.
//! The front axle starts at x = 0 and the rear wheels see the front profile
//! delayed by L/v. A [`RoadStream`] samples the front profile once per time step,
//! `H + 1` steps ahead of the car (the preview and the first-order hold need
//! them), and keeps a ring buffer long enough for the rear delay, so memory per
//! car does not grow with the episode length. A road that is the same for every car
//! (any but ISO) is sampled once per batch instead: a [`ContactTable`] of the contact
//! rows, which the cars of the batch read while their episode matches it.

use std::f64::consts::PI;
use std::path::Path;
use std::sync::Arc;

use crate::error::{EnvError, Result};
use crate::iso::{IsoClass, IsoTrack};
use crate::model::NW;
use crate::rng::Rng;

/// Most front samples a stream keeps (rear delay plus preview): 2^22 samples, 100 MB per car.
pub const MAX_ROAD_SAMPLES: usize = 1 << 22;

/// Which tracks a bump or pothole covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tracks {
    /// Both tracks.
    Both,
    /// The left track only (corners 1 and 3).
    Left,
    /// The right track only (corners 2 and 4).
    Right,
}

impl Tracks {
    /// Parses `both`, `left` or `right`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "both" => Ok(Self::Both),
            "left" => Ok(Self::Left),
            "right" => Ok(Self::Right),
            _ => Err(EnvError::UnknownName {
                kind: "tracks",
                name: name.into(),
                valid: "both, left, right".into(),
            }),
        }
    }

    fn mask(self) -> [f64; 2] {
        match self {
            Self::Both => [1.0, 1.0],
            Self::Left => [1.0, 0.0],
            Self::Right => [0.0, 1.0],
        }
    }
}

/// A measured profile: x in m, left and right heights in m, x strictly increasing.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// Where the profile was read from (for messages).
    pub source: String,
    /// Positions along the path, strictly increasing.
    pub x: Vec<f64>,
    /// Left-track heights.
    pub left: Vec<f64>,
    /// Right-track heights.
    pub right: Vec<f64>,
}

impl Profile {
    /// Parses CSV text of `x,left,right` rows; a first non-numeric line is a header,
    /// `#` starts a comment. Errors give the 1-based line number.
    pub fn parse_csv(text: &str, source: &str) -> Result<Self> {
        let err = |line: usize, message: String| EnvError::ProfileParse {
            path: source.to_string(),
            line,
            message,
        };
        let (mut x, mut left, mut right) = (Vec::new(), Vec::new(), Vec::new());
        let mut seen_data = false;
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let parsed: std::result::Result<Vec<f64>, _> =
                fields.iter().map(|f| f.parse::<f64>()).collect();
            let values = match parsed {
                Ok(v) => v,
                Err(_)
                    if !seen_data
                        && x.is_empty()
                        && fields.iter().all(|f| f.parse::<f64>().is_err()) =>
                {
                    seen_data = true; // a header line
                    continue;
                }
                Err(_) => {
                    return Err(err(
                        line_no,
                        format!("expected three numbers `x,left,right`, got `{line}`"),
                    ));
                }
            };
            seen_data = true;
            if values.len() != 3 {
                return Err(err(
                    line_no,
                    format!("expected 3 columns `x,left,right`, got {}", values.len()),
                ));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(err(line_no, "values must be finite".into()));
            }
            if let Some(&last) = x.last() {
                if values[0] <= last {
                    return Err(err(
                        line_no,
                        format!("x must increase strictly: {} after {last}", values[0]),
                    ));
                }
            }
            x.push(values[0]);
            left.push(values[1]);
            right.push(values[2]);
        }
        if x.len() < 2 {
            return Err(err(
                text.lines().count().max(1),
                "a profile needs at least two rows".into(),
            ));
        }
        Ok(Self {
            source: source.to_string(),
            x,
            left,
            right,
        })
    }

    /// Reads a CSV profile from a file.
    pub fn read_csv(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| EnvError::ProfileParse {
            path: path.display().to_string(),
            line: 0,
            message: e.to_string(),
        })?;
        Self::parse_csv(&text, &path.display().to_string())
    }

    /// Linear interpolation at `xq`, holding the end values outside the profile.
    /// `cursor` speeds up monotone queries.
    fn at(&self, xq: f64, cursor: &mut usize) -> [f64; 2] {
        let n = self.x.len();
        if xq <= self.x[0] {
            return [self.left[0], self.right[0]];
        }
        if xq >= self.x[n - 1] {
            return [self.left[n - 1], self.right[n - 1]];
        }
        let mut i = (*cursor).min(n - 2);
        if self.x[i] > xq {
            i = self.x.partition_point(|&v| v <= xq).saturating_sub(1);
        }
        while self.x[i + 1] < xq {
            i += 1;
        }
        *cursor = i;
        let f = (xq - self.x[i]) / (self.x[i + 1] - self.x[i]);
        [
            self.left[i] + f * (self.left[i + 1] - self.left[i]),
            self.right[i] + f * (self.right[i + 1] - self.right[i]),
        ]
    }
}

/// A road profile definition.
#[derive(Debug, Clone, PartialEq)]
pub enum Road {
    /// Flat ground (the stationary case).
    Flat,
    /// Both tracks `amplitude·sin(2πx/wavelength)` for x ≥ 0.
    Sine { amplitude: f64, wavelength: f64 },
    /// Left track only `amplitude·(1 − cos(2πx/wavelength))`: bumps from 0 to 2·amplitude.
    SingleSide { amplitude: f64, wavelength: f64 },
    /// ISO 8608 random road of a class, identical tracks unless `independent_tracks`.
    Iso {
        class: IsoClass,
        independent_tracks: bool,
    },
    /// A raised-cosine bump (height > 0) or pothole (height < 0) of `length` starting at `position`.
    Bump {
        height: f64,
        length: f64,
        position: f64,
        tracks: Tracks,
    },
    /// A measured profile.
    Profile(Arc<Profile>),
}

/// Names accepted by [`Road::parse`].
pub const ROAD_NAMES: &[&str] = &[
    "flat",
    "sine",
    "single-side",
    "iso-a",
    "iso-b",
    "iso-c",
    "iso-d",
    "iso-e",
    "iso-f",
    "iso-g",
    "iso-h",
    "bump",
    "pothole",
    "profile",
];

impl Road {
    /// The paper's sine road: 0.05 m, 0.75 m wavelength.
    pub fn paper_sine() -> Self {
        Self::Sine {
            amplitude: 0.05,
            wavelength: 0.75,
        }
    }

    /// The paper's single-side road: 0.05 m, 0.75 m wavelength, left track.
    pub fn paper_single_side() -> Self {
        Self::SingleSide {
            amplitude: 0.05,
            wavelength: 0.75,
        }
    }

    /// Parses a road name with its defaults. `profile` needs a file: use [`Road::Profile`].
    pub fn parse(name: &str) -> Result<Self> {
        let unknown = || EnvError::UnknownName {
            kind: "road",
            name: name.into(),
            valid: ROAD_NAMES.join(", "),
        };
        match name {
            "flat" => Ok(Self::Flat),
            "sine" => Ok(Self::paper_sine()),
            "single-side" => Ok(Self::paper_single_side()),
            "bump" => Ok(Self::Bump {
                height: 0.05,
                length: 0.5,
                position: 2.0,
                tracks: Tracks::Both,
            }),
            "pothole" => Ok(Self::Bump {
                height: -0.05,
                length: 0.5,
                position: 2.0,
                tracks: Tracks::Both,
            }),
            "profile" => Err(EnvError::invalid(
                "road",
                "profile",
                "a `profile` road needs a CSV file: pass road_options={\"path\": ...}",
            )),
            _ => {
                let class = name
                    .strip_prefix("iso-")
                    .filter(|c| c.len() == 1)
                    .and_then(|c| c.chars().next())
                    .and_then(IsoClass::from_letter)
                    .ok_or_else(unknown)?;
                Ok(Self::Iso {
                    class,
                    independent_tracks: false,
                })
            }
        }
    }

    /// The canonical name of this road.
    pub fn name(&self) -> String {
        match self {
            Self::Flat => "flat".into(),
            Self::Sine { .. } => "sine".into(),
            Self::SingleSide { .. } => "single-side".into(),
            Self::Iso { class, .. } => format!("iso-{}", class.letter().to_ascii_lowercase()),
            Self::Bump { height, .. } if *height < 0.0 => "pothole".into(),
            Self::Bump { .. } => "bump".into(),
            Self::Profile(_) => "profile".into(),
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(EnvError::invalid(field, v, "a finite number > 0"))
            }
        };
        let finite = |field: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(EnvError::invalid(field, v, "a finite number"))
            }
        };
        match self {
            Self::Flat | Self::Iso { .. } | Self::Profile(_) => Ok(()),
            Self::Sine {
                amplitude,
                wavelength,
            }
            | Self::SingleSide {
                amplitude,
                wavelength,
            } => {
                finite("road.amplitude", *amplitude)?;
                positive("road.wavelength", *wavelength)
            }
            Self::Bump {
                height,
                length,
                position,
                ..
            } => {
                finite("road.height", *height)?;
                positive("road.length", *length)?;
                finite("road.position", *position)
            }
        }
    }

    /// Whether the road depends on the seed.
    pub fn is_random(&self) -> bool {
        matches!(self, Self::Iso { .. })
    }
}

/// The per-car generator of front-axle samples.
// Boxed in the stream (a reset rebuilds it in place, without allocating), so the stream's
// fields that every step reads share a few cache lines.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum FrontSource {
    Analytic(Road),
    Iso {
        left: IsoTrack,
        right: Option<IsoTrack>,
    },
    Profile {
        profile: Arc<Profile>,
        cursor: usize,
    },
}

impl FrontSource {
    fn new(road: &Road, dx: f64, seed: u64) -> Result<Self> {
        Ok(match road {
            Road::Iso {
                class,
                independent_tracks,
            } => {
                let left = IsoTrack::new(*class, dx, Rng::derive(seed, 1).next_u64())?;
                let right = if *independent_tracks {
                    Some(IsoTrack::new(*class, dx, Rng::derive(seed, 2).next_u64())?)
                } else {
                    None
                };
                Self::Iso { left, right }
            }
            Road::Profile(p) => Self::Profile {
                profile: Arc::clone(p),
                cursor: 0,
            },
            other => Self::Analytic(other.clone()),
        })
    }

    /// The next front sample [left, right] at x (samples are requested in order).
    fn next(&mut self, x: f64) -> [f64; 2] {
        match self {
            Self::Analytic(road) => analytic_height(road, x),
            Self::Iso { left, right } => {
                let l = left.next();
                let r = match right {
                    Some(r) => r.next(),
                    None => l,
                };
                [l, r]
            }
            Self::Profile { profile, cursor } => profile.at(x, cursor),
        }
    }
}

/// Height of an analytic road at x: flat before the start.
fn analytic_height(road: &Road, x: f64) -> [f64; 2] {
    match *road {
        Road::Sine {
            amplitude,
            wavelength,
        } if x >= 0.0 => {
            let h = amplitude * (2.0 * PI * x / wavelength).sin();
            [h, h]
        }
        Road::SingleSide {
            amplitude,
            wavelength,
        } if x >= 0.0 => [amplitude * (1.0 - (2.0 * PI * x / wavelength).cos()), 0.0],
        Road::Bump {
            height,
            length,
            position,
            tracks,
        } if x >= position && x <= position + length => {
            let h = height * 0.5 * (1.0 - (2.0 * PI * (x - position) / length).cos());
            let m = tracks.mask();
            [h * m[0], h * m[1]]
        }
        _ => [0.0, 0.0],
    }
}

/// The road seen by one car: front samples ahead of it, rear samples behind.
#[derive(Debug, Clone)]
pub struct RoadStream {
    source: Box<FrontSource>,
    /// Front samples `[left, right]`, sample n stored at `n & mask`.
    ring: Vec<[f64; 2]>,
    /// The same samples in f32, so the observation's road preview is a plain copy.
    ring32: Vec<[f32; 2]>,
    mask: usize,
    /// Index of the next front sample to generate.
    next_index: usize,
    /// Spatial step v·dt, m.
    dx: f64,
    /// Rear delay L/(v·dt) in samples, split into whole and fractional parts.
    delay_whole: usize,
    delay_frac: f64,
    /// Front samples kept ahead of the current step (preview + the FOH sample).
    lookahead: usize,
    /// Front samples at x < 0 (index −1, −2, …, −(delay_whole + 2)) that the rear wheels
    /// start on: zero for the built-in roads, the measured heights for a profile. They are
    /// held in the rings at their index modulo the ring length, like every other sample, so
    /// the previews are plain copies from the first step on.
    behind: usize,
    /// Factor on every height (a randomized car's road roughness; 1 by default).
    scale: f64,
    /// The contact rows of this road shared by the cars of a batch (see [`ContactTable`]).
    table: Option<Arc<ContactTable>>,
    /// This episode reads `table` (it matches the stream) and the rings are not filled:
    /// steps past the table fill them first ([`RoadStream::advance_to`]).
    on_table: bool,
}

/// The contact rows `contact(k)`, k = 0, 1, …, of a road that is the same for every car (any
/// road but ISO), computed once by a stream of the same road, step, delay, preview and scale,
/// in f64 and in f32: the cars of a batch read them instead of filling their own rings, so a
/// step touches no per-car road memory and the previews are one slice copy. The values are
/// the stream's own (same code, same order of samples), so results are bit-identical.
#[derive(Debug)]
pub struct ContactTable {
    /// What the rows were computed for: dx, delay, look-ahead and scale of the stream.
    key: TableKey,
    rows: Vec<[f64; NW]>,
    /// `rows` in f32, flat (row k at `4k..4k + 4`).
    rows32: Vec<f32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct TableKey {
    dx: u64,
    delay_whole: usize,
    delay_frac: u64,
    lookahead: usize,
    scale: u64,
}

impl ContactTable {
    /// Rows k..k + rows in f32 (rows × 4, flat), when the table holds them: the road preview.
    #[inline]
    pub fn preview(&self, k: usize, rows: usize) -> Option<&[f32]> {
        self.rows32.get(k * NW..(k + rows) * NW)
    }

    /// Number of rows (steps 0..len).
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Heap bytes held.
    pub fn heap_bytes(&self) -> usize {
        self.rows.len() * NW * (8 + 4)
    }
}

impl RoadStream {
    /// A stream for `road` at speed·dt = `dx`, rear delay `wheelbase`, `preview_steps` ahead.
    pub fn new(
        road: &Road,
        dx: f64,
        wheelbase: f64,
        preview_steps: usize,
        seed: u64,
    ) -> Result<Self> {
        road.validate()?;
        if !(dx.is_finite() && dx > 0.0) {
            return Err(EnvError::invalid("speed*dt", dx, "a finite number > 0"));
        }
        let delay = wheelbase / dx;
        // Snap to the nearest whole sample when within rounding of it (1.3/0.01 = 130.00000000000003).
        let rounded = delay.round();
        let (delay_whole, delay_frac) = if (delay - rounded).abs() < 1e-9 * delay.max(1.0) {
            (rounded as usize, 0.0)
        } else {
            (delay.floor() as usize, delay - delay.floor())
        };
        let lookahead = preview_steps + 1;
        if delay_whole.saturating_add(lookahead) > MAX_ROAD_SAMPLES {
            return Err(EnvError::invalid(
                "params.speed",
                format!(
                    "{:.3e} m/s with wheelbase {wheelbase} m (a rear delay of {delay:.3e} samples)",
                    dx
                ),
                format!("wheelbase / (speed * dt) + preview_steps <= {MAX_ROAD_SAMPLES} samples"),
            ));
        }
        let cap = (delay_whole + lookahead + 4).next_power_of_two();
        let mut s = Self {
            source: Box::new(FrontSource::new(road, dx, seed)?),
            ring: vec![[0.0; 2]; cap],
            ring32: vec![[0.0; 2]; cap],
            mask: cap - 1,
            next_index: 0,
            dx,
            delay_whole,
            delay_frac,
            lookahead,
            behind: delay_whole + 2,
            scale: 1.0,
            table: None,
            on_table: false,
        };
        s.fill_behind();
        s.fill_ahead(0);
        Ok(s)
    }

    fn fill_behind(&mut self) {
        let mut cursor = 0;
        let k = self.scale;
        let profile = match &*self.source {
            FrontSource::Profile { profile, .. } => Some(Arc::clone(profile)),
            _ => None,
        };
        for i in 0..self.behind {
            let v = match &profile {
                Some(p) => p
                    .at(-((i + 1) as f64) * self.dx, &mut cursor)
                    .map(|h| h * k),
                None => [0.0, 0.0],
            };
            // Index −(i + 1) modulo the ring length; the ring holds lookahead + behind samples.
            let at = self.mask - i;
            self.ring[at] = v;
            self.ring32[at] = [v[0] as f32, v[1] as f32];
        }
    }

    /// Heap bytes this stream holds (its ring buffers, with the samples behind the start, and
    /// its source).
    pub fn heap_bytes(&self) -> usize {
        self.ring.len() * (16 + 8) + std::mem::size_of::<FrontSource>()
    }

    /// Scales every height of the next [`RoadStream::reset`] by `scale` (> 0).
    pub fn set_scale(&mut self, scale: f64) {
        self.scale = scale;
    }

    fn key(&self) -> TableKey {
        TableKey {
            dx: self.dx.to_bits(),
            delay_whole: self.delay_whole,
            delay_frac: self.delay_frac.to_bits(),
            lookahead: self.lookahead,
            scale: self.scale.to_bits(),
        }
    }

    /// The contact rows of steps 0..`rows` of `road` as this stream computes them (after a
    /// reset, at its step, delay, preview and scale), for [`RoadStream::attach_table`];
    /// `None` for a random road, whose rows differ from car to car.
    pub fn contact_table(&self, road: &Road, rows: usize) -> Result<Option<Arc<ContactTable>>> {
        if road.is_random() || rows == 0 {
            return Ok(None);
        }
        let mut s = self.clone();
        s.table = None;
        s.reset(road, 0)?;
        let mut table = Vec::new();
        let mut table32 = Vec::new();
        table
            .try_reserve_exact(rows)
            .and_then(|()| table32.try_reserve_exact(rows * NW))
            .map_err(|e| EnvError::MemoryLimit {
                what: format!("the road's contact table ({rows} rows): {e}"),
                estimate: (rows * NW * 12) as u64,
                limit: 0,
            })?;
        for k in 0..rows {
            s.advance_to(k);
            let c = s.contact(k);
            table.push(c);
            table32.extend(c.map(|v| v as f32));
        }
        Ok(Some(Arc::new(ContactTable {
            key: s.key(),
            rows: table,
            rows32: table32,
        })))
    }

    /// Reads the contact rows from `table` (built by [`RoadStream::contact_table`] for the
    /// road this stream is reset with) from the next reset on, in every episode whose step,
    /// delay, preview and scale match the table's; other episodes fill the rings as before.
    pub fn attach_table(&mut self, table: Arc<ContactTable>) {
        self.table = Some(table);
    }

    /// Whether this episode reads the shared contact table.
    pub fn on_table(&self) -> bool {
        self.on_table
    }

    /// Restarts the road at x = 0 with a new seed (no allocation).
    pub fn reset(&mut self, road: &Road, seed: u64) -> Result<()> {
        *self.source = FrontSource::new(road, self.dx, seed)?;
        self.next_index = 0;
        self.on_table = self.table.as_ref().is_some_and(|t| t.key == self.key());
        if !self.on_table {
            self.fill_rings(0);
        }
        Ok(())
    }

    /// Fills the rings from the start of the road up to step `k`'s look-ahead, as the
    /// steps 0..=k would have (same samples in the same order).
    fn fill_rings(&mut self, k: usize) {
        self.next_index = 0;
        self.ring.iter_mut().for_each(|v| *v = [0.0; 2]);
        self.ring32.iter_mut().for_each(|v| *v = [0.0; 2]);
        self.fill_behind();
        self.fill_ahead(k);
    }

    fn fill_ahead(&mut self, k: usize) {
        while self.next_index <= k + self.lookahead {
            let x = self.next_index as f64 * self.dx;
            let v = self.source.next(x).map(|h| h * self.scale);
            self.ring[self.next_index & self.mask] = v;
            self.ring32[self.next_index & self.mask] = [v[0] as f32, v[1] as f32];
            self.next_index += 1;
        }
    }

    /// Makes the samples for step `k` and its look-ahead available (call with k increasing by one).
    pub fn advance_to(&mut self, k: usize) {
        if self.on_table {
            match &self.table {
                Some(t) if k + self.lookahead < t.rows.len() => return,
                _ => {
                    // Past the table: from here on the rings, filled as if stepped from 0.
                    self.on_table = false;
                    self.fill_rings(k);
                    return;
                }
            }
        }
        self.fill_ahead(k);
    }

    /// Front sample `n` (n >= −(delay_whole + 2)): from the ring, also for x < 0.
    #[inline]
    fn front(&self, n: isize) -> [f64; 2] {
        self.ring[n as usize & self.mask]
    }

    /// Heights under the four contact points [FL, FR, RL, RR] at step `k`
    /// (k at most `lookahead` ahead of the last `advance_to`).
    #[inline]
    pub fn contact(&self, k: usize) -> [f64; NW] {
        if self.on_table {
            if let Some(r) = self.table.as_ref().and_then(|t| t.rows.get(k)) {
                return *r;
            }
        }
        let k = k as isize;
        let f = self.front(k);
        let r0 = self.front(k - self.delay_whole as isize);
        let r = if self.delay_frac == 0.0 {
            r0
        } else {
            let r1 = self.front(k - self.delay_whole as isize - 1);
            let a = self.delay_frac;
            [(1.0 - a) * r0[0] + a * r1[0], (1.0 - a) * r0[1] + a * r1[1]]
        };
        [f[0], f[1], r[0], r[1]]
    }

    /// Whether this episode reads `table` (the batch's shared one) now.
    #[inline]
    pub fn reads_table(&self, table: &Arc<ContactTable>) -> bool {
        self.on_table && self.table.as_ref().is_some_and(|t| Arc::ptr_eq(t, table))
    }

    /// Writes `contact(k + i)` for i in 0..rows into `out` (rows × 4, f32): the road preview.
    #[inline]
    pub fn preview_into(&self, k: usize, out: &mut [f32]) {
        let rows = out.len() / NW;
        if self.on_table {
            if let Some(t) = self.table.as_ref().and_then(|t| t.preview(k, rows)) {
                crate::observation::copy_preview(&mut out[..rows * NW], t);
                return;
            }
        }
        if self.delay_frac != 0.0 {
            // A fractional delay: the rear wheels interpolate between samples.
            for (i, o) in out.chunks_exact_mut(NW).enumerate() {
                let c = self.contact(k + i);
                for j in 0..NW {
                    o[j] = c[j] as f32;
                }
            }
            return;
        }
        let mask = self.mask;
        // Before the rear wheels reach x = 0 this index wraps to the samples behind the start.
        let rear0 = k.wrapping_sub(self.delay_whole);
        for (i, o) in out.chunks_exact_mut(NW).take(rows).enumerate() {
            let f = self.ring32[(k + i) & mask];
            let r = self.ring32[rear0.wrapping_add(i) & mask];
            o[..2].copy_from_slice(&f);
            o[2..].copy_from_slice(&r);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn rear_wheels_see_the_front_delayed() {
        let road = Road::paper_sine();
        let mut s = RoadStream::new(&road, 0.01, 1.3, 20, 0).unwrap();
        let mut history = Vec::new();
        for k in 0..400 {
            s.advance_to(k);
            history.push(s.contact(k));
        }
        for k in 130..400 {
            assert_eq!(history[k][2], history[k - 130][0]);
            assert_eq!(history[k][3], history[k - 130][1]);
        }
        for h in history.iter().take(130) {
            assert_eq!(h[2], 0.0);
        }
    }

    #[test]
    fn preview_matches_later_contact() {
        let road = Road::Iso {
            class: IsoClass::C,
            independent_tracks: true,
        };
        let mut s = RoadStream::new(&road, 0.013, 1.3, 20, 9).unwrap();
        let mut seen = std::collections::HashMap::new();
        for k in 0..300 {
            s.advance_to(k);
            for i in 0..=20 {
                let c = s.contact(k + i);
                if let Some(prev) = seen.insert(k + i, c) {
                    assert_eq!(prev, c, "step {}", k + i);
                }
            }
        }
    }

    #[test]
    fn rear_wheels_start_on_the_profile_behind_the_start_in_contact_and_preview() {
        // Heights at x < 0 differ per position, so a wrong ring index for the samples behind
        // the start shows up; the expected values are the profile's own interpolation.
        let p = Profile::parse_csv("-3,0.3,-0.1\n0,0.0,0.2\n5,0.5,0.0\n", "t.csv").unwrap();
        let road = Road::Profile(Arc::new(p.clone()));
        for scale in [1.0, 0.5] {
            let mut s = RoadStream::new(&road, 0.01, 1.3, 20, 0).unwrap();
            s.set_scale(scale);
            s.reset(&road, 0).unwrap();
            let mut out = vec![0.0f32; 21 * 4];
            for k in 0..200 {
                s.advance_to(k);
                s.preview_into(k, &mut out);
                for i in 0..21 {
                    let n = (k + i) as f64 - 130.0;
                    let mut cursor = 0;
                    let want = p.at(n * 0.01, &mut cursor).map(|h| h * scale);
                    let c = s.contact(k + i);
                    assert_eq!([c[2], c[3]], want, "k {k} i {i}");
                    assert_eq!(out[i * 4 + 2], want[0] as f32, "k {k} i {i}");
                    assert_eq!(out[i * 4 + 3], want[1] as f32, "k {k} i {i}");
                }
            }
        }
    }

    #[test]
    fn preview_into_equals_contact() {
        for (dx, seed) in [(0.01, 1u64), (0.013, 2)] {
            let road = Road::Iso {
                class: IsoClass::C,
                independent_tracks: true,
            };
            let mut s = RoadStream::new(&road, dx, 1.3, 20, seed).unwrap();
            let mut out = vec![0.0f32; 21 * 4];
            for k in 0..400 {
                s.advance_to(k);
                s.preview_into(k, &mut out);
                for i in 0..21 {
                    let c = s.contact(k + i);
                    for j in 0..4 {
                        assert_eq!(out[i * 4 + j], c[j] as f32, "k {k} i {i} j {j}");
                    }
                }
            }
        }
    }

    /// A stream reading the shared contact table gives the contacts and previews of one
    /// filling its own rings, bit for bit, on the table and past it (where it fills its rings
    /// as if it had stepped from 0), for whole and fractional rear delays and a profile; a
    /// stream of another scale does not read the table.
    #[test]
    fn the_contact_table_gives_the_rings_bits_on_and_past_it() {
        let p = Profile::parse_csv(
            "-3,0.3,-0.1\n0,0.0,0.2\n0.9,0.05,0.01\n5,0.5,0.0\n",
            "t.csv",
        )
        .unwrap();
        let roads = [
            Road::paper_single_side(),
            Road::paper_sine(),
            Road::Profile(Arc::new(p)),
        ];
        for road in &roads {
            for dx in [0.01, 0.0137] {
                let own = RoadStream::new(road, dx, 1.3, 20, 0).unwrap();
                let table = own.contact_table(road, 200).unwrap().unwrap();
                assert_eq!(table.len(), 200);
                let mut shared = own.clone();
                shared.attach_table(Arc::clone(&table));
                let (mut a, mut b) = (own.clone(), shared);
                a.reset(road, 3).unwrap();
                b.reset(road, 3).unwrap();
                assert!(b.on_table() && !a.on_table());
                let (mut pa, mut pb) = (vec![0.0f32; 21 * 4], vec![0.0f32; 21 * 4]);
                for k in 0..500 {
                    if k > 0 {
                        a.advance_to(k);
                        b.advance_to(k);
                    }
                    // The table covers steps 0..200: the stream leaves it at k = 200 - 21.
                    assert_eq!(b.on_table(), k + 21 < 200, "k {k}");
                    for i in 0..=21 {
                        let (ca, cb) = (a.contact(k + i), b.contact(k + i));
                        assert_eq!(ca.map(f64::to_bits), cb.map(f64::to_bits), "k {k} i {i}");
                    }
                    a.preview_into(k, &mut pa);
                    b.preview_into(k, &mut pb);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&pa), bits(&pb), "k {k}");
                }
                let mut scaled = own.clone();
                scaled.attach_table(Arc::clone(&table));
                scaled.set_scale(0.5);
                scaled.reset(road, 0).unwrap();
                assert!(!scaled.on_table());
            }
        }
        let iso = Road::Iso {
            class: IsoClass::C,
            independent_tracks: false,
        };
        let s = RoadStream::new(&iso, 0.01, 1.3, 20, 0).unwrap();
        assert!(
            s.contact_table(&iso, 100).unwrap().is_none(),
            "ISO rows differ per car"
        );
    }

    #[test]
    fn single_side_is_left_only() {
        let h = analytic_height(&Road::paper_single_side(), 0.375);
        assert!((h[0] - 0.1).abs() < 1e-12);
        assert_eq!(h[1], 0.0);
    }

    #[test]
    fn csv_errors_give_the_line() {
        let err = Profile::parse_csv("x,left,right\n0,0,0\n1,0.1\n", "t.csv").unwrap_err();
        assert!(
            matches!(err, EnvError::ProfileParse { line: 3, .. }),
            "{err:?}"
        );
        let err = Profile::parse_csv("0,0,0\n1,abc,0\n", "t.csv").unwrap_err();
        assert!(
            matches!(err, EnvError::ProfileParse { line: 2, .. }),
            "{err:?}"
        );
        let err = Profile::parse_csv("0,0,0\n0,0,0\n", "t.csv").unwrap_err();
        assert!(
            matches!(err, EnvError::ProfileParse { line: 2, .. }),
            "{err:?}"
        );
        let p =
            Profile::parse_csv("# a comment\nx,left,right\n0,0,0\n2,0.2,-0.2\n", "t.csv").unwrap();
        let mut c = 0;
        assert_eq!(p.at(1.0, &mut c), [0.1, -0.1]);
    }

    #[test]
    fn unknown_road_lists_names() {
        match Road::parse("cobbles") {
            Err(EnvError::UnknownName { valid, .. }) => assert!(valid.contains("iso-c")),
            other => unreachable!("{other:?}"),
        }
        assert!(Road::parse("iso-z").is_err());
        assert_eq!(Road::parse("iso-c").unwrap().name(), "iso-c");
    }
}
