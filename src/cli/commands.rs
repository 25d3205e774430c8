//! One function per command: resolve the arguments into a library spec, run
//! it, print the result.

use std::path::{Path, PathBuf};

use crate::dataset::ingest::{Format, IngestReport, IngestSpec};
use crate::dataset::inspect::{Inspection, Stats};
use crate::dataset::{DropCounts, ReadOptions};
use anyhow::{Context as _, Result};

use super::args::{
    Cli, CollectArgs, Command, EvaluateArgs, ExportArgs, FitArgs, Global, IngestArgs, InspectArgs,
    OnlineArgs, PenaltyArgs, PenaltyCommand, PenaltyQueryArgs, RegressArgs, RunArgs, TrainArgs,
};
use super::progress::Bars;

/// A usage mistake the CLI itself finds (exit code 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Results that moved beyond their baseline (exit code 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct RegressionError(pub String);

pub fn dispatch(cli: Cli) -> Result<()> {
    let g = cli.global;
    let bars = Bars::new(!g.quiet && !g.no_progress);
    match cli.command {
        Command::Ingest(a) => ingest(&g, &bars, a),
        Command::Inspect(a) => inspect(&g, a),
        Command::Run(a) => run(&g, &bars, a),
        Command::Collect(a) => collect(&g, &bars, a),
        Command::Evaluate(a) => evaluate(&g, &bars, a),
        Command::Fit(a) => fit(&g, &bars, a),
        Command::Penalty(a) => penalty(&g, &bars, a),
        Command::Train(a) => train(&g, &bars, a),
        Command::Online(a) => online(&g, &bars, a),
        Command::Regress(a) => regress(&g, &bars, a),
        Command::Export(a) => export(&g, a),
    }
}

/// Expands glob patterns the shell left alone (quoted, or on a shell that
/// does not expand them); a pattern matching nothing is an error.
fn expand_inputs(inputs: &[String]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for i in inputs {
        let is_pattern = i.contains(['*', '?', '[']) && !Path::new(i).exists();
        if !is_pattern {
            out.push(PathBuf::from(i));
            continue;
        }
        let mut matched: Vec<PathBuf> = glob::glob(i)
            .map_err(|e| UsageError(format!("bad glob pattern `{i}`: {e}")))?
            .filter_map(|p| p.ok())
            .collect();
        if matched.is_empty() {
            return Err(UsageError(format!("{i}: no file matches")).into());
        }
        matched.sort();
        out.extend(matched);
    }
    Ok(out)
}

fn drops_text(d: &DropCounts) -> String {
    d.iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn ingest(g: &Global, bars: &Bars, a: IngestArgs) -> Result<()> {
    let format: Format = a.format.parse().map_err(UsageError)?;
    let spec = IngestSpec {
        inputs: expand_inputs(&a.inputs)?,
        format,
        mapping: a.mapping,
        read: ReadOptions {
            drop_nonfinite: a.drop_nonfinite,
            topic: a.topic,
        },
        env: a.env,
    };
    let report = crate::dataset::ingest::ingest(&spec, &a.out, bars)?;
    print_ingest(g, &report);
    Ok(())
}

fn print_ingest(g: &Global, r: &IngestReport) {
    if g.json {
        println!("{}", serde_json::json!({"type": "ingest", "report": r}));
        return;
    }
    let dropped: u64 = r.dropped.values().sum();
    if dropped > 0 && !g.quiet {
        eprintln!("dropped {dropped} steps: {}", drops_text(&r.dropped));
        for i in r.inputs.iter().filter(|i| !i.dropped.is_empty()) {
            eprintln!("  {}: {}", i.path, drops_text(&i.dropped));
        }
    }
    println!(
        "wrote {}: {} transitions in {} episodes (obs {}, action {}) from {} input{}",
        r.out,
        r.meta.transitions,
        r.meta.episodes,
        r.meta.obs_dim,
        r.meta.act_dim,
        r.inputs.len(),
        if r.inputs.len() == 1 { "" } else { "s" }
    );
}

fn inspect(g: &Global, a: InspectArgs) -> Result<()> {
    let i = crate::dataset::inspect::inspect(&a.dataset)?;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "inspect", "inspection": i})
        );
    } else {
        print!("{}", inspection_text(&i));
    }
    Ok(())
}

fn stats_row(name: &str, s: &Stats) -> String {
    format!(
        "  {name:<10} {:>12.5} {:>12.5} {:>12.5} {:>12.5}\n",
        s.mean, s.std, s.min, s.max
    )
}

/// The human form of an inspection (also used in reports).
pub fn inspection_text(i: &Inspection) -> String {
    let mut s = format!("{} ({} bytes)\n", i.path, i.bytes);
    if let Some(m) = &i.meta {
        s += &format!(
            "env: {}   lvrep {}   sources: {}\n",
            m.env.as_deref().unwrap_or("-"),
            m.lvrep_version,
            m.source
                .iter()
                .map(|s| format!("{} ({})", s.path, s.format))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s += "schema:\n";
    for (name, ty) in &i.schema {
        s += &format!("  {name:<13} {ty}\n");
    }
    s += &format!(
        "{} transitions, {} episodes ({} terminated, {} truncated)\n",
        i.transitions, i.episodes, i.terminated, i.truncated
    );
    s += &format!(
        "  {:<10} {:>12} {:>12} {:>12} {:>12}\n",
        "", "mean", "std", "min", "max"
    );
    s += &stats_row("return", &i.episode_return);
    if let Some(score) = i.normalized_score {
        s += &format!("  D4RL normalised score of the mean return: {score:.1}\n");
    }
    s += &stats_row("length", &i.episode_length);
    s += &stats_row("reward", &i.reward);
    for (k, st) in i.obs.iter().enumerate() {
        s += &stats_row(&format!("obs[{k}]"), st);
    }
    for (k, st) in i.action.iter().enumerate() {
        s += &stats_row(&format!("action[{k}]"), st);
    }
    s
}

fn run(g: &Global, bars: &Bars, a: RunArgs) -> Result<()> {
    run_pipeline(g, bars, &a.pipeline, a.explain, &a.force, a.report_dir)?;
    Ok(())
}

/// Runs a pipeline through the cache, printing each stage, and writes its
/// report (default `reports/<name>`); returns the spec's name and the
/// stages' outcomes.
fn run_pipeline(
    g: &Global,
    bars: &Bars,
    pipeline: &Path,
    explain: bool,
    force: &[String],
    report_dir: Option<PathBuf>,
) -> Result<(String, Vec<crate::pipeline::StageOutcome>)> {
    let spec = crate::pipeline::load(pipeline)?;
    let opts = crate::pipeline::RunOptions {
        cache_dir: g.cache_dir.clone(),
        explain,
        force: force.to_vec(),
    };
    let mut on_event = |e: crate::pipeline::Event<'_>| match e {
        crate::pipeline::Event::Started { name, why } => {
            if !g.quiet && !g.json {
                eprintln!("running {name}");
                if explain {
                    for w in why {
                        eprintln!("  because {w}");
                    }
                }
            }
        }
        crate::pipeline::Event::Finished(o) => {
            if g.json {
                println!(
                    "{}",
                    serde_json::json!({"type": "stage", "name": o.name, "kind": o.kind, "key": o.key,
                        "reused": o.reused, "why": o.why, "seconds": o.seconds, "dir": o.dir, "summary": o.summary})
                );
            } else if o.reused {
                println!(
                    "{} ({}): reused {}",
                    o.name,
                    o.kind,
                    &o.key[..12.min(o.key.len())]
                );
            } else {
                println!(
                    "{} ({}): ran in {:.1}s -> {}",
                    o.name,
                    o.kind,
                    o.seconds,
                    &o.key[..12.min(o.key.len())]
                );
            }
        }
    };
    let outcomes = crate::pipeline::run(&spec, &crate::stages::build, &opts, bars, &mut on_event)?;
    let dir = report_dir.unwrap_or_else(|| PathBuf::from("reports").join(&spec.name));
    let report = crate::report::write_pipeline_report(&dir, &spec.name, &outcomes)
        .with_context(|| format!("writing the report into {}", dir.display()))?;
    if g.json {
        println!("{}", serde_json::json!({"type": "report", "path": report}));
    } else {
        println!("report: {}", report.display());
    }
    Ok((spec.name, outcomes))
}

/// `lvrep regress`: each pipeline run, its numbers compared with its
/// committed baseline (or, with `--update`, written as the new baseline).
fn regress(g: &Global, bars: &Bars, a: RegressArgs) -> Result<()> {
    use crate::report::regress;
    let pipelines = if a.pipelines.is_empty() {
        expand_inputs(&["pipelines/ci-*.toml".to_string()])?
    } else {
        a.pipelines.clone()
    };
    let mut moved = Vec::new();
    for p in &pipelines {
        let (name, outcomes) = run_pipeline(g, bars, p, false, &[], None)?;
        let now = regress::metrics(&outcomes);
        let path = regress::baseline_path(&a.baseline_dir, &name);
        let old = regress::load(&path)?;
        if a.update {
            let new = regress::updated(&name, old.as_ref(), &now);
            regress::save(&path, &new)?;
            println!(
                "{name}: wrote {} metrics to {}",
                new.metrics.len(),
                path.display()
            );
            continue;
        }
        let Some(old) = old else {
            return Err(UsageError(format!(
                "{}: no baseline for pipeline {name} (`lvrep regress --update` writes one; review its diff)",
                path.display()
            ))
            .into());
        };
        let checks = regress::compare(&old, &now);
        let bad = checks.iter().filter(|c| !c.ok).count();
        if g.json {
            println!(
                "{}",
                serde_json::json!({"type": "regress", "pipeline": name, "baseline": path, "checks": checks})
            );
        } else {
            println!(
                "{name} against {}: {} metrics, {bad} moved\n{}",
                path.display(),
                checks.len(),
                regress::table(&checks)
            );
        }
        if bad > 0 {
            moved.push(format!("{name} ({bad})"));
        }
    }
    if !moved.is_empty() {
        return Err(RegressionError(format!(
            "results moved beyond their baseline's tolerance: {} (if intended, `lvrep regress --update` and review the diff)",
            moved.join(", ")
        ))
        .into());
    }
    Ok(())
}

fn collect(g: &Global, bars: &Bars, a: CollectArgs) -> Result<()> {
    use crate::sim::collect::CollectSpec;
    let spec = CollectSpec {
        env: a
            .env
            .parse()
            .map_err(|e| UsageError(format!("--env: {e}")))?,
        policy: a.policy.parse().map_err(UsageError)?,
        episodes: a.episodes,
        seed: a.seed,
        sampling: crate::policy::Sampling {
            stochastic: a.stochastic,
            noise: a.noise,
        },
        encoding: a.encoding.parse().map_err(UsageError)?,
    };
    let r = crate::sim::collect::collect(&spec, &a.out, bars)?;
    if g.json {
        println!("{}", serde_json::json!({"type": "collect", "report": r}));
        return Ok(());
    }
    println!(
        "wrote {}: {} steps in {} episodes of {} ({}, {}), seed {}",
        r.out, r.steps, r.episodes, r.env, r.policy, r.encoding, r.seed
    );
    println!(
        "return {:.2} ± {:.2} (min {:.2}, max {:.2}); mean length {:.1}; {} of {} terminated",
        r.ret.mean, r.ret.std, r.ret.min, r.ret.max, r.length_mean, r.terminated, r.episodes
    );
    Ok(())
}

/// `lvrep evaluate`: the `evaluate` stage run through the cache on its own,
/// then `evaluate.json` copied to `--out`.
fn evaluate(g: &Global, bars: &Bars, a: EvaluateArgs) -> Result<()> {
    use crate::stages::evaluate::{EvaluateConfig, EvaluateStage, PolicyRef, REPORT_FILE};
    let env: crate::env::EnvId = a
        .env
        .parse()
        .map_err(|e| UsageError(format!("--env: {e}")))?;
    let config = EvaluateConfig {
        env: env.to_string(),
        policy: PolicyRef::Named(a.policy.clone()),
        episodes: a.episodes,
        seed: Some(a.seed),
    };
    let stage = EvaluateStage::new("evaluate", &config, a.seed)?;
    // Plan, then run: a missing, corrupt or mismatched policy is reported
    // as itself before the cache hashes its files.
    let source: crate::policy::PolicySource = a.policy.parse().map_err(UsageError)?;
    crate::policy::Policy::load(&source, &crate::sim::target(&crate::sim::env_spec(env)?))?;
    let outcome = run_alone(g, bars, "evaluate", &stage, a.force)?;
    let from = outcome.dir.join(REPORT_FILE);
    copy_atomic(&from, &a.out)?;
    let r = &outcome.summary;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "evaluate", "result": r, "policy_path": a.policy,
                "out": a.out, "reused": outcome.reused, "key": outcome.key})
        );
        return Ok(());
    }
    print!("{}", evaluation_text(r, &a.policy));
    let note = if outcome.reused { " (cached)" } else { "" };
    println!("wrote {}{note}", a.out.display());
    Ok(())
}

/// `lvrep fit`: the `fit` stage run through the cache on its own, then the
/// model directory copied to `--out` (`model.json` last, so a reader never
/// sees a config without its weights).
fn fit(g: &Global, bars: &Bars, a: FitArgs) -> Result<()> {
    use crate::model::ModelConfig;
    use crate::model::checkpoint::{CONFIG_FILE, WEIGHTS_FILE};
    use crate::stages::fit::{DataRef, FitConfig, FitStage, REPORT_FILE};
    let model: ModelConfig = read_config(a.config.as_deref())?;
    if !a.data.is_file() {
        return Err(UsageError(format!("{}: no such dataset file", a.data.display())).into());
    }
    let config = FitConfig {
        data: DataRef::Path(a.data.clone()),
        model,
    };
    let stage = FitStage::new("fit", &config)?;
    let outcome = run_alone(g, bars, "fit", &stage, a.force)?;
    copy_outputs(
        &outcome.dir,
        &a.out,
        &[WEIGHTS_FILE, REPORT_FILE, CONFIG_FILE],
    )?;
    let r = &outcome.summary;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "fit", "result": r, "data": a.data, "out": a.out,
                "reused": outcome.reused, "key": outcome.key})
        );
        return Ok(());
    }
    let num = |v: &serde_json::Value| v.as_f64().map(|x| format!("{x:.4}")).unwrap_or("-".into());
    println!(
        "best epoch {} of {}{}",
        r["best_epoch"],
        r["epochs"],
        if r["stopped_early"] == true {
            " (stopped early)"
        } else {
            ""
        }
    );
    println!(
        "train: elbo {} recon {} kl {}",
        num(&r["train"]["elbo"]),
        num(&r["train"]["state_ll"]),
        num(&r["train"]["kl"])
    );
    if !r["val"].is_null() {
        println!(
            "validation: elbo {} log-likelihood {} next-state mse {} (s'=s {}, s'=s+mean delta {})",
            num(&r["val"]["terms"]["elbo"]),
            num(&r["val"]["log_likelihood"]),
            num(&r["val"]["next_obs_mse"]),
            num(&r["baselines"]["same_obs_mse"]),
            num(&r["baselines"]["mean_delta_mse"])
        );
    }
    let note = if outcome.reused { " (cached)" } else { "" };
    println!("wrote {}{note}", a.out.display());
    Ok(())
}

/// A stage command's `--config` TOML, or the defaults without one.
fn read_config<T: serde::de::DeserializeOwned + Default>(path: Option<&Path>) -> Result<T> {
    let Some(p) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(p).map_err(|e| UsageError(format!("{}: {e}", p.display())))?;
    Ok(toml::from_str(&text).map_err(|e| UsageError(format!("{}: {e}", p.display())))?)
}

/// `lvrep penalty`: the `penalty` stage run through the cache on its own,
/// then its outputs copied to `--out`.
fn penalty(g: &Global, bars: &Bars, a: PenaltyArgs) -> Result<()> {
    use crate::model::checkpoint::{CONFIG_FILE, WEIGHTS_FILE};
    use crate::stages::fit::DataRef;
    use crate::stages::penalty::{
        FACTOR_FILE, FEATURES_FILE, ModelRef, PLOT_FILE, PenaltyStage, PenaltyStageConfig,
        REPORT_FILE, VALUES_FILE,
    };
    if let Some(PenaltyCommand::Query(q)) = a.query {
        return penalty_query(g, bars, q);
    }
    // clap requires all three unless `query` is given.
    let (Some(data), Some(model), Some(out)) = (a.data, a.model, a.out) else {
        return Err(UsageError("--data, --model and --out are required".into()).into());
    };
    if !data.is_file() {
        return Err(UsageError(format!("{}: no such dataset file", data.display())).into());
    }
    if !model.is_dir() {
        return Err(UsageError(format!("{}: no such model directory", model.display())).into());
    }
    let config = PenaltyStageConfig {
        data: DataRef::Path(data.clone()),
        model: ModelRef::Path(model.clone()),
        penalty: read_config(a.config.as_deref())?,
        export_features: a.export_features,
    };
    let stage = PenaltyStage::new("penalty", &config)?;
    let outcome = run_alone(g, bars, "penalty", &stage, a.force)?;
    // penalty.json last: a reader that finds it finds everything else.
    copy_outputs(
        &outcome.dir,
        &out,
        &[
            FACTOR_FILE,
            VALUES_FILE,
            FEATURES_FILE,
            PLOT_FILE,
            WEIGHTS_FILE,
            CONFIG_FILE,
            REPORT_FILE,
        ],
    )?;
    let r = &outcome.summary;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "penalty", "result": r, "data": data, "model": model,
                "out": out, "reused": outcome.reused, "key": outcome.key})
        );
        return Ok(());
    }
    println!(
        "{} (lambda {}, alpha {})",
        b_summary(&r["b"]),
        r["lambda"],
        r["alpha"]
    );
    // (absent from a penalty that an older build cached)
    let sep = &r["separation"];
    if let (Some(ratio), Some(above)) = (sep["mean_ratio"].as_f64(), sep["fraction_above"].as_f64())
    {
        println!(
            "b at random actions in the data's range: mean {ratio:.2}× the data's, above it at {:.1}% of states",
            100.0 * above
        );
    }
    let note = if outcome.reused { " (cached)" } else { "" };
    println!("wrote {}{note}", out.display());
    Ok(())
}

/// `lvrep train`: the `train` stage run through the cache on its own, then
/// its outputs copied to `--out` (`config.json` last, so a reader never sees
/// a policy config without its weights).
fn train(g: &Global, bars: &Bars, a: TrainArgs) -> Result<()> {
    use crate::policy::format::{CONFIG_FILE, WEIGHTS_FILE};
    use crate::policy::train::{Algo, TrainConfig};
    use crate::stages::fit::DataRef;
    use crate::stages::train::{
        BEST_DIR, CURVE_FILE, PLOT_FILE, PenaltyRef, REPORT_FILE, TrainStage, TrainStageConfig,
    };
    let mut train: TrainConfig = read_config(a.config.as_deref())?;
    if let Some(algo) = &a.algo {
        train.algo = match algo.as_str() {
            "lvrep_sac" | "lvrep-sac" => Algo::LvrepSac,
            "bc" => Algo::Bc,
            "sac" => Algo::Sac,
            other => {
                return Err(UsageError(format!(
                    "--algo {other}: unknown algorithm (lvrep_sac, bc or sac)"
                ))
                .into());
            }
        };
    }
    if !a.data.is_file() {
        return Err(UsageError(format!("{}: no such dataset file", a.data.display())).into());
    }
    if train.algo == Algo::LvrepSac {
        let Some(p) = &a.penalty else {
            return Err(UsageError(
                "--penalty is required for lvrep_sac (or pass --algo bc or sac)".into(),
            )
            .into());
        };
        if !p.is_dir() {
            return Err(UsageError(format!("{}: no such penalty directory", p.display())).into());
        }
        if let Some(m) = &a.model {
            if !m.is_dir() {
                return Err(UsageError(format!("{}: no such model directory", m.display())).into());
            }
            crate::stages::train::check_model(m, p)?;
        }
    }
    let config = TrainStageConfig {
        data: DataRef::Path(a.data.clone()),
        penalty: a.penalty.clone().map(PenaltyRef::Path),
        train,
    };
    let stage = TrainStage::new("train", &config)?;
    let outcome = run_alone(g, bars, "train", &stage, a.force)?;
    copy_outputs(
        &outcome.dir.join(BEST_DIR),
        &a.out.join(BEST_DIR),
        &[WEIGHTS_FILE, CONFIG_FILE],
    )?;
    copy_outputs(
        &outcome.dir,
        &a.out,
        &[
            PLOT_FILE,
            CURVE_FILE,
            REPORT_FILE,
            WEIGHTS_FILE,
            CONFIG_FILE,
        ],
    )?;
    let r = &outcome.summary;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "train", "result": r, "data": a.data, "penalty": a.penalty,
                "out": a.out, "reused": outcome.reused, "key": outcome.key})
        );
        return Ok(());
    }
    let score = |s: &serde_json::Value| {
        let e = &s["eval"];
        if e.is_null() {
            return "not evaluated (the dataset names no environment)".to_string();
        }
        let mut t = format!(
            "return {:.1}",
            e["return_mean"].as_f64().unwrap_or(f64::NAN)
        );
        if let Some(sc) = e["normalized_score"].as_f64() {
            t += &format!(", D4RL score {sc:.1}");
        }
        t
    };
    println!(
        "{} steps ({:.0} updates/s); last: {}",
        r["steps"],
        r["updates_per_second"].as_f64().unwrap_or(0.0),
        score(&r["last"])
    );
    if !r["best"].is_null() {
        println!("best at step {}: {}", r["best"]["step"], score(&r["best"]));
    }
    let note = if outcome.reused { " (cached)" } else { "" };
    println!("wrote {}{note}", a.out.display());
    Ok(())
}

/// One line on the distribution of b.
fn b_summary(b: &serde_json::Value) -> String {
    let num = |v: &serde_json::Value| v.as_f64().map(|x| format!("{x:.4}")).unwrap_or("-".into());
    format!(
        "b over {} transitions: mean {}, median {}, 95% {}, max {}",
        b["count"],
        num(&b["mean"]),
        num(&b["quantiles"][3][1]),
        num(&b["quantiles"][5][1]),
        num(&b["max"])
    )
}

/// `lvrep penalty query`: b of a computed penalty at another dataset's rows.
fn penalty_query(g: &Global, bars: &Bars, a: PenaltyQueryArgs) -> Result<()> {
    if !a.penalty.is_dir() {
        return Err(UsageError(format!(
            "{}: no such penalty directory",
            a.penalty.display()
        ))
        .into());
    }
    if !a.data.is_file() {
        return Err(UsageError(format!("{}: no such dataset file", a.data.display())).into());
    }
    let dist = crate::stages::penalty::query(&a.penalty, &a.data, &a.out, bars)?;
    let b = serde_json::to_value(&dist)?;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "penalty_query", "b": b, "penalty": a.penalty,
                "data": a.data, "out": a.out})
        );
        return Ok(());
    }
    println!("{}", b_summary(&b));
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Runs one stage through the cache on its own (a stage command outside a
/// pipeline), with the stage's own error, without the `stage NAME:` prefix
/// the runner adds (there is no pipeline here to name a stage of).
fn run_alone(
    g: &Global,
    bars: &Bars,
    name: &str,
    stage: &dyn crate::stages::Stage,
    force: bool,
) -> Result<crate::pipeline::StageOutcome> {
    let cache = crate::cache::Cache::open(&g.cache_dir)
        .with_context(|| format!("opening the cache {}", g.cache_dir.display()))?;
    let root = std::env::current_dir().context("reading the working directory")?;
    let job = crate::pipeline::StageJob {
        pipeline: name,
        name,
        stage,
        root: &root,
        force,
        explain: false,
    };
    crate::pipeline::run_stage(&cache, &job, &[], bars, &mut |_| {}).map_err(|e| match e {
        crate::pipeline::Error::Run { source, .. } => anyhow::Error::from(source),
        other => anyhow::Error::from(other),
    })
}

/// Copies `from` to `to` through a temporary file beside `to`.
/// Copies the files of a stage output that exist, in the order given (the
/// last one is the file a reader looks for first), into `to`.
fn copy_outputs(from: &Path, to: &Path, files: &[&str]) -> Result<()> {
    for f in files {
        let src = from.join(f);
        if src.exists() {
            copy_atomic(&src, &to.join(f))?;
        }
    }
    Ok(())
}

fn copy_atomic(from: &Path, to: &Path) -> Result<()> {
    let dir = match to.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let bytes = std::fs::read(from).with_context(|| format!("reading {}", from.display()))?;
    crate::io::write_atomic(to, &bytes)
        .map_err(|(p, e)| anyhow::Error::from(e).context(format!("writing {}", p.display())))
}

/// The human form of an `evaluate.json` (also used in reports).
pub fn evaluation_text(r: &serde_json::Value, policy: &str) -> String {
    let f = |path: &[&str]| {
        path.iter()
            .try_fold(r, |v, k| v.get(k))
            .and_then(serde_json::Value::as_f64)
            .map_or("-".to_string(), |x| format!("{x:.2}"))
    };
    let hash = r["policy_hash"]
        .as_str()
        .map(|h| format!(" (sha256 {})", &h[..12.min(h.len())]))
        .unwrap_or_default();
    let mut s = format!(
        "{}: policy {policy}{hash}, {} episodes, seed {}\n",
        r["env"].as_str().unwrap_or("-"),
        r["episodes"],
        r["seed"]
    );
    s += &format!(
        "return {} ± {} (min {}, max {}); mean length {}; {} of {} terminated\n",
        f(&["return", "mean"]),
        f(&["return", "std"]),
        f(&["return", "min"]),
        f(&["return", "max"]),
        f(&["length_mean"]),
        r["terminated"],
        r["episodes"]
    );
    if r["normalized_score"].is_object() {
        s += &format!(
            "D4RL normalised score {} ± {}\n",
            f(&["normalized_score", "mean"]),
            f(&["normalized_score", "std"])
        );
    }
    s
}

/// `lvrep online`: SAC in a MuJoCo environment into a run directory
/// (resumed when it holds this run).
fn online(g: &Global, bars: &Bars, a: OnlineArgs) -> Result<()> {
    use crate::policy::online::{OnlineAlgo, OnlineConfig};
    let env: crate::env::EnvId = a.env.parse()?;
    let mut config: OnlineConfig = read_config(a.config.as_deref())?;
    if let Some(algo) = &a.algo {
        config.algo = match algo.as_str() {
            "sac" => OnlineAlgo::Sac,
            "lvrep" | "lv-rep" => OnlineAlgo::Lvrep,
            other => {
                return Err(UsageError(format!(
                    "--algo {other}: unknown algorithm (sac or lvrep)"
                ))
                .into());
            }
        };
    }
    if let Some(s) = a.steps {
        config.steps = s;
    }
    if let Some(s) = a.seed {
        config.seed = s;
    }
    if a.print_config {
        config.validate()?;
        println!("{}", serde_json::to_string(&config)?);
        return Ok(());
    }
    let out = a
        .out
        .ok_or_else(|| UsageError("--out: the run directory is needed to run".into()))?;
    let r = crate::policy::online::run(env, &config, &out, bars)?;
    if g.json {
        println!(
            "{}",
            serde_json::json!({"type": "online", "out": out, "env": r.env, "steps": r.steps,
                "episodes": r.episodes, "resumed_from": r.resumed_from, "last": r.last,
                "best_step": r.best_step, "best": r.best, "steps_per_second": r.steps_per_second})
        );
        return Ok(());
    }
    let score = |e: &crate::policy::train::EvalPoint| {
        let mut t = format!("return {:.1}", e.return_mean);
        if let Some(s) = e.normalized_score {
            t += &format!(", D4RL score {s:.1}");
        }
        t
    };
    if let Some(s) = r.resumed_from {
        println!("resumed from the checkpoint at step {s}");
    }
    println!(
        "{} steps, {} episodes ({:.0} steps/s); last: {}",
        r.steps,
        r.episodes,
        r.steps_per_second,
        score(&r.last)
    );
    println!("best at step {}: {}", r.best_step, score(&r.best));
    println!("wrote {}", out.display());
    Ok(())
}

/// `lvrep export`: a dataset as an MCAP log.
fn export(g: &Global, a: ExportArgs) -> Result<()> {
    let encoding: crate::dataset::mcap_log::Encoding =
        a.encoding.parse().map_err(|e: String| UsageError(e))?;
    if !a.data.is_file() {
        return Err(UsageError(format!("{}: no such dataset file", a.data.display())).into());
    }
    let (meta, t) = crate::dataset::parquet::load(&a.data)?;
    let sha = crate::dataset::ingest::sha256_file(&a.data)?;
    let r = crate::dataset::mcap_log::export(&a.out, encoding, &meta, &sha, &t, a.episode_stride)?;
    if g.json {
        println!("{}", serde_json::json!({"type": "export", "result": r}));
    } else {
        println!(
            "wrote {} ({} transitions, {} episodes, {})",
            r.out, r.transitions, r.episodes, r.encoding
        );
    }
    Ok(())
}
