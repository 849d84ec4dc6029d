#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use taps_agents::{Agent, AgentError, Lqr, LqrMode, Mpc, MpcOptions, ObsReader, Passive};
use taps_env_core::model::{NU, NW, NX, NY};
use taps_env_core::{ObsLayout, ObsMode, Scenario, SimConfig};

fn cfg(scaled: bool) -> SimConfig {
    SimConfig {
        scenario: Scenario::parse("sine/step").unwrap(),
        scaled,
        ..SimConfig::default()
    }
}

fn agents(c: &SimConfig) -> Vec<Box<dyn Agent>> {
    vec![
        Box::new(Lqr::from_config(c, LqrMode::Frozen).unwrap()),
        Box::new(Lqr::from_config(c, LqrMode::Preview { steps: 20 }).unwrap()),
        Box::new(Mpc::from_config(c, 20, MpcOptions::default()).unwrap()),
        Box::new(Passive::from_config(c).unwrap()),
    ]
}

fn sample_obs(layout: &ObsLayout) -> Vec<f32> {
    let mut st = 4u64;
    let x: Vec<f64> = (0..NX).map(|_| 0.01 * common::rand_pm1(&mut st)).collect();
    let h = layout.preview_steps + 1;
    let reference: Vec<f64> = (0..h * NY)
        .map(|_| 0.01 * common::rand_pm1(&mut st))
        .collect();
    let road: Vec<f64> = (0..h * NW)
        .map(|_| 0.01 * common::rand_pm1(&mut st))
        .collect();
    common::make_obs(layout, &x, &reference, &road)
}

#[test]
fn wrong_observation_length_is_a_named_error() {
    let c = cfg(false);
    let layout = ObsLayout::new(c.obs_mode, c.preview_steps).unwrap();
    let obs = sample_obs(&layout);
    for mut a in agents(&c) {
        let mut act = [0.0f32; NU];
        let e = a.act(&obs[..obs.len() - 1], &mut act);
        assert!(
            matches!(e, Err(AgentError::Shape { field: "obs", .. })),
            "{}: {e:?}",
            a.name()
        );
        let mut longer = obs.clone();
        longer.push(0.0);
        assert!(matches!(
            a.act(&longer, &mut act),
            Err(AgentError::Shape { field: "obs", .. })
        ));
        let mut act3 = [0.0f32; 3];
        assert!(matches!(
            a.act(&obs, &mut act3),
            Err(AgentError::Shape {
                field: "action",
                ..
            })
        ));
        assert!(a.act(&obs, &mut act).is_ok());
    }
}

#[test]
fn nan_in_an_observation_is_a_named_error() {
    let c = cfg(false);
    let layout = ObsLayout::new(c.obs_mode, c.preview_steps).unwrap();
    let obs = sample_obs(&layout);
    let state = layout.block("state").unwrap().start;
    let road = layout.block("road").unwrap().start;
    let reference = layout.block("reference").unwrap().start;
    for mut a in agents(&c) {
        for (at, block, bad) in [
            (state + 3, "state", f32::NAN),
            (reference + 7, "reference", f32::INFINITY),
            (road + 5, "road", f32::NAN),
        ] {
            let mut o = obs.clone();
            o[at] = bad;
            let mut act = [0.0f32; NU];
            let e = a.act(&o, &mut act);
            match e {
                Err(AgentError::NonFinite {
                    field: "obs",
                    block: b,
                    index,
                    ..
                }) => {
                    assert_eq!(b, block);
                    assert_eq!(index, at);
                }
                other => panic!("{}: expected NonFinite, got {other:?}", a.name()),
            }
        }
    }
    // The message names the field and the allowed values.
    let mut o = obs.clone();
    o[state] = f32::NAN;
    let msg = Lqr::from_config(&c, LqrMode::Frozen)
        .unwrap()
        .control_obs(&o)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("obs") && msg.contains("state") && msg.contains("finite"),
        "{msg}"
    );
}

#[test]
fn si_inputs_are_checked_too() {
    let c = cfg(false);
    let lqr = Lqr::from_config(&c, LqrMode::Frozen).unwrap();
    let x = vec![0.0; NX];
    assert!(matches!(
        lqr.control(&x[1..], &[0.0; 2 * NY], &[0.0; 2 * NW]),
        Err(AgentError::Shape { field: "x", .. })
    ));
    assert!(matches!(
        lqr.control(&x, &[0.0; NY - 1], &[0.0; NW]),
        Err(AgentError::Shape {
            field: "reference",
            ..
        })
    ));
    assert!(matches!(
        lqr.control(&x, &[0.0; 2 * NY], &[f64::NAN; 2 * NW]),
        Err(AgentError::NonFinite { field: "road", .. })
    ));
    let mut mpc = Mpc::from_config(&c, 20, MpcOptions::default()).unwrap();
    // The MPC needs N + 1 reference rows and N + 1 road rows (the plant's FOH road).
    assert!(matches!(
        mpc.solve(&x, &vec![0.0; 20 * NY], &vec![0.0; 20 * NW]),
        Err(AgentError::Shape {
            field: "reference",
            ..
        })
    ));
    assert!(mpc
        .solve(&x, &vec![0.0; 21 * NY], &vec![0.0; 21 * NW])
        .is_ok());
    assert!(matches!(
        mpc.solve(&x, &vec![0.0; 21 * NY], &vec![0.0; 20 * NW]),
        Err(AgentError::Shape { field: "road", .. })
    ));
}

#[test]
fn sensor_mode_names_the_missing_block_and_passive_still_works() {
    let c = SimConfig {
        obs_mode: ObsMode::Sensor,
        ..cfg(false)
    };
    let e = Lqr::from_config(&c, LqrMode::Frozen).unwrap_err();
    assert!(matches!(e, AgentError::MissingBlock { block: "state", .. }));
    assert!(e.to_string().contains("state"), "{e}");
    let layout = ObsLayout::new(ObsMode::Sensor, 20).unwrap();
    assert!(matches!(
        ObsReader::new(&layout, false, "test"),
        Err(AgentError::MissingBlock { block: "state", .. })
    ));
    let mut p = Passive::from_config(&c).unwrap();
    let mut act = [1.0f32; NU];
    p.act(&vec![0.0; layout.dim], &mut act).unwrap();
    assert_eq!(act, [0.0; NU]);
}

#[test]
fn scaled_observations_are_unscaled_before_use() {
    let plain = cfg(false);
    let scaled = cfg(true);
    let layout = ObsLayout::new(plain.obs_mode, plain.preview_steps).unwrap();
    let obs = sample_obs(&layout);
    let scales = layout.scales();
    let obs_scaled: Vec<f32> = obs
        .iter()
        .zip(&scales)
        .map(|(v, s)| (f64::from(*v) / s) as f32)
        .collect();
    let a = Lqr::from_config(&plain, LqrMode::Frozen).unwrap();
    let b = Lqr::from_config(&scaled, LqrMode::Frozen).unwrap();
    let ua = a.control_obs(&obs).unwrap();
    let ub = b.control_obs(&obs_scaled).unwrap();
    let scale = ua.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(scale > 1e-4);
    assert!(
        common::max_abs_diff(&ua, &ub) < 1e-5 * scale,
        "{ua:?} vs {ub:?}"
    );
    // Reading scaled observations as SI would be wrong: the test can tell.
    let uc = a.control_obs(&obs_scaled).unwrap();
    assert!(common::max_abs_diff(&ua, &uc) > 1e-3 * scale);
}
