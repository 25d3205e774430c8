//! The stage cache and pipeline runner through the library API, with two
//! small stages defined here: `concat` joins its input files into `out.txt`
//! and `upper` upper-cases its upstream's `out.txt`. Each appends a line to a
//! counter file outside the cache whenever it really runs, so a test can tell
//! a reused stage from a rerun one.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Barrier;
use std::time::Duration;

use lvrep::cache::{Cache, KeyParts};
use lvrep::pipeline::{self, Event, RunOptions, StageEnv, StageJob, StageOutcome};
use lvrep::progress::NoProgress;
use lvrep::stages::{self, Context, Stage};
use serde_json::{Value, json};

struct Concat {
    name: String,
    inputs: Vec<PathBuf>,
    sep: String,
    counter: PathBuf,
    fail: bool,
    sleep_ms: u64,
}

impl Stage for Concat {
    fn kind(&self) -> &'static str {
        "concat"
    }
    fn key_config(&self) -> Value {
        json!({"sep": self.sep, "fail": self.fail})
    }
    fn external_inputs(&self) -> Vec<PathBuf> {
        self.inputs.clone()
    }
    fn upstream(&self) -> Vec<String> {
        Vec::new()
    }
    fn run(&self, ctx: &Context<'_>) -> Result<Value, stages::Error> {
        count_run(&self.counter);
        std::thread::sleep(Duration::from_millis(self.sleep_ms));
        let mut parts = Vec::new();
        for p in &self.inputs {
            parts.push(fs::read_to_string(p).map_err(|e| missing(&self.name, e))?);
        }
        let out = parts.join(&self.sep);
        fs::write(ctx.out_dir.join("out.txt"), &out).map_err(|e| missing(&self.name, e))?;
        if self.fail {
            return Err(stages::Error::Missing {
                stage: self.name.clone(),
                msg: "failing on purpose after writing output".into(),
            });
        }
        Ok(json!({"bytes": out.len()}))
    }
}

struct Upper {
    name: String,
    upstream: String,
    counter: PathBuf,
}

impl Stage for Upper {
    fn kind(&self) -> &'static str {
        "upper"
    }
    fn key_config(&self) -> Value {
        json!({})
    }
    fn external_inputs(&self) -> Vec<PathBuf> {
        Vec::new()
    }
    fn upstream(&self) -> Vec<String> {
        vec![self.upstream.clone()]
    }
    fn run(&self, ctx: &Context<'_>) -> Result<Value, stages::Error> {
        count_run(&self.counter);
        let dir = ctx
            .upstream
            .get(&self.upstream)
            .ok_or_else(|| stages::Error::Missing {
                stage: self.name.clone(),
                msg: format!("no output of `{}`", self.upstream),
            })?;
        let text = fs::read_to_string(dir.join("out.txt")).map_err(|e| missing(&self.name, e))?;
        fs::write(ctx.out_dir.join("out.txt"), text.to_uppercase())
            .map_err(|e| missing(&self.name, e))?;
        Ok(json!({"upstream_dir_exists": dir.is_dir()}))
    }
}

fn missing(stage: &str, e: std::io::Error) -> stages::Error {
    stages::Error::Missing {
        stage: stage.to_string(),
        msg: e.to_string(),
    }
}

fn count_run(counter: &Path) {
    use std::io::Write as _;
    let mut f = fs::File::options()
        .create(true)
        .append(true)
        .open(counter)
        .expect("counter");
    writeln!(f, "run").expect("count");
}

fn runs(counter: &Path) -> usize {
    fs::read_to_string(counter)
        .map(|s| s.lines().count())
        .unwrap_or(0)
}

fn config_err(stage: &str, msg: String) -> stages::Error {
    stages::Error::Config {
        stage: stage.to_string(),
        msg,
    }
}

fn get_str(config: &toml::Table, stage: &str, key: &str) -> Result<Option<String>, stages::Error> {
    match config.get(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s.clone())),
        Some(_) => Err(config_err(stage, format!("`{key}` must be a string"))),
    }
}

/// The factory the CLI would pass, for the two test kinds; it rejects
/// unknown kinds and keys as real factories must.
fn factory(
    kind: &str,
    name: &str,
    config: &toml::Table,
    env: &StageEnv,
) -> Result<Box<dyn Stage>, stages::Error> {
    let allowed: &[&str] = match kind {
        "concat" => &["inputs", "sep", "counter", "fail", "sleep_ms"],
        "upper" => &["upstream", "counter"],
        other => return Err(config_err(name, format!("unknown kind `{other}`"))),
    };
    if let Some(k) = config.keys().find(|k| !allowed.contains(&k.as_str())) {
        return Err(config_err(name, format!("unknown key `{k}`")));
    }
    let counter = env
        .root
        .join(get_str(config, name, "counter")?.unwrap_or(format!("{name}.runs")));
    match kind {
        "concat" => {
            let inputs = match config.get("inputs") {
                Some(toml::Value::Array(a)) => a
                    .iter()
                    .map(|v| {
                        v.as_str()
                            .map(|s| env.root.join(s))
                            .ok_or_else(|| config_err(name, "`inputs` must be strings".into()))
                    })
                    .collect::<Result<Vec<_>, _>>()?,
                _ => return Err(config_err(name, "`inputs` must be an array".into())),
            };
            Ok(Box::new(Concat {
                name: name.to_string(),
                inputs,
                sep: get_str(config, name, "sep")?.unwrap_or_default(),
                counter,
                fail: config
                    .get("fail")
                    .and_then(toml::Value::as_bool)
                    .unwrap_or(false),
                sleep_ms: config
                    .get("sleep_ms")
                    .and_then(toml::Value::as_integer)
                    .and_then(|i| u64::try_from(i).ok())
                    .unwrap_or(0),
            }))
        }
        _ => Ok(Box::new(Upper {
            name: name.to_string(),
            upstream: get_str(config, name, "upstream")?
                .ok_or_else(|| config_err(name, "no `upstream`".into()))?,
            counter,
        })),
    }
}

/// A project directory: `pipelines/p.toml` and `data/*.txt`; stage
/// counters land beside the pipeline file.
struct Project {
    root: PathBuf,
}

impl Project {
    fn new(root: PathBuf, concat_extra: &str) -> Project {
        fs::create_dir_all(root.join("pipelines")).expect("mkdir");
        fs::create_dir_all(root.join("data")).expect("mkdir");
        fs::write(root.join("data/a.txt"), "alpha").expect("write");
        fs::write(root.join("data/b.txt"), "beta").expect("write");
        let p = Project { root };
        p.write_spec(concat_extra);
        p
    }

    fn write_spec(&self, concat_extra: &str) {
        let text = format!(
            r#"
[pipeline]
name = "demo"

[stages.shout]
kind = "upper"
upstream = "cat"

[stages.cat]
kind = "concat"
inputs = ["../data/a.txt", "../data/b.txt"]
{concat_extra}
"#
        );
        fs::write(self.spec_path(), text).expect("write spec");
    }

    fn spec_path(&self) -> PathBuf {
        self.root.join("pipelines/p.toml")
    }

    fn counter(&self, stage: &str) -> PathBuf {
        self.root.join(format!("pipelines/{stage}.runs"))
    }

    fn cache_dir(&self) -> PathBuf {
        self.root.join(".lvrep/cache")
    }

    fn run(&self, explain: bool, force: &[&str]) -> pipeline::Result<Vec<StageOutcome>> {
        self.run_events(explain, force).map(|(o, _)| o)
    }

    /// Also returns the events, as `started NAME` / `finished NAME reused`.
    fn run_events(
        &self,
        explain: bool,
        force: &[&str],
    ) -> pipeline::Result<(Vec<StageOutcome>, Vec<String>)> {
        let spec = pipeline::load(&self.spec_path())?;
        let opts = RunOptions {
            cache_dir: self.cache_dir(),
            explain,
            force: force.iter().map(|s| s.to_string()).collect(),
        };
        let mut events = Vec::new();
        let outcomes = pipeline::run(&spec, &factory, &opts, &NoProgress, &mut |e| match e {
            Event::Started { name, .. } => events.push(format!("started {name}")),
            Event::Finished(o) => events.push(format!("finished {} reused={}", o.name, o.reused)),
        })?;
        Ok((outcomes, events))
    }
}

fn by_name<'a>(outcomes: &'a [StageOutcome], name: &str) -> &'a StageOutcome {
    outcomes
        .iter()
        .find(|o| o.name == name)
        .expect("stage in outcomes")
}

fn keys(outcomes: &[StageOutcome]) -> (String, String) {
    (
        by_name(outcomes, "cat").key.clone(),
        by_name(outcomes, "shout").key.clone(),
    )
}

#[test]
fn runs_in_dependency_order_then_reuses_every_stage() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), r#"sep = "+""#);

    let (first, events) = p.run_events(false, &[]).expect("first run");
    assert_eq!(
        events,
        [
            "started cat",
            "finished cat reused=false",
            "started shout",
            "finished shout reused=false"
        ]
    );
    let shout = by_name(&first, "shout");
    assert_eq!(
        fs::read_to_string(shout.dir.join("out.txt")).expect("out"),
        "ALPHA+BETA"
    );
    assert_eq!(shout.summary, json!({"upstream_dir_exists": true}));
    assert_eq!(by_name(&first, "cat").summary, json!({"bytes": 10}));
    assert_eq!(shout.dir, p.cache_dir().join(&shout.key));

    let record: Value =
        serde_json::from_slice(&fs::read(shout.dir.join("record.json")).expect("record"))
            .expect("record json");
    assert_eq!(record["stage"], "shout");
    assert_eq!(record["kind"], "upper");
    assert_eq!(record["lvrep_version"], lvrep::VERSION);
    assert_eq!(
        record["upstream"],
        json!([{"name": "cat", "key": by_name(&first, "cat").key}])
    );
    let cat_record: Value = serde_json::from_slice(
        &fs::read(by_name(&first, "cat").dir.join("record.json")).expect("record"),
    )
    .expect("record json");
    assert_eq!(cat_record["inputs"][0]["path"], "../data/a.txt");
    assert_eq!(cat_record["config"], json!({"sep": "+", "fail": false}));

    let (second, events) = p.run_events(true, &[]).expect("second run");
    assert_eq!(
        events,
        ["finished cat reused=true", "finished shout reused=true"]
    );
    assert!(second.iter().all(|o| o.reused && o.why.is_empty()));
    assert_eq!(keys(&first), keys(&second));
    assert_eq!(by_name(&second, "cat").summary, json!({"bytes": 10}));
    assert_eq!((runs(&p.counter("cat")), runs(&p.counter("shout"))), (1, 1));
}

#[test]
fn keys_do_not_depend_on_where_the_project_lives() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "");
    let before = p.run(false, &[]).expect("run");

    // The whole project, cache included, moves: everything is reused.
    let moved = dir.path().join("elsewhere/proj2");
    fs::create_dir_all(dir.path().join("elsewhere")).expect("mkdir");
    fs::rename(&p.root, &moved).expect("move project");
    let p = Project { root: moved };
    let after = p.run(true, &[]).expect("run after move");
    assert!(after.iter().all(|o| o.reused), "{after:?}");
    assert_eq!(keys(&before), keys(&after));
    assert_eq!((runs(&p.counter("cat")), runs(&p.counter("shout"))), (1, 1));

    // Same content under other names, one cache: same key.
    let other = Project::new(dir.path().join("copy"), "");
    fs::rename(
        other.root.join("data/a.txt"),
        other.root.join("data/first.txt"),
    )
    .expect("rename");
    let text = fs::read_to_string(other.spec_path())
        .expect("spec")
        .replace("a.txt", "first.txt");
    fs::write(other.spec_path(), text).expect("spec");
    let spec = pipeline::load(&other.spec_path()).expect("load");
    let opts = RunOptions {
        cache_dir: p.cache_dir(),
        ..RunOptions::default()
    };
    let copied = pipeline::run(&spec, &factory, &opts, &NoProgress, &mut |_| {}).expect("run copy");
    assert_eq!(keys(&before), keys(&copied));
    assert!(copied.iter().all(|o| o.reused));
}

#[test]
fn keys_follow_config_inputs_upstream_and_version() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "");
    let base = p.run(false, &[]).expect("run");
    let (cat0, shout0) = keys(&base);

    // Any config value; the downstream key follows its upstream's.
    p.write_spec(r#"sep = "-""#);
    let (cat1, shout1) = keys(&p.run(false, &[]).expect("run"));
    assert_ne!(cat0, cat1);
    assert_ne!(shout0, shout1);
    p.write_spec("fail = false");
    assert_eq!(
        keys(&p.run(false, &[]).expect("run")),
        (cat0.clone(), shout0.clone()),
        "the default spelled out is the same config"
    );

    // Input content.
    fs::write(p.root.join("data/b.txt"), "BETA?").expect("write");
    let (cat2, shout2) = keys(&p.run(false, &[]).expect("run"));
    assert_ne!(cat0, cat2);
    assert_ne!(shout0, shout2);

    // The key is exactly the hash of these components, version and the
    // stage's output revision included.
    let sha = |s: &str| {
        use sha2::Digest as _;
        sha2::Sha256::digest(s.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    };
    let mut parts = KeyParts {
        kind: "concat".into(),
        version: lvrep::VERSION.into(),
        revision: 1,
        config: json!({"sep": "", "fail": false}),
        inputs: vec![
            lvrep::cache::InputHash {
                path: "whatever".into(),
                sha256: sha("alpha"),
            },
            lvrep::cache::InputHash {
                path: "else".into(),
                sha256: sha("BETA?"),
            },
        ],
        upstream: vec![],
    };
    assert_eq!(parts.key(), cat2);
    parts.revision = 2;
    assert_ne!(parts.key(), cat2);
    parts.revision = 1;
    parts.version = "999.0.0".into();
    assert_ne!(parts.key(), cat2);
}

#[test]
fn explain_says_why_each_stage_runs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), r#"sep = """#);
    let why = |outcomes: &[StageOutcome], name: &str| by_name(outcomes, name).why.clone();

    let o = p.run(true, &[]).expect("run");
    assert_eq!(why(&o, "cat"), ["no cached output (first run)"]);
    assert_eq!(why(&o, "shout"), ["no cached output (first run)"]);

    p.write_spec(r#"sep = "-""#);
    let o = p.run(true, &[]).expect("run");
    assert_eq!(why(&o, "cat"), [r#"config `sep` changed: "" → "-""#]);
    assert_eq!(why(&o, "shout"), ["upstream `cat` changed"]);

    fs::write(p.root.join("data/a.txt"), "ALPHA").expect("write");
    let o = p.run(true, &[]).expect("run");
    assert_eq!(why(&o, "cat"), ["input `../data/a.txt` content changed"]);

    let text = fs::read_to_string(p.spec_path()).expect("spec").replace(
        r#""../data/b.txt"]"#,
        r#""../data/b.txt", "../data/c.txt"]"#,
    );
    fs::write(p.spec_path(), text).expect("spec");
    fs::write(p.root.join("data/c.txt"), "gamma").expect("write");
    let o = p.run(true, &[]).expect("run");
    assert_eq!(why(&o, "cat"), ["inputs changed: added `../data/c.txt`"]);

    fs::remove_dir_all(&by_name(&o, "shout").dir).expect("clear entry");
    let o = p.run(true, &[]).expect("run");
    assert!(by_name(&o, "cat").reused);
    assert_eq!(why(&o, "shout"), ["cached entry missing (cache cleared?)"]);

    let o = p.run(true, &["cat"]).expect("run");
    assert!(!by_name(&o, "cat").reused);
    assert_eq!(why(&o, "cat"), ["forced (--force)"]);
    // Same key, same output: a forced upstream does not dirty its consumers.
    assert!(by_name(&o, "shout").reused);
    assert_eq!(runs(&p.counter("cat")), 5);

    // Without explain, nothing is diffed.
    p.write_spec(r#"sep = "/""#);
    let o = p.run(false, &[]).expect("run");
    assert!(!by_name(&o, "cat").reused && why(&o, "cat").is_empty());
}

#[test]
fn a_failing_stage_leaves_no_entry_and_no_temporary() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "fail = true");
    let err = p.run(true, &[]).expect_err("stage fails");
    let msg = err.to_string();
    assert!(msg.starts_with("stage `cat`: failing on purpose"), "{msg}");
    assert!(err.is_bad_input());
    assert_eq!(runs(&p.counter("cat")), 1);
    assert_eq!(
        runs(&p.counter("shout")),
        0,
        "downstream of a failure does not run"
    );

    let cache = p.cache_dir();
    assert_eq!(fs::read_dir(cache.join("tmp")).expect("tmp").count(), 0);
    let entries: Vec<String> = fs::read_dir(&cache)
        .expect("cache")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.len() == 64)
        .collect();
    assert!(entries.is_empty(), "{entries:?}");

    // Fixed, it runs, and the explanation is against the last good state
    // (there is none): a first run, not a cleared cache.
    p.write_spec("");
    let o = p.run(true, &[]).expect("run");
    assert_eq!(by_name(&o, "cat").why, ["no cached output (first run)"]);
}

#[test]
fn concurrent_runs_of_the_same_stage_run_it_once() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "sleep_ms = 300");
    let spec = pipeline::load(&p.spec_path()).expect("load");
    let opts = RunOptions {
        cache_dir: p.cache_dir(),
        ..RunOptions::default()
    };
    let start = Barrier::new(2);
    let results: Vec<Vec<StageOutcome>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    start.wait();
                    pipeline::run(&spec, &factory, &opts, &NoProgress, &mut |_| {}).expect("run")
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("thread"))
            .collect()
    });
    assert_eq!(runs(&p.counter("cat")), 1);
    assert_eq!(runs(&p.counter("shout")), 1);
    assert_eq!(keys(&results[0]), keys(&results[1]));
    let reused_cat = results.iter().filter(|r| by_name(r, "cat").reused).count();
    assert_eq!(
        reused_cat, 1,
        "one thread ran `cat`, the other waited and reused it"
    );
}

#[test]
fn a_stand_alone_stage_shares_the_cache_with_pipelines() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "");
    let root = p.root.join("pipelines");
    let env = StageEnv {
        root: root.clone(),
        seed: 0,
    };
    let mut config = toml::Table::new();
    config.insert(
        "inputs".into(),
        toml::Value::Array(vec!["../data/a.txt".into(), "../data/b.txt".into()]),
    );
    let stage = factory("concat", "cat", &config, &env).expect("stage");
    let cache = Cache::open(&p.cache_dir()).expect("cache");
    let job = StageJob {
        pipeline: "concat-command",
        name: "cat",
        stage: stage.as_ref(),
        root: &root,
        force: false,
        explain: true,
    };
    let alone = pipeline::run_stage(&cache, &job, &[], &NoProgress, &mut |_| {}).expect("stage");
    assert!(!alone.reused);
    assert_eq!(
        fs::read_to_string(alone.dir.join("out.txt")).expect("out"),
        "alphabeta"
    );

    let o = p.run(false, &[]).expect("run");
    assert!(by_name(&o, "cat").reused);
    assert_eq!(by_name(&o, "cat").key, alone.key);
    assert_eq!(runs(&p.counter("cat")), 1);

    // A downstream stage run alone must be handed its upstream's outcome.
    let upper = factory("upper", "shout", &toml::toml! { upstream = "cat" }, &env).expect("stage");
    let job = StageJob {
        name: "shout",
        stage: upper.as_ref(),
        ..job
    };
    let err =
        pipeline::run_stage(&cache, &job, &[], &NoProgress, &mut |_| {}).expect_err("no upstream");
    assert_eq!(
        err.to_string(),
        "stage `shout`: upstream stage `cat` has no output yet"
    );
    let ok = pipeline::run_stage(&cache, &job, &[alone], &NoProgress, &mut |_| {}).expect("stage");
    assert!(ok.reused, "same key as the pipeline's `shout`");
}

#[test]
fn spec_errors_name_the_file_and_the_stage() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "");
    let cases = [
        (
            "[pipeline]\nname = \"x\"\nparallel = 2\n[stages.a]\nkind = \"upper\"\nupstream = \"a\"\n",
            "p.toml: unknown key `pipeline.parallel`",
        ),
        (
            "[stages.a]\nupstream = \"b\"\n",
            "p.toml: stage `a`: no `kind`",
        ),
        (
            "[stages.a]\nkind = \"sort\"\n",
            "p.toml: stage `a`: unknown kind `sort`",
        ),
        (
            "[stages.a]\nkind = \"concat\"\ninputs = []\nspe = \"-\"\n",
            "p.toml: stage `a`: unknown key `spe`",
        ),
        (
            "[stages.a]\nkind = \"upper\"\nupstream = \"ghost\"\n",
            "p.toml: stage `a`: unknown upstream stage `ghost`",
        ),
        (
            "[stages.a]\nkind = \"upper\"\nupstream = \"b\"\n[stages.b]\nkind = \"upper\"\nupstream = \"a\"\n",
            "p.toml: dependency cycle: a → b → a",
        ),
    ];
    for (text, want) in cases {
        fs::write(p.spec_path(), text).expect("spec");
        let err = p.run(false, &[]).expect_err(text);
        let msg = err.to_string();
        assert!(msg.contains(want), "{text:?}: got {msg:?}, want {want:?}");
        assert!(
            msg.contains(&p.root.display().to_string()),
            "names the full path: {msg}"
        );
        assert!(err.is_bad_input(), "{msg}");
    }
    assert!(
        !p.cache_dir().exists(),
        "spec errors are found before the cache is touched"
    );

    p.write_spec("");
    let err = p.run(false, &["dog"]).expect_err("unknown --force");
    assert!(
        err.to_string().ends_with("--force: no stage named `dog`"),
        "{err}"
    );
}

#[test]
fn a_missing_input_is_bad_input_naming_the_file_and_stage() {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = Project::new(dir.path().join("proj"), "");
    fs::remove_file(p.root.join("data/b.txt")).expect("remove");
    let err = p.run(false, &[]).expect_err("missing input");
    let msg = err.to_string();
    assert!(msg.starts_with("stage `cat`: input "), "{msg}");
    assert!(msg.contains("b.txt"), "{msg}");
    assert!(err.is_bad_input());
}
