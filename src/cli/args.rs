//! The command line as clap sees it: flags close to what the user types.
//! Resolution into library specs happens in the command modules.

use std::num::NonZeroU64;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "lvrep",
    version,
    about = "Offline RL with latent variable representations (LV-Rep), as cached batch stages"
)]
pub struct Cli {
    #[command(flatten)]
    pub global: Global,
    #[command(subcommand)]
    pub command: Command,
}

/// Flags every command takes.
#[derive(Debug, Clone, Args)]
pub struct Global {
    /// Print only results and errors (no progress, no notes).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More log output on stderr (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Results as JSON Lines on stdout, each object with a "type" field.
    #[arg(long, global = true)]
    pub json: bool,
    /// Where stage outputs are cached.
    #[arg(
        long,
        global = true,
        env = "LVREP_CACHE_DIR",
        default_value = ".lvrep/cache"
    )]
    pub cache_dir: PathBuf,
    /// No progress on stderr (bars on a terminal, else a line a minute from long work).
    #[arg(long, global = true)]
    pub no_progress: bool,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Turn logs (MCAP, D4RL or Minari HDF5, lvrep Parquet) into a transition dataset (Parquet).
    Ingest(IngestArgs),
    /// Show a dataset's schema, metadata, counts and statistics.
    Inspect(InspectArgs),
    /// Run the stages a pipeline file names, reusing cached outputs.
    Run(RunArgs),
    /// Run a policy in a MuJoCo environment and log every step as MCAP (for `ingest`).
    Collect(CollectArgs),
    /// Measure a policy's return and D4RL normalised score in a MuJoCo environment.
    Evaluate(EvaluateArgs),
    /// Fit the latent variable model (LV-Rep) to a dataset by maximising the ELBO.
    Fit(FitArgs),
    /// Compute the pessimistic penalty b(s,a) = α φᵀΣ⁻¹φ of a fitted model over a dataset.
    Penalty(PenaltyArgs),
    /// Train a policy: penalised SAC on the model's features (LV-Rep), or behaviour cloning.
    Train(TrainArgs),
    /// Learn a policy by acting in a MuJoCo environment (SAC or online LV-Rep), with checkpoints and its replay buffer as a dataset; resumes a stopped run.
    Online(OnlineArgs),
    /// Write a dataset (Parquet) as an MCAP log in the transition layout, which `ingest` reads back to the same transitions.
    Export(ExportArgs),
    /// Run pipelines and compare their results with the committed baselines (reports/baseline/); `--update` rewrites them.
    Regress(RegressArgs),
}

#[derive(Debug, Args)]
pub struct IngestArgs {
    /// Input files (several are concatenated, episodes renumbered); glob patterns are expanded.
    #[arg(required = true)]
    pub inputs: Vec<String>,
    /// The dataset file to write.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Input format: auto, mcap, d4rl, minari, parquet.
    #[arg(long, default_value = "auto")]
    pub format: String,
    /// Stream-layout mapping (TOML) for MCAP logs with separate topics.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// The MCAP transition topic.
    #[arg(long)]
    pub topic: Option<String>,
    /// Drop steps with NaN or infinite values (counted) instead of failing.
    #[arg(long)]
    pub drop_nonfinite: bool,
    /// The environment id to record (e.g. Hopper-v5), overriding what the sources name.
    #[arg(long)]
    pub env: Option<String>,
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A dataset file written by `lvrep ingest`.
    pub dataset: PathBuf,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The pipeline file (pipelines/NAME.toml).
    pub pipeline: PathBuf,
    /// Say why each stage that runs is dirty.
    #[arg(long)]
    pub explain: bool,
    /// Rerun this stage even if cached (repeatable).
    #[arg(long, value_name = "STAGE")]
    pub force: Vec<String>,
    /// Where the report goes (default: reports/<pipeline name>).
    #[arg(long)]
    pub report_dir: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CollectArgs {
    /// The environment: HalfCheetah-v5, Hopper-v5, Walker2d-v5, Ant-v5.
    #[arg(long)]
    pub env: String,
    /// `random` (uniform in the action box) or a policy directory (config.json + actor.safetensors).
    #[arg(long)]
    pub policy: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Root seed: episode i runs on seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Std of Gaussian noise added to the policy's action, in [-1, 1] action units.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Sample actions from the policy's Gaussian instead of taking tanh(mean).
    #[arg(long)]
    pub stochastic: bool,
    /// Message encoding: json, protobuf or cdr.
    #[arg(long, default_value = "json")]
    pub encoding: String,
    /// The MCAP file to write.
    #[arg(short, long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// `random` or a policy directory (config.json + actor.safetensors).
    #[arg(long)]
    pub policy: String,
    /// The environment: HalfCheetah-v5, Hopper-v5, Walker2d-v5, Ant-v5.
    #[arg(long)]
    pub env: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Root seed: episode i runs on seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to write evaluate.json.
    #[arg(short, long, default_value = "evaluate.json")]
    pub out: PathBuf,
    /// Rerun even if the cache holds this evaluation.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct PenaltyArgs {
    #[command(subcommand)]
    pub query: Option<PenaltyCommand>,
    /// The dataset (Parquet, as `lvrep ingest` writes it).
    #[arg(long, required = true)]
    pub data: Option<PathBuf>,
    /// The model directory (as `lvrep fit` writes it).
    #[arg(long, required = true)]
    pub model: Option<PathBuf>,
    /// The penalty config (TOML, the fields of the `penalty` table of a `penalty` stage); defaults if left out.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The directory to write (penalty.safetensors, penalty.json, penalty.parquet, b_histogram.svg, the model).
    #[arg(short, long, required = true)]
    pub out: Option<PathBuf>,
    /// Also write φ(s,a) at every transition (features.parquet: episode, step, phi).
    #[arg(long)]
    pub export_features: bool,
    /// Recompute even if the cache holds this penalty.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Subcommand)]
pub enum PenaltyCommand {
    /// b(s,a) of a computed penalty at the (obs, action) rows of any dataset.
    Query(PenaltyQueryArgs),
}

#[derive(Debug, Args)]
pub struct PenaltyQueryArgs {
    /// A directory `lvrep penalty` wrote.
    #[arg(long)]
    pub penalty: PathBuf,
    /// The dataset whose rows to score (Parquet, in lvrep's schema).
    #[arg(long)]
    pub data: PathBuf,
    /// The Parquet file to write: episode, step, b.
    #[arg(short, long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct FitArgs {
    /// The dataset (Parquet, as `lvrep ingest` writes it).
    #[arg(long)]
    pub data: PathBuf,
    /// The model config (TOML, the fields of the `model` table of a `fit` stage); defaults if left out.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The model directory to write (model.json, model.safetensors, fit.json).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Refit even if the cache holds this model.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The dataset (Parquet, as `lvrep ingest` writes it).
    #[arg(long)]
    pub data: PathBuf,
    /// The penalty directory (as `lvrep penalty` writes it, with its model); not read by `--algo bc` or `sac`.
    #[arg(long)]
    pub penalty: Option<PathBuf>,
    /// The model directory; optional, checked to be the one the penalty was computed with.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The train config (TOML, the fields of the `train` table of a `train` stage); defaults if left out.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `lvrep_sac`, `bc` (behaviour cloning) or `sac` (SAC with the critic on (s, a), no penalty); overrides the config's `algo`.
    #[arg(long)]
    pub algo: Option<String>,
    /// The policy directory to write (config.json, actor.safetensors, best/, train.json, curve.csv, learning_curve.svg).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Retrain even if the cache holds this policy.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct OnlineArgs {
    /// The environment: HalfCheetah-v5, Hopper-v5, Walker2d-v5, Ant-v5.
    #[arg(long)]
    pub env: String,
    /// `sac` (plain soft actor-critic, critic on (s, a)) or `lvrep` (the paper's Algorithm 1: critic on the latent model's φ, UCB bonus); overrides the config's `algo`.
    #[arg(long)]
    pub algo: Option<String>,
    /// Environment steps; overrides the config's `steps` (default 300000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Root seed; overrides the config's `seed` (default 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// The online config (TOML, the fields of `OnlineConfig`); defaults if left out.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The run directory (checkpoints/, policy/, best/, replay.parquet, online.json, curve.csv); a directory holding this run resumes it.
    #[arg(short, long, required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Print the config this invocation resolves to (the `config` that online.json records: defaults, the TOML, the flags), as one JSON line, and exit without running.
    #[arg(long)]
    pub print_config: bool,
}

#[derive(Debug, Args)]
pub struct RegressArgs {
    /// Pipeline files (default: pipelines/ci-*.toml).
    pub pipelines: Vec<PathBuf>,
    /// Where the baselines are (one `<pipeline name>.json` each).
    #[arg(long, default_value = "reports/baseline")]
    pub baseline_dir: PathBuf,
    /// Write the run's results as the new baselines (keeping their tolerances) instead of checking.
    #[arg(long)]
    pub update: bool,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The dataset (Parquet, as `lvrep ingest` writes it).
    #[arg(long)]
    pub data: PathBuf,
    /// The MCAP file to write.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Message encoding: json, protobuf or cdr.
    #[arg(long, default_value = "json")]
    pub encoding: String,
    /// Write every N-th episode only (the first, the (N+1)-th, ...), whole;
    /// 1 writes them all.
    #[arg(long, default_value_t = NonZeroU64::MIN, value_name = "N")]
    pub episode_stride: NonZeroU64,
}
