//! What an online run keeps on disk: `run.json` (the env and config the
//! directory belongs to), the checkpoints (policy, replay buffer, and in
//! `state/` the learner's weights, its Adam moments, the generators'
//! positions and the curve so far) and, at the end, the summary files.
//!
//! The Adam moments are burn's optimiser records, keyed by parameter id, so
//! the networks get fixed ids ([`with_ids`]) that a resumed run gives them
//! again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use super::{
    BEST_DIR, CHECKPOINTS_DIR, CURVE_FILE, Error, OnlineConfig, OnlineReport, OnlineRow, PLOT_FILE,
    POLICY_DIR, REPLAY_FILE, REPORT_FILE, Result, Run, Window, stream,
};
use crate::cache::lock::EntryLock;
use crate::env::EnvId;
use crate::policy::format;
use crate::policy::train::EvalPoint;

/// The file naming the run a directory holds.
pub const RUN_FILE: &str = "run.json";
/// Inside a checkpoint: what a resume reads.
const STATE_DIR: &str = "state";
const STATE_FILE: &str = "state.json";
const LEARNER_FILE: &str = "learner.safetensors";
const OPTIMISERS: [&str; 4] = ["actor", "critic", "alpha", "latent"];
/// The `format_version` of `state.json`.
const FORMAT_VERSION: u32 = 1;

/// First parameter ids of the actor, the critics and log α.
pub const ACTOR_IDS: u64 = 1 << 40;
pub const CRITIC_IDS: u64 = 2 << 40;
pub const ALPHA_IDS: u64 = 3 << 40;
pub const LATENT_IDS: u64 = 4 << 40;

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunFile {
    env: String,
    config: OnlineConfig,
}

/// `state/state.json`.
#[derive(Debug, Serialize, Deserialize)]
struct Saved {
    format_version: u32,
    step: u64,
    episode: u32,
    seconds: f64,
    /// Word positions of the explore, reset, batch and noise generators.
    rng_positions: [String; 4],
    window: Window,
    curve: Vec<OnlineRow>,
    /// The best evaluation (its policy is `state/best/`).
    best: Option<(u64, EvalPoint)>,
    /// `lvrep` after learning started: the latent generator's word position.
    #[serde(default)]
    latent_rng: Option<String>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::OutDir {
        path: path.to_path_buf(),
        msg: format!("does not read: {e}"),
    })
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::OutDir {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    bytes.push(b'\n');
    crate::io::write_atomic(path, &bytes).map_err(|(path, source)| Error::Io { path, source })
}

/// The lock a running run holds in its directory.
const LOCK_FILE: &str = "run.lock";

/// Takes `out` for this run: writes `run.json` into a new or empty
/// directory, accepts one that holds the same run (its `steps` may differ:
/// a run is continued to more steps, or resumed to fewer than it was
/// planned for if it has not passed them), refuses anything else. The
/// returned lock keeps a second `lvrep online` out of the directory while
/// this one runs; under it, what a killed run left half-written is removed.
pub fn claim(out: &Path, env: EnvId, config: &OnlineConfig) -> Result<EntryLock> {
    check_run_file(out, env, config)?;
    let path = out.join(LOCK_FILE);
    let lock = EntryLock::try_acquire(&path)
        .map_err(|e| Error::OutDir {
            path: path.clone(),
            msg: e.to_string(),
        })?
        .ok_or_else(|| Error::OutDir {
            path: out.to_path_buf(),
            msg: "another `lvrep online` is running in this directory".into(),
        })?;
    let dir = out.join(CHECKPOINTS_DIR);
    if dir.exists() {
        for entry in std::fs::read_dir(&dir).map_err(Error::io(&dir))? {
            let entry = entry.map_err(Error::io(&dir))?;
            if entry
                .file_name()
                .to_string_lossy()
                .starts_with(".lvrep-tmp-")
            {
                let p = entry.path();
                std::fs::remove_dir_all(&p).map_err(Error::io(&p))?;
            }
        }
    }
    Ok(lock)
}

fn check_run_file(out: &Path, env: EnvId, config: &OnlineConfig) -> Result<()> {
    let mine = RunFile {
        env: env.to_string(),
        config: config.clone(),
    };
    let file = out.join(RUN_FILE);
    if file.exists() {
        let mut theirs: RunFile = read_json(&file)?;
        // More (or fewer) steps continue the same run.
        theirs.config.steps = config.steps;
        if theirs != mine {
            let a = serde_json::to_value(&theirs).unwrap_or_default();
            let b = serde_json::to_value(&mine).unwrap_or_default();
            let fields: Vec<String> = ["env"]
                .iter()
                .filter(|k| a[**k] != b[**k])
                .map(|k| k.to_string())
                .chain(
                    a["config"]
                        .as_object()
                        .into_iter()
                        .flatten()
                        .filter(|(k, v)| b["config"][k.as_str()] != **v)
                        .map(|(k, _)| k.clone()),
                )
                .collect();
            return Err(Error::OutDir {
                path: out.to_path_buf(),
                msg: format!(
                    "holds an online run with another {} ({}); give another --out to start a new run",
                    if fields.len() == 1 {
                        "setting"
                    } else {
                        "settings"
                    },
                    fields.join(", ")
                ),
            });
        }
        if let Some(dir) = latest(out)?
            && let Some(step) = checkpoint_step(&dir)
            && step > config.steps
        {
            return Err(Error::OutDir {
                path: out.to_path_buf(),
                msg: format!(
                    "holds this run up to step {step}, past the {} steps asked for",
                    config.steps
                ),
            });
        }
        return write_json(&file, &mine);
    }
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(Error::io(out))?;
        if entries.next().is_some() {
            return Err(Error::OutDir {
                path: out.to_path_buf(),
                msg: format!("is not empty and holds no {RUN_FILE}: not an online run directory"),
            });
        }
    }
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    write_json(&file, &mine)
}

fn checkpoint_name(step: u64) -> String {
    format!("step-{step:09}")
}

/// The step a checkpoint directory's name says.
fn checkpoint_step(dir: &Path) -> Option<u64> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("step-")?
        .parse()
        .ok()
}

/// The last complete checkpoint of `out`, if any.
pub fn latest(out: &Path) -> Result<Option<PathBuf>> {
    let dir = out.join(CHECKPOINTS_DIR);
    if !dir.exists() {
        return Ok(None);
    }
    let mut best: Option<(u64, PathBuf)> = None;
    for entry in std::fs::read_dir(&dir).map_err(Error::io(&dir))? {
        let entry = entry.map_err(Error::io(&dir))?;
        let path = entry.path();
        let Some(step) = checkpoint_step(&path) else {
            continue;
        };
        if path.join(STATE_DIR).join(STATE_FILE).exists()
            && best.as_ref().is_none_or(|b| step > b.0)
        {
            best = Some((step, path));
        }
    }
    Ok(best.map(|b| b.1))
}

/// Gives every parameter of `module` the id `base + i` in visiting order.
pub fn with_ids<M: Module>(module: M, base: u64) -> M {
    struct Ids(u64);
    impl ModuleMapper for Ids {
        fn map_float<const D: usize>(&mut self, mut p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            p.id = ParamId::from(self.0);
            self.0 += 1;
            p
        }
    }
    module.map(&mut Ids(base))
}

/// A module's parameters in visiting order: shape and values.
type Parameters = Vec<(Vec<usize>, Vec<f32>)>;

/// A module's parameters in visiting order.
fn parameters<M: Module>(module: &M) -> Parameters {
    struct Collect(Parameters);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let t = p.val();
            let shape = t.dims().to_vec();
            // A tensor that does not read is left empty; `save` refuses it.
            let values = crate::model::net::read(t).unwrap_or_default();
            self.0.push((shape, values));
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}

/// `module` with its parameters' values replaced, in visiting order (ids
/// and gradient state kept); an error names the first that does not fit.
fn load_parameters<M: Module>(module: M, values: Parameters, what: &str, path: &Path) -> Result<M> {
    struct Load {
        values: std::vec::IntoIter<(Vec<usize>, Vec<f32>)>,
        error: Option<String>,
        i: usize,
    }
    impl ModuleMapper for Load {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let i = self.i;
            self.i += 1;
            let Some((shape, data)) = self.values.next() else {
                self.error
                    .get_or_insert(format!("parameter {i} is missing"));
                return p;
            };
            p.map(|t| {
                if t.dims().as_slice() != shape.as_slice() {
                    self.error.get_or_insert(format!(
                        "parameter {i} has shape {shape:?}, the network {:?}",
                        t.dims()
                    ));
                    return t;
                }
                let loaded = Tensor::from_data(TensorData::new(data, shape), &t.device());
                if t.is_require_grad() {
                    loaded.require_grad()
                } else {
                    loaded
                }
            })
        }
    }
    let n = values.len();
    let mut l = Load {
        values: values.into_iter(),
        error: None,
        i: 0,
    };
    let module = module.map(&mut l);
    if l.error.is_none() && l.i != n {
        l.error = Some(format!("{n} parameters, the network has {}", l.i));
    }
    match l.error {
        Some(msg) => Err(Error::OutDir {
            path: path.to_path_buf(),
            msg: format!("{what}: {msg}"),
        }),
        None => Ok(module),
    }
}

/// The learner's networks, in file order (with the latent model's, once
/// `lvrep` has one).
fn networks(run: &Run<'_>) -> Vec<(&'static str, Parameters)> {
    let mut v = vec![
        ("actor", parameters(&run.actor)),
        ("critics", parameters(&run.sac.critics)),
        ("target", parameters(&run.sac.target)),
        ("log_alpha", parameters(&run.sac.log_alpha)),
    ];
    if let Some(l) = &run.latent {
        v.push(("latent_online", parameters(&l.trainer.online)));
        v.push(("latent_target", parameters(&l.trainer.target)));
    }
    v
}

/// The optimiser of `name`, if the run has it.
fn optimiser<'r>(run: &'r mut Run<'_>, name: &str) -> Option<&'r mut ModuleOptimizer> {
    match name {
        "actor" => Some(&mut run.sac.actor_opt),
        "critic" => Some(&mut run.sac.critic_opt),
        "alpha" => Some(&mut run.sac.alpha_opt),
        _ => run.latent.as_mut().map(|l| &mut l.trainer.optim),
    }
}

fn record_error<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::OutDir {
        path: path.to_path_buf(),
        msg: format!("optimiser state: {e}"),
    }
}

/// Writes the checkpoint of `run` at its step (whole or not at all).
pub fn save(out: &Path, run: &Run<'_>, seconds: f64) -> Result<()> {
    let dir = out.join(CHECKPOINTS_DIR);
    std::fs::create_dir_all(&dir).map_err(Error::io(&dir))?;
    let tmp = tempfile::Builder::new()
        .prefix(".lvrep-tmp-")
        .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o777))
        .tempdir_in(&dir)
        .map_err(Error::io(&dir))?;
    let at = tmp.path();
    format::write_into(at, &run.frame.config, &run.actor.tensors()?)?;
    crate::dataset::parquet::write(&at.join(REPLAY_FILE), &run.meta(), run.buffer.clone())?;

    let state = at.join(STATE_DIR);
    std::fs::create_dir(&state).map_err(Error::io(&state))?;
    let p = state.join(LEARNER_FILE);
    let mut named = Vec::new();
    for (what, params) in networks(run) {
        for (i, (shape, values)) in params.into_iter().enumerate() {
            if values.len() != shape.iter().product::<usize>() {
                return Err(Error::OutDir {
                    path: p,
                    msg: format!("{what}.{i} could not be read from the network"),
                });
            }
            named.push((format!("{what}.{i}"), shape, values));
        }
    }
    let bytes = crate::io::tensors::encode_f32(
        named
            .iter()
            .map(|(n, shape, v)| (n.as_str(), shape.as_slice(), v.as_slice())),
    )
    .map_err(|msg| Error::OutDir {
        path: p.clone(),
        msg,
    })?;
    std::fs::write(&p, bytes).map_err(Error::io(&p))?;
    let optimisers = [
        Some(&run.sac.actor_opt),
        Some(&run.sac.critic_opt),
        Some(&run.sac.alpha_opt),
        run.latent.as_ref().map(|l| &l.trainer.optim),
    ];
    for (name, opt) in OPTIMISERS.iter().zip(optimisers) {
        if let Some(opt) = opt {
            let p = state.join(format!("optim-{name}.bpk"));
            opt.to_record().save(&p).map_err(record_error(&p))?;
        }
    }
    if let Some(b) = &run.best {
        format::save(&state.join(BEST_DIR), &b.config, &b.tensors)?;
    }
    let r = &run.rngs;
    let saved = Saved {
        format_version: FORMAT_VERSION,
        step: run.step,
        episode: run.episode,
        seconds,
        rng_positions: [&r.explore, &r.reset, &r.batch, &r.noise]
            .map(|g| g.get_word_pos().to_string()),
        window: run.window.clone(),
        curve: run.curve.clone(),
        best: run.best.as_ref().and_then(|b| b.eval.map(|e| (b.step, e))),
        latent_rng: run
            .latent
            .as_ref()
            .map(|l| l.trainer.rng.get_word_pos().to_string()),
    };
    write_json(&state.join(STATE_FILE), &saved)?;
    let target = dir.join(checkpoint_name(run.step));
    if target.exists() {
        // A checkpoint of this step from a run killed before it recorded
        // more: the same bits, replaced whole.
        std::fs::remove_dir_all(&target).map_err(Error::io(&target))?;
    }
    let staged = tmp.keep();
    std::fs::rename(&staged, &target).map_err(|e| {
        let _ = std::fs::remove_dir_all(&staged);
        Error::io(&target)(e)
    })
}

/// Restores `run` from the checkpoint directory `dir`.
pub fn load(dir: &Path, run: &mut Run<'_>) -> Result<()> {
    let state = dir.join(STATE_DIR);
    let saved: Saved = read_json(&state.join(STATE_FILE))?;
    let bad = |path: &Path, msg: String| Error::OutDir {
        path: path.to_path_buf(),
        msg,
    };
    if saved.format_version != FORMAT_VERSION {
        return Err(bad(
            &state.join(STATE_FILE),
            format!(
                "format_version {} (this lvrep reads {FORMAT_VERSION})",
                saved.format_version
            ),
        ));
    }
    let (_, buffer) = crate::dataset::parquet::load(&dir.join(REPLAY_FILE))?;
    if buffer.len() as u64 != saved.step {
        return Err(bad(
            &dir.join(REPLAY_FILE),
            format!(
                "{} transitions, the checkpoint is at step {}",
                buffer.len(),
                saved.step
            ),
        ));
    }
    run.not_done = crate::policy::train::not_done(&buffer.terminated);
    run.buffer = buffer;

    if saved.latent_rng.is_some() {
        run.latent = Some(super::Latent::start(
            run.config,
            &run.spec,
            &run.buffer,
            &run.device,
        )?);
    }
    let p = state.join(LEARNER_FILE);
    let bytes = std::fs::read(&p).map_err(Error::io(&p))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(&p, e.to_string()))?;
    let mut groups: BTreeMap<&str, Parameters> = BTreeMap::new();
    for (what, params) in networks(run) {
        let mut values = Vec::with_capacity(params.len());
        for i in 0..params.len() {
            let name = format!("{what}.{i}");
            let t = st
                .tensor(&name)
                .map_err(|e| bad(&p, format!("{name}: {e}")))?;
            let v = crate::io::tensors::finite_f32(&name, &t).map_err(|msg| bad(&p, msg))?;
            values.push((t.shape().to_vec(), v));
        }
        groups.insert(what, values);
    }
    let mut take = |k: &str| groups.remove(k).unwrap_or_default();
    run.actor = load_parameters(run.actor.clone(), take("actor"), "actor", &p)?;
    run.sac.critics = load_parameters(run.sac.critics.clone(), take("critics"), "critics", &p)?;
    run.sac.target = load_parameters(run.sac.target.clone(), take("target"), "target", &p)?;
    run.sac.log_alpha = load_parameters(
        run.sac.log_alpha.clone(),
        take("log_alpha"),
        "log_alpha",
        &p,
    )?;
    if let Some(l) = run.latent.as_mut() {
        let t = &mut l.trainer;
        t.online = load_parameters(t.online.clone(), take("latent_online"), "latent_online", &p)?;
        t.target = load_parameters(t.target.clone(), take("latent_target"), "latent_target", &p)?;
    }
    for name in OPTIMISERS {
        let p = state.join(format!("optim-{name}.bpk"));
        let Some(opt) = optimiser(run, name) else {
            continue;
        };
        let record = OptimizerRecord::load(&p).map_err(record_error(&p))?;
        *opt = opt.clone().load_record(record);
    }

    // A generator of the run's seed, at its saved position in `stream`.
    let seed = run.config.seed;
    let rng_at = |stream: u64, pos: &str| -> Result<ChaCha8Rng> {
        let pos = pos
            .parse::<u128>()
            .map_err(|_| bad(&state.join(STATE_FILE), format!("rng position `{pos}`")))?;
        let mut r = crate::policy::train::rng(seed, stream);
        r.set_word_pos(pos);
        Ok(r)
    };
    let [e, r, b, n] = &saved.rng_positions;
    run.rngs.explore = rng_at(stream::EXPLORE, e)?;
    run.rngs.reset = rng_at(stream::RESET, r)?;
    run.rngs.batch = rng_at(stream::BATCH, b)?;
    run.rngs.noise = rng_at(stream::NOISE, n)?;
    if let (Some(l), Some(pos)) = (run.latent.as_mut(), &saved.latent_rng) {
        l.trainer.rng = rng_at(stream::LATENT, pos)?;
        // The checkpoint refreshed Σ from this target network (module docs).
        l.refresh(&run.buffer, &run.device)?;
    }
    run.best = match saved.best {
        Some((step, eval)) => {
            let files = format::load(&state.join(BEST_DIR))?;
            Some(crate::policy::train::Snapshot {
                step,
                config: files.config,
                tensors: files.tensors,
                eval: Some(eval),
            })
        }
        None => None,
    };
    run.step = saved.step;
    run.episode = saved.episode;
    run.episode_step = 0;
    run.episode_return = 0.0;
    run.window = saved.window;
    run.curve = saved.curve;
    run.seconds_before = saved.seconds;
    Ok(())
}

/// The summary files of a finished run: `policy/`, `best/` and
/// `replay.parquet` (links to, or copies of, the last checkpoint's), the
/// report, the curve.
pub fn finish(out: &Path, run: &Run<'_>, report: &OnlineReport) -> Result<()> {
    let last = out.join(CHECKPOINTS_DIR).join(checkpoint_name(run.step));
    let place = |from: &Path, to: &Path| -> Result<()> {
        if to.exists() {
            std::fs::remove_file(to).map_err(Error::io(to))?;
        }
        std::fs::hard_link(from, to)
            .or_else(|_| std::fs::copy(from, to).map(|_| ()))
            .map_err(Error::io(to))
    };
    place(&last.join(REPLAY_FILE), &out.join(REPLAY_FILE))?;
    for (name, from) in [
        (POLICY_DIR, last.clone()),
        (BEST_DIR, last.join(STATE_DIR).join(BEST_DIR)),
    ] {
        let to = out.join(name);
        if !from.join(format::CONFIG_FILE).exists() {
            continue;
        }
        std::fs::create_dir_all(&to).map_err(Error::io(&to))?;
        for f in [format::CONFIG_FILE, format::WEIGHTS_FILE] {
            place(&from.join(f), &to.join(f))?;
        }
    }
    write_json(&out.join(REPORT_FILE), report)?;
    let p = out.join(CURVE_FILE);
    std::fs::write(&p, curve_csv(&report.curve)).map_err(Error::io(&p))?;
    let series = |f: fn(&OnlineRow) -> Option<f64>| -> Vec<(f64, f64)> {
        report
            .curve
            .iter()
            .filter_map(|r| f(r).map(|y| (r.step as f64, y)))
            .collect()
    };
    let scored = report
        .curve
        .iter()
        .any(|r| r.eval.normalized_score.is_some());
    let (eval, y) = if scored {
        (series(|r| r.eval.normalized_score), "D4RL normalised score")
    } else {
        (series(|r| Some(r.eval.return_mean)), "return")
    };
    if let Ok(svg) = crate::report::plot::lines_svg(
        &[("evaluation", eval)],
        "online learning curve",
        "environment step",
        y,
    ) {
        let p = out.join(PLOT_FILE);
        std::fs::write(&p, svg).map_err(Error::io(&p))?;
    }
    Ok(())
}

/// The curve as CSV; empty cells where a value does not apply.
fn curve_csv(curve: &[OnlineRow]) -> String {
    let mut s = String::from(
        "step,seconds,episodes,train_return,critic_loss,actor_loss,alpha,q_mean,eval_return,eval_return_std,eval_score\n",
    );
    let f = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
    for r in curve {
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            r.step,
            r.seconds,
            r.episodes,
            f(r.train_return),
            f(r.critic_loss),
            f(r.actor_loss),
            f(r.alpha),
            f(r.q_mean),
            r.eval.return_mean,
            r.eval.return_std,
            f(r.eval.normalized_score),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::train::nets::Critics;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn ids<M: Module>(m: &M) -> Vec<u64> {
        struct Ids(Vec<u64>);
        impl ModuleVisitor for Ids {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                self.0.push(p.id.val());
            }
        }
        let mut v = Ids(Vec::new());
        m.visit(&mut v);
        v.0
    }

    #[test]
    fn parameters_load_into_another_network_keeping_its_ids() {
        let d = crate::model::inference_device().autodiff();
        let net = |seed| {
            with_ids(
                Critics::on_input(5, &[4], &mut ChaCha8Rng::seed_from_u64(seed), &d),
                CRITIC_IDS,
            )
        };
        let (a, b) = (net(1), net(2));
        // Two critics × (2 layers × weight and bias).
        assert_eq!(ids(&a), (0..8).map(|i| CRITIC_IDS + i).collect::<Vec<_>>());
        let pa = parameters(&a);
        assert_ne!(pa, parameters(&b));
        let b = load_parameters(b, pa.clone(), "critics", Path::new("x")).unwrap();
        assert_eq!(parameters(&b), pa);
        assert_eq!(ids(&b), ids(&a));

        let other = Critics::on_input(6, &[4], &mut ChaCha8Rng::seed_from_u64(3), &d);
        let e = load_parameters(other, pa.clone(), "critics", Path::new("x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("critics: parameter 0 has shape"), "{e}");
        let e = load_parameters(net(4), pa[..7].to_vec(), "critics", Path::new("x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("parameter 7 is missing"), "{e}");
    }
}
