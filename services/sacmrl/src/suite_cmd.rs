//! `sacmrl eval suite`: every evaluation family for one or more controllers side by side
//! (the library part is `sacmrl_train::suite`; definitions in docs/evaluation.md).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Args};
use sacmrl_sim::Controller;
use sacmrl_train::EvalController;
use sacmrl_train::suite::{
    ComplianceRules, Family, FamilyRun, SuiteEntry, plan, run_suite, slug, write_suite,
};

use crate::files;
use crate::train_cmd::{load_policy, selection};

#[derive(Debug, Args)]
#[command(group(
    ArgGroup::new("columns")
        .args(["checkpoint", "controller"])
        .required(true)
        .multiple(true)
))]
pub struct SuiteArgs {
    /// A trained policy (run directory, checkpoint directory or .sacmrlw file); repeat to
    /// compare several. Columns: checkpoints first, then controllers, in the order given.
    #[arg(long)]
    pub checkpoint: Vec<PathBuf>,
    /// A scripted controller: goal-seeking, vo or keep-course; repeat to compare several.
    #[arg(long)]
    pub controller: Vec<String>,
    /// Fields that override every column's env (a checkpoint's own env, else the defaults).
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    /// Policies take the most likely action instead of sampling (seeded per map).
    #[arg(long)]
    pub greedy: bool,
    /// Fewer maps per family (10 generator maps, 5 runs of Water Area B, the canonical
    /// encounters at TCPA 10 min, the 2 km empty-sea maps): a check in seconds.
    #[arg(long)]
    pub quick: bool,
    /// Only these families (comma-separated): high-risk, water-area-a, water-area-b, crossing,
    /// canonical, empty-sea.
    #[arg(long, value_delimiter = ',')]
    pub families: Vec<String>,
    /// Write suite.json, suite.md, per column and family maps.json and path diagrams here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Path diagrams per family and column (with --out).
    #[arg(long, default_value_t = 2)]
    pub diagrams: usize,
    /// Print suite.json instead of the markdown table.
    #[arg(long)]
    pub json: bool,
}

/// A column label for a checkpoint: `policy vN (name)`, the name being the run directory's
/// (for `run/checkpoint` or `run/checkpoint/policy.sacmrlw`, `run`).
fn checkpoint_label(path: &std::path::Path, controller: &EvalController) -> String {
    let name = path
        .ancestors()
        .filter_map(|p| p.file_name().and_then(|n| n.to_str()))
        .find(|n| *n != "checkpoint" && !n.ends_with(".sacmrlw"))
        .unwrap_or("policy");
    format!("{} ({name})", controller.name())
}

pub fn run(args: SuiteArgs) -> Result<()> {
    let selection = selection(args.greedy);
    let mut entries = Vec::new();
    for ck in &args.checkpoint {
        let (controller, env) = load_policy(ck, args.env_config.as_deref(), selection)?;
        entries.push(SuiteEntry {
            label: checkpoint_label(ck, &controller),
            controller,
            env,
            checkpoint: Some(ck.display().to_string()),
        });
    }
    for name in &args.controller {
        let c = Controller::parse(name)?;
        if c == Controller::Policy {
            bail!("`--controller policy` needs --checkpoint PATH instead");
        }
        entries.push(SuiteEntry {
            label: c.name().to_string(),
            controller: EvalController::Scripted(c),
            env: files::load_env_config(args.env_config.as_deref())?,
            checkpoint: None,
        });
    }
    // The same label twice (the same controller, or two runs with the same name): number them.
    let mut seen = std::collections::BTreeMap::<String, usize>::new();
    for e in &mut entries {
        let n = seen.entry(e.label.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            e.label = format!("{} #{n}", e.label);
        }
    }
    let mut plans = plan(args.quick)?;
    if !args.families.is_empty() {
        let wanted = args
            .families
            .iter()
            .map(|f| Family::parse(f))
            .collect::<Result<Vec<_>, _>>()?;
        plans.retain(|p| wanted.contains(&p.family));
    }
    let rules = ComplianceRules::default();
    let keep = if args.out.is_some() { args.diagrams } else { 0 };
    let started = std::time::Instant::now();
    let mut progress = |run: &FamilyRun, seconds: f64| {
        let m = &run.metrics;
        eprintln!(
            "{:<13} {:<28} {:>3} maps  success {:>5.1}%  collisions {}/{}  compliance {}  {:.1} s",
            run.family.name(),
            run.label,
            m.maps,
            100.0 * m.success_rate,
            m.vessel_collisions,
            m.obstacle_collisions,
            m.colregs_compliance
                .map_or("–".to_string(), |c| format!("{:.1}%", 100.0 * c)),
            seconds
        );
    };
    let (report, runs) = run_suite(
        &plans,
        &entries,
        &rules,
        args.quick,
        selection,
        keep,
        &mut progress,
    )?;
    if let Some(out) = &args.out {
        write_suite(out, &report, &runs, args.diagrams)
            .with_context(|| format!("writing the suite to `{}`", out.display()))?;
        eprintln!(
            "wrote {0}/suite.json, {0}/suite.md and {0}/{{{1}}}/<family>/ in {2:.0} s",
            out.display(),
            entries
                .iter()
                .map(|e| slug(&e.label))
                .collect::<Vec<_>>()
                .join(","),
            started.elapsed().as_secs_f64()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.to_markdown());
    }
    Ok(())
}
