//! `inspect`: what a dataset file holds — schema, metadata, episode and
//! transition counts, per-dimension statistics and episode returns —
//! computed with polars, so the numbers come from an independent reader of
//! the Parquet file rather than from our own decoding of it.

use std::path::Path;

use polars::prelude::*;
use serde::Serialize;

use super::schema::METADATA_KEY;
use super::{DatasetMeta, Error, Result};

/// Summary statistics of one quantity (population std, as numpy's default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

/// Everything `lvrep inspect` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    pub path: String,
    pub bytes: u64,
    /// Column name and Arrow type, in file order.
    pub schema: Vec<(String, String)>,
    pub meta: Option<DatasetMeta>,
    pub transitions: u64,
    pub episodes: u64,
    pub terminated: u64,
    pub truncated: u64,
    pub obs: Vec<Stats>,
    pub action: Vec<Stats>,
    pub reward: Stats,
    pub episode_return: Stats,
    /// The D4RL normalised score of the mean episode return, when the
    /// dataset names an environment with reference returns.
    pub normalized_score: Option<f64>,
    pub episode_length: Stats,
}

fn stats_exprs(e: Expr, name: &str) -> [Expr; 4] {
    [
        e.clone()
            .cast(DataType::Float64)
            .mean()
            .alias(format!("{name}/mean")),
        e.clone()
            .cast(DataType::Float64)
            .std(0)
            .alias(format!("{name}/std")),
        e.clone()
            .cast(DataType::Float64)
            .min()
            .alias(format!("{name}/min")),
        e.cast(DataType::Float64).max().alias(format!("{name}/max")),
    ]
}

impl Stats {
    /// The statistics of `xs` in their order (NaN for none), as numpy
    /// computes them: mean, then the population std about it.
    fn of(xs: &[f64]) -> Stats {
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        Stats {
            mean,
            std: (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt(),
            min: xs.iter().copied().reduce(f64::min).unwrap_or(f64::NAN),
            max: xs.iter().copied().reduce(f64::max).unwrap_or(f64::NAN),
        }
    }
}

/// Each episode's return (its rewards summed in row order) and length, in
/// episode order: one pass, so the same file gives the same bits (a
/// polars group-by's partial sums and their order vary from run to run).
fn per_episode(df: &DataFrame) -> Result<(Vec<f64>, Vec<f64>)> {
    let mut by = std::collections::BTreeMap::<u32, (f64, f64)>::new();
    let episode = df.column("episode")?.u32()?;
    let reward = df.column("reward")?.f32()?;
    for (e, r) in episode.iter().zip(reward.iter()) {
        if let (Some(e), Some(r)) = (e, r) {
            let ep = by.entry(e).or_default();
            ep.0 += f64::from(r);
            ep.1 += 1.0;
        }
    }
    Ok(by.into_values().unzip())
}

fn get_stats(df: &DataFrame, name: &str) -> Result<Stats> {
    let v = |s: &str| -> Result<f64> {
        let c = df.column(&format!("{name}/{s}"))?;
        Ok(c.f64()?.get(0).unwrap_or(f64::NAN))
    };
    Ok(Stats {
        mean: v("mean")?,
        std: v("std")?,
        min: v("min")?,
        max: v("max")?,
    })
}

/// Inspects a dataset file.
pub fn inspect(path: &Path) -> Result<Inspection> {
    let (arrow_schema, kv, _) = crate::io::parquet::read_metadata(path)?;
    let meta = match kv.get(METADATA_KEY) {
        Some(json) => Some(serde_json::from_str::<DatasetMeta>(json).map_err(|e| {
            Error::input(path, format!("metadata `{METADATA_KEY}` is not valid: {e}"))
        })?),
        None => None,
    };
    let dim = |name: &str| match arrow_schema
        .field_with_name(name)
        .map(|f| f.data_type().clone())
    {
        Ok(arrow::datatypes::DataType::FixedSizeList(_, n)) => Ok(n as usize),
        _ => Err(Error::input(
            path,
            format!("column `{name}` is missing or not a fixed-size list"),
        )),
    };
    let (obs_dim, act_dim) = (dim("obs")?, dim("action")?);
    let file = std::fs::File::open(path).map_err(|e| crate::io::Error::io(path, e))?;
    let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let df = ParquetReader::new(file).finish()?;
    let lf = df.clone().lazy();

    let mut exprs = vec![
        len().cast(DataType::UInt64).alias("transitions"),
        col("terminated")
            .sum()
            .cast(DataType::UInt64)
            .alias("terminated"),
        col("truncated")
            .sum()
            .cast(DataType::UInt64)
            .alias("truncated"),
        col("episode")
            .n_unique()
            .cast(DataType::UInt64)
            .alias("episodes"),
    ];
    for i in 0..obs_dim {
        exprs.extend(stats_exprs(
            col("obs").arr().get(lit(i as i64), false),
            &format!("obs{i}"),
        ));
    }
    for i in 0..act_dim {
        exprs.extend(stats_exprs(
            col("action").arr().get(lit(i as i64), false),
            &format!("action{i}"),
        ));
    }
    exprs.extend(stats_exprs(col("reward"), "reward"));
    let totals = lf.clone().select(exprs).collect()?;
    let count = |name: &str| -> Result<u64> { Ok(totals.column(name)?.u64()?.get(0).unwrap_or(0)) };

    let (returns, lengths) = per_episode(&df)?;
    let episode_return = Stats::of(&returns);
    let normalized_score = meta
        .as_ref()
        .and_then(|m| m.env.as_deref())
        .and_then(crate::sim::score::reference)
        .map(|r| r.normalize(episode_return.mean));
    Ok(Inspection {
        path: path.display().to_string(),
        bytes,
        schema: arrow_schema
            .fields()
            .iter()
            .map(|f| (f.name().clone(), f.data_type().to_string()))
            .collect(),
        meta,
        transitions: count("transitions")?,
        episodes: count("episodes")?,
        terminated: count("terminated")?,
        truncated: count("truncated")?,
        obs: (0..obs_dim)
            .map(|i| get_stats(&totals, &format!("obs{i}")))
            .collect::<Result<_>>()?,
        action: (0..act_dim)
            .map(|i| get_stats(&totals, &format!("action{i}")))
            .collect::<Result<_>>()?,
        reward: get_stats(&totals, "reward")?,
        episode_return,
        normalized_score,
        episode_length: Stats::of(&lengths),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-episode statistics are the same bits every time for the same
    /// file (a polars group-by gave three different last digits of the
    /// return's std in eight runs here), and they are numpy's.
    #[test]
    fn episode_statistics_are_reproducible_and_numpys() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/hopper-medium-replay.parquet");
        let first = inspect(&path).unwrap();
        assert!(first.episodes > 100);
        let bits = |i: &Inspection| {
            [&i.episode_return, &i.episode_length]
                .map(|s| [s.mean, s.std, s.min, s.max].map(f64::to_bits))
        };
        for _ in 0..7 {
            assert_eq!(bits(&inspect(&path).unwrap()), bits(&first));
        }
        let s = Stats::of(&[1.0, 2.0, 4.0, 9.0]);
        // numpy: mean 4.0, std 3.082207001484488 (ddof 0).
        assert_eq!((s.mean, s.min, s.max), (4.0, 1.0, 9.0));
        assert!((s.std - 3.082207001484488).abs() < 1e-15);
        assert!(Stats::of(&[]).mean.is_nan());
    }
}
