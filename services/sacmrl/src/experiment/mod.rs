//! `sacmrl experiment paper`: the paper's experiments (§4.2) from one command.
//!
//! For every arm (SACMRL, SACMRL/TS and the baselines, each a preset of `configs/presets/`) and
//! seed, one pipeline of stages, each a child `sacmrl` process whose output goes to a log file
//! beside its results:
//! 1. `train`: meta-training in the training generator (Water Area A, as the paper);
//! 2. `eval-high-risk` (sampled and greedy), `eval-a`: 100 maps each (Fig. 6, Fig. 8a);
//! 3. `eval-b-before`: the trained policy on 100 perturbed Water Area B maps;
//! 4. `finetune`: meta-testing, 4000 episodes in Water Area B with the arm's own method;
//! 5. `eval-b`: after fine-tuning, on the same maps (Fig. 8b).
//!
//! Then `report.md` with Tables 2 and 3, the figures (PNG and SVG) and `summary.json`
//! ([`report`]). A stage is done when its marker file exists; an interrupted training resumes
//! from its last checkpoint; so running the same command again continues where it stopped.
//! Pipelines run `--jobs` at a time, each training then with `cores / jobs` libtorch threads.

mod report;

use std::collections::VecDeque;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::files;

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// The paper's comparisons: every arm × seed meta-trained in Water Area A, evaluated on
    /// the high-risk maps and in A, fine-tuned in Water Area B and evaluated there; a report
    /// with Tables 2 and 3 and Figs. 4–8 (docs/experiments.md).
    Paper(PaperArgs),
}

#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Output directory; running the command again on it resumes the experiment.
    #[arg(long)]
    pub out: PathBuf,
    /// Seeds per arm (training seeds 1..=N).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// `paper`: the presets' budgets (20,000 training episodes, 4000 fine-tuning episodes,
    /// 100 maps per evaluation); `short`: a tenth of those episodes, 100 maps; `small`: a few
    /// updates and maps, to check the pipeline.
    #[arg(long, value_enum, default_value_t = Budget::Paper)]
    pub budget: Budget,
    /// Arms to run, by preset name (default: all of them).
    #[arg(long, value_delimiter = ',', default_values_t = ARMS.iter().map(|a| a.preset.to_string()))]
    pub arms: Vec<String>,
    /// Pipelines run at the same time (default: one per two cores, at least one).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// libtorch threads of each training (default: cores / jobs); 1 where something else
    /// runs beside the experiment (oversubscribed libtorch threads slow updates several times).
    #[arg(long)]
    pub torch_threads: Option<usize>,
    /// The directory of the arms' presets.
    #[arg(long, default_value = "configs/presets")]
    pub presets: PathBuf,
    /// The generator every arm is meta-trained on (the paper: Water Area A).
    #[arg(long, default_value = "water-area-a")]
    pub train_generator: String,
    /// Only write the report from what the output directory holds; run nothing.
    #[arg(long)]
    pub report_only: bool,
    /// The formats of the report's figures; `svg` for a report to check in (text, small,
    /// and what a carried directory's path diagrams are).
    #[arg(long, value_enum, default_value_t = FigureFormats::PngSvg)]
    pub figures: FigureFormats,
}

/// Which files each figure of the report is written as; the report links the first one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FigureFormats {
    /// A PNG to view and an SVG to scale.
    PngSvg,
    /// SVG only.
    Svg,
}

impl FigureFormats {
    /// The file extensions written, the one the report links first.
    pub fn extensions(self) -> &'static [&'static str] {
        match self {
            FigureFormats::PngSvg => &["png", "svg"],
            FigureFormats::Svg => &["svg"],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Budget {
    /// The paper's: 20,000 training and 4000 fine-tuning episodes, 100 maps.
    Paper,
    /// A tenth of the paper's episodes (and of its table windows), 100 maps: the comparison
    /// a 2-core machine runs in well under an hour with 3 seeds.
    Short,
    /// A few small updates and 4 maps: checks the pipeline (the test suite runs it).
    Small,
}

/// One arm of the comparison.
#[derive(Debug, Clone, Copy)]
pub struct Arm {
    /// Preset file stem (`configs/presets/<preset>.toml`) and directory name.
    pub preset: &'static str,
    /// The name in the paper's tables and figures.
    pub label: &'static str,
    /// The paper's Table 2 and Table 3 values (mean, std), where it reports the arm.
    pub paper_table2: Option<(f64, f64)>,
    pub paper_table3: Option<(f64, f64)>,
}

/// The arms in the paper's order of its tables (SACMRL last there; first here).
pub const ARMS: [Arm; 6] = [
    Arm {
        preset: "sacmrl",
        label: "SACMRL",
        paper_table2: Some((-240.75, 5.02)),
        paper_table3: Some((-243.06, 14.43)),
    },
    Arm {
        preset: "sacmrl-ts",
        label: "SACMRL/TS",
        paper_table2: None,
        paper_table3: None,
    },
    Arm {
        preset: "msccadrl",
        label: "MSCCADRL",
        paper_table2: Some((-257.99, 6.40)),
        paper_table3: Some((-465.44, 81.8)),
    },
    Arm {
        preset: "trpo",
        label: "TRPO",
        paper_table2: Some((-329.76, 22.26)),
        paper_table3: Some((-359.23, 5.91)),
    },
    Arm {
        preset: "mappo",
        label: "MAPPO",
        paper_table2: None,
        paper_table3: None,
    },
    Arm {
        preset: "ma2cl",
        label: "MA2CL",
        paper_table2: Some((-310.07, 11.88)),
        paper_table3: Some((-358.17, 15.89)),
    },
];

/// Seeds of the evaluation maps (the presets' `eval.seed`).
const EVAL_SEED: u64 = 1_000_000;

/// What a budget sets.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct BudgetSettings {
    /// `run.updates` of the training; `None`: the preset's.
    pub train_updates: Option<u64>,
    pub finetune_updates: u64,
    pub maps: usize,
    /// Episodes at the end of training (Table 2) and of fine-tuning (Table 3) the tables
    /// average over.
    pub table2_episodes: u64,
    pub table3_episodes: u64,
}

impl Budget {
    pub fn settings(self) -> BudgetSettings {
        match self {
            Budget::Paper => BudgetSettings {
                train_updates: None,
                finetune_updates: 125, // × 16 tasks × K = 2: 4000 episodes
                maps: 100,
                table2_episodes: 5000,
                table3_episodes: 2000,
            },
            Budget::Short => BudgetSettings {
                train_updates: Some(63),
                finetune_updates: 13,
                maps: 100,
                table2_episodes: 500,
                table3_episodes: 200,
            },
            Budget::Small => BudgetSettings {
                train_updates: Some(3),
                finetune_updates: 2,
                maps: 4,
                table2_episodes: 5000,
                table3_episodes: 2000,
            },
        }
    }
}

/// What `experiment.json` records of a run of the command (the latest).
#[derive(Debug, Serialize, Deserialize)]
struct ExperimentRecord {
    budget: Budget,
    settings: BudgetSettings,
    seeds: u64,
    arms: Vec<String>,
    train_generator: String,
    jobs: usize,
    torch_threads: usize,
    eval_seed: u64,
    version: String,
}

/// One stage of a pipeline, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Train,
    EvalHighRisk,
    EvalHighRiskGreedy,
    EvalA,
    EvalBBefore,
    Finetune,
    EvalB,
}

const STAGES: [Stage; 7] = [
    Stage::Train,
    Stage::EvalHighRisk,
    Stage::EvalHighRiskGreedy,
    Stage::EvalA,
    Stage::EvalBBefore,
    Stage::Finetune,
    Stage::EvalB,
];

impl Stage {
    /// The stage's directory under the pipeline's, and the name of its marker and log.
    pub fn dir(self) -> &'static str {
        match self {
            Stage::Train => "train",
            Stage::EvalHighRisk => "eval-high-risk",
            Stage::EvalHighRiskGreedy => "eval-high-risk-greedy",
            Stage::EvalA => "eval-a",
            Stage::EvalBBefore => "eval-b-before",
            Stage::Finetune => "finetune",
            Stage::EvalB => "eval-b",
        }
    }
}

/// The directory of one arm's seed.
pub fn pipeline_dir(out: &Path, arm: &str, seed: u64) -> PathBuf {
    out.join("arms").join(arm).join(format!("seed-{seed}"))
}

/// The marker that a stage finished.
fn marker(dir: &Path, stage: Stage) -> PathBuf {
    dir.join(format!("{}.done", stage.dir()))
}

pub fn run(cmd: ExperimentCommand) -> Result<()> {
    match cmd {
        ExperimentCommand::Paper(args) => run_paper(args),
    }
}

fn run_paper(args: PaperArgs) -> Result<()> {
    if args.seeds == 0 {
        bail!("--seeds must be ≥ 1");
    }
    let arms: Vec<Arm> = args
        .arms
        .iter()
        .map(|name| {
            ARMS.iter()
                .find(|a| a.preset == name)
                .copied()
                .with_context(|| {
                    let known: Vec<&str> = ARMS.iter().map(|a| a.preset).collect();
                    format!("unknown arm `{name}` (known: {})", known.join(", "))
                })
        })
        .collect::<Result<_>>()?;
    let settings = args.budget.settings();
    files::create_dir(&args.out)?;
    // Absolute: the generated configs name each other (`base`) and are read from their own
    // directories.
    let out =
        fs::canonicalize(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let report = report::ReportSpec {
        out: &out,
        shown_as: &args.out,
        seeds: args.seeds,
        settings: &settings,
        train_generator: &args.train_generator,
        figures: args.figures,
    };
    let failures = if args.report_only {
        Vec::new()
    } else {
        let presets = fs::canonicalize(&args.presets)
            .with_context(|| format!("--presets {}", args.presets.display()))?;
        for arm in &arms {
            let preset = presets.join(format!("{}.toml", arm.preset));
            // Loaded once here, so that a broken preset fails before any training starts.
            sacmrl_config::TrainConfig::load(&preset)
                .with_context(|| format!("arm `{}`: {}", arm.preset, preset.display()))?;
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let jobs = args.jobs.unwrap_or((cores / 2).max(1)).max(1);
        let torch_threads = args.torch_threads.unwrap_or(cores / jobs).max(1);
        let record = ExperimentRecord {
            budget: args.budget,
            settings,
            seeds: args.seeds,
            arms: arms.iter().map(|a| a.preset.to_string()).collect(),
            train_generator: args.train_generator.clone(),
            jobs,
            torch_threads,
            eval_seed: EVAL_SEED,
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        files::write_atomic(
            &out.join("experiment.json"),
            serde_json::to_string_pretty(&record)?.as_bytes(),
        )?;
        let plan = Plan {
            out: out.clone(),
            presets,
            settings,
            train_generator: args.train_generator.clone(),
            torch_threads,
            exe: std::env::current_exe().context("the path of this sacmrl binary")?,
        };
        // Seed-major: every arm's first seed before any arm's second, so that an experiment
        // stopped early has the same seeds of every arm.
        let queue: Mutex<VecDeque<(Arm, u64)>> = Mutex::new(
            (1..=args.seeds)
                .flat_map(|s| arms.iter().map(move |&arm| (arm, s)))
                .collect(),
        );
        let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
        eprintln!(
            "experiment paper: {} arms × {} seeds, budget {:?}, {jobs} at a time, {torch_threads} libtorch threads each, in {}",
            arms.len(),
            args.seeds,
            args.budget,
            out.display()
        );
        std::thread::scope(|scope| {
            for _ in 0..jobs {
                scope.spawn(|| {
                    loop {
                        let next = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
                        let Some((arm, seed)) = next else { break };
                        if let Err(e) = plan.run_pipeline(arm, seed) {
                            let line = format!("{} seed {seed}: {e:#}", arm.preset);
                            eprintln!("FAILED {line}");
                            failures
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .push(line);
                        }
                    }
                });
            }
        });
        failures.into_inner().unwrap_or_else(|p| p.into_inner())
    };
    report::write_report(&report, &arms)?;
    if !failures.is_empty() {
        bail!(
            "{} pipeline(s) failed (the report shows what finished; run the command again to retry):\n{}",
            failures.len(),
            failures.join("\n")
        );
    }
    eprintln!("report: {}", out.join("report.md").display());
    Ok(())
}

/// What every pipeline shares.
struct Plan {
    out: PathBuf,
    presets: PathBuf,
    settings: BudgetSettings,
    train_generator: String,
    torch_threads: usize,
    exe: PathBuf,
}

/// A TOML string literal.
fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

impl Plan {
    /// The training config of an arm: its preset, meta-trained on the training generator,
    /// with the budget's updates and this run's thread count.
    fn train_config(&self, arm: Arm) -> String {
        let preset = self.presets.join(format!("{}.toml", arm.preset));
        let mut text = format!(
            "# Written by `sacmrl experiment paper`: the arm's preset, trained on the experiment's\n\
             # generator.\nbase = {}\nname = {}\n\n[task]\ngenerator = {}\n\n[learner]\ntorch_threads = {}\n",
            toml_str(&preset.display().to_string()),
            toml_str(arm.preset),
            toml_str(&self.train_generator),
            self.torch_threads,
        );
        if self.settings.maps < 100 {
            // The small budget: a few small updates, so the whole pipeline runs in minutes.
            text.push_str(
                "meta_rollouts_per_update = 4\nepochs = 1\nminibatch_chunks = 8\n\n[worker]\nn_envs = 4\n",
            );
        }
        if let Some(updates) = self.settings.train_updates {
            text.push_str(&format!(
                "\n[run]\nupdates = {updates}\ncheckpoint_every_updates = {}\n",
                updates.div_ceil(5).clamp(1, 25)
            ));
        }
        text
    }

    /// The meta-testing config of an arm: its training config in Water Area B, for the
    /// budget's updates, with the learning rates and entropy bonus where a meta-trained
    /// policy ends (as `sacmrl-finetune-water-area-b.toml`), the arm's own method otherwise.
    fn finetune_config(&self, train_config: &Path) -> String {
        format!(
            "# Written by `sacmrl experiment paper`: meta-testing in Water Area B with the arm's\n\
             # own method (as presets/sacmrl-finetune-water-area-b.toml for SACMRL).\n\
             base = {}\n\n[run]\nupdates = {}\ncheckpoint_every_updates = {}\n\n[task]\ngenerator = \"water-area-b\"\n\n\
             [learner]\nlr_policy = 0.0003\nactor_lr = 0.0003\ncritic_lr = 0.0003\nclassifier_lr = 0.0003\n\
             lr_final_fraction = 1.0\ninner = {{ entropy_coef = 0.001, entropy_coef_final = 0.001 }}\n\n\
             [eval]\ngenerator = \"water-area-b\"\n",
            toml_str(&train_config.display().to_string()),
            self.settings.finetune_updates,
            self.settings.finetune_updates.min(25),
        )
    }

    fn run_pipeline(&self, arm: Arm, seed: u64) -> Result<()> {
        let dir = pipeline_dir(&self.out, arm.preset, seed);
        files::create_dir(&dir)?;
        let train_toml = dir.join("train.toml");
        let finetune_toml = dir.join("finetune.toml");
        files::write_atomic(&train_toml, self.train_config(arm).as_bytes())?;
        files::write_atomic(&finetune_toml, self.finetune_config(&train_toml).as_bytes())?;
        for stage in STAGES {
            if marker(&dir, stage).exists() {
                continue;
            }
            let started = Instant::now();
            let args = self.stage_args(stage, &dir, seed, &train_toml, &finetune_toml)?;
            let log_path = dir.join(format!("{}.log", stage.dir()));
            let mut log = fs::File::create(&log_path)
                .with_context(|| format!("creating {}", log_path.display()))?;
            // The command first, so a log says what ran (and whether a run was resumed).
            writeln!(log, "$ sacmrl {}", args.join(" "))
                .with_context(|| format!("writing {}", log_path.display()))?;
            let status = sacmrl_runtime::pass_log_format(Command::new(&self.exe).args(&args))
                .env("OMP_NUM_THREADS", self.torch_threads.to_string())
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .status()
                .with_context(|| format!("starting {}", self.exe.display()))?;
            if !status.success() {
                bail!(
                    "stage {} failed ({status}); its log: {}",
                    stage.dir(),
                    log_path.display()
                );
            }
            files::write_atomic(
                &marker(&dir, stage),
                format!("{:.1} s\n", started.elapsed().as_secs_f64()).as_bytes(),
            )?;
            eprintln!(
                "{} seed {seed}: {} done in {:.0} s",
                arm.preset,
                stage.dir(),
                started.elapsed().as_secs_f64()
            );
        }
        Ok(())
    }

    /// The `sacmrl` arguments of a stage.
    fn stage_args(
        &self,
        stage: Stage,
        dir: &Path,
        seed: u64,
        train_toml: &Path,
        finetune_toml: &Path,
    ) -> Result<Vec<String>> {
        let path = |p: PathBuf| p.display().to_string();
        let stage_dir = dir.join(stage.dir());
        let maps = self.settings.maps.to_string();
        let eval = |checkpoint: &str, generator: &str, greedy: bool| {
            let mut a = vec![
                "eval".to_string(),
                "--checkpoint".into(),
                path(dir.join(checkpoint)),
                "--generator".into(),
                generator.into(),
                "--maps".into(),
                maps.clone(),
                "--seed".into(),
                EVAL_SEED.to_string(),
                "--diagrams".into(),
                "1".into(),
                "--out".into(),
                path(stage_dir.clone()),
            ];
            if greedy {
                a.push("--greedy".into());
            }
            a
        };
        // A training or fine-tuning interrupted after a checkpoint resumes from it; one
        // interrupted before its first is started again.
        let resumable = |run_dir: &Path| -> Result<bool> {
            if !run_dir.exists() {
                return Ok(false);
            }
            if run_dir.join("checkpoint").exists() {
                return Ok(true);
            }
            fs::remove_dir_all(run_dir)
                .with_context(|| format!("clearing the unfinished {}", run_dir.display()))?;
            Ok(false)
        };
        Ok(match stage {
            Stage::Train | Stage::Finetune => {
                let (config, command) = if stage == Stage::Train {
                    (train_toml, "train")
                } else {
                    (finetune_toml, "finetune")
                };
                let mut a: Vec<String> = vec![command.into()];
                if resumable(&stage_dir)? {
                    // To this run's budget: a resumed run keeps its own config otherwise.
                    let updates = sacmrl_config::TrainConfig::load(config)
                        .with_context(|| format!("reading {}", config.display()))?
                        .run
                        .updates;
                    a.extend([
                        "--resume".into(),
                        path(stage_dir.clone()),
                        "--updates".into(),
                        updates.to_string(),
                    ]);
                } else {
                    a.extend(["--config".into(), path(config.to_path_buf())]);
                    a.extend(["--seed".into(), seed.to_string()]);
                    if stage == Stage::Finetune {
                        a.extend(["--checkpoint".into(), path(dir.join("train"))]);
                    }
                }
                a.extend([
                    "--out".into(),
                    path(stage_dir.clone()),
                    "--in-process".into(),
                    "--no-eval".into(),
                ]);
                a
            }
            Stage::EvalHighRisk => eval("train", "high-risk", false),
            Stage::EvalHighRiskGreedy => eval("train", "high-risk", true),
            Stage::EvalA => eval("train", "water-area-a", false),
            Stage::EvalBBefore => eval("train", "water-area-b", false),
            Stage::EvalB => eval("finetune", "water-area-b", false),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(settings: BudgetSettings) -> Plan {
        Plan {
            out: PathBuf::from("/x"),
            presets: PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../configs/presets"
            )),
            settings,
            train_generator: "water-area-a".into(),
            torch_threads: 1,
            exe: PathBuf::from("sacmrl"),
        }
    }

    #[test]
    fn every_arm_has_a_preset_that_loads() {
        let p = plan(Budget::Paper.settings());
        let dir = tempfile::tempdir().unwrap();
        for arm in ARMS {
            let preset = p.presets.join(format!("{}.toml", arm.preset));
            assert!(preset.exists(), "{}", preset.display());
            let train = dir.path().join(format!("{}.toml", arm.preset));
            std::fs::write(&train, p.train_config(arm)).unwrap();
            let config = sacmrl_config::TrainConfig::load(&train).unwrap();
            config.validate().unwrap();
            assert_eq!(config.task.generator, "water-area-a");
            assert_eq!(config.name, arm.preset);
            let finetune = dir.path().join(format!("{}-ft.toml", arm.preset));
            std::fs::write(&finetune, p.finetune_config(&train)).unwrap();
            let ft = sacmrl_config::TrainConfig::load(&finetune).unwrap();
            ft.validate().unwrap();
            assert_eq!(ft.task.generator, "water-area-b");
            assert_eq!(ft.run.updates, 125);
            // The arm's own method and network carry over to its meta-testing.
            assert_eq!(ft.learner.outer, config.learner.outer);
            assert_eq!(ft.learner.policy_update, config.learner.policy_update);
            assert_eq!(ft.learner.critic, config.learner.critic);
            assert_eq!(ft.model, config.model);
            assert_eq!(ft.sampler, config.sampler);
        }
    }

    #[test]
    fn the_small_budget_shrinks_the_training() {
        let p = plan(Budget::Small.settings());
        let dir = tempfile::tempdir().unwrap();
        let train = dir.path().join("t.toml");
        std::fs::write(&train, p.train_config(ARMS[0])).unwrap();
        let config = sacmrl_config::TrainConfig::load(&train).unwrap();
        assert_eq!(config.run.updates, 3);
        assert_eq!(config.learner.meta_rollouts_per_update, 4);
        assert_eq!(config.worker.n_envs, 4);
        // The short budget keeps the batch and cuts the updates to a tenth.
        let p = plan(Budget::Short.settings());
        std::fs::write(&train, p.train_config(ARMS[0])).unwrap();
        let config = sacmrl_config::TrainConfig::load(&train).unwrap();
        assert_eq!(config.run.updates, 63);
        assert_eq!(config.learner.meta_rollouts_per_update, 16);
    }
}
