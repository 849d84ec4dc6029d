//! Integration tests of the batched simulator: determinism across batch sizes
//! and thread counts, error handling, truncation and autoreset, actuator limits
//! and the reward.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use taps_env_core::model::{NU, NX, NY, UP, UPD};
use taps_env_core::sim::{done, stat};
use taps_env_core::{
    AutoReset, BatchSim, CostWeights, EnvError, Reference, Scenario, SimConfig, StepOut,
    VehicleParams,
};

/// A batch with its output buffers.
struct Run {
    sim: BatchSim,
    obs: Vec<f32>,
    stats: Vec<f64>,
    done: Vec<u8>,
}

impl Run {
    fn new(cfg: SimConfig, n: usize) -> Self {
        let sim = BatchSim::new(cfg, n).unwrap();
        let dim = sim.layout().dim;
        Self {
            sim,
            obs: vec![0.0; n * dim],
            stats: vec![0.0; n * stat::N],
            done: vec![0; n],
        }
    }

    fn dim(&self) -> usize {
        self.sim.layout().dim
    }

    fn reset(&mut self, seeds: &[u64]) {
        self.sim.reset(seeds, &mut self.obs).unwrap();
    }

    fn try_step<T: Copy + Into<f64> + Sync>(&mut self, actions: &[T]) -> Result<(), EnvError> {
        self.sim.step(
            actions,
            StepOut {
                obs: &mut self.obs,
                stats: &mut self.stats,
                done: &mut self.done,
            },
        )
    }

    fn step<T: Copy + Into<f64> + Sync>(&mut self, actions: &[T]) {
        self.try_step(actions).unwrap();
    }

    fn obs_row(&self, i: usize) -> &[f32] {
        let dim = self.dim();
        &self.obs[i * dim..(i + 1) * dim]
    }

    fn stats_row(&self, i: usize) -> &[f64] {
        &self.stats[i * stat::N..(i + 1) * stat::N]
    }
}

fn cfg(scenario: &str) -> SimConfig {
    SimConfig {
        scenario: Scenario::parse(scenario).unwrap(),
        ..SimConfig::default()
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A pseudo-random action in [-1.25, 1.25] (so some entries get clipped) that
/// depends only on (car, step, actuator).
fn action(car: usize, step: usize, j: usize) -> f32 {
    let h = splitmix(((car as u64) << 40) ^ ((step as u64) << 8) ^ j as u64);
    let unit = (h >> 40) as f32 / (1u64 << 24) as f32; // [0, 1)
    2.5 * unit - 1.25
}

fn actions(n: usize, step: usize) -> Vec<f32> {
    (0..n * NU).map(|i| action(i / NU, step, i % NU)).collect()
}

/// FNV-1a over the bit patterns of a car's obs and stats rows.
fn fold(hash: &mut u64, obs: &[f32], stats: &[f64]) {
    let mut mix = |v: u64| {
        *hash ^= v;
        *hash = hash.wrapping_mul(0x0000_0100_0000_01B3);
    };
    obs.iter().for_each(|v| mix(u64::from(v.to_bits())));
    stats.iter().for_each(|v| mix(v.to_bits()));
}

/// Car 0's full trace (obs and stats bits for every step) and a digest of every car.
struct Trace {
    car0_obs: Vec<u32>,
    car0_stats: Vec<u64>,
    digests: Vec<u64>,
}

fn drive(scenario: &str, n: usize, threads: Option<usize>, seed0: u64, steps: usize) -> Trace {
    let mut run = Run::new(
        SimConfig {
            threads,
            ..cfg(scenario)
        },
        n,
    );
    let seeds: Vec<u64> = (0..n as u64).map(|i| seed0 + i).collect();
    run.reset(&seeds);
    let mut digests = vec![0xCBF2_9CE4_8422_2325u64; n];
    let mut car0_obs: Vec<u32> = run.obs_row(0).iter().map(|v| v.to_bits()).collect();
    let mut car0_stats = Vec::new();
    for (i, d) in digests.iter_mut().enumerate() {
        fold(d, run.obs_row(i), &[]);
    }
    for k in 0..steps {
        run.step(&actions(n, k));
        assert!(run.done.iter().all(|d| *d == 0), "no episode ends here");
        car0_obs.extend(run.obs_row(0).iter().map(|v| v.to_bits()));
        car0_stats.extend(run.stats_row(0).iter().map(|v| v.to_bits()));
        for (i, d) in digests.iter_mut().enumerate() {
            fold(d, run.obs_row(i), run.stats_row(i));
        }
    }
    Trace {
        car0_obs,
        car0_stats,
        digests,
    }
}

// ---------------------------------------------------------------------------
// 7. Determinism.
// ---------------------------------------------------------------------------

#[test]
fn results_are_bit_identical_for_any_batch_size_and_thread_count() {
    const STEPS: usize = 500;
    let reference = drive("iso-c/sine", 1, Some(1), 100, STEPS);
    let mut configs = Vec::new();
    for n in [1, 7, 33] {
        for threads in [Some(1), Some(2)] {
            configs.push((n, threads));
        }
    }
    // Above PARALLEL_THRESHOLD the batch is really split across threads.
    for threads in [Some(1), Some(2), None] {
        configs.push((300, threads));
    }
    let mut big: Option<Vec<u64>> = None;
    let mut mid: Option<Vec<u64>> = None;
    for (n, threads) in configs {
        let t = drive("iso-c/sine", n, threads, 100, STEPS);
        assert!(
            t.car0_obs == reference.car0_obs,
            "car 0 obs differ for n = {n}, threads = {threads:?}"
        );
        assert!(
            t.car0_stats == reference.car0_stats,
            "car 0 stats differ for n = {n}, threads = {threads:?}"
        );
        assert_eq!(t.digests[0], reference.digests[0]);
        // Every car common to two batches is identical too (car i has seed 100 + i).
        let keep = if n == 300 { &mut big } else { &mut mid };
        match keep {
            Some(prev) => {
                let common = prev.len().min(t.digests.len());
                assert_eq!(
                    prev[..common],
                    t.digests[..common],
                    "n = {n}, threads = {threads:?}"
                );
            }
            None => *keep = Some(t.digests.clone()),
        }
        if let (Some(b), Some(m)) = (&big, &mid) {
            let common = b.len().min(m.len());
            assert_eq!(b[..common], m[..common], "n = 300 vs n = {}", m.len());
        }
    }
}

#[test]
fn same_run_twice_is_identical_and_seeds_change_the_road() {
    let a = drive("iso-c/sine", 7, Some(1), 100, 300);
    let b = drive("iso-c/sine", 7, Some(1), 100, 300);
    assert!(a.car0_obs == b.car0_obs && a.car0_stats == b.car0_stats);
    assert_eq!(a.digests, b.digests);
    // Distinct seeds give distinct cars within a batch.
    for i in 1..7 {
        assert_ne!(a.digests[0], a.digests[i], "car {i} repeats car 0");
    }

    // Car 0 with another seed sees another road.
    let mut r1 = Run::new(cfg("iso-c/zero"), 1);
    let mut r2 = Run::new(cfg("iso-c/zero"), 1);
    r1.reset(&[100]);
    r2.reset(&[101]);
    let mut differ = 0;
    for _ in 0..300 {
        r1.step(&[0.0f32; NU]);
        r2.step(&[0.0f32; NU]);
        let w1 = &r1.stats_row(0)[stat::ROAD..stat::ROAD + 4];
        let w2 = &r2.stats_row(0)[stat::ROAD..stat::ROAD + 4];
        if w1 != w2 {
            differ += 1;
        }
    }
    assert!(
        differ > 250,
        "roads of seeds 100 and 101 differ at only {differ} of 300 steps"
    );
}

// ---------------------------------------------------------------------------
// 8. Error handling.
// ---------------------------------------------------------------------------

#[test]
fn step_before_reset_is_not_reset() {
    let mut run = Run::new(cfg("iso-c/zero"), 2);
    assert!(matches!(
        run.try_step(&[0.0f32; 2 * NU]),
        Err(EnvError::NotReset)
    ));
    // Resetting only one of the cars is not enough.
    let dim = run.dim();
    let mut obs = vec![0.0f32; dim];
    run.sim.reset_one(0, 5, &mut obs).unwrap();
    assert!(matches!(
        run.try_step(&[0.0f32; 2 * NU]),
        Err(EnvError::NotReset)
    ));
    run.sim.reset_one(1, 6, &mut obs).unwrap();
    run.step(&[0.0f32; 2 * NU]);
}

#[test]
fn non_finite_action_names_car_and_actuator_and_changes_nothing() {
    let n = 3;
    let mut run = Run::new(cfg("iso-c/sine"), n);
    let mut twin = Run::new(cfg("iso-c/sine"), n);
    run.reset(&[1, 2, 3]);
    twin.reset(&[1, 2, 3]);
    for k in 0..50 {
        run.step(&actions(n, k));
        twin.step(&actions(n, k));
    }
    let before: Vec<[f64; NX]> = (0..n).map(|i| run.sim.state(i).unwrap()).collect();
    let steps_before: Vec<usize> = (0..n).map(|i| run.sim.step_index(i).unwrap()).collect();
    let obs_before = run.obs.clone();
    let stats_before = run.stats.clone();

    let mut bad = actions(n, 50);
    bad[2 * NU + 1] = f32::NAN;
    match run.try_step(&bad) {
        Err(EnvError::NonFiniteAction {
            car,
            actuator,
            value,
        }) => {
            assert_eq!((car, actuator), (2, 1));
            assert!(value.is_nan());
        }
        other => panic!("expected NonFiniteAction, got {other:?}"),
    }
    let mut bad64: Vec<f64> = actions(n, 50).iter().map(|v| f64::from(*v)).collect();
    bad64[3] = f64::NEG_INFINITY;
    bad64[NU + 2] = f64::INFINITY;
    match run.try_step(&bad64) {
        Err(EnvError::NonFiniteAction {
            car,
            actuator,
            value,
        }) => {
            assert_eq!((car, actuator), (0, 3), "the first bad entry is reported");
            assert_eq!(value, f64::NEG_INFINITY);
        }
        other => panic!("expected NonFiniteAction, got {other:?}"),
    }
    for i in 0..n {
        let after = run.sim.state(i).unwrap();
        assert!(
            before[i]
                .iter()
                .zip(&after)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "car {i}: state changed by a rejected step"
        );
        assert_eq!(run.sim.step_index(i).unwrap(), steps_before[i]);
    }
    assert!(run.obs == obs_before, "obs written by a rejected step");
    assert!(
        run.stats == stats_before,
        "stats written by a rejected step"
    );

    // The rejected calls left no trace: the run continues exactly like its twin.
    for k in 50..60 {
        run.step(&actions(n, k));
        twin.step(&actions(n, k));
        assert!(run.obs == twin.obs && run.stats == twin.stats, "step {k}");
    }
}

#[test]
fn wrong_shapes_are_shape_errors() {
    let n = 2;
    let mut run = Run::new(cfg("flat/zero"), n);
    run.reset(&[0, 1]);
    let x0 = run.sim.state(0).unwrap();
    for len in [0, n * NU - 1, n * NU + 1, NU] {
        match run.try_step(&vec![0.0f32; len]) {
            Err(EnvError::Shape { field, .. }) => assert_eq!(field, "action"),
            other => panic!("len {len}: expected Shape, got {other:?}"),
        }
    }
    // Output buffers of the wrong size are named too.
    let dim = run.dim();
    let mut obs = vec![0.0f32; n * dim - 1];
    let mut stats = vec![0.0f64; n * stat::N];
    let mut dn = vec![0u8; n];
    let r = run.sim.step(
        &[0.0f32; 2 * NU],
        StepOut {
            obs: &mut obs,
            stats: &mut stats,
            done: &mut dn,
        },
    );
    assert!(
        matches!(r, Err(EnvError::Shape { field: "obs", .. })),
        "{r:?}"
    );
    let mut obs = vec![0.0f32; n * dim];
    let mut dn = vec![0u8; n + 1];
    let r = run.sim.step(
        &[0.0f32; 2 * NU],
        StepOut {
            obs: &mut obs,
            stats: &mut stats,
            done: &mut dn,
        },
    );
    assert!(
        matches!(r, Err(EnvError::Shape { field: "done", .. })),
        "{r:?}"
    );
    // Wrong seed count at reset.
    let r = run.sim.reset(&[1, 2, 3], &mut obs);
    assert!(
        matches!(r, Err(EnvError::Shape { field: "seeds", .. })),
        "{r:?}"
    );
    assert_eq!(run.sim.state(0).unwrap(), x0);
    assert_eq!(run.sim.step_index(0).unwrap(), 0);
}

#[test]
fn too_large_dt_is_an_invalid_dt() {
    let c = SimConfig {
        dt: 0.05, // > 1/omega_c = 0.025 s
        ..cfg("iso-c/zero")
    };
    match BatchSim::new(c, 1) {
        Err(EnvError::InvalidParameter { field, .. }) => assert_eq!(field, "dt"),
        other => panic!("expected InvalidParameter(dt), got {other:?}"),
    }
    let ok = SimConfig {
        dt: 0.025,
        ..cfg("iso-c/zero")
    };
    assert!(BatchSim::new(ok, 1).is_ok(), "dt = 1/omega_c is allowed");
}

// ---------------------------------------------------------------------------
// 9. Truncation and autoreset.
// ---------------------------------------------------------------------------

fn short(autoreset: AutoReset) -> SimConfig {
    let mut c = cfg("sine/sine");
    c.scenario.duration = 0.1;
    c.autoreset = autoreset;
    c
}

#[test]
fn next_step_autoreset() {
    let n = 2;
    let mut run = Run::new(short(AutoReset::NextStep), n);
    assert_eq!(run.sim.episode_steps(), 10);
    run.reset(&[3, 4]);
    let first_obs = run.obs.clone();
    let first_state: Vec<[f64; NX]> = (0..n).map(|i| run.sim.state(i).unwrap()).collect();
    let mut episode_obs = Vec::new();
    for k in 0..10 {
        run.step(&actions(n, k));
        episode_obs.push(run.obs.clone());
        let want = if k == 9 { done::TRUNCATED } else { 0 };
        assert_eq!(run.done, vec![want; n], "step {}", k + 1);
        for i in 0..n {
            assert_eq!(run.stats_row(i)[stat::STEP], (k + 1) as f64);
        }
    }
    // Step 11: the reset step; its action is ignored.
    run.step(&[1.0f32; 2 * NU]);
    for i in 0..n {
        assert_eq!(run.done[i], done::RESET, "car {i}");
        let row = run.stats_row(i);
        assert_eq!(row[stat::REWARD], 0.0);
        assert_eq!(row[stat::STEP], 0.0);
        assert_eq!(row[stat::CLIPPED], 0.0);
        assert_eq!(run.sim.step_index(i).unwrap(), 0);
        assert_eq!(run.sim.state(i).unwrap(), first_state[i], "car {i}");
    }
    // The sine road and reference do not depend on the seed: a fresh episode.
    assert!(
        run.obs == first_obs,
        "reset obs differs from the first reset"
    );
    // Step 12 is step 1 of the new episode.
    run.step(&actions(n, 0));
    assert_eq!(run.done, vec![0; n]);
    assert!(run.obs == episode_obs[0]);
    for i in 0..n {
        assert_eq!(run.stats_row(i)[stat::STEP], 1.0);
    }
}

#[test]
fn same_step_autoreset_keeps_the_terminal_obs() {
    let n = 2;
    let mut run = Run::new(short(AutoReset::SameStep), n);
    let mut plain = Run::new(short(AutoReset::Disabled), n);
    run.reset(&[3, 4]);
    plain.reset(&[3, 4]);
    let first_obs = run.obs.clone();
    let first_state: Vec<[f64; NX]> = (0..n).map(|i| run.sim.state(i).unwrap()).collect();
    for k in 0..10 {
        run.step(&actions(n, k));
        plain.step(&actions(n, k));
        let want = if k == 9 { done::TRUNCATED } else { 0 };
        assert_eq!(run.done, vec![want; n], "step {}", k + 1);
        assert_eq!(plain.done, vec![want; n], "disabled, step {}", k + 1);
        if k < 9 {
            assert!(run.obs == plain.obs, "step {}", k + 1);
        }
    }
    // The final observation and the final step's stats are kept.
    assert!(
        run.sim.terminal_obs() == plain.obs.as_slice(),
        "terminal_obs is not the final obs"
    );
    assert!(run.stats == plain.stats, "stats of the final step");
    assert!(run.obs != plain.obs);
    // The returned obs is a fresh reset observation.
    assert!(run.obs == first_obs, "returned obs is not a reset obs");
    let dim = run.dim();
    for i in 0..n {
        let x = run.sim.state(i).unwrap();
        assert_eq!(x, first_state[i], "car {i}: not the reset state");
        let state_block = &run.obs[i * dim..i * dim + NX];
        for j in 0..NX {
            assert_eq!(state_block[j], x[j] as f32, "car {i}, state {j}");
        }
        assert_eq!(run.sim.step_index(i).unwrap(), 0);
    }
    // The next step is step 1 of the new episode.
    run.step(&actions(n, 0));
    let mut fresh = Run::new(short(AutoReset::Disabled), n);
    fresh.reset(&[3, 4]);
    fresh.step(&actions(n, 0));
    assert!(run.obs == fresh.obs && run.stats == fresh.stats);
    assert_eq!(run.done, vec![0; n]);
}

/// A block whose cars all step from the same k on the shared road and reference tables
/// finds its previews' table slices once and copies them to every car. Every car of such a
/// batch must see what it sees alone, in every layout, through resets at other steps than
/// its neighbours' (the block is then stepped car by car) and same-step restarts.
#[test]
fn shared_previews_are_each_cars_own() {
    use taps_env_core::observation::ObsMode;
    let layouts = [
        (ObsMode::Full, 20, false),
        (ObsMode::Full, 20, true),
        (ObsMode::Full, 3, false),
        (ObsMode::Sensor, 20, true),
        (ObsMode::Full, 0, false),
    ];
    for (mode, h, scaled) in layouts {
        for autoreset in [AutoReset::NextStep, AutoReset::SameStep] {
            let mut c = cfg("single-side/sine");
            c.scenario.duration = 0.3;
            (c.obs_mode, c.preview_steps, c.scaled, c.autoreset) = (mode, h, scaled, autoreset);
            let what = format!("{mode:?} H={h} scaled={scaled} {autoreset:?}");
            let n = 11;
            let seeds: Vec<u64> = (0..n as u64).collect();
            let mut batch = Run::new(c.clone(), n);
            batch.reset(&seeds);
            let mut alone: Vec<Run> = (0..n).map(|_| Run::new(c.clone(), 1)).collect();
            for (i, r) in alone.iter_mut().enumerate() {
                r.reset(&[seeds[i]]);
            }
            let dim = batch.dim();
            let mut tails = std::collections::HashSet::new();
            for k in 0..70 {
                if k == 13 {
                    // Car 5 restarts alone: its block no longer steps from one k.
                    let mut row = vec![0.0; dim];
                    batch.sim.reset_one(5, 99, &mut row).unwrap();
                    alone[5].reset(&[99]);
                    assert!(row == alone[5].obs, "{what}: reset_one obs");
                }
                let act = actions(n, k);
                batch.step(&act);
                for (i, r) in alone.iter_mut().enumerate() {
                    r.step(&act[i * NU..(i + 1) * NU]);
                    assert!(
                        batch.obs_row(i) == r.obs.as_slice(),
                        "{what}: car {i}, step {k}: obs"
                    );
                    assert!(
                        batch.stats_row(i) == r.stats.as_slice(),
                        "{what}: car {i}, step {k}: stats"
                    );
                    assert_eq!(batch.done[i], r.done[0], "{what}: car {i}, step {k}");
                    let at = batch.sim.layout().block("reference").unwrap().start;
                    tails.insert(r.obs[at..].iter().map(|v| v.to_bits()).collect::<Vec<_>>());
                    if autoreset == AutoReset::SameStep && r.done[0] != 0 {
                        assert!(
                            batch.sim.terminal_obs()[i * dim..(i + 1) * dim]
                                == *r.sim.terminal_obs(),
                            "{what}: car {i}, step {k}: terminal obs"
                        );
                    }
                }
            }
            // The sine road and reference move: the previews compared were not all alike.
            assert!(
                tails.len() > 10,
                "{what}: {} distinct previews",
                tails.len()
            );
        }
    }
}

// ---------------------------------------------------------------------------
// 10. Actuator limits.
// ---------------------------------------------------------------------------

#[test]
fn travel_limit_holds_and_clipping_is_counted() {
    let mut run = Run::new(cfg("flat/zero"), 1);
    run.reset(&[0]);
    let travel = VehicleParams::default().travel_limit;
    let act = [5.0f32, -5.0, 5.0, -5.0];
    let mut saturated = 0.0;
    let mut reached = 0.0f64;
    for k in 0..200 {
        run.step(&act);
        let row = run.stats_row(0);
        assert_eq!(row[stat::CLIPPED], 4.0, "step {k}");
        for j in 0..NU {
            let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
            assert_eq!(
                row[stat::U + j],
                sign * travel,
                "the demand is clipped to ±travel"
            );
        }
        saturated += row[stat::SAT_TRAVEL];
        let x = run.sim.state(0).unwrap();
        for j in 0..NU {
            assert!(
                x[UP + j].abs() <= travel,
                "step {k}: u'_{} = {} beyond the travel limit",
                j + 1,
                x[UP + j]
            );
            reached = reached.max(x[UP + j].abs());
        }
    }
    assert_eq!(reached, travel, "the actuators reach their end stop");
    assert!(saturated > 0.0, "the LPF overshoot should hit the end stop");

    // Inside [-1, 1] nothing is clipped.
    run.step(&[1.0f32, -1.0, 0.5, 0.0]);
    assert_eq!(run.stats_row(0)[stat::CLIPPED], 0.0);
}

/// A square-wave demand between ±1 that switches every 40 steps.
fn square(k: usize) -> [f32; NU] {
    let s = if (k / 40) % 2 == 0 { 1.0 } else { -1.0 };
    [s, -s, s, 0.5 * s]
}

fn speed_limited() -> SimConfig {
    let mut c = cfg("flat/zero");
    c.params.speed_limit = Some(0.3);
    c
}

#[test]
fn speed_limit_holds_on_the_actuator_speed_state() {
    let mut run = Run::new(speed_limited(), 1);
    run.reset(&[0]);
    let travel = run.sim.config().params.travel_limit;
    let mut hits = 0.0;
    for k in 0..400 {
        run.step(&square(k));
        hits += run.stats_row(0)[stat::SAT_SPEED];
        let x = run.sim.state(0).unwrap();
        for j in 0..NU {
            assert!(
                x[UPD + j].abs() <= 0.3,
                "step {k}: u̇'_{} = {}",
                j + 1,
                x[UPD + j]
            );
            assert!(x[UP + j].abs() <= travel);
        }
    }
    assert!(hits > 0.0, "the speed limit never acted");
}

/// The speed limit should bound how fast the actuator actually extends: over one
/// sample, |Δu'| ≤ v_max·dt. The plant only clamps the velocity *state* after each
/// step, while the position was already integrated with the unclamped velocity.
#[test]
fn speed_limit_bounds_the_actuator_displacement_rate() {
    let mut run = Run::new(speed_limited(), 1);
    run.reset(&[0]);
    let dt = run.sim.config().dt;
    let mut prev = run.sim.state(0).unwrap();
    let mut worst = 0.0f64;
    for k in 0..400 {
        run.step(&square(k));
        let x = run.sim.state(0).unwrap();
        for j in 0..NU {
            worst = worst.max((x[UP + j] - prev[UP + j]).abs() / dt);
        }
        prev = x;
    }
    assert!(
        worst <= 0.3 * (1.0 + 1e-9),
        "the actuator extended at {worst:.3} m/s with a 0.3 m/s speed limit"
    );
}

// ---------------------------------------------------------------------------
// 12. The reward is the paper's cost.
// ---------------------------------------------------------------------------

#[test]
fn reward_is_minus_the_cost_recomputed_by_hand() {
    let n = 3;
    let c = cfg("iso-c/sine");
    let (dt, travel) = (c.dt, c.params.travel_limit);
    let reference = Reference::parse("sine").unwrap();
    let mut run = Run::new(c, n);
    run.reset(&[10, 11, 12]);
    let w = CostWeights::default();
    let out_c = run.sim.model().c.clone();
    let mut max_control: f64 = 0.0;
    for k in 0..300 {
        let acts = actions(n, k);
        run.step(&acts);
        for i in 0..n {
            let row = run.stats_row(i);
            let y = &row[stat::Y..stat::Y + NY];
            let yd = &row[stat::REFERENCE..stat::REFERENCE + NY];
            let u = &row[stat::U..stat::U + NU];
            let tracking: f64 = (0..NY).map(|j| w.q[j] * (yd[j] - y[j]).powi(2)).sum();
            let control: f64 = (0..NU).map(|j| w.r[j] * u[j] * u[j]).sum();
            let cost = tracking + control;
            let tol = 1e-12 * cost.max(1e-12);
            assert!(
                (row[stat::REWARD] + cost).abs() <= tol,
                "step {k}, car {i}: reward {} vs −cost {}",
                row[stat::REWARD],
                -cost
            );
            assert!((row[stat::COST_TRACKING] - tracking).abs() <= tol);
            assert!((row[stat::COST_CONTROL] - control).abs() <= tol);
            max_control = max_control.max(control);
            // The signals the cost was built from are the right ones.
            for j in 0..NU {
                let a = f64::from(acts[i * NU + j]);
                assert_eq!(u[j], a.clamp(-1.0, 1.0) * travel, "applied u");
            }
            let want_ref = reference.at(k + 1, dt);
            for j in 0..NY {
                assert!((yd[j] - want_ref[j]).abs() <= 1e-12, "reference {j}");
            }
            let x = run.sim.state(i).unwrap();
            for r in 0..NY {
                let yr: f64 = (0..NX).map(|col| out_c[(r, col)] * x[col]).sum();
                assert!(
                    (y[r] - yr).abs() <= 1e-9 * (1.0 + yr.abs()),
                    "y[{r}] = {} vs C x = {yr}",
                    y[r]
                );
            }
        }
    }
    assert!(max_control > 0.0);
}
