//! lvrep: offline reinforcement learning with latent variable representations
//! (LV-Rep, ICLR 2023) as a batch pipeline of cached stages. The binary in
//! `main.rs` is a thin CLI over this library; see DESIGN.md for the map.

pub mod cache;
pub mod cli;
pub mod dataset;
pub mod env;
pub mod io;
pub mod model;
pub mod optim;
pub mod penalty;
pub mod pipeline;
pub mod policy;
pub mod progress;
pub mod report;
pub mod sim;
pub mod stages;

/// The lvrep version recorded in datasets and cache keys.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// mimalloc instead of glibc's allocator, for the binary, the tests and the
/// benchmarks alike: decoding and writing run on different threads, and
/// glibc's arena locks (a block freed by another thread than the one that
/// allocated it) cost a fifth of an ingest's time in futex waits.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
