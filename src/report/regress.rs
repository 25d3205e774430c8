//! Regression checks: the numbers a pipeline run concludes (dataset counts,
//! fit metrics, penalty quantiles, scores) against a committed baseline,
//! `reports/baseline/<pipeline>.json`, each with the tolerance the baseline
//! states.
//!
//! Default tolerances ([`default_tolerance`]) follow how reproducible each
//! number is. Every stage is deterministic for one seed, thread count and
//! CPU, so on one machine every number repeats to the bit; the tolerances
//! allow what another CPU's float kernels (other SIMD widths, other FMA
//! use) can change, and no more:
//! - counts (transitions, episodes): exact;
//! - dataset statistics: relative 1e-9 (sums in a fixed order);
//! - fit metrics (ELBO terms, validation errors): relative 1e-2 (epochs of
//!   float arithmetic, each step's rounding carried into the next);
//! - penalty quantiles and mean: relative 5e-2 (b amplifies the model's
//!   differences through Σ⁻¹);
//! - scores after training: ±10 D4RL points, returns (checked only where
//!   there is no score) relative 0.25: RL training is chaotic, a different
//!   last bit early on is a different policy, so only a real change of
//!   quality should fail the check.
//!
//! A baseline changes only by `lvrep regress --update`, which keeps the
//! tolerances a reviewer may have edited and writes the new values.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::pipeline::StageOutcome;

/// How far a number may move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tolerance {
    /// Equal to the bit.
    Exact,
    /// |new − old| ≤ rel · |old|.
    Rel(f64),
    /// |new − old| ≤ abs.
    Abs(f64),
}

impl Tolerance {
    pub fn allows(self, old: f64, new: f64) -> bool {
        match self {
            Tolerance::Exact => old.to_bits() == new.to_bits(),
            Tolerance::Rel(r) => (new - old).abs() <= r * old.abs(),
            Tolerance::Abs(a) => (new - old).abs() <= a,
        }
    }

    fn text(self) -> String {
        match self {
            Tolerance::Exact => "exact".into(),
            Tolerance::Rel(r) => format!("±{r:e} rel"),
            Tolerance::Abs(a) => format!("±{a} abs"),
        }
    }
}

/// One number of the baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metric {
    pub value: f64,
    pub tolerance: Tolerance,
}

/// `reports/baseline/<pipeline>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Baseline {
    pub pipeline: String,
    /// The lvrep version that wrote the values.
    pub lvrep_version: String,
    /// By `<stage>.<metric>`.
    pub metrics: BTreeMap<String, Metric>,
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {msg}", path.display())]
    Baseline { path: PathBuf, msg: String },
}

impl Error {
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Error::Baseline { .. })
    }
}

/// The tolerance a new metric gets (module docs).
pub fn default_tolerance(kind: &str, metric: &str) -> Tolerance {
    match (kind, metric) {
        ("ingest", "transitions" | "episodes") => Tolerance::Exact,
        ("ingest", _) => Tolerance::Rel(1e-9),
        ("fit", _) => Tolerance::Rel(1e-2),
        ("penalty", _) => Tolerance::Rel(5e-2),
        (_, m) if m.ends_with("score") => Tolerance::Abs(10.0),
        _ => Tolerance::Rel(0.25),
    }
}

/// The numbers checked for a stage of `kind`: names and JSON pointers into
/// its summary (absent values are left out: a train stage on a dataset of
/// no environment has no score).
fn pointers(kind: &str) -> Vec<(String, String)> {
    let p = |n: &str, ptr: &str| (n.to_string(), ptr.to_string());
    match kind {
        "ingest" => vec![
            p("transitions", "/transitions"),
            p("episodes", "/episodes"),
            p("return_mean", "/inspection/episode_return/mean"),
            p("reward_mean", "/inspection/reward/mean"),
        ],
        "fit" => vec![
            p("train_elbo", "/train/elbo"),
            p("val_elbo", "/val/terms/elbo"),
            p("val_next_obs_mse", "/val/next_obs_mse"),
            p("val_reward_mse", "/val/reward_mse"),
        ],
        "penalty" => {
            let mut v = vec![p("b_mean", "/b/mean")];
            for (i, q) in ["q01", "q05", "q25", "q50", "q75", "q95", "q99"]
                .iter()
                .enumerate()
            {
                v.push(p(&format!("b_{q}"), &format!("/b/quantiles/{i}/1")));
            }
            v
        }
        "train" => vec![
            p("last_return", "/last/eval/return_mean"),
            p("last_score", "/last/eval/normalized_score"),
            p("best_score", "/best/eval/normalized_score"),
        ],
        "evaluate" => vec![
            p("return", "/return/mean"),
            p("score", "/normalized_score/mean"),
        ],
        _ => vec![],
    }
}

/// The checked numbers of a run, by `<stage>.<metric>`, with the kind of
/// their stage. A return is checked only where the stage has no D4RL
/// score (the score is the return, rescaled).
pub fn metrics(outcomes: &[StageOutcome]) -> BTreeMap<String, (f64, &str)> {
    let mut out = BTreeMap::new();
    for o in outcomes {
        let found: Vec<(String, f64)> = pointers(&o.kind)
            .into_iter()
            .filter_map(|(name, ptr)| Some((name, o.summary.pointer(&ptr)?.as_f64()?)))
            .collect();
        let scored = found.iter().any(|(n, _)| n.ends_with("score"));
        for (name, v) in found {
            if !(scored && name.ends_with("return")) {
                out.insert(format!("{}.{name}", o.name), (v, o.kind.as_str()));
            }
        }
    }
    out
}

/// One metric compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub metric: String,
    pub old: Option<f64>,
    pub new: Option<f64>,
    pub tolerance: Option<Tolerance>,
    pub ok: bool,
}

/// Every metric of the baseline and of the run, compared: a metric only
/// one side has fails.
pub fn compare(baseline: &Baseline, new: &BTreeMap<String, (f64, &str)>) -> Vec<Check> {
    let mut names: Vec<&String> = baseline.metrics.keys().chain(new.keys()).collect();
    names.sort();
    names.dedup();
    names
        .into_iter()
        .map(|m| {
            let old = baseline.metrics.get(m);
            let n = new.get(m).map(|v| v.0);
            Check {
                metric: m.clone(),
                old: old.map(|o| o.value),
                new: n,
                tolerance: old.map(|o| o.tolerance),
                ok: match (old, n) {
                    (Some(o), Some(n)) => o.tolerance.allows(o.value, n),
                    _ => false,
                },
            }
        })
        .collect()
}

/// The baseline of `pipeline` updated to the run's values: the tolerances
/// of metrics it already had are kept.
pub fn updated(
    pipeline: &str,
    old: Option<&Baseline>,
    new: &BTreeMap<String, (f64, &str)>,
) -> Baseline {
    let metrics = new
        .iter()
        .map(|(m, (value, kind))| {
            let stage_metric = m.split_once('.').map_or(m.as_str(), |(_, x)| x);
            let tolerance = old
                .and_then(|b| b.metrics.get(m))
                .map_or_else(|| default_tolerance(kind, stage_metric), |o| o.tolerance);
            (
                m.clone(),
                Metric {
                    value: *value,
                    tolerance,
                },
            )
        })
        .collect();
    Baseline {
        pipeline: pipeline.to_string(),
        lvrep_version: crate::VERSION.to_string(),
        metrics,
    }
}

/// The baseline file of `pipeline` in `dir`.
pub fn baseline_path(dir: &Path, pipeline: &str) -> PathBuf {
    dir.join(format!("{pipeline}.json"))
}

/// Reads a baseline (none if the file does not exist).
pub fn load(path: &Path) -> Result<Option<Baseline>, Error> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| Error::Baseline {
            path: path.to_path_buf(),
            msg: format!("does not read: {e}"),
        })
}

/// Writes a baseline (pretty JSON, atomically).
pub fn save(path: &Path, b: &Baseline) -> Result<(), Error> {
    let mut text = serde_json::to_string_pretty(b).map_err(|e| Error::Baseline {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    text.push('\n');
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    crate::io::write_atomic(path, text.as_bytes())
        .map_err(|(path, source)| Error::Io { path, source })
}

/// The comparison as text lines: every metric, old and new, the tolerance,
/// and whether it held.
pub fn table(checks: &[Check]) -> String {
    let w = checks
        .iter()
        .map(|c| c.metric.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let num = |v: Option<f64>| v.map_or("absent".to_string(), |x| format!("{x:.6e}"));
    let mut s = format!(
        "{:w$}  {:>13}  {:>13}  {:>13}  {}\n",
        "metric",
        "baseline",
        "now",
        "tolerance",
        "",
        w = w
    );
    for c in checks {
        s += &format!(
            "{:w$}  {:>13}  {:>13}  {:>13}  {}\n",
            c.metric,
            num(c.old),
            num(c.new),
            c.tolerance.map_or("-".into(), Tolerance::text),
            if c.ok { "ok" } else { "MOVED" },
            w = w
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(name: &str, kind: &str, summary: serde_json::Value) -> StageOutcome {
        StageOutcome {
            name: name.into(),
            kind: kind.into(),
            key: String::new(),
            dir: PathBuf::new(),
            reused: false,
            why: vec![],
            summary,
            seconds: 0.0,
        }
    }

    #[test]
    fn a_run_within_tolerance_passes_and_a_moved_or_missing_metric_fails() {
        let run = |transitions: u64, score: f64, elbo: f64| {
            vec![
                outcome(
                    "data",
                    "ingest",
                    serde_json::json!({"transitions": transitions, "episodes": 3}),
                ),
                outcome("model", "fit", serde_json::json!({"train": {"elbo": elbo}})),
                outcome(
                    "eval",
                    "evaluate",
                    serde_json::json!({"return": {"mean": 100.0}, "normalized_score": {"mean": score}}),
                ),
            ]
        };
        let first = run(50, 40.0, -10.0);
        let base = updated("p", None, &metrics(&first));
        assert_eq!(base.metrics["data.transitions"].tolerance, Tolerance::Exact);
        assert_eq!(
            base.metrics["model.train_elbo"].tolerance,
            Tolerance::Rel(1e-2)
        );
        assert_eq!(base.metrics["eval.score"].tolerance, Tolerance::Abs(10.0));
        // The return is left to the score.
        assert!(!base.metrics.contains_key("eval.return"));
        assert_eq!(base.metrics.len(), 4);

        let same = compare(&base, &metrics(&run(50, 49.0, -10.09)));
        assert!(same.iter().all(|c| c.ok), "{}", table(&same));
        let moved = compare(&base, &metrics(&run(51, 29.0, -10.2)));
        let bad: Vec<&str> = moved
            .iter()
            .filter(|c| !c.ok)
            .map(|c| c.metric.as_str())
            .collect();
        assert_eq!(bad, ["data.transitions", "eval.score", "model.train_elbo"]);
        let text = table(&moved);
        assert!(
            text.contains("MOVED") && text.contains("5.100000e1"),
            "{text}"
        );

        // A metric the run no longer has fails; an edited tolerance survives
        // an update.
        let mut fewer = run(50, 40.0, -10.0);
        fewer.pop();
        let checks = compare(&base, &metrics(&fewer));
        assert!(!checks.iter().find(|c| c.metric == "eval.score").unwrap().ok);
        let mut edited = base.clone();
        edited.metrics.get_mut("eval.score").unwrap().tolerance = Tolerance::Abs(1.0);
        let again = updated("p", Some(&edited), &metrics(&first));
        assert_eq!(again.metrics["eval.score"].tolerance, Tolerance::Abs(1.0));
        assert_eq!(again, edited);
    }

    #[test]
    fn tolerances_read_as_written() {
        let t: Vec<Tolerance> =
            serde_json::from_str(r#"["exact", {"rel": 0.001}, {"abs": 10.0}]"#).unwrap();
        assert_eq!(
            t,
            [Tolerance::Exact, Tolerance::Rel(1e-3), Tolerance::Abs(10.0)]
        );
        assert!(Tolerance::Exact.allows(1.5, 1.5) && !Tolerance::Exact.allows(1.5, 1.5000001));
        assert!(
            Tolerance::Rel(0.1).allows(-10.0, -10.9) && !Tolerance::Rel(0.1).allows(-10.0, -11.1)
        );
    }
}
