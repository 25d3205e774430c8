//! An interrupt (Ctrl-C) stops a pipeline between stages. Kept in its own
//! test binary because the interrupt flag is process-wide and would stop
//! any other test running beside it.

use std::fs;
use std::path::PathBuf;

use lvrep::pipeline::{self, Event, RunOptions, StageEnv};
use lvrep::progress::NoProgress;
use lvrep::stages::{self, Context, Stage};
use serde_json::{Value, json};

/// Writes `out.txt`; with `interrupt`, raises the interrupt flag as the
/// CLI's Ctrl-C handler would while the stage runs.
struct Step {
    up: Vec<String>,
    interrupt: bool,
}

impl Stage for Step {
    fn kind(&self) -> &'static str {
        "step"
    }
    fn key_config(&self) -> Value {
        json!({"interrupt": self.interrupt})
    }
    fn external_inputs(&self) -> Vec<PathBuf> {
        Vec::new()
    }
    fn upstream(&self) -> Vec<String> {
        self.up.clone()
    }
    fn run(&self, ctx: &Context<'_>) -> Result<Value, stages::Error> {
        if self.interrupt {
            lvrep::progress::interrupt();
        }
        fs::write(ctx.out_dir.join("out.txt"), "done").map_err(|e| stages::Error::Missing {
            stage: "step".into(),
            msg: e.to_string(),
        })?;
        Ok(json!({}))
    }
}

fn factory(
    _kind: &str,
    _name: &str,
    config: &toml::Table,
    _env: &StageEnv,
) -> Result<Box<dyn Stage>, stages::Error> {
    let up = config
        .get("after")
        .and_then(toml::Value::as_str)
        .map(String::from);
    let interrupt = config
        .get("interrupt")
        .and_then(toml::Value::as_bool)
        .unwrap_or(false);
    Ok(Box::new(Step {
        up: up.into_iter().collect(),
        interrupt,
    }))
}

#[test]
fn an_interrupt_stops_the_run_between_stages() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("p.toml");
    fs::write(
        &path,
        "[stages.first]\nkind = \"step\"\ninterrupt = true\n\
         [stages.second]\nkind = \"step\"\nafter = \"first\"\n",
    )
    .expect("spec");
    let spec = pipeline::load(&path).expect("load");
    let opts = RunOptions {
        cache_dir: dir.path().join("cache"),
        ..RunOptions::default()
    };
    let mut finished = Vec::new();
    let err = pipeline::run(&spec, &factory, &opts, &NoProgress, &mut |e| {
        if let Event::Finished(o) = e {
            finished.push(o.name.clone());
        }
    })
    .expect_err("interrupted");
    assert!(err.is_interrupted(), "{err}");
    assert!(!err.is_bad_input());
    // The stage that was running when the interrupt came finished and is
    // cached; the next one never started.
    assert_eq!(finished, ["first"]);
    let entries = fs::read_dir(dir.path().join("cache"))
        .expect("cache")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().len() == 64)
        .count();
    assert_eq!(entries, 1);
}
