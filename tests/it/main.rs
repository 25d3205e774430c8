//! The integration tests, as one test binary: every test links the whole
//! crate (polars, arrow, burn, MuJoCo), so one binary instead of one per file
//! saves minutes of linking and gigabytes of disk. `pipeline_interrupt` stays
//! a binary of its own (its interrupt flag is process-wide).

mod common;

mod collect_evaluate;
mod env_parity;
mod fit_cli;
mod hdf5_readers;
mod ingest_cli;
mod online_cli;
mod penalty_cli;
mod pipeline_cache;
mod pipeline_cli;
mod quickstart;
mod train_cli;
