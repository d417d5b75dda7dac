//! Whole-episode properties of the simulator: mirror symmetry and bit-for-bit determinism.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sacmrl_sim::episode::{EpisodeRecord, run_episode};
use sacmrl_sim::fixtures::ring_crossing;
use sacmrl_sim::{Controller, EnvConfig, Scenario, StepOutput};

/// Actions chosen by a seeded RNG for every acting slot, so runs exercise the policy path.
fn random_chooser(seed: u64) -> impl FnMut(&StepOutput, &mut [u8]) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move |out: &StepOutput, actions: &mut [u8]| {
        for (a, &active) in actions.iter_mut().zip(&out.agent_active) {
            let draw = rng.random_range(0..5u8);
            if active {
                *a = draw;
            }
        }
    }
}

/// Mirror of an action about the x-axis: rudder −δ, i.e. index 4 − a.
fn mirrored_chooser(seed: u64) -> impl FnMut(&StepOutput, &mut [u8]) {
    let mut inner = random_chooser(seed);
    move |out: &StepOutput, actions: &mut [u8]| {
        inner(out, actions);
        for a in actions.iter_mut() {
            *a = 4 - *a;
        }
    }
}

fn run(
    scenario: &Scenario,
    override_controller: Option<Controller>,
    chooser: &mut dyn FnMut(&StepOutput, &mut [u8]),
) -> EpisodeRecord {
    let mut c = chooser;
    run_episode(
        &EnvConfig::default(),
        Arc::new(scenario.clone()),
        override_controller,
        &mut c,
    )
    .unwrap()
}

fn scenario() -> Scenario {
    let mut s = ring_crossing(3, 2500.0);
    s.vessels[1].controller = Controller::GoalSeeking;
    s.vessels[2].controller = Controller::KeepCourse;
    s
}

#[test]
fn mirrored_scenario_gives_mirrored_tracks() {
    let s = scenario();
    let m = s.mirrored_about_x_axis();
    for override_controller in [None, Some(Controller::GoalSeeking)] {
        let a = run(&s, override_controller, &mut random_chooser(11));
        let b = run(&m, override_controller, &mut mirrored_chooser(11));
        assert_eq!(a.frames.len(), b.frames.len(), "same episode length");
        assert_eq!(
            a.summary
                .vessels
                .iter()
                .map(|v| v.outcome)
                .collect::<Vec<_>>(),
            b.summary
                .vessels
                .iter()
                .map(|v| v.outcome)
                .collect::<Vec<_>>()
        );
        for (fa, fb) in a.frames.iter().zip(&b.frames) {
            for (va, vb) in fa.vessels.iter().zip(&fb.vessels) {
                assert!((va.x_m - vb.x_m).abs() < 1e-9, "x {} vs {}", va.x_m, vb.x_m);
                assert!(
                    (va.y_m + vb.y_m).abs() < 1e-9,
                    "y {} vs −{}",
                    va.y_m,
                    vb.y_m
                );
                let mirrored_heading = (540.0 - va.heading_deg) % 360.0;
                let dh = ((mirrored_heading - vb.heading_deg + 540.0) % 360.0) - 180.0;
                assert!(
                    dh.abs() < 1e-9,
                    "heading {} vs {}",
                    va.heading_deg,
                    vb.heading_deg
                );
                assert!((va.rudder_deg + vb.rudder_deg).abs() < 1e-9);
                assert!((va.episode_return - vb.episode_return).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn same_seed_gives_the_same_trajectory_bit_for_bit() {
    let s = scenario();
    let a = run(&s, None, &mut random_chooser(5));
    let b = run(&s, None, &mut random_chooser(5));
    assert_eq!(a.frames.len(), b.frames.len());
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        for (va, vb) in fa.vessels.iter().zip(&fb.vessels) {
            assert_eq!(va.x_m.to_bits(), vb.x_m.to_bits());
            assert_eq!(va.y_m.to_bits(), vb.y_m.to_bits());
            assert_eq!(va.heading_deg.to_bits(), vb.heading_deg.to_bits());
            assert_eq!(va.episode_return.to_bits(), vb.episode_return.to_bits());
        }
    }
    assert_eq!(a.summary, b.summary);
    let c = run(&s, None, &mut random_chooser(6));
    assert_ne!(
        a.frames.last().unwrap().vessels[0].x_m.to_bits(),
        c.frames.last().unwrap().vessels[0].x_m.to_bits(),
        "a different seed changes the run"
    );
}
