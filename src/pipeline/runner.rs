//! Running stages through the cache. [`plan`] builds each stage with the
//! caller's factory and orders them topologically over their upstreams
//! (ties broken by file order); [`run`] then, stage by stage, computes the
//! key (config, input content, upstream keys), reuses the entry when it
//! exists, and otherwise runs the stage into a temporary entry under the
//! entry's lock and renames it into place. [`run_stage`] is the same step
//! for one stage, for the stand-alone commands.
//!
//! Keys depend on upstream keys, not upstream output bytes, so a forced
//! rerun of a stage leaves its downstream stages reused: a stage is pure, so
//! the same key means the same output.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use serde_json::Value;

use super::{Error, Result, Spec};
use crate::cache::{Cache, InputHash, KeyParts, Lookup, Record, UpstreamKey};
use crate::progress::{self, Progress};
use crate::stages::{Context, Stage};

/// Builds a stage from its kind, its name, its config (without `kind`) and
/// the pipeline's environment; an unknown kind or key is an error.
pub type Factory<'a> = dyn Fn(&str, &str, &toml::Table, &StageEnv) -> Result<Box<dyn Stage>, crate::stages::Error>
    + 'a;

/// What every stage of a pipeline shares.
#[derive(Debug, Clone, PartialEq)]
pub struct StageEnv {
    /// Where relative paths in the config are resolved (the directory
    /// holding the pipeline file).
    pub root: PathBuf,
    /// The pipeline's root seed. A stage that draws random numbers derives
    /// its seed from this and puts it in its `key_config`; the runner does
    /// not add it to keys itself, so seed-free stages (ingest) are not made
    /// dirty by a seed change.
    pub seed: u64,
}

#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub cache_dir: PathBuf,
    /// Fill [`StageOutcome::why`] for the stages that run.
    pub explain: bool,
    /// Stage names to rerun even if cached.
    pub force: Vec<String>,
}

/// What happened to one stage.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutcome {
    pub name: String,
    pub kind: String,
    pub key: String,
    /// The finished entry holding the stage's outputs.
    pub dir: PathBuf,
    pub reused: bool,
    /// Why the stage ran (with `explain`); empty when reused.
    pub why: Vec<String>,
    pub summary: Value,
    /// Wall time this stage took in this run, input hashing included (near
    /// zero when reused).
    pub seconds: f64,
}

pub enum Event<'a> {
    /// A stage is about to run (it was not reused).
    Started { name: &'a str, why: &'a [String] },
    /// A stage was reused or has run.
    Finished(&'a StageOutcome),
}

/// A stage built from the spec, ready to run.
pub struct PlannedStage {
    pub name: String,
    pub stage: Box<dyn Stage>,
}

/// The stages of a pipeline in run order.
pub struct Plan {
    pub pipeline: String,
    pub root: PathBuf,
    pub stages: Vec<PlannedStage>,
}

/// Builds every stage and orders them; all spec errors (unknown kind or
/// key, unknown upstream, cycle) surface here, before anything runs.
pub fn plan(spec: &Spec, factory: &Factory<'_>) -> Result<Plan> {
    let env = StageEnv {
        root: spec.root(),
        seed: spec.seed,
    };
    let mut built = Vec::with_capacity(spec.stages.len());
    for s in &spec.stages {
        let stage =
            factory(&s.kind, &s.name, &s.config, &env).map_err(|source| Error::Factory {
                path: spec.path.clone(),
                stage: s.name.clone(),
                source,
            })?;
        built.push(PlannedStage {
            name: s.name.clone(),
            stage,
        });
    }

    let deps: Vec<Vec<usize>> = built
        .iter()
        .map(|p| {
            p.stage
                .upstream()
                .iter()
                .map(|u| {
                    built.iter().position(|q| &q.name == u).ok_or_else(|| {
                        Error::stage_spec(
                            &spec.path,
                            &p.name,
                            format!("unknown upstream stage `{u}`"),
                        )
                    })
                })
                .collect::<Result<Vec<usize>>>()
        })
        .collect::<Result<_>>()?;

    // Kahn's algorithm, always taking the earliest ready stage in file
    // order, so independent stages run in the order the file lists them.
    let n = built.len();
    let mut placed = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let ready = (0..n).find(|&i| !placed[i] && deps[i].iter().all(|&d| placed[d]));
        match ready {
            Some(i) => {
                placed[i] = true;
                order.push(i);
            }
            None => {
                let cycle = find_cycle(&deps, &placed)
                    .into_iter()
                    .map(|i| built[i].name.clone())
                    .collect();
                return Err(Error::Cycle {
                    path: spec.path.clone(),
                    cycle,
                });
            }
        }
    }

    let mut slots: Vec<Option<PlannedStage>> = built.into_iter().map(Some).collect();
    let stages = order.into_iter().filter_map(|i| slots[i].take()).collect();
    Ok(Plan {
        pipeline: spec.name.clone(),
        root: env.root,
        stages,
    })
}

/// A cycle among the unplaced stages, as a path that returns to its start
/// (`a → b → a`). Every unplaced stage has an unplaced dependency (else it
/// would be ready), so following those must revisit a stage.
fn find_cycle(deps: &[Vec<usize>], placed: &[bool]) -> Vec<usize> {
    let Some(start) = (0..deps.len()).find(|&i| !placed[i]) else {
        return Vec::new();
    };
    let mut path = vec![start];
    let mut cur = start;
    loop {
        let Some(&next) = deps[cur].iter().find(|&&d| !placed[d]) else {
            return path;
        };
        if let Some(pos) = path.iter().position(|&p| p == next) {
            let mut cycle = path.split_off(pos);
            cycle.push(next);
            // Dependencies point upstream; show the cycle in data-flow order.
            cycle.reverse();
            return cycle;
        }
        path.push(next);
        cur = next;
    }
}

/// Runs a pipeline: every stage in order, reusing cached entries, stopping
/// at the first failure or when the process is interrupted.
pub fn run(
    spec: &Spec,
    factory: &Factory<'_>,
    opts: &RunOptions,
    progress: &dyn Progress,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Vec<StageOutcome>> {
    let plan = plan(spec, factory)?;
    for f in &opts.force {
        if !plan.stages.iter().any(|s| &s.name == f) {
            return Err(Error::Spec {
                path: spec.path.clone(),
                msg: format!("--force: no stage named `{f}`"),
            });
        }
    }
    let cache = Cache::open(&opts.cache_dir).map_err(|source| Error::Cache {
        stage: None,
        source,
    })?;
    let mut done: Vec<StageOutcome> = Vec::with_capacity(plan.stages.len());
    for p in &plan.stages {
        if progress::interrupted() {
            return Err(Error::Interrupted);
        }
        let job = StageJob {
            pipeline: &plan.pipeline,
            name: &p.name,
            stage: p.stage.as_ref(),
            root: &plan.root,
            force: opts.force.contains(&p.name),
            explain: opts.explain,
        };
        let outcome = run_stage(&cache, &job, &done, progress, on_event)?;
        done.push(outcome);
    }
    Ok(done)
}

/// One stage to run through the cache.
pub struct StageJob<'a> {
    /// Names the `--explain` memory (`<cache>/last/<pipeline>/<stage>.json`);
    /// a stand-alone command passes its own name.
    pub pipeline: &'a str,
    pub name: &'a str,
    pub stage: &'a dyn Stage,
    /// Where relative input paths are resolved.
    pub root: &'a Path,
    /// Rerun even if an entry exists (and replace it).
    pub force: bool,
    pub explain: bool,
}

/// Runs one stage through the cache: reuses its entry if there is one,
/// otherwise runs it under the entry's lock (so a concurrent run of the same
/// stage waits and then reuses this one's result). `upstream` holds the
/// outcomes of (at least) the stages it names as upstream.
pub fn run_stage(
    cache: &Cache,
    job: &StageJob<'_>,
    upstream: &[StageOutcome],
    progress: &dyn Progress,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<StageOutcome> {
    let t0 = Instant::now();
    let cache_err = |source| Error::Cache {
        stage: Some(job.name.to_string()),
        source,
    };

    let mut up_keys = Vec::new();
    let mut up_dirs = BTreeMap::new();
    for name in job.stage.upstream() {
        let o = upstream
            .iter()
            .find(|o| o.name == name)
            .ok_or_else(|| Error::MissingUpstream {
                stage: job.name.to_string(),
                upstream: name.clone(),
            })?;
        up_keys.push(UpstreamKey {
            name: name.clone(),
            key: o.key.clone(),
        });
        up_dirs.insert(name, o.dir.clone());
    }
    let mut inputs = Vec::new();
    for given in job.stage.external_inputs() {
        let resolved = if given.is_absolute() {
            given.clone()
        } else {
            job.root.join(&given)
        };
        let sha256 = cache.hash_input(&resolved, progress).map_err(cache_err)?;
        inputs.push(InputHash {
            path: shown_path(&given, job.root),
            sha256,
        });
    }
    let parts = KeyParts {
        kind: job.stage.kind().to_string(),
        version: crate::VERSION.to_string(),
        revision: job.stage.revision(),
        config: job.stage.key_config(),
        inputs,
        upstream: up_keys,
    };
    let key = parts.key();

    let reused = |record: &Record| -> Result<StageOutcome> {
        cache
            .remember(job.pipeline, job.name, &parts)
            .map_err(cache_err)?;
        Ok(StageOutcome {
            name: job.name.to_string(),
            kind: parts.kind.clone(),
            key: key.clone(),
            dir: cache.entry_dir(&key),
            reused: true,
            why: Vec::new(),
            summary: record.summary.clone(),
            seconds: t0.elapsed().as_secs_f64(),
        })
    };

    // Finished entries never change, so a hit needs no lock.
    if !job.force
        && let Lookup::Hit(record) = cache.lookup(&key)
    {
        let outcome = reused(&record)?;
        on_event(Event::Finished(&outcome));
        return Ok(outcome);
    }

    let _lock = cache.lock(&key).map_err(cache_err)?;
    // Another process may have made the entry while we waited for the lock.
    let found = cache.lookup(&key);
    if !job.force
        && let Lookup::Hit(record) = &found
    {
        let outcome = reused(record)?;
        on_event(Event::Finished(&outcome));
        return Ok(outcome);
    }

    let why = if job.explain {
        reasons(
            cache.last(job.pipeline, job.name).as_ref(),
            &parts,
            &found,
            job.force,
        )
    } else {
        Vec::new()
    };
    on_event(Event::Started {
        name: job.name,
        why: &why,
    });

    let pending = cache.begin(&key).map_err(cache_err)?;
    let ctx = Context {
        out_dir: pending.path(),
        upstream: &up_dirs,
        root: job.root,
        progress,
    };
    let started = SystemTime::now();
    let t_run = Instant::now();
    // On error `pending` drops here and takes the partial output with it.
    let summary = job.stage.run(&ctx).map_err(|source| Error::Run {
        stage: job.name.to_string(),
        source,
    })?;
    let record = Record::new(
        job.pipeline,
        job.name,
        &parts,
        started,
        t_run.elapsed().as_secs_f64(),
        summary,
    );
    let dir = pending.commit(&record).map_err(cache_err)?;
    // Remembered only once the entry exists, so a failed run is explained
    // next time against the last good one ("config x changed"), not as a
    // cleared cache.
    cache
        .remember(job.pipeline, job.name, &parts)
        .map_err(cache_err)?;

    let outcome = StageOutcome {
        name: job.name.to_string(),
        kind: parts.kind.clone(),
        key,
        dir,
        reused: false,
        why,
        summary: record.summary,
        seconds: t0.elapsed().as_secs_f64(),
    };
    on_event(Event::Finished(&outcome));
    Ok(outcome)
}

/// Why a stage with components `cur` has to run.
fn reasons(prev: Option<&KeyParts>, cur: &KeyParts, found: &Lookup, force: bool) -> Vec<String> {
    let mut why = Vec::new();
    if force {
        why.push("forced (--force)".to_string());
    }
    match found {
        Lookup::Hit(_) => return why,
        Lookup::Damaged(msg) => {
            why.push(format!("cached entry damaged ({msg})"));
            return why;
        }
        Lookup::Missing => {}
    }
    match prev {
        None => why.push("no cached output (first run)".to_string()),
        Some(prev) => {
            let diff = crate::cache::explain(prev, cur);
            if diff.is_empty() {
                why.push("cached entry missing (cache cleared?)".to_string());
            } else {
                why.extend(diff);
            }
        }
    }
    why
}

/// An input path as records and explanations show it: relative to the
/// project root when it lies inside it (so it reads `datasets/x.mcap`
/// however the stage spelled it), else as given.
fn shown_path(given: &Path, root: &Path) -> String {
    let rel = given.strip_prefix(root).unwrap_or(given);
    rel.to_string_lossy().into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages;
    use serde_json::json;

    /// A stage that only declares upstreams; enough to test planning.
    struct Node {
        up: Vec<String>,
    }

    impl Stage for Node {
        fn kind(&self) -> &'static str {
            "node"
        }
        fn key_config(&self) -> Value {
            json!({})
        }
        fn external_inputs(&self) -> Vec<PathBuf> {
            Vec::new()
        }
        fn upstream(&self) -> Vec<String> {
            self.up.clone()
        }
        fn run(&self, _: &Context<'_>) -> Result<Value, stages::Error> {
            Ok(json!({}))
        }
    }

    fn node_factory(
        kind: &str,
        name: &str,
        config: &toml::Table,
        _: &StageEnv,
    ) -> Result<Box<dyn Stage>, stages::Error> {
        if kind != "node" {
            return Err(stages::Error::Config {
                stage: name.to_string(),
                msg: format!("unknown kind `{kind}`"),
            });
        }
        let up = match config.get("after") {
            Some(toml::Value::Array(a)) => a
                .iter()
                .filter_map(|v| v.as_str().map(String::from))
                .collect(),
            _ => Vec::new(),
        };
        Ok(Box::new(Node { up }))
    }

    fn planned(text: &str) -> Result<Vec<String>> {
        let spec = super::super::parse(text, Path::new("/p/demo.toml"))?;
        Ok(plan(&spec, &node_factory)?
            .stages
            .into_iter()
            .map(|s| s.name)
            .collect())
    }

    #[test]
    fn order_is_topological_with_file_order_for_ties() {
        let order = planned(
            r#"
            [stages.report]
            kind = "node"
            after = ["train", "fit"]
            [stages.train]
            kind = "node"
            after = ["fit"]
            [stages.z]
            kind = "node"
            [stages.fit]
            kind = "node"
            after = ["data"]
            [stages.data]
            kind = "node"
            "#,
        )
        .expect("plan");
        assert_eq!(order, ["z", "data", "fit", "train", "report"]);
    }

    #[test]
    fn plan_errors_name_file_and_stage() {
        let err =
            planned("[stages.a]\nkind = \"node\"\nafter = [\"ghost\"]\n").expect_err("upstream");
        assert_eq!(
            err.to_string(),
            "/p/demo.toml: stage `a`: unknown upstream stage `ghost`"
        );

        let err = planned("[stages.a]\nkind = \"nope\"\n").expect_err("kind");
        assert_eq!(
            err.to_string(),
            "/p/demo.toml: stage `a`: unknown kind `nope`"
        );
        assert!(err.is_bad_input());

        let err = planned(
            "[stages.x]\nkind = \"node\"\n[stages.a]\nkind = \"node\"\nafter = [\"c\"]\n\
             [stages.b]\nkind = \"node\"\nafter = [\"a\", \"x\"]\n[stages.c]\nkind = \"node\"\nafter = [\"b\"]\n",
        )
        .expect_err("cycle");
        assert_eq!(
            err.to_string(),
            "/p/demo.toml: dependency cycle: a → b → c → a"
        );

        let err = planned("[stages.a]\nkind = \"node\"\nafter = [\"a\"]\n").expect_err("self");
        assert_eq!(err.to_string(), "/p/demo.toml: dependency cycle: a → a");
    }

    #[test]
    fn shown_paths_are_relative_to_the_root_when_inside_it() {
        let root = Path::new("/proj/pipelines");
        assert_eq!(
            shown_path(Path::new("/proj/pipelines/../d/x.mcap"), root),
            "../d/x.mcap"
        );
        assert_eq!(shown_path(Path::new("d/x.mcap"), root), "d/x.mcap");
        assert_eq!(shown_path(Path::new("/data/x.mcap"), root), "/data/x.mcap");
    }

    #[test]
    fn reasons_cover_first_run_cleared_cache_and_force() {
        let parts = KeyParts {
            kind: "node".into(),
            version: "0.1.0".into(),
            revision: 1,
            config: json!({"a": 1}),
            inputs: vec![],
            upstream: vec![],
        };
        assert_eq!(
            reasons(None, &parts, &Lookup::Missing, false),
            ["no cached output (first run)"]
        );
        assert_eq!(
            reasons(Some(&parts), &parts, &Lookup::Missing, false),
            ["cached entry missing (cache cleared?)"]
        );
        let mut older = parts.clone();
        older.version = "0.0.9".into();
        assert_eq!(
            reasons(Some(&older), &parts, &Lookup::Missing, true),
            ["forced (--force)", "lvrep version changed 0.0.9 → 0.1.0"]
        );
    }
}
