//! The host's controller: its observation against a hand-built one, the road preview modes,
//! the scaled observation, and the road model of the agents (FOH and ZOH agree on a held
//! road, and differ on a varying one).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use taps_deploy::controller::Controller;
use taps_deploy::host::{preset_params, HostConfig};
use taps_env_core::spec::reference_from_spec;
use taps_env_core::{ObsLayout, ObsMode};

const DT: f64 = 0.01;

fn controller(agent: &str, reference: &str, road_preview: &str, scaled: bool) -> Controller {
    let cfg = HostConfig {
        agent: agent.into(),
        reference: reference.into(),
        preset: "default".into(),
        duration: 2.0,
        road_preview: road_preview.into(),
        ..HostConfig::default()
    };
    let params = preset_params("default").unwrap();
    let r = reference_from_spec(reference, DT).unwrap();
    Controller::new(&cfg, &params, &r, scaled).unwrap()
}

fn state(seed: u64) -> [f64; 22] {
    let mut x = [0.0; 22];
    for (i, v) in x.iter_mut().enumerate() {
        *v = 0.01 * (((seed as f64) + 1.3 * i as f64).sin());
    }
    x
}

#[test]
fn the_observation_is_the_estimate_the_reference_rows_and_the_held_road() {
    let mut c = controller("passive", "sine:theta=0.05,phi=0.02,z=0", "hold", false);
    let table = reference_from_spec("sine:theta=0.05,phi=0.02,z=0", DT)
        .unwrap()
        .table(DT, 400);
    let road = [0.01, -0.02, 0.03, -0.04];
    let h1 = c.layout().preview_steps + 1;
    for k in [0usize, 7, 150] {
        let x = state(k as u64);
        c.observe(&x, &road, k, None).unwrap();
        let o = c.observation();
        assert_eq!(o.len(), 22 + 10 * h1);
        for i in 0..22 {
            assert_eq!(o[i], x[i] as f32);
        }
        for j in 0..h1 {
            for col in 0..6 {
                assert_eq!(
                    o[22 + 6 * j + col],
                    table[k + j][col] as f32,
                    "k {k} row {j}"
                );
            }
            for w in 0..4 {
                assert_eq!(o[22 + 6 * h1 + 4 * j + w], road[w] as f32);
            }
        }
        assert_eq!(c.reference_at(k), table[k]);
    }
    // Past the table the reference holds its last row.
    assert_eq!(c.reference_at(1_000_000), c.reference_at(223));
}

#[test]
fn zero_road_a_logged_preview_and_a_bad_preview_length() {
    let mut z = controller("passive", "zero", "zero", false);
    z.observe(&state(1), &[0.1; 4], 0, None).unwrap();
    let road_at = 22 + 6 * 21;
    assert!(z.observation()[road_at..].iter().all(|&v| v == 0.0));
    let logged: Vec<f64> = (0..84).map(|i| 0.001 * i as f64).collect();
    z.observe(&state(1), &[0.1; 4], 0, Some(&logged)).unwrap();
    for (o, v) in z.observation()[road_at..].iter().zip(&logged) {
        assert_eq!(*o, *v as f32);
    }
    let err = z
        .observe(&state(1), &[0.1; 4], 0, Some(&logged[..80]))
        .unwrap_err();
    assert!(
        err.to_string().contains("`road`") && err.to_string().contains("84"),
        "{err}"
    );
}

#[test]
fn a_scaled_observation_is_the_raw_one_over_the_layout_scales() {
    let mut raw = controller("passive", "step", "hold", false);
    let mut scaled = controller("passive", "step", "hold", true);
    assert!(scaled.scaled() && !raw.scaled());
    let scales = ObsLayout::new(ObsMode::Full, 20).unwrap().scales();
    let (x, road) = (state(3), [0.02, 0.01, -0.01, 0.0]);
    raw.observe(&x, &road, 120, None).unwrap();
    scaled.observe(&x, &road, 120, None).unwrap();
    for ((r, s), k) in raw
        .observation()
        .iter()
        .zip(scaled.observation())
        .zip(&scales)
    {
        assert!(
            (r * (1.0 / *k as f32) - s).abs() <= 1e-6 * s.abs().max(1.0),
            "{r} {s} {k}"
        );
    }
}

#[test]
fn foh_and_zoh_agents_agree_on_a_held_road_and_differ_on_a_varying_one() {
    for agent in ["lqr", "mpc"] {
        let mut foh = controller(&format!("{agent}:road_model=foh"), "step", "hold", false);
        let mut zoh = controller(&format!("{agent}:road_model=zoh"), "step", "hold", false);
        let mut default = controller(agent, "step", "hold", false);
        let (x, road) = (state(5), [0.02, 0.01, -0.01, 0.005]);
        let mut a = [[0.0f32; 4]; 3];
        for (c, out) in [&mut foh, &mut zoh, &mut default]
            .into_iter()
            .zip(a.iter_mut())
        {
            c.observe(&x, &road, 90, None).unwrap();
            c.act(out).unwrap();
        }
        for i in 0..4 {
            assert!((a[0][i] - a[1][i]).abs() < 1e-5, "{agent}: {:?}", a);
            assert_eq!(a[0][i], a[2][i], "{agent}: the default is foh");
        }
        // A ramp in the previewed road: the piecewise-linear model sees the slope within a sample.
        let ramp: Vec<f64> = (0..84).map(|i| 0.002 * (i / 4) as f64).collect();
        foh.observe(&x, &road, 90, Some(&ramp)).unwrap();
        zoh.observe(&x, &road, 90, Some(&ramp)).unwrap();
        let (mut f, mut z) = ([0.0f32; 4], [0.0f32; 4]);
        foh.act(&mut f).unwrap();
        zoh.act(&mut z).unwrap();
        let diff = (0..4).map(|i| (f[i] - z[i]).abs()).fold(0.0f32, f32::max);
        assert!(diff > 1e-4, "{agent}: foh {f:?} zoh {z:?}");
    }
    let err = taps_deploy::host::build_agent(
        "lqr:road_model=cubic",
        &taps_agents::ControlModel::new(
            &preset_params("default").unwrap(),
            DT,
            &taps_env_core::CostWeights::default(),
        )
        .unwrap(),
        &ObsLayout::new(ObsMode::Full, 20).unwrap(),
    )
    .err()
    .unwrap();
    assert!(
        err.to_string().contains("road_model") && err.to_string().contains("foh, zoh"),
        "{err}"
    );
}

/// An MPC's on/off options take the registry's spellings, in any case; anything else (`on`
/// misspelt, `maybe`) is refused by name instead of switching the constraint off.
#[test]
fn mpc_flags_are_strict_and_name_the_option() {
    let cm = taps_agents::ControlModel::new(
        &preset_params("default").unwrap(),
        DT,
        &taps_env_core::CostWeights::default(),
    )
    .unwrap();
    let layout = ObsLayout::new(ObsMode::Full, 20).unwrap();
    for ok in ["true", "FALSE", "1", "0", "yes", "No", "on", "off"] {
        let spec = format!("mpc:horizon=5,travel_state_constraints={ok}");
        let built = taps_deploy::host::build_agent(&spec, &cm, &layout);
        assert!(built.is_ok(), "{spec}: {:?}", built.err());
        // The default car declares no speed limit: speed constraints switched on are refused
        // for that, which shows how the spelling was read.
        let spec = format!("mpc:horizon=5,speed_constraints={ok}");
        let on = ["true", "1", "yes", "on"].contains(&ok.to_ascii_lowercase().as_str());
        match taps_deploy::host::build_agent(&spec, &cm, &layout) {
            Ok(_) => assert!(!on, "{spec} was read as off"),
            Err(e) => assert!(on && e.to_string().contains("speed_limit"), "{spec}: {e}"),
        }
    }
    for bad in ["maybe", "onn", "", "2", "truee"] {
        for key in ["speed_constraints", "travel_state_constraints"] {
            let spec = format!("mpc:horizon=5,{key}={bad}");
            let err = taps_deploy::host::build_agent(&spec, &cm, &layout)
                .err()
                .unwrap()
                .to_string();
            assert!(
                err.contains(&format!("agent option {key}")) && err.contains("yes, no, on, off"),
                "{spec}: {err}"
            );
        }
    }
}
