//! The report of `sacmrl experiment paper`: `report.md`, `summary.json` and `figures/`, from
//! what the experiment's directory holds (missing pipelines or stages are reported as such).
//!
//! - Tables 2 and 3: the mean cumulative reward per episode over the last 5000 episodes of
//!   meta-training and the last 2000 of meta-testing (all of them when a run is shorter), per
//!   seed the mean and the standard deviation over the updates in that window (each update's
//!   value is the mean over its batch's episodes), then the mean over seeds of both, and the
//!   standard deviation of the seed means (the seed spread).
//! - Figs. 4 and 5: the reward per episode against episodes, a moving average per seed, the
//!   mean over seeds with a ±1 std band over seeds.
//! - Figs. 6 and 8: collisions of policy vessels (with vessels and with land) on the 100 maps,
//!   the mean over seeds with a 95% confidence interval (Student's t over seeds).
//! - Fig. 7: the path diagram of the first high-risk map of the first seed, per arm.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use super::{Arm, BudgetSettings, FigureFormats, Stage, pipeline_dir};
use crate::files;

/// One seed's curve: (episodes so far, mean reward per episode of the update's batch).
type Curve = Vec<(f64, f64)>;

/// Mean and population standard deviation; `None` for no values.
fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// Two-sided 95% quantile of Student's t with `df` degrees of freedom.
fn t95(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => 1.96,
    }
}

/// Mean over seeds with a 95% t interval (`None` interval for one seed).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Estimate {
    pub mean: f64,
    pub ci95: Option<(f64, f64)>,
    pub n: usize,
}

impl Estimate {
    /// The interval cut to what the quantity can be (`lo..=hi`).
    fn clamped(self, lo: f64, hi: f64) -> Self {
        Self {
            ci95: self.ci95.map(|(a, b)| (a.clamp(lo, hi), b.clamp(lo, hi))),
            ..self
        }
    }
}

fn estimate(values: &[f64]) -> Option<Estimate> {
    let n = values.len();
    let (mean, _) = mean_std(values)?;
    let ci95 = (n >= 2).then(|| {
        let s = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        let half = t95(n - 1) * s / (n as f64).sqrt();
        (mean - half, mean + half)
    });
    Some(Estimate { mean, ci95, n })
}

/// A table row of one arm (Table 2 or 3).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct TableRow {
    /// Mean over seeds of each seed's mean reward per episode in the window.
    pub mean: f64,
    /// Mean over seeds of each seed's standard deviation over the window.
    pub std_within: f64,
    /// Standard deviation of the seed means.
    pub seed_spread: f64,
    pub seeds: usize,
}

/// The window statistics of one seed's curve: the rows (updates) whose episodes all lie in
/// the last `episodes` episodes (a row's episodes follow the previous row's count).
fn window_stats(curve: &Curve, episodes: u64) -> Option<(f64, f64)> {
    let last = curve.last()?.0;
    let start = last - episodes as f64;
    let values: Vec<f64> = curve
        .iter()
        .enumerate()
        .filter(|(i, _)| i.checked_sub(1).map_or(0.0, |p| curve[p].0) >= start)
        .map(|(_, &(_, r))| r)
        .collect();
    mean_std(&values)
}

fn table_row(curves: &[Curve], episodes: u64) -> Option<TableRow> {
    let stats: Vec<(f64, f64)> = curves
        .iter()
        .filter_map(|c| window_stats(c, episodes))
        .collect();
    let means: Vec<f64> = stats.iter().map(|s| s.0).collect();
    let (mean, seed_spread) = mean_std(&means)?;
    let stds: Vec<f64> = stats.iter().map(|s| s.1).collect();
    Some(TableRow {
        mean,
        std_within: mean_std(&stds)?.0,
        seed_spread,
        seeds: stats.len(),
    })
}

/// Reads `training.csv` of a run: (episodes, mean_return / episodes_per_task) per row.
fn read_curve(run_dir: &Path, episodes_per_task: f64) -> Option<Curve> {
    let text = fs::read_to_string(run_dir.join("training.csv")).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (e, r) = (col("episodes")?, col("mean_return")?);
    let curve: Curve = lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.get(e)?.parse().ok()?,
                f.get(r)?.parse::<f64>().ok()? / episodes_per_task,
            ))
        })
        .collect();
    (!curve.is_empty()).then_some(curve)
}

/// What one evaluation stage reported.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct EvalNumbers {
    pub success_rate: f64,
    pub vessel_collisions: f64,
    pub obstacle_collisions: f64,
    pub maps: f64,
}

impl EvalNumbers {
    /// Collisions of policy vessels, with vessels and with land.
    pub fn collisions(&self) -> f64 {
        self.vessel_collisions + self.obstacle_collisions
    }
}

fn read_eval(dir: &Path) -> Option<EvalNumbers> {
    let text = fs::read_to_string(dir.join("eval.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let f = |k: &str| v.get(k).and_then(|x| x.as_f64());
    Some(EvalNumbers {
        success_rate: f("success_rate")?,
        vessel_collisions: f("vessel_collisions")?,
        obstacle_collisions: f("obstacle_collisions")?,
        maps: f("maps")?,
    })
}

/// Everything the report knows of one arm.
#[derive(Debug, Default, Serialize)]
pub struct ArmData {
    pub preset: String,
    pub label: String,
    #[serde(skip)]
    train_curves: Vec<Curve>,
    #[serde(skip)]
    finetune_curves: Vec<Curve>,
    /// Per evaluation stage, one entry per seed that finished it.
    pub evals: Vec<(String, Vec<EvalNumbers>)>,
    pub table2: Option<TableRow>,
    pub table3: Option<TableRow>,
    pub paper_table2: Option<(f64, f64)>,
    pub paper_table3: Option<(f64, f64)>,
    /// Seeds whose every stage finished.
    pub complete_seeds: usize,
}

impl ArmData {
    fn eval(&self, stage: Stage) -> &[EvalNumbers] {
        self.evals
            .iter()
            .find(|(s, _)| s == stage.dir())
            .map_or(&[], |(_, v)| v.as_slice())
    }

    fn collisions(&self, stage: Stage) -> Option<Estimate> {
        estimate(
            &self
                .eval(stage)
                .iter()
                .map(|e| e.collisions())
                .collect::<Vec<_>>(),
        )
        .map(|e| e.clamped(0.0, f64::INFINITY))
    }

    fn success(&self, stage: Stage) -> Option<Estimate> {
        estimate(
            &self
                .eval(stage)
                .iter()
                .map(|e| e.success_rate)
                .collect::<Vec<_>>(),
        )
        .map(|e| e.clamped(0.0, 1.0))
    }
}

const EVAL_STAGES: [Stage; 5] = [
    Stage::EvalHighRisk,
    Stage::EvalHighRiskGreedy,
    Stage::EvalA,
    Stage::EvalBBefore,
    Stage::EvalB,
];

fn episodes_per_task(config: &Path) -> f64 {
    sacmrl_config::TrainConfig::load(config)
        .map(|c| c.task.episodes_per_task as f64)
        .unwrap_or(1.0)
}

fn gather(out: &Path, arm: &Arm, seeds: u64, settings: &BudgetSettings) -> ArmData {
    let mut data = ArmData {
        preset: arm.preset.into(),
        label: arm.label.into(),
        paper_table2: arm.paper_table2,
        paper_table3: arm.paper_table3,
        evals: EVAL_STAGES
            .iter()
            .map(|s| (s.dir().to_string(), Vec::new()))
            .collect(),
        ..Default::default()
    };
    for seed in 1..=seeds {
        let dir = pipeline_dir(out, arm.preset, seed);
        let k_train = episodes_per_task(&dir.join("train.toml"));
        let k_finetune = episodes_per_task(&dir.join("finetune.toml"));
        if let Some(c) = read_curve(&dir.join("train"), k_train) {
            data.train_curves.push(c);
        }
        if let Some(c) = read_curve(&dir.join("finetune"), k_finetune) {
            data.finetune_curves.push(c);
        }
        for (stage, values) in EVAL_STAGES.iter().zip(data.evals.iter_mut()) {
            if let Some(e) = read_eval(&dir.join(stage.dir())) {
                values.1.push(e);
            }
        }
        if super::STAGES
            .iter()
            .all(|&s| super::marker(&dir, s).exists())
        {
            data.complete_seeds += 1;
        }
    }
    data.table2 = table_row(&data.train_curves, settings.table2_episodes);
    data.table3 = table_row(&data.finetune_curves, settings.table3_episodes);
    data
}

/// Mean over seeds (±1 std) of each seed's moving average, aligned by row (the seeds of an
/// arm run the same updates); x from the first seed.
fn seed_band(curves: &[Curve]) -> Option<sacmrl_render::Series> {
    let len = curves.iter().map(Vec::len).min()?;
    if len < 2 {
        return None;
    }
    let window = (len / 10).clamp(1, 50);
    let smoothed: Vec<Curve> = curves
        .iter()
        .map(|c| sacmrl_render::moving_average(&c[..len], window))
        .collect();
    let mut points = Vec::with_capacity(len);
    let mut band = Vec::with_capacity(len);
    for i in 0..len {
        let ys: Vec<f64> = smoothed.iter().map(|c| c[i].1).collect();
        let (m, s) = mean_std(&ys)?;
        points.push((curves[0][i].0, m));
        band.push((curves[0][i].0, m - s, m + s));
    }
    Some(sacmrl_render::Series {
        name: String::new(),
        points,
        band: Some(band),
    })
}

fn write_figure_files(
    dir: &Path,
    stem: &str,
    formats: FigureFormats,
    png: impl Fn(&Path) -> Result<(), sacmrl_render::RenderError>,
    svg: impl Fn(&Path) -> Result<(), sacmrl_render::RenderError>,
) -> Result<()> {
    for &ext in formats.extensions() {
        let path = dir.join(format!("{stem}.{ext}"));
        let drawn = if ext == "png" { png(&path) } else { svg(&path) };
        drawn.with_context(|| format!("drawing {stem}.{ext}"))?;
    }
    Ok(())
}

fn curves_figure(
    dir: &Path,
    stem: &str,
    formats: FigureFormats,
    title: &str,
    arms: &[ArmData],
    curves: impl Fn(&ArmData) -> &[Curve],
) -> Result<bool> {
    let series: Vec<sacmrl_render::Series> = arms
        .iter()
        .filter_map(|a| {
            seed_band(curves(a)).map(|mut s| {
                s.name = format!("{} ({} seeds)", a.label, curves(a).len());
                s
            })
        })
        .collect();
    if series.is_empty() {
        return Ok(false);
    }
    let chart = sacmrl_render::LineChart {
        title: title.into(),
        x_label: "episodes".into(),
        y_label: "mean cumulative reward per episode".into(),
        series,
    };
    write_figure_files(
        dir,
        stem,
        formats,
        |p| sacmrl_render::write_line_chart_png(&chart, p, 1000, 600),
        |p| sacmrl_render::write_line_chart_svg(&chart, p, 1000, 600),
    )?;
    Ok(true)
}

fn bar(e: Option<Estimate>) -> Option<sacmrl_render::Bar> {
    e.map(|e| sacmrl_render::Bar {
        value: e.mean.max(0.0),
        interval: e.ci95.map(|(lo, hi)| (lo.max(0.0), hi.max(0.0))),
    })
}

fn bar_figure(
    dir: &Path,
    stem: &str,
    formats: FigureFormats,
    chart: &sacmrl_render::BarChart,
) -> Result<bool> {
    if chart
        .series
        .iter()
        .all(|s| s.bars.iter().all(Option::is_none))
    {
        return Ok(false);
    }
    write_figure_files(
        dir,
        stem,
        formats,
        |p| sacmrl_render::write_bar_chart_png(chart, p, 1000, 600),
        |p| sacmrl_render::write_bar_chart_svg(chart, p, 1000, 600),
    )?;
    Ok(true)
}

fn fmt_estimate(e: Option<Estimate>, decimals: usize) -> String {
    match e {
        None => "–".into(),
        Some(Estimate {
            mean, ci95: None, ..
        }) => format!("{mean:.decimals$}"),
        Some(Estimate {
            mean,
            ci95: Some((lo, hi)),
            ..
        }) => format!("{mean:.decimals$} [{lo:.decimals$}, {hi:.decimals$}]"),
    }
}

fn fmt_percent(e: Option<Estimate>) -> String {
    if e.is_none() {
        return "–".into();
    }
    let text = fmt_estimate(
        e.map(|e| Estimate {
            mean: 100.0 * e.mean,
            ci95: e.ci95.map(|(a, b)| (100.0 * a, 100.0 * b)),
            n: e.n,
        }),
        0,
    );
    format!("{text}%")
}

/// The verdict on a claim that `arm` is best (lowest when `lower`) among `others` by `value`.
fn best_claim<'a>(
    arm: &'a ArmData,
    others: &[&'a ArmData],
    value: impl Fn(&ArmData) -> Option<Estimate>,
    lower: bool,
) -> String {
    let Some(mine) = value(arm) else {
        return format!("not measured ({} has no data)", arm.label);
    };
    let measured: Vec<(&ArmData, Estimate)> = others
        .iter()
        .filter_map(|a| value(a).map(|v| (*a, v)))
        .collect();
    if measured.is_empty() {
        return "not measured (no other arm has data)".into();
    }
    let better = |a: f64, b: f64| if lower { a < b } else { a > b };
    let beaten_by: Vec<&str> = measured
        .iter()
        .filter(|(_, v)| !better(mine.mean, v.mean))
        .map(|(a, _)| a.label.as_str())
        .collect();
    let overlapping: Vec<&str> = measured
        .iter()
        .filter(|(_, v)| match (mine.ci95, v.ci95) {
            (Some((lo, hi)), Some((olo, ohi))) => lo <= ohi && olo <= hi,
            _ => false,
        })
        .map(|(a, _)| a.label.as_str())
        .collect();
    let missing = others.len() - measured.len();
    let mut verdict = if beaten_by.is_empty() {
        "**reproduced**".to_string()
    } else {
        format!(
            "**not reproduced**: {} at least as good",
            beaten_by.join(", ")
        )
    };
    if beaten_by.is_empty() && !overlapping.is_empty() {
        verdict.push_str(&format!(
            " (but its 95% interval overlaps {}'s)",
            overlapping.join(", ")
        ));
    }
    if missing > 0 {
        verdict.push_str(&format!(" ({missing} arm(s) without data)"));
    }
    verdict
}

fn table_estimate(row: Option<TableRow>) -> Option<Estimate> {
    row.map(|r| Estimate {
        mean: r.mean,
        ci95: None,
        n: r.seeds,
    })
}

/// `value / of` where both have the same sign (a ratio of rewards of opposite signs, or of
/// one near 0, says nothing), else "–".
fn ratio(value: f64, of: Option<f64>) -> String {
    match of {
        Some(of) if of.abs() > 1e-9 && value.signum() == of.signum() => {
            format!("{:.2}", value / of)
        }
        _ => "–".into(),
    }
}

fn table_markdown(
    arms: &[ArmData],
    pick: impl Fn(&ArmData) -> (Option<TableRow>, Option<(f64, f64)>),
) -> String {
    let sacmrl = arms
        .iter()
        .find(|a| a.preset == "sacmrl")
        .and_then(|a| pick(a).0);
    let paper_sacmrl = arms
        .iter()
        .find(|a| a.preset == "sacmrl")
        .and_then(|a| pick(a).1);
    let mut s = String::from(
        "| arm | mean reward per episode | std over the window | seed spread (seeds) | ÷ SACMRL | paper | paper std | paper ÷ SACMRL |\n|---|---|---|---|---|---|---|---|\n",
    );
    for a in arms {
        let (row, paper) = pick(a);
        let ours = match row {
            Some(r) => format!(
                "{:.2} | {:.2} | {:.2} ({}) | {}",
                r.mean,
                r.std_within,
                r.seed_spread,
                r.seeds,
                ratio(r.mean, sacmrl.map(|m| m.mean)),
            ),
            None => "– | – | – | –".into(),
        };
        let theirs = match paper {
            Some((m, sd)) => format!(
                "{m:.2} | {sd:.2} | {}",
                ratio(m, paper_sacmrl.map(|(p, _)| p))
            ),
            None => "not in the paper | – | –".into(),
        };
        s.push_str(&format!("| {} | {ours} | {theirs} |\n", a.label));
    }
    s
}

/// What a report is written from and how.
pub struct ReportSpec<'a> {
    /// The experiment's directory (absolute); the report goes into it.
    pub out: &'a Path,
    /// The directory as the user named it, for the report's text.
    pub shown_as: &'a Path,
    /// Seeds per arm the experiment was asked for.
    pub seeds: u64,
    pub settings: &'a BudgetSettings,
    /// Names the training distribution in titles: what `experiment.json` records, else this.
    pub train_generator: &'a str,
    pub figures: FigureFormats,
}

/// Writes `report.md`, `summary.json` and `figures/` into `spec.out`.
pub fn write_report(spec: &ReportSpec, arms: &[Arm]) -> Result<()> {
    let &ReportSpec {
        out,
        shown_as,
        seeds,
        settings,
        train_generator,
        figures: formats,
    } = spec;
    let recorded = fs::read_to_string(out.join("experiment.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("train_generator")?.as_str().map(str::to_string));
    let generator = recorded.as_deref().unwrap_or(train_generator);
    let area = if generator == "water-area-a" {
        "Water Area A".to_string()
    } else {
        format!("`{generator}`")
    };
    let data: Vec<ArmData> = arms
        .iter()
        .map(|a| gather(out, a, seeds, settings))
        .collect();
    let drawn = draw_figures(out, formats, &area, settings, &data)?;

    let mut md = String::new();
    md.push_str("# The paper's experiments (§4.2), reproduced\n\n");
    md.push_str(&format!(
        "Written by `sacmrl experiment paper` from `{}`: {} arm(s) × {seeds} seed(s); training \
         {}, fine-tuning {} updates, {} maps per evaluation (map seed {}). Rerun the command on \
         this directory to resume it or to rewrite this report (`--report-only`).\n\n",
        shown_as.display(),
        data.len(),
        settings
            .train_updates
            .map_or("at the presets' budget".to_string(), |u| format!(
                "{u} updates"
            )),
        settings.finetune_updates,
        settings.maps,
        super::EVAL_SEED,
    ));
    md.push_str(
        "Our reward is not the paper's (its scale and terms differ: docs/training.md), so the \
         tables compare orderings and ratios to SACMRL, not values.\n\n",
    );
    md.push_str("## Completeness\n\n| arm | seeds with every stage done |\n|---|---|\n");
    for a in &data {
        md.push_str(&format!(
            "| {} | {} of {seeds} |\n",
            a.label, a.complete_seeds
        ));
    }
    md.push_str(&claims_markdown(&data));
    md.push_str(&format!(
        "\n## Table 2: meta-training in {area} (last {} episodes)\n\n",
        settings.table2_episodes
    ));
    md.push_str(&table_markdown(&data, |a| (a.table2, a.paper_table2)));
    md.push_str(&format!(
        "\n## Table 3: meta-testing in Water Area B (last {} episodes)\n\n",
        settings.table3_episodes
    ));
    md.push_str(&table_markdown(&data, |a| (a.table3, a.paper_table3)));
    md.push_str(
        "\nMean and std: per seed, over the updates in the window (each update's value is the \
         mean over its batch's episodes, so the std is smaller than one over single episodes), \
         then averaged over seeds; the seed spread is the std of the seed means.\n",
    );
    md.push_str(&evaluations_markdown(&data));
    md.push_str(&figures_markdown(formats, &drawn));
    files::write_atomic(&out.join("report.md"), md.as_bytes())?;
    files::write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&data)?.as_bytes(),
    )?;
    Ok(())
}

/// Which figures [`draw_figures`] wrote (a figure without data is not drawn).
struct Drawn {
    fig4: bool,
    fig5: bool,
    fig6: bool,
    /// Per arm with a diagram: its label, preset and the format linked.
    fig7: Vec<(String, String, &'static str)>,
    fig8: bool,
}

/// Figs. 4, 5, 6 and 8 drawn from `data`, and Fig. 7 copied from each arm's first high-risk
/// map, into `out/figures/`.
fn draw_figures(
    out: &Path,
    formats: FigureFormats,
    area: &str,
    settings: &BudgetSettings,
    data: &[ArmData],
) -> Result<Drawn> {
    let figures = out.join("figures");
    files::create_dir(&figures)?;
    let fig4 = curves_figure(
        &figures,
        "fig4-meta-training",
        formats,
        &format!("Meta-training in {}", area.trim_matches('`')),
        data,
        |a| &a.train_curves,
    )?;
    let fig5 = curves_figure(
        &figures,
        "fig5-meta-testing",
        formats,
        "Meta-testing in Water Area B",
        data,
        |a| &a.finetune_curves,
    )?;
    let fig6_chart = sacmrl_render::BarChart {
        title: format!("Collisions on {} high-risk maps", settings.maps),
        y_label: "collisions of policy vessels (vessels + land)".into(),
        groups: data.iter().map(|a| a.label.clone()).collect(),
        series: vec![
            sacmrl_render::BarSeries {
                name: "sampled actions".into(),
                bars: data
                    .iter()
                    .map(|a| bar(a.collisions(Stage::EvalHighRisk)))
                    .collect(),
            },
            sacmrl_render::BarSeries {
                name: "greedy actions".into(),
                bars: data
                    .iter()
                    .map(|a| bar(a.collisions(Stage::EvalHighRiskGreedy)))
                    .collect(),
            },
        ],
    };
    let fig6 = bar_figure(&figures, "fig6-high-risk-collisions", formats, &fig6_chart)?;
    let ablation: Vec<&ArmData> = data
        .iter()
        .filter(|a| a.preset == "sacmrl" || a.preset == "sacmrl-ts")
        .collect();
    let fig8_chart = sacmrl_render::BarChart {
        title: format!("Collisions on {} maps: SACMRL and SACMRL/TS", settings.maps),
        y_label: "collisions of policy vessels (vessels + land)".into(),
        groups: vec![
            "Water Area A, after meta-training".to_string(),
            "Water Area B, after meta-testing".into(),
        ],
        series: ablation
            .iter()
            .map(|a| sacmrl_render::BarSeries {
                name: a.label.clone(),
                bars: vec![
                    bar(a.collisions(Stage::EvalA)),
                    bar(a.collisions(Stage::EvalB)),
                ],
            })
            .collect(),
    };
    let fig8 = !ablation.is_empty()
        && bar_figure(&figures, "fig8-ablation-collisions", formats, &fig8_chart)?;
    let mut fig7 = Vec::new();
    for a in data {
        let src = pipeline_dir(out, &a.preset, 1).join(Stage::EvalHighRisk.dir());
        // Link the first format there is: a carried pipeline keeps only its SVG diagrams.
        let mut linked = None;
        for &ext in formats.extensions() {
            let from = src.join(format!("map-000.{ext}"));
            if from.exists() {
                let to = figures.join(format!("fig7-{}.{ext}", a.preset));
                fs::copy(&from, &to).with_context(|| format!("copying {}", from.display()))?;
                linked.get_or_insert(ext);
            }
        }
        if let Some(ext) = linked {
            fig7.push((a.label.clone(), a.preset.clone(), ext));
        }
    }
    Ok(Drawn {
        fig4,
        fig5,
        fig6,
        fig7,
        fig8,
    })
}

/// "The paper's claims": each claim of §4.2 with its verdict over `data`.
fn claims_markdown(data: &[ArmData]) -> String {
    let mut md = String::from("\n## The paper's claims\n\n| claim | verdict |\n|---|---|\n");
    let Some(s) = data.iter().find(|a| a.preset == "sacmrl") else {
        md.push_str("| (SACMRL is not among the arms: no claim can be checked) | – |\n");
        return md;
    };
    let only = |presets: &[&str]| -> Vec<&ArmData> {
        data.iter()
            .filter(|a| presets.contains(&a.preset.as_str()))
            .collect()
    };
    let others = |exclude: &[&str]| -> Vec<&ArmData> {
        data.iter()
            .filter(|a| !exclude.contains(&a.preset.as_str()))
            .collect()
    };
    let baselines = others(&["sacmrl", "sacmrl-ts"]);
    let claims: Vec<(&str, String)> = vec![
        (
            "Table 2: SACMRL has the highest mean cumulative reward in meta-training",
            best_claim(s, &baselines, |a| table_estimate(a.table2), false),
        ),
        (
            "Table 3: SACMRL has the highest mean cumulative reward in meta-testing (B)",
            best_claim(s, &baselines, |a| table_estimate(a.table3), false),
        ),
        (
            "Table 3: SACMRL's reward varies less than MSCCADRL's and MA2CL's in meta-testing",
            best_claim(
                s,
                &only(&["msccadrl", "ma2cl"]),
                |a| {
                    a.table3.map(|r| Estimate {
                        mean: r.std_within,
                        ci95: None,
                        n: r.seeds,
                    })
                },
                true,
            ),
        ),
        (
            "Fig. 6: SACMRL has the fewest collisions on the high-risk maps (sampled)",
            best_claim(s, &baselines, |a| a.collisions(Stage::EvalHighRisk), true),
        ),
        (
            "Fig. 6, greedy actions: SACMRL has the fewest collisions on the high-risk maps",
            best_claim(
                s,
                &baselines,
                |a| a.collisions(Stage::EvalHighRiskGreedy),
                true,
            ),
        ),
        (
            "Fig. 8a: SACMRL has fewer collisions than SACMRL/TS in A after meta-training",
            best_claim(
                s,
                &only(&["sacmrl-ts"]),
                |a| a.collisions(Stage::EvalA),
                true,
            ),
        ),
        (
            "Fig. 8b: SACMRL has fewer collisions than SACMRL/TS in B after meta-testing",
            best_claim(
                s,
                &only(&["sacmrl-ts"]),
                |a| a.collisions(Stage::EvalB),
                true,
            ),
        ),
        (
            "SACMRL has the fewest collisions of all arms in B after fine-tuning",
            best_claim(
                s,
                &others(&["sacmrl"]),
                |a| a.collisions(Stage::EvalB),
                true,
            ),
        ),
    ];
    for (claim, verdict) in claims {
        md.push_str(&format!("| {claim} | {verdict} |\n"));
    }
    md
}

/// The evaluation table: success and collisions of every arm at every evaluation stage.
fn evaluations_markdown(data: &[ArmData]) -> String {
    let mut md = String::from(
        "\n## Evaluations (mean over seeds [95% interval])\n\n| arm | high-risk success | high-risk collisions | high-risk greedy success | greedy collisions | A success | A collisions | B before fine-tuning: success | collisions | B after: success | collisions |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for a in data {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            a.label,
            fmt_percent(a.success(Stage::EvalHighRisk)),
            fmt_estimate(a.collisions(Stage::EvalHighRisk), 1),
            fmt_percent(a.success(Stage::EvalHighRiskGreedy)),
            fmt_estimate(a.collisions(Stage::EvalHighRiskGreedy), 1),
            fmt_percent(a.success(Stage::EvalA)),
            fmt_estimate(a.collisions(Stage::EvalA), 1),
            fmt_percent(a.success(Stage::EvalBBefore)),
            fmt_estimate(a.collisions(Stage::EvalBBefore), 1),
            fmt_percent(a.success(Stage::EvalB)),
            fmt_estimate(a.collisions(Stage::EvalB), 1),
        ));
    }
    md.push_str(
        "\nCollisions: of policy vessels with other vessels and with land, summed over the maps.\n",
    );
    md
}

/// The "Figures" section: each drawn figure linked in the first format, the others named.
fn figures_markdown(formats: FigureFormats, drawn: &Drawn) -> String {
    let mut md = String::from("\n## Figures\n\n");
    let first = formats.extensions()[0];
    let figure = |md: &mut String, shown: bool, stem: &str, caption: &str| {
        if shown {
            let others: String = formats.extensions()[1..]
                .iter()
                .map(|ext| format!(" (`figures/{stem}.{ext}`)"))
                .collect();
            md.push_str(&format!(
                "![{caption}](figures/{stem}.{first})\n\n{caption}{others}.\n\n"
            ));
        } else {
            md.push_str(&format!("{caption}: no data yet.\n\n"));
        }
    };
    figure(
        &mut md,
        drawn.fig4,
        "fig4-meta-training",
        "Fig. 4: reward during meta-training, mean over seeds ± 1 std",
    );
    figure(
        &mut md,
        drawn.fig5,
        "fig5-meta-testing",
        "Fig. 5: reward during meta-testing in B, mean over seeds ± 1 std",
    );
    figure(
        &mut md,
        drawn.fig6,
        "fig6-high-risk-collisions",
        "Fig. 6: collisions on the high-risk maps, mean over seeds with 95% intervals",
    );
    for (label, preset, ext) in &drawn.fig7 {
        md.push_str(&format!(
            "![Fig. 7, {label}](figures/fig7-{preset}.{ext})\n\nFig. 7, {label}: the first high-risk map, seed 1, sampled actions.\n\n"
        ));
    }
    figure(
        &mut md,
        drawn.fig8,
        "fig8-ablation-collisions",
        "Fig. 8: SACMRL against SACMRL/TS, collisions in A after meta-training and in B after meta-testing",
    );
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_intervals_and_window_statistics() {
        let e = estimate(&[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(e.mean, 2.0);
        let (lo, hi) = e.ci95.unwrap();
        // s = 1, t(2) = 4.303, half = 4.303 / √3.
        assert!(
            (hi - 2.0 - 4.303 / 3f64.sqrt()).abs() < 1e-9 && (2.0 - lo - (hi - 2.0)).abs() < 1e-12
        );
        assert!(estimate(&[5.0]).unwrap().ci95.is_none());
        assert!(estimate(&[]).is_none());
        // The last 100 episodes of 32-episode updates: the rows at 224, 256, 288 (their
        // episodes start after 188; the row at 192 covers 161..=192).
        let curve: Curve = (1..=9).map(|i| (32.0 * i as f64, i as f64)).collect();
        let (m, s) = window_stats(&curve, 100).unwrap();
        assert_eq!(m, 8.0);
        assert!((s - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // A window longer than the run takes every row.
        assert_eq!(window_stats(&curve, 5000).unwrap().0, 5.0);
    }

    fn arm(label: &str, collisions: &[f64]) -> ArmData {
        ArmData {
            preset: label.to_lowercase(),
            label: label.into(),
            evals: vec![(
                Stage::EvalHighRisk.dir().into(),
                collisions
                    .iter()
                    .map(|&c| EvalNumbers {
                        success_rate: 0.5,
                        vessel_collisions: c,
                        obstacle_collisions: 0.0,
                        maps: 100.0,
                    })
                    .collect(),
            )],
            ..Default::default()
        }
    }

    #[test]
    fn claims_are_judged_with_their_intervals() {
        let s = arm("SACMRL", &[2.0, 3.0, 4.0]);
        let far = arm("TRPO", &[20.0, 21.0, 22.0]);
        let near = arm("MAPPO", &[3.0, 4.0, 5.0]);
        let worse_mean_better = arm("MA2CL", &[1.0, 1.0, 2.0]);
        let c = |a: &ArmData| a.collisions(Stage::EvalHighRisk);
        assert_eq!(best_claim(&s, &[&far], c, true), "**reproduced**");
        assert!(best_claim(&s, &[&far, &near], c, true).contains("overlaps MAPPO"));
        assert!(
            best_claim(&s, &[&worse_mean_better], c, true).starts_with("**not reproduced**: MA2CL")
        );
        assert!(best_claim(&s, &[&ArmData::default()], c, true).starts_with("not measured"));
    }

    #[test]
    fn ratios_only_between_rewards_of_one_sign() {
        assert_eq!(ratio(-330.0, Some(-240.0)), "1.38");
        assert_eq!(ratio(2.0, Some(4.0)), "0.50");
        assert_eq!(ratio(2.0, Some(-4.0)), "–");
        assert_eq!(ratio(2.0, Some(0.0)), "–");
        assert_eq!(ratio(2.0, None), "–");
        assert_eq!(fmt_percent(None), "–");
        assert_eq!(
            fmt_percent(Some(Estimate {
                mean: 0.5,
                ci95: Some((0.4, 0.6)),
                n: 3
            })),
            "50 [40, 60]%"
        );
    }

    #[test]
    fn curves_are_read_from_training_csv_by_column_name() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("training.csv"),
            "update,episodes,mean_return,x\n1,32,-10.0,7\n2,64,-6.0,7\n",
        )
        .unwrap();
        let c = read_curve(dir.path(), 2.0).unwrap();
        assert_eq!(c, vec![(32.0, -5.0), (64.0, -3.0)]);
        assert!(read_curve(&dir.path().join("missing"), 1.0).is_none());
    }
}
