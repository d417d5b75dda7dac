//! The batched environment against hand-computed steps, the scalar formulas and itself
//! (episodes stepped together and alone, resets, mirror symmetry).

use super::events::land_near_miss;
use super::*;
use crate::config::{RewardPreset, RudderChangeOn};
use crate::reward::{RewardInputs, shaped_addend};
use crate::scenario::{Obstacle, VesselSpec};
use crate::units::fast_atan2;

fn vessel(
    name: &str,
    controller: Controller,
    x: f64,
    y: f64,
    heading: f64,
    gx: f64,
    gy: f64,
) -> VesselSpec {
    VesselSpec {
        name: name.into(),
        vessel_type: "coastal".into(),
        controller,
        x_m: x,
        y_m: y,
        heading_deg: heading,
        speed_mps: Some(6.0),
        goal_x_m: gx,
        goal_y_m: gy,
        goal_name: None,
        goal_radius_m: 150.0,
    }
}

fn area() -> WaterArea {
    WaterArea {
        x_min_m: -5000.0,
        x_max_m: 5000.0,
        y_min_m: -5000.0,
        y_max_m: 5000.0,
    }
}

fn scenario(vessels: Vec<VesselSpec>, obstacles: Vec<Obstacle>) -> Arc<Scenario> {
    let s = Scenario {
        name: "t".into(),
        description: String::new(),
        max_duration_s: None,
        area: area(),
        obstacles,
        vessels,
    };
    s.validate(&EnvConfig::default()).unwrap();
    Arc::new(s)
}

/// One keep-course vessel from the origin heading north to (0, 4000) and one named round
/// obstacle.
fn northbound_past(name: &str, x_m: f64, y_m: f64, radius_m: f64) -> Arc<Scenario> {
    scenario(
        vec![vessel(
            "A",
            Controller::KeepCourse,
            0.0,
            0.0,
            0.0,
            0.0,
            4000.0,
        )],
        vec![Obstacle {
            name: Some(name.into()),
            x_m,
            y_m,
            radius_m,
        }],
    )
}

fn run_to_end(env: &mut BatchEnv, action: u8) -> EpisodeSummary {
    let mut out = env.new_output();
    let actions = vec![action; env.n_envs() * env.max_vessels()];
    for _ in 0..10_000 {
        env.step(&actions, &mut out, None).unwrap();
        if let Some(s) = out.finished.first() {
            return s.clone();
        }
    }
    panic!("episode did not end");
}

/// Two keep-course vessels on a collision course: A heads north from (0, −3000), B heads west
/// from (3000, 0); both at 6 m/s reach the origin at t = 500 s. With a 150 m circle they
/// collide shortly before: separation √2·(3000 − 6t) < 150 ⇒ t > 482.3 s, i.e. step 97.
#[test]
fn crossing_keep_course_vessels_collide_at_the_hand_computed_step() {
    let s = scenario(
        vec![
            vessel("A", Controller::KeepCourse, 0.0, -3000.0, 0.0, 0.0, 4000.0),
            vessel(
                "B",
                Controller::KeepCourse,
                3000.0,
                0.0,
                270.0,
                -4000.0,
                0.0,
            ),
        ],
        vec![],
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 2, s).unwrap();
    let sum = run_to_end(&mut env, 0);
    assert_eq!(sum.steps, 97, "{sum:?}");
    assert_eq!(sum.vessels[0].outcome, Outcome::VesselCollision);
    assert_eq!(sum.vessels[0].collided_with.as_deref(), Some("B"));
    assert_eq!(sum.vessels[1].collided_with.as_deref(), Some("A"));
    // At the end of step 97 (t = 485 s) the separation is √2·(3000 − 2910) = 127.28 m, the
    // minimum so far.
    assert!(
        (sum.vessels[0].min_separation_m - 2f64.sqrt() * 90.0).abs() < 1e-6,
        "{}",
        sum.vessels[0].min_separation_m
    );
}

/// Fast vessels cannot tunnel: two vessels 100 m apart head straight at each other at 20 m/s
/// each and a 10 s step; they would swap places within one step.
#[test]
fn collision_inside_a_step_is_detected() {
    let mut v1 = vessel("A", Controller::KeepCourse, 0.0, -200.0, 0.0, 0.0, 4000.0);
    let mut v2 = vessel("B", Controller::KeepCourse, 0.0, 200.0, 180.0, 0.0, -4000.0);
    v1.speed_mps = Some(20.0);
    v2.speed_mps = Some(20.0);
    let s = scenario(vec![v1, v2], vec![]);
    let cfg = EnvConfig {
        time_step_s: 20.0,
        ..EnvConfig::default()
    };
    let mut env = BatchEnv::new(cfg, 1, 2, s).unwrap();
    let sum = run_to_end(&mut env, 0);
    assert_eq!(sum.steps, 1);
    assert_eq!(sum.vessels[0].outcome, Outcome::VesselCollision);
    assert!(sum.vessels[0].min_separation_m < 1e-6);
}

/// A vessel heading straight for a rock of radius 200 m at 1000 m hits it when its centre
/// comes within 200 + 53 m (half of the coaster's 106 m): after (1000 − 253)/6 = 124.5 s,
/// i.e. during step 25.
#[test]
fn obstacle_collision_at_the_hand_computed_step() {
    let s = northbound_past("rock", 0.0, 1000.0, 200.0);
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
    let sum = run_to_end(&mut env, 0);
    assert_eq!(sum.steps, 25);
    assert_eq!(sum.vessels[0].outcome, Outcome::ObstacleCollision);
    assert_eq!(sum.vessels[0].collided_with.as_deref(), Some("rock"));
}

#[test]
fn goal_seeking_reaches_a_goal_behind_it_and_keep_course_leaves_the_area() {
    let s = scenario(
        vec![vessel(
            "A",
            Controller::GoalSeeking,
            0.0,
            0.0,
            180.0,
            2000.0,
            3000.0,
        )],
        vec![],
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
    let sum = run_to_end(&mut env, 0);
    assert_eq!(sum.vessels[0].outcome, Outcome::Goal, "{sum:?}");
    let s = scenario(
        vec![vessel(
            "A",
            Controller::KeepCourse,
            0.0,
            0.0,
            90.0,
            0.0,
            3000.0,
        )],
        vec![],
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
    let sum = run_to_end(&mut env, 0);
    assert_eq!(sum.vessels[0].outcome, Outcome::OutOfArea);
    // 5000 m at 6 m/s: the boundary is crossed during step ceil(5000/30) = 167.
    assert_eq!(sum.steps, 167);
}

#[test]
fn policy_actions_turn_to_starboard_and_port() {
    let s = scenario(
        vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
        vec![],
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s.clone()).unwrap();
    let mut out = env.new_output();
    for _ in 0..10 {
        env.step(&[4], &mut out, None).unwrap(); // +35°: starboard
    }
    assert!(
        env.vessel(0, 0).x_m > 0.0
            && env.vessel(0, 0).heading_deg > 0.0
            && env.vessel(0, 0).heading_deg < 180.0
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 1, 1, s).unwrap();
    for _ in 0..10 {
        env.step(&[0], &mut out, None).unwrap(); // −35°: port
    }
    assert!(env.vessel(0, 0).x_m < 0.0 && env.vessel(0, 0).heading_deg > 180.0);
    assert!(env.step(&[7], &mut out, None).is_err());
}

#[test]
fn observation_features_in_own_frame() {
    // Own vessel heading east at the origin; the other is 1000 m north (port side) heading
    // south; goal 2000 m east (dead ahead).
    let s = scenario(
        vec![
            vessel("A", Controller::Policy, 0.0, 0.0, 90.0, 2000.0, 0.0),
            vessel(
                "B",
                Controller::KeepCourse,
                0.0,
                1000.0,
                180.0,
                0.0,
                -4000.0,
            ),
        ],
        vec![Obstacle {
            name: None,
            x_m: 0.0,
            y_m: -600.0,
            radius_m: 100.0,
        }],
    );
    let env = BatchEnv::new(EnvConfig::default(), 1, 2, s).unwrap();
    let out = env.new_output();
    let o = &out.obs[..env.obs_dim()];
    let close = |a: f32, b: f64| (f64::from(a) - b).abs() < 1e-6;
    assert!(close(o[0], 1.0) && close(o[1], 0.0), "sin/cos heading");
    assert!(
        close(o[5], 2.0) && close(o[6], 0.0) && close(o[7], 2.0),
        "goal ahead 2 km"
    );
    let v = &o[13..21];
    assert!(close(v[0], 1.0));
    assert!(
        close(v[1], 0.0) && close(v[2], -1.0),
        "other is 1 km to port"
    );
    // relative velocity (0,−6) − (6,0) = (−6,−6) → ahead −0.6, starboard +0.6
    assert!(close(v[3], -0.6) && close(v[4], 0.6), "{:?}", v);
    assert!(close(v[5], 1.0));
    // cpa: p=(0,1000), v=(−6,−6): tcpa = 6000/72 = 83.33 s; dcpa = |(−500, 500)| = 707.1 m
    assert!(
        close(v[6], std::f64::consts::FRAC_1_SQRT_2) && close(v[7], 83.333333 / 600.0),
        "{:?}",
        v
    );
    let ob = &o[13 + 24..13 + 24 + 5];
    // obstacle 600 m south = starboard side when heading east
    assert!(
        close(ob[0], 1.0)
            && close(ob[1], 0.0)
            && close(ob[2], 0.6)
            && close(ob[3], 0.1)
            && close(ob[4], 0.5),
        "{:?}",
        ob
    );
    // empty vessel slots stay zero
    assert!(o[21..37].iter().all(|&f| f == 0.0));
    // scripted slot gets no observation
    assert!(!out.agent_active[1] && out.agent_active[0]);
}

/// Land rays: heading east with an island 600 m south (radius 100 m), the starboard ray
/// (90° clockwise from the bow) meets its edge at 500 m; the others see no land.
#[test]
fn land_rays_see_the_island_on_the_starboard_side() {
    let s = scenario(
        vec![vessel("A", Controller::Policy, 0.0, 0.0, 90.0, 2000.0, 0.0)],
        vec![Obstacle {
            name: None,
            x_m: 0.0,
            y_m: -600.0,
            radius_m: 100.0,
        }],
    );
    let mut config = EnvConfig::default();
    config.observation.land_rays = 4;
    config.observation.land_ray_range_m = 2000.0;
    let env = BatchEnv::new(config, 1, 1, s).unwrap();
    let out = env.new_output();
    let o = &out.obs[..env.obs_dim()];
    let rays = &o[o.len() - 4..];
    assert!((rays[1] - 0.25).abs() < 1e-6, "{rays:?}");
    assert_eq!([rays[0], rays[2], rays[3]], [1.0, 1.0, 1.0], "{rays:?}");
}

/// Goal bearing: heading east (090°) with the goal 8.5 km east and 8.5 km south (135°,
/// 45° to starboard of the bow). The clipped distance features read (5, 5) whatever the
/// ratio; the bearing features read (sin 45°, cos 45°), and after the last block.
#[test]
fn goal_bearing_gives_the_direction_beyond_the_clip() {
    let s = scenario(
        vec![vessel(
            "A",
            Controller::Policy,
            -4000.0,
            4000.0,
            90.0,
            4500.0,
            -4500.0,
        )],
        vec![],
    );
    let mut config = EnvConfig::default();
    config.observation.goal_bearing = true;
    config.observation.colregs_roles = true;
    let env = BatchEnv::new(config, 1, 1, s).unwrap();
    let out = env.new_output();
    let o = &out.obs[..env.obs_dim()];
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!(
        (o[o.len() - 2] - h).abs() < 1e-6 && (o[o.len() - 1] - h).abs() < 1e-6,
        "{o:?}"
    );
    assert_eq!([o[5], o[6]], [5.0, 5.0]);
    // a goal 3 km dead astern and 4 km to port: bearing 180° + 53.13° from the bow
    let s = scenario(
        vec![vessel(
            "A",
            Controller::Policy,
            2000.0,
            2000.0,
            0.0,
            -2000.0,
            -1000.0,
        )],
        vec![],
    );
    let mut config = EnvConfig::default();
    config.observation.goal_bearing = true;
    let env = BatchEnv::new(config, 1, 1, s).unwrap();
    let out = env.new_output();
    let o = &out.obs[..env.obs_dim()];
    assert!(
        (o[o.len() - 2] + 0.8).abs() < 1e-6 && (o[o.len() - 1] + 0.6).abs() < 1e-6,
        "{o:?}"
    );
}

/// COLREGs roles: heading north with a target dead ahead on the reciprocal course
/// (head-on: give way) and one coming from the port side on a collision course (crossing
/// with the other to port: stand on).
#[test]
fn colregs_roles_follow_rules_14_and_15() {
    let s = scenario(
        vec![
            vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0),
            vessel(
                "B",
                Controller::KeepCourse,
                0.0,
                2500.0,
                180.0,
                0.0,
                -4000.0,
            ),
            // Reaches (0, 1800) when A does (300 s at 6 m/s) from 1800 m to port.
            vessel(
                "C",
                Controller::KeepCourse,
                -1800.0,
                1800.0,
                90.0,
                4000.0,
                1800.0,
            ),
        ],
        vec![],
    );
    let mut config = EnvConfig::default();
    config.observation.colregs_roles = true;
    let env = BatchEnv::new(config, 1, 3, s).unwrap();
    let out = env.new_output();
    let o = &out.obs[..env.obs_dim()];
    let roles = &o[o.len() - 6..];
    // Sorted by distance: B (2500 m) then C (2546 m); the third entry is empty.
    assert_eq!(roles, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0], "{roles:?}");
}

/// The COLREGs reward term: head-on at 2500 m, own ship (the policy vessel) turning to port
/// is charged, turning to starboard is not; with the weight 0 nothing changes.
#[test]
fn the_colregs_term_charges_a_port_turn_in_a_head_on_encounter() {
    let s = scenario(
        vec![
            vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0),
            vessel(
                "B",
                Controller::KeepCourse,
                0.0,
                2500.0,
                180.0,
                0.0,
                -4000.0,
            ),
        ],
        vec![],
    );
    let rewards = |weight: f64, action: u8| -> f64 {
        let mut config = EnvConfig::default();
        config.reward.shaped.colregs_weight = weight;
        let mut env = BatchEnv::new(config, 1, 2, s.clone()).unwrap();
        let mut out = env.new_output();
        let mut sum = 0.0;
        for _ in 0..6 {
            env.step(&[action, 2], &mut out, None).unwrap();
            sum += f64::from(out.reward[0]);
        }
        sum
    };
    let (port, starboard) = (0u8, 4u8);
    assert!(
        rewards(1.0, port) < rewards(0.0, port) - 0.5,
        "port turn charged"
    );
    assert_eq!(rewards(1.0, starboard), rewards(0.0, starboard));
    assert_eq!(
        rewards(0.0, 2),
        rewards(1.0, 2),
        "holding course is no violation"
    );
}

/// The rudder-change term: a steady command (even a hard turn) pays nothing after the first
/// step; alternating between 15° port and 15° starboard pays 30/70 of the weight every step
/// after the first; with the weight 0 the rewards are those of the default.
#[test]
fn the_rudder_change_term_charges_a_changing_command_only() {
    let s = scenario(
        vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
        vec![],
    );
    let rewards = |weight: f64, actions: &[u8]| -> Vec<f64> {
        let mut config = EnvConfig::default();
        config.reward.shaped.rudder_change_weight = weight;
        let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
        let mut out = env.new_output();
        actions
            .iter()
            .map(|&a| {
                env.step(&[a], &mut out, None).unwrap();
                f64::from(out.reward[0])
            })
            .collect()
    };
    let steady = [4u8; 6];
    let (with, without) = (rewards(1.0, &steady), rewards(0.0, &steady));
    // The first step swings the command from the initial 0 to 35° (half the travel).
    assert!(
        (without[0] - with[0] - 0.5).abs() < 1e-6,
        "{with:?} {without:?}"
    );
    assert_eq!(with[1..], without[1..]);
    let dither = [1u8, 3, 1, 3, 1, 3];
    let (with, without) = (rewards(1.0, &dither), rewards(0.0, &dither));
    for (k, (w, o)) in with.iter().zip(&without).enumerate().skip(1) {
        assert!((o - w - 30.0 / 70.0).abs() < 1e-6, "step {k}: {w} {o}");
    }
    let straight = [2u8; 6];
    assert_eq!(rewards(1.0, &straight), rewards(0.0, &straight));
}

/// The land near miss: a keep-course vessel passing 250 m abeam of a round island is charged,
/// per step, the weight times max(0, 1 − gap/150 m) (the default distance), gap its
/// distance to the island's edge widened by its clearance, computed here from its
/// positions; nothing while it is far.
#[test]
fn the_land_near_miss_charges_the_gap_to_the_nearest_obstacle() {
    let s = northbound_past("island", 250.0, 2000.0, 100.0);
    let run = |weight: f64| -> (Vec<f64>, Vec<f64>) {
        let mut config = EnvConfig::default();
        config.reward.shaped.land_near_miss_weight = weight;
        let clearance = 0.5 * config.vessel_type("coastal").unwrap().length_m;
        let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
        let mut out = env.new_output();
        let (mut rewards, mut expected) = (vec![], vec![]);
        for _ in 0..100 {
            env.step(&[0], &mut out, None).unwrap();
            let v = env.vessel(0, 0);
            let gap = ((v.x_m - 250.0).hypot(v.y_m - 2000.0) - 100.0 - clearance).max(0.0);
            rewards.push(f64::from(out.reward[0]));
            expected.push((1.0 - gap / 150.0).max(0.0));
        }
        (rewards, expected)
    };
    let (with, expected) = run(0.5);
    let (without, _) = run(0.0);
    assert!(
        expected[0] == 0.0 && expected.iter().any(|&e| e > 0.2),
        "{expected:?}"
    );
    for (k, ((w, o), e)) in with.iter().zip(&without).zip(&expected).enumerate() {
        assert!((o - w - 0.5 * e).abs() < 1e-5, "step {k}: {w} {o} {e}");
    }
}

/// Only the nearest obstacle counts, so a bank drawn with more circles costs no more.
#[test]
fn the_land_near_miss_takes_the_nearest_obstacle_only() {
    let one = [[0.0, 0.0, 100.0]];
    let two = [[0.0, 0.0, 100.0], [0.0, 10.0, 100.0]];
    // 250 m from the centre, 100 m radius, 50 m clearance: gap 100 m of 200 m.
    assert!((land_near_miss(&one, 50.0, 250.0, 0.0, 200.0) - 0.5).abs() < 1e-12);
    assert_eq!(
        land_near_miss(&two, 50.0, 250.0, 0.0, 200.0),
        land_near_miss(&one, 50.0, 250.0, 0.0, 200.0).max(land_near_miss(
            &two[1..],
            50.0,
            250.0,
            0.0,
            200.0
        ))
    );
    assert_eq!(land_near_miss(&one, 50.0, 400.0, 0.0, 200.0), 0.0);
    assert_eq!(land_near_miss(&one, 50.0, 120.0, 0.0, 200.0), 1.0);
    assert_eq!(land_near_miss(&[], 50.0, 0.0, 0.0, 200.0), 0.0);
}

/// `rudder_change_on = "reversal"`: a dither through midships (15° port, 0, 15° starboard,
/// 0, ...) pays 30/70 of the weight at every swing to the other side and nothing at the
/// steps to midships; putting the rudder over to one side and back (a course correction)
/// pays nothing at all.
#[test]
fn the_reversal_term_charges_only_a_swing_to_the_other_side() {
    let s = scenario(
        vec![vessel("A", Controller::Policy, 0.0, 0.0, 0.0, 0.0, 4000.0)],
        vec![],
    );
    let rewards = |weight: f64, actions: &[u8]| -> Vec<f64> {
        let mut config = EnvConfig::default();
        config.reward.shaped.rudder_change_weight = weight;
        config.reward.shaped.rudder_change_on = RudderChangeOn::Reversal;
        let mut env = BatchEnv::new(config, 1, 1, s.clone()).unwrap();
        let mut out = env.new_output();
        actions
            .iter()
            .map(|&a| {
                env.step(&[a], &mut out, None).unwrap();
                f64::from(out.reward[0])
            })
            .collect()
    };
    let dither = [1u8, 2, 3, 2, 1, 2, 3];
    let (with, without) = (rewards(1.0, &dither), rewards(0.0, &dither));
    for (k, (w, o)) in with.iter().zip(&without).enumerate() {
        let charged = if matches!(k, 2 | 4 | 6) {
            30.0 / 70.0
        } else {
            0.0
        };
        assert!((o - w - charged).abs() < 1e-6, "step {k}: {w} {o}");
    }
    let correction = [0u8, 0, 1, 2, 2, 2];
    assert_eq!(rewards(1.0, &correction), rewards(0.0, &correction));
    // Hard port straight to hard starboard: the whole travel.
    let (with, without) = (rewards(1.0, &[0, 4]), rewards(0.0, &[0, 4]));
    assert!(
        (without[1] - with[1] - 1.0).abs() < 1e-6,
        "{with:?} {without:?}"
    );
}

/// The rewards of all vessels at once equal `step_reward` of each, bit for bit: both
/// presets, with and without the heading term, every event, and vessels exactly on their
/// goal (the atan2 fix-up).
#[test]
fn reward_batch_equals_step_reward() {
    use crate::reward::step_reward;
    let events = [
        StepEvent::None,
        StepEvent::GoalReached,
        StepEvent::VesselCollision,
        StepEvent::ObstacleCollision,
        StepEvent::OutOfArea,
    ];
    let mut unit = crate::fixtures::uniform_draws(0x1234_5678_9abc_def1);
    let mut next = move || unit() - 0.5;
    for (preset, heading_weight) in [
        (RewardPreset::Shaped, 0.02),
        (RewardPreset::Shaped, 0.0),
        (RewardPreset::Paper, 0.02),
    ] {
        let mut cfg = EnvConfig::default().reward;
        cfg.preset = preset;
        cfg.shaped.heading_weight = heading_weight;
        cfg.shaped.colregs_weight = 0.3;
        cfg.shaped.rudder_change_weight = 0.05;
        cfg.shaped.land_near_miss_weight = 0.1;
        let n = 37;
        let mut batch = RewardBatch::new(n, &cfg);
        let mut slots = vec![Slot::empty(); n];
        for (i, slot) in slots.iter_mut().enumerate() {
            slot.status = VesselStatus::Active;
            let ev = events[i % events.len()];
            slot.event = ev;
            let (gdx, gdy) = if i % 7 == 3 {
                (0.0, 0.0)
            } else {
                (next() * 8000.0, next() * 8000.0)
            };
            let (sp, cp) = (next() * 2.0).sin_cos();
            batch.gdx[i] = gdx;
            batch.gdy[i] = gdy;
            batch.starboard[i] = gdx * cp - gdy * sp;
            batch.ahead[i] = gdx * sp + gdy * cp;
            batch.before[i] = (next() + 0.5) * 5000.0;
            batch.rudder_fraction[i] = next().abs() * 2.0;
            batch.near_miss[i] = next().abs();
            batch.colregs[i] = if i % 3 == 0 { next().abs() } else { 0.0 };
            batch.command_change[i] = next().abs();
            batch.land_near_miss[i] = if i % 4 == 1 { next().abs() } else { 0.0 };
            batch.term[i] = shaped_addend(
                &cfg.shaped,
                batch.event_term[ev as usize],
                batch.colregs[i],
                batch.command_change[i],
                batch.land_near_miss[i],
            );
            batch.collision[i] = if ev.is_collision() { u64::MAX } else { 0 };
        }
        batch.compute(&cfg, &slots);
        for (i, slot) in slots.iter().enumerate() {
            let ev = slot.event;
            let needs_heading = match preset {
                RewardPreset::Paper => ev != StepEvent::None && ev != StepEvent::GoalReached,
                RewardPreset::Shaped => heading_weight != 0.0,
            };
            let goal_d = norm(batch.gdx[i], batch.gdy[i]);
            let inputs = RewardInputs {
                goal_distance_before_m: batch.before[i],
                goal_distance_m: goal_d,
                heading_error_rad: if needs_heading {
                    fast_atan2(batch.starboard[i], batch.ahead[i])
                } else {
                    0.0
                },
                rudder_fraction: batch.rudder_fraction[i],
                near_miss_sum: batch.near_miss[i],
                colregs_sum: batch.colregs[i],
                command_change: batch.command_change[i],
                land_near_miss: batch.land_near_miss[i],
                event: ev,
            };
            assert_eq!(
                batch.goal_d[i].to_bits(),
                goal_d.to_bits(),
                "{preset:?} {i}"
            );
            assert_eq!(
                batch.reward[i].to_bits(),
                step_reward(&cfg, &inputs).to_bits(),
                "{preset:?} heading {heading_weight} slot {i} {ev:?}"
            );
        }
    }
}

#[test]
fn auto_reset_restarts_finished_episodes() {
    let s = scenario(
        vec![vessel(
            "A",
            Controller::KeepCourse,
            0.0,
            0.0,
            90.0,
            0.0,
            3000.0,
        )],
        vec![],
    );
    let mut env = BatchEnv::new(EnvConfig::default(), 2, 1, s.clone()).unwrap();
    let mut src = FixedScenario(s);
    let mut out = env.new_output();
    let mut finished = 0;
    for _ in 0..400 {
        env.step(&[0, 0], &mut out, Some(&mut src)).unwrap();
        finished += out.finished.len();
    }
    assert_eq!(
        finished, 4,
        "two episodes of 167 steps each in each of 2 envs"
    );
    assert!(!env.episode_over(0));
}
