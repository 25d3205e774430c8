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
    let lf = df.lazy();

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

    let per_episode = lf
        .group_by([col("episode")])
        .agg([
            col("reward").cast(DataType::Float64).sum().alias("return"),
            len().alias("length"),
        ])
        .select(
            stats_exprs(col("return"), "return")
                .into_iter()
                .chain(stats_exprs(col("length"), "length"))
                .collect::<Vec<_>>(),
        )
        .collect()?;

    let episode_return = get_stats(&per_episode, "return")?;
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
        episode_length: get_stats(&per_episode, "length")?,
    })
}
