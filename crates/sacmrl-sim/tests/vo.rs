//! Whole episodes with the `vo` controller: one-target encounters against a target that keeps
//! its course, two `vo` vessels meeting head-on, and the high-risk narrows with every vessel
//! `vo` against every vessel `goal-seeking`.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sacmrl_sim::episode::{EpisodeRecord, amidships, run_episode};
use sacmrl_sim::generators::{HighRisk, ScenarioGenerator};
use sacmrl_sim::scenario::{VesselSpec, WaterArea};
use sacmrl_sim::{Controller, EnvConfig, Outcome, Scenario};

fn vessel(
    name: &str,
    controller: Controller,
    (x, y): (f64, f64),
    heading_deg: f64,
    speed_mps: f64,
    goal: (f64, f64),
) -> VesselSpec {
    VesselSpec {
        name: name.into(),
        vessel_type: "coastal".into(),
        controller,
        x_m: x,
        y_m: y,
        heading_deg,
        speed_mps: Some(speed_mps),
        goal_x_m: goal.0,
        goal_y_m: goal.1,
        goal_name: None,
        goal_radius_m: 150.0,
    }
}

fn scenario(vessels: Vec<VesselSpec>) -> Scenario {
    Scenario {
        name: "vo-encounter".into(),
        description: String::new(),
        max_duration_s: Some(3000.0),
        area: WaterArea {
            x_min_m: -8000.0,
            x_max_m: 8000.0,
            y_min_m: -8000.0,
            y_max_m: 8000.0,
        },
        obstacles: vec![],
        vessels,
    }
}

/// Runs `s` with its `policy` vessels driven by `vo` (they count as the agents).
fn run_vo(s: Scenario) -> EpisodeRecord {
    run_episode(
        &EnvConfig::default(),
        Arc::new(s),
        Some(Controller::Vo),
        &mut amidships,
    )
    .unwrap()
}

/// The first heading change of vessel `v` larger than 2°: (time, signed change in degrees,
/// positive = starboard) and the distance to vessel `other` at that moment.
fn first_manoeuvre(r: &EpisodeRecord, v: usize, other: usize) -> (f64, f64, f64) {
    let h0 = r.frames[0].vessels[v].heading_deg;
    for f in &r.frames {
        let d = (f.vessels[v].heading_deg - h0 + 540.0) % 360.0 - 180.0;
        if d.abs() > 2.0 {
            let (a, b) = (&f.vessels[v], &f.vessels[other]);
            return (f.t_s, d, (a.x_m - b.x_m).hypot(a.y_m - b.y_m));
        }
    }
    panic!("vessel {v} never manoeuvred");
}

/// The own ship `O` (bound north from (0, −4000) to (0, 4000) at 6 m/s) meets target `T`
/// keeping course; the two are 8 km or more apart at the start, beyond the 4 km sensor range.
/// `O` reaches its goal, passes at least `min_sep_m`, and its first manoeuvre is to
/// starboard, made once `T` is within sensor range.
fn one_target(t: VesselSpec, min_sep_m: f64) {
    let own = vessel(
        "O",
        Controller::Policy,
        (0.0, -4000.0),
        0.0,
        6.0,
        (0.0, 4000.0),
    );
    let r = run_vo(scenario(vec![own, t]));
    let o = &r.summary.vessels[0];
    assert_eq!(o.outcome, Outcome::Goal, "{:?}", r.summary);
    assert!(
        o.min_separation_m >= min_sep_m,
        "passed at {:.0} m",
        o.min_separation_m
    );
    let (t_s, turn_deg, range_m) = first_manoeuvre(&r, 0, 1);
    assert!(turn_deg > 0.0, "first manoeuvre {turn_deg:.1}° at {t_s} s");
    assert!(
        range_m <= 4000.0,
        "manoeuvred at {range_m:.0} m, before detection"
    );
}

/// Head-on: T from (0, 4000) southbound; they would meet at the origin after 667 s.
#[test]
fn vo_head_on_turns_to_starboard_and_passes_clear() {
    one_target(
        vessel(
            "T",
            Controller::KeepCourse,
            (0.0, 4000.0),
            180.0,
            6.0,
            (0.0, -7000.0),
        ),
        800.0,
    );
}

/// Crossing from starboard, own ship gives way: T from (4000, 0) westbound reaches the origin
/// with O after 667 s (DCPA 0).
#[test]
fn vo_gives_way_to_a_crossing_target_to_starboard() {
    one_target(
        vessel(
            "T",
            Controller::KeepCourse,
            (4000.0, 0.0),
            270.0,
            6.0,
            (-7000.0, 0.0),
        ),
        800.0,
    );
}

/// Overtaking: T 1.5 km dead ahead on the same course at 3 m/s; O (6.17 m/s here) comes up
/// from astern and keeps clear.
#[test]
fn vo_overtakes_a_slower_target_clear_to_starboard() {
    let own = vessel(
        "O",
        Controller::Policy,
        (0.0, -4000.0),
        0.0,
        6.17,
        (0.0, 6000.0),
    );
    let t = vessel(
        "T",
        Controller::KeepCourse,
        (0.0, -2500.0),
        0.0,
        3.0,
        (0.0, 7900.0),
    );
    let r = run_vo(scenario(vec![own, t]));
    let o = &r.summary.vessels[0];
    assert_eq!(o.outcome, Outcome::Goal, "{:?}", r.summary);
    assert!(o.min_separation_m >= 800.0, "{:.0}", o.min_separation_m);
    let (_, turn_deg, _) = first_manoeuvre(&r, 0, 1);
    assert!(turn_deg > 0.0, "{turn_deg}");
}

/// Crossing from port, own ship stands on, and the give-way target keeps its course (it does
/// not give way). O holds its course until action is required, then avoids the collision, to
/// starboard (Rule 17).
#[test]
fn vo_stands_on_then_acts_when_the_give_way_vessel_does_not() {
    let own = vessel(
        "O",
        Controller::Policy,
        (0.0, -4000.0),
        0.0,
        6.0,
        (0.0, 4000.0),
    );
    let t = vessel(
        "T",
        Controller::KeepCourse,
        (-4000.0, 0.0),
        90.0,
        6.0,
        (7000.0, 0.0),
    );
    let r = run_vo(scenario(vec![own, t]));
    let o = &r.summary.vessels[0];
    assert_eq!(o.outcome, Outcome::Goal, "{:?}", r.summary);
    assert!(o.min_separation_m >= 200.0, "{:.0}", o.min_separation_m);
    let (t_s, turn_deg, _) = first_manoeuvre(&r, 0, 1);
    // Detected at 4 km (t = 195 s, TCPA 472 s): course held while the TCPA exceeds 180 s.
    assert!(t_s >= 667.0 - 180.0 - 10.0, "acted at {t_s} s");
    assert!(turn_deg > 0.0, "{turn_deg}");
}

/// Two `vo` vessels head-on: both alter to starboard, nobody collides, both arrive.
#[test]
fn two_vo_vessels_head_on_both_turn_to_starboard() {
    let a = vessel(
        "A",
        Controller::Policy,
        (0.0, -4000.0),
        0.0,
        6.0,
        (0.0, 4000.0),
    );
    let b = vessel(
        "B",
        Controller::Policy,
        (0.0, 4000.0),
        180.0,
        6.0,
        (0.0, -4000.0),
    );
    let r = run_vo(scenario(vec![a, b]));
    for v in &r.summary.vessels {
        assert_eq!(v.outcome, Outcome::Goal, "{:?}", r.summary);
        assert!(v.min_separation_m >= 800.0, "{:.0}", v.min_separation_m);
    }
    for (v, other) in [(0, 1), (1, 0)] {
        let (_, turn_deg, _) = first_manoeuvre(&r, v, other);
        assert!(turn_deg > 0.0, "vessel {v}: {turn_deg}");
    }
}

/// The same encounter twice gives the same trajectory, bit for bit.
#[test]
fn vo_episodes_are_deterministic() {
    let make = || {
        scenario(vec![
            vessel(
                "A",
                Controller::Policy,
                (0.0, -4000.0),
                0.0,
                6.0,
                (0.0, 4000.0),
            ),
            vessel(
                "B",
                Controller::Vo,
                (3000.0, 500.0),
                250.0,
                5.5,
                (-5000.0, -2000.0),
            ),
            vessel(
                "C",
                Controller::KeepCourse,
                (-2500.0, 2500.0),
                135.0,
                6.5,
                (5000.0, -5000.0),
            ),
        ])
    };
    let (a, b) = (run_vo(make()), run_vo(make()));
    assert_eq!(a.frames.len(), b.frames.len());
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        for (va, vb) in fa.vessels.iter().zip(&fb.vessels) {
            assert_eq!(va.x_m.to_bits(), vb.x_m.to_bits());
            assert_eq!(va.y_m.to_bits(), vb.y_m.to_bits());
            assert_eq!(va.heading_deg.to_bits(), vb.heading_deg.to_bits());
        }
    }
    assert_eq!(a.summary, b.summary);
}

/// The high-risk narrows (three vessels through a narrow passage, all three steered by one
/// controller) on 20 consecutive scenario seeds (500–519, z drawn uniformly from a seeded
/// stream; chosen before the first run): `vo` has fewer collisions in total (vessel, obstacle
/// and area) than `goal-seeking`. Measured: vo 3, goal-seeking 8 (16 of 20 maps succeed with
/// either); on the 100 maps of `sacmrl eval --generator high-risk --seed 7` the counts are
/// about 20 and 100.
#[test]
fn vo_has_fewer_collisions_than_goal_seeking_in_the_narrows() {
    let env = EnvConfig::default();
    let g = HighRisk::new();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let maps: Vec<Arc<Scenario>> = (0..20u64)
        .map(|seed| {
            let z: Vec<f64> = (0..g.dims().len()).map(|_| rng.random()).collect();
            Arc::new(g.generate(&z, 500 + seed, &env).unwrap())
        })
        .collect();
    let collisions = |c: Controller| -> (usize, usize) {
        let (mut hits, mut successes) = (0, 0);
        for m in &maps {
            let r = run_episode(&env, m.clone(), Some(c), &mut amidships).unwrap();
            hits += r
                .summary
                .vessels
                .iter()
                .filter(|v| v.outcome.is_collision())
                .count();
            successes += usize::from(r.summary.success());
        }
        (hits, successes)
    };
    let (vo, vo_success) = collisions(Controller::Vo);
    let (gs, gs_success) = collisions(Controller::GoalSeeking);
    eprintln!(
        "high-risk, 20 maps: vo {vo} collisions, {vo_success} successes; goal-seeking {gs} \
         collisions, {gs_success} successes"
    );
    assert!(vo < gs, "vo {vo} vs goal-seeking {gs}");
}
