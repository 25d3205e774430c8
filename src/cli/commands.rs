//! One function per command: resolve the arguments into a library spec, run
//! it, print the result.

use std::path::{Path, PathBuf};

use crate::dataset::ingest::{Format, IngestReport, IngestSpec};
use crate::dataset::inspect::{Inspection, Stats};
use crate::dataset::{DropCounts, ReadOptions};
use anyhow::{Context as _, Result};

use super::args::{Cli, Command, Global, IngestArgs, InspectArgs, RunArgs};
use super::progress::Bars;

/// A usage mistake the CLI itself finds (exit code 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

pub fn dispatch(cli: Cli) -> Result<()> {
    let g = cli.global;
    let bars = Bars::new(!g.quiet && !g.no_progress);
    match cli.command {
        Command::Ingest(a) => ingest(&g, &bars, a),
        Command::Inspect(a) => inspect(&g, a),
        Command::Run(a) => run(&g, &bars, a),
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
    let spec = crate::pipeline::load(&a.pipeline)?;
    let opts = crate::pipeline::RunOptions {
        cache_dir: g.cache_dir.clone(),
        explain: a.explain,
        force: a.force,
    };
    let mut on_event = |e: crate::pipeline::Event<'_>| match e {
        crate::pipeline::Event::Started { name, why } => {
            if !g.quiet && !g.json {
                eprintln!("running {name}");
                if a.explain {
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
    let dir = a
        .report_dir
        .unwrap_or_else(|| PathBuf::from("reports").join(&spec.name));
    let report = crate::report::write_pipeline_report(&dir, &spec.name, &outcomes)
        .with_context(|| format!("writing the report into {}", dir.display()))?;
    if g.json {
        println!("{}", serde_json::json!({"type": "report", "path": report}));
    } else {
        println!("report: {}", report.display());
    }
    Ok(())
}
