//! Reports: what a pipeline run concludes, as Markdown (`report.md`) beside
//! machine-readable `metrics.json`, in `reports/<pipeline>/`.

pub mod plot;
pub mod regress;

use std::path::{Path, PathBuf};

use serde_json::Value as Json;

use crate::pipeline::StageOutcome;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

fn write_atomic(path: &Path, text: &str) -> Result<(), Error> {
    crate::io::write_atomic(path, text.as_bytes())
        .map_err(|(path, source)| Error::Io { path, source })
}

fn num(v: &Json, path: &[&str]) -> Option<f64> {
    path.iter().try_fold(v, |v, k| v.get(k))?.as_f64()
}

fn ingest_section(s: &Json) -> String {
    let mut md = String::new();
    let get = |k: &str| s.get(k).cloned().unwrap_or(Json::Null);
    md += &format!(
        "{} transitions in {} episodes; obs dim {}, action dim {}; env {}.\n\n",
        get("transitions"),
        get("episodes"),
        get("obs_dim"),
        get("act_dim"),
        s.get("env").and_then(Json::as_str).unwrap_or("not named")
    );
    if let Some(d) = s.get("dropped").and_then(Json::as_object) {
        if d.is_empty() {
            md += "No step was dropped.\n\n";
        } else {
            md += "Dropped steps (never filled with made-up values):\n\n| reason | steps |\n|---|---|\n";
            for (k, v) in d {
                md += &format!("| {k} | {v} |\n");
            }
            md += "\n";
        }
    }
    if let Some(i) = s.get("inspection") {
        md += "| quantity | mean | std | min | max |\n|---|---|---|---|---|\n";
        for (label, key) in [
            ("episode return", "episode_return"),
            ("episode length", "episode_length"),
            ("reward", "reward"),
        ] {
            let f = |stat: &str| num(i, &[key, stat]).map_or("-".into(), |x| format!("{x:.4}"));
            md += &format!(
                "| {label} | {} | {} | {} | {} |\n",
                f("mean"),
                f("std"),
                f("min"),
                f("max")
            );
        }
        for (col, label) in [("obs", "obs"), ("action", "action")] {
            if let Some(dims) = i.get(col).and_then(Json::as_array) {
                for (k, d) in dims.iter().enumerate() {
                    let f = |stat: &str| num(d, &[stat]).map_or("-".into(), |x| format!("{x:.4}"));
                    md += &format!(
                        "| {label}[{k}] | {} | {} | {} | {} |\n",
                        f("mean"),
                        f("std"),
                        f("min"),
                        f("max")
                    );
                }
            }
        }
        md += "\n";
    }
    md
}

fn evaluate_section(s: &Json) -> String {
    let f = |path: &[&str]| num(s, path).map_or("-".into(), |x| format!("{x:.2}"));
    let mut md = format!(
        "{} episodes of {} (seed {}), policy {}{}.\n\n",
        s.get("episodes").cloned().unwrap_or(Json::Null),
        s.get("env").and_then(Json::as_str).unwrap_or("-"),
        s.get("seed").cloned().unwrap_or(Json::Null),
        s.get("policy").and_then(Json::as_str).unwrap_or("-"),
        s.get("policy_hash")
            .and_then(Json::as_str)
            .map(|h| format!(" `{}`", &h[..12.min(h.len())]))
            .unwrap_or_default(),
    );
    md += "| return mean | std | min | max | mean length | terminated | D4RL score |\n|---|---|---|---|---|---|---|\n";
    let score = if s.get("normalized_score").is_some_and(Json::is_object) {
        format!(
            "{} ± {}",
            f(&["normalized_score", "mean"]),
            f(&["normalized_score", "std"])
        )
    } else {
        "-".into()
    };
    md += &format!(
        "| {} | {} | {} | {} | {} | {} | {} |\n\n",
        f(&["return", "mean"]),
        f(&["return", "std"]),
        f(&["return", "min"]),
        f(&["return", "max"]),
        f(&["length_mean"]),
        s.get("terminated").cloned().unwrap_or(Json::Null),
        score
    );
    md
}

fn train_section(s: &Json) -> String {
    // "return (score)" of the `which` policy's evaluation, or "-".
    let score = |which: &str| match s.pointer(&format!("/{which}/eval")) {
        Some(e) if !e.is_null() => {
            let mut t = num(e, &["return_mean"]).map_or("-".into(), |x| format!("{x:.1}"));
            if let Some(sc) = num(e, &["normalized_score"]) {
                t += &format!(" (score {sc:.1})");
            }
            t
        }
        _ => "-".to_string(),
    };
    format!(
        "Algorithm `{}`, {} gradient steps, {:.0} updates/s.\n\n| policy | step | return (D4RL score) |\n|---|---|---|\n| last | {} | {} |\n| best evaluated | {} | {} |\n\n",
        s.get("algo").and_then(Json::as_str).unwrap_or("-"),
        s.get("steps").cloned().unwrap_or(Json::Null),
        num(s, &["updates_per_second"]).unwrap_or(f64::NAN),
        s.pointer("/last/step").cloned().unwrap_or(Json::Null),
        score("last"),
        s.pointer("/best/step").cloned().unwrap_or(Json::Null),
        score("best"),
    )
}

/// Copies a stage's plot into the report directory as `<stage>-<file>` and
/// returns the Markdown that shows it; nothing when the stage made none.
fn plot(dir: &Path, o: &StageOutcome, file: &str, alt: &str) -> Result<String, Error> {
    let from = o.dir.join(file);
    if !from.is_file() {
        return Ok(String::new());
    }
    let name = format!("{}-{file}", o.name);
    let bytes = std::fs::read(&from).map_err(|source| Error::Io {
        path: from.clone(),
        source,
    })?;
    write_atomic(&dir.join(&name), &String::from_utf8_lossy(&bytes))?;
    Ok(format!("![{alt}]({name})\n\n"))
}

/// A stage's summary as a JSON block.
fn json_section(summary: &serde_json::Value) -> String {
    format!(
        "```json\n{}\n```\n\n",
        serde_json::to_string_pretty(summary).unwrap_or_default()
    )
}

/// Writes `report.md` and `metrics.json` for a pipeline run into `dir`;
/// returns the Markdown file's path.
pub fn write_pipeline_report(
    dir: &Path,
    pipeline: &str,
    outcomes: &[StageOutcome],
) -> Result<PathBuf, Error> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut md = format!(
        "# Pipeline `{pipeline}`\n\n| stage | kind | cache key | status |\n|---|---|---|---|\n"
    );
    for o in outcomes {
        let status = if o.reused {
            "reused".to_string()
        } else {
            format!("ran in {:.1} s", o.seconds)
        };
        md += &format!(
            "| {} | {} | `{}` | {} |\n",
            o.name,
            o.kind,
            &o.key[..12.min(o.key.len())],
            status
        );
    }
    md += "\n";
    let evals: Vec<&StageOutcome> = outcomes.iter().filter(|o| o.kind == "evaluate").collect();
    if !evals.is_empty() {
        md += "## Scores\n\n| evaluation | env | policy | return mean ± std | D4RL score |\n|---|---|---|---|---|\n";
        for o in evals {
            let s = &o.summary;
            let f = |p: &[&str]| num(s, p).map_or("-".into(), |x| format!("{x:.1}"));
            md += &format!(
                "| {} | {} | {} | {} ± {} | {} |\n",
                o.name,
                s.get("env").and_then(Json::as_str).unwrap_or("-"),
                s.get("policy").and_then(Json::as_str).unwrap_or("-"),
                f(&["return", "mean"]),
                f(&["return", "std"]),
                f(&["normalized_score", "mean"]),
            );
        }
        md += "\n";
    }
    for o in outcomes {
        md += &format!("## {} ({})\n\n", o.name, o.kind);
        md += &match o.kind.as_str() {
            "ingest" => ingest_section(&o.summary),
            "evaluate" => {
                evaluate_section(&o.summary) + &plot(dir, o, "returns.svg", "return histogram")?
            }
            "penalty" => {
                json_section(&o.summary) + &plot(dir, o, "b_histogram.svg", "histogram of b(s,a)")?
            }
            "train" => {
                train_section(&o.summary) + &plot(dir, o, "learning_curve.svg", "learning curve")?
            }
            _ => json_section(&o.summary),
        };
        md += &format!("Output: `{}`\n\n", o.dir.display());
    }
    let metrics = serde_json::json!({
        "pipeline": pipeline,
        "lvrep_version": crate::VERSION,
        "stages": outcomes.iter().map(|o| serde_json::json!({
            "name": o.name, "kind": o.kind, "key": o.key, "reused": o.reused, "summary": o.summary,
        })).collect::<Vec<_>>(),
    });
    write_atomic(
        &dir.join("metrics.json"),
        &serde_json::to_string_pretty(&metrics).unwrap_or_default(),
    )?;
    let path = dir.join("report.md");
    write_atomic(&path, &md)?;
    Ok(path)
}
