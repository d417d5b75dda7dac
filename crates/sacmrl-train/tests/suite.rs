//! The evaluation suite on the simulator: the canonical encounters are the situations they
//! are built to be, `vo` keeps the rules there while keep-course collides, goal-seeking
//! steers straight in empty sea, and a quick suite writes parseable suite.json / suite.md.

use std::collections::BTreeSet;

use sacmrl_rollout::ActionSelection;
use sacmrl_sim::canonical::canonical_encounters;
use sacmrl_sim::risk::EncounterClass;
use sacmrl_sim::{Controller, EnvConfig, Outcome};
use sacmrl_train::EvalController;
use sacmrl_train::suite::{
    ComplianceRules, Family, FamilyPlan, FamilyRun, SuiteEntry, plan, run_family, run_suite,
    write_suite,
};

fn entry(c: Controller) -> SuiteEntry {
    SuiteEntry {
        label: c.name().into(),
        controller: EvalController::Scripted(c),
        env: EnvConfig::default(),
        checkpoint: None,
    }
}

fn full(family: Family) -> FamilyPlan {
    plan(false)
        .unwrap()
        .into_iter()
        .find(|p| p.family == family)
        .unwrap()
}

fn run(family: Family, c: Controller) -> FamilyRun {
    run_family(&full(family), &entry(c), &ComplianceRules::default(), 0).unwrap()
}

/// On straight courses (keep-course), the class the suite's analysis gives each detected
/// target at detection is the one its design intends; every target of a one-ship encounter
/// and the first of every encounter is detected; together they cover all five classes of
/// Rules 13–15.
#[test]
fn canonical_encounters_are_the_situations_they_are_built_to_be() {
    let design = canonical_encounters(&sacmrl_sim::canonical::CANONICAL_TCPAS_S);
    let r = run(Family::Canonical, Controller::KeepCourse);
    assert_eq!(r.maps.len(), design.len());
    let mut covered = BTreeSet::new();
    for (m, d) in r.maps.iter().zip(&design) {
        assert_eq!(m.scenario, d.name);
        for (i, t) in d.targets.iter().enumerate() {
            let name = format!("T{}", i + 1);
            let e = m.encounters.iter().find(|e| e.target == name);
            if i == 0 || d.targets.len() == 1 {
                assert!(e.is_some(), "{}: {name} never within sensor range", d.name);
            }
            if let Some(e) = e {
                assert_eq!(e.class, t.kind.intended_class(), "{} {name}: {e:?}", d.name);
                assert_eq!(e.class_s, Some(e.detected_s), "{} {name}", d.name);
                assert_eq!(e.intended_class, Some(t.kind.intended_class()));
                covered.insert(format!("{:?}", e.class));
            }
        }
    }
    let all: BTreeSet<String> = [
        EncounterClass::HeadOn,
        EncounterClass::CrossingGiveWay,
        EncounterClass::CrossingStandOn,
        EncounterClass::Overtaking,
        EncounterClass::BeingOvertaken,
    ]
    .iter()
    .map(|c| format!("{c:?}"))
    .collect();
    assert_eq!(covered, all);
}

/// keep-course collides with the first target of every collision-course encounter and earns
/// no compliance; `vo` avoids every collision and keeps the rules in most encounters (it
/// measured 0 collisions, every goal reached and 80.6 % compliance over 72 judged encounters: it turns
/// to port in the fine 45° crossing and, with several targets, manoeuvres for one target in
/// a way that breaks its stand-on duty to another).
#[test]
fn vo_keeps_the_rules_on_the_canonical_set_and_keep_course_collides() {
    let design = canonical_encounters(&sacmrl_sim::canonical::CANONICAL_TCPAS_S);
    let keep = run(Family::Canonical, Controller::KeepCourse);
    for (m, d) in keep.maps.iter().zip(&design) {
        let own = &m.vessels[0];
        if d.all_on_collision_course() {
            assert_eq!(own.outcome, Outcome::VesselCollision, "{}", d.name);
            assert_eq!(own.collided_with.as_deref(), Some("T1"), "{}", d.name);
        } else {
            assert_eq!(own.outcome, Outcome::Goal, "{}", d.name);
        }
    }
    assert_eq!(
        keep.metrics.colregs_compliance,
        Some(0.0),
        "{:?}",
        keep.metrics
    );
    assert!(keep.metrics.colregs_encounters >= design.len());

    let vo = run(Family::Canonical, Controller::Vo);
    let m = &vo.metrics;
    assert_eq!(
        (m.vessel_collisions, m.obstacle_collisions),
        (0, 0),
        "{m:?}"
    );
    assert!(m.success_rate >= 0.95, "{m:?}");
    let compliance = m.colregs_compliance.unwrap();
    assert!(compliance >= 0.75, "vo compliance {compliance}: {m:?}");
    // The one-ship give-way encounters head-on and from starboard at 90° are textbook for vo:
    // a starboard alteration after detection every time.
    for map in &vo.maps {
        if map.scenario.starts_with("head-on/") || map.scenario.starts_with("crossing-give-way-90/")
        {
            let e = &map.encounters[0];
            assert_eq!(e.compliant(), Some(true), "{}: {e:?}", map.scenario);
            let start_s = e.manoeuvre.unwrap().start_s;
            assert!(start_s > e.detected_s, "{}: {e:?}", map.scenario);
        }
    }
}

/// Alone at sea, goal-seeking sails at most 5 % more than the straight distance to the goal
/// circle, also where it starts 30° off the goal bearing; keep-course reaches only the goals
/// it already points at (one map in three).
#[test]
fn goal_seeking_steers_straight_in_empty_sea() {
    let g = run(Family::EmptySea, Controller::GoalSeeking);
    assert_eq!(g.metrics.success_rate, 1.0, "{:?}", g.metrics);
    let max = g.metrics.max_path_length_ratio.unwrap();
    assert!(max <= 1.05, "{:?}", g.metrics);
    assert!(g.metrics.path_length_ratio.unwrap() >= 1.0);
    assert_eq!(g.metrics.encounters, 0);
    let k = run(Family::EmptySea, Controller::KeepCourse);
    assert!(
        (k.metrics.success_rate - 1.0 / 3.0).abs() < 1e-9,
        "{:?}",
        k.metrics
    );
}

/// A quick suite of two controllers: suite.json holds every family for both columns with
/// the config, suite.md a row per metric per family, and each column and family its
/// maps.json and a path diagram. Scripted controllers on the fixed Water Area B give the
/// same run for every seed.
#[test]
fn a_quick_suite_writes_parseable_json_and_markdown() {
    let plans = plan(true).unwrap();
    let entries = [entry(Controller::Vo), entry(Controller::GoalSeeking)];
    let mut heard = 0;
    let (report, runs) = run_suite(
        &plans,
        &entries,
        &ComplianceRules::default(),
        true,
        ActionSelection::Sample,
        1,
        &mut |_, _| heard += 1,
    )
    .unwrap();
    assert_eq!(heard, 12);
    let dir = tempfile::tempdir().unwrap();
    write_suite(dir.path(), &report, &runs, 1).unwrap();

    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("suite.json")).unwrap()).unwrap();
    assert_eq!(json["quick"], true);
    assert_eq!(json["action_selection"], "sample");
    assert_eq!(json["families"].as_array().unwrap().len(), 6);
    assert_eq!(json["families"][0]["seed"], 7);
    assert_eq!(json["families"][0]["maps"], 10);
    assert_eq!(json["rules"]["safe_distance_m"], 926.0);
    for family in Family::ALL {
        for c in ["vo", "goal-seeking"] {
            let m = &json["results"][family.name()][c];
            assert!(m["success_rate"].as_f64().is_some(), "{family:?} {c}: {m}");
            assert!(m["maps"].as_u64().unwrap() > 0, "{family:?} {c}: {m}");
            for key in [
                "vessel_collisions",
                "obstacle_collisions",
                "min_separation_m",
                "safe_passing_rate",
                "colregs_compliance",
                "path_length_ratio",
                "mean_time_to_goal_s",
            ] {
                assert!(m.get(key).is_some(), "{family:?} {c} lacks {key}");
            }
            let sub = dir.path().join(c).join(family.name());
            let maps: serde_json::Value =
                serde_json::from_slice(&std::fs::read(sub.join("maps.json")).unwrap()).unwrap();
            assert_eq!(
                maps.as_array().unwrap().len() as u64,
                m["maps"].as_u64().unwrap()
            );
            assert!(sub.join("map-000.png").exists() && sub.join("map-000.svg").exists());
        }
    }
    // vo beats goal-seeking where there is traffic.
    let success = |f: &str, c: &str| json["results"][f][c]["success_rate"].as_f64().unwrap();
    assert!(success("canonical", "vo") > success("canonical", "goal-seeking"));
    assert_eq!(success("crossing", "goal-seeking"), 0.0);

    let md = std::fs::read_to_string(dir.path().join("suite.md")).unwrap();
    assert!(
        md.contains("| family | metric | vo | goal-seeking |"),
        "{md}"
    );
    let rows = md.lines().filter(|l| l.starts_with("| ")).count();
    assert_eq!(rows, 1 + 6 * 10, "{md}");
    for family in Family::ALL {
        assert!(md.contains(&format!("**{}**", family.name())), "{md}");
    }

    let wab = runs
        .iter()
        .find(|r| r.family == Family::WaterAreaB && r.label == "goal-seeking")
        .unwrap();
    for m in &wab.maps[1..] {
        assert_eq!(m.vessels, wab.maps[0].vessels);
        assert_eq!(m.encounters, wab.maps[0].encounters);
    }
}

/// A shipped policy (see `policies/README.md`), loaded with its training env, in empty sea:
/// every map reached, mean path-length ratio ≤ 1.05 (a policy that steers for its goal rather
/// than turning by habit).
fn shipped_policy_steers_straight_in_empty_sea(name: &str, selection: ActionSelection) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(std::path::Path::parent)
        .expect("crates/<name> lives two levels down")
        .join("policies")
        .join(name);
    let policy = sacmrl_train::CheckpointPolicy::load(&dir).unwrap();
    let e = SuiteEntry {
        label: name.into(),
        controller: policy.controller(selection),
        env: policy.env(),
        checkpoint: Some(dir.display().to_string()),
    };
    let r = run_family(&full(Family::EmptySea), &e, &ComplianceRules::default(), 0).unwrap();
    assert_eq!(r.metrics.success_rate, 1.0, "{name}: {:?}", r.metrics);
    let mean = r.metrics.path_length_ratio.unwrap();
    assert!(mean <= 1.05, "{name}: {:?}", r.metrics);
}

/// The meta-trained `policies/sacmrl`, sampling as in training (seeded): ratio 1.023. The
/// single-task `policies/default` does not pass (1.10: it makes its trained starboard turn with
/// no target in sight); acting greedily `policies/sacmrl` gives 1.045 and leaves the area on 2
/// of the 24 maps (`docs/results/policy-quality.md`).
#[test]
fn the_shipped_sacmrl_policy_steers_straight_for_its_goal_in_empty_sea() {
    shipped_policy_steers_straight_in_empty_sea("sacmrl", ActionSelection::Sample);
}

/// `policies/sacmrl-ts-land` passes both as trained (sampled, ratio 1.020) and greedy, the
/// deployment mode (1.025, every map reached).
#[test]
fn the_shipped_sacmrl_ts_land_policy_steers_straight_sampled_and_greedy() {
    shipped_policy_steers_straight_in_empty_sea("sacmrl-ts-land", ActionSelection::Sample);
    shipped_policy_steers_straight_in_empty_sea("sacmrl-ts-land", ActionSelection::Greedy);
}
