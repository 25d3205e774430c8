//! The pipeline file, `pipelines/NAME.toml`:
//! ```toml
//! [pipeline]
//! name = "ingest-example"   # optional, default: the file stem
//! seed = 0                  # root seed, passed to every stage factory
//!
//! [stages.dataset]          # a stage named "dataset"
//! kind = "ingest"
//! inputs = ["../datasets/pendulum-stream.mcap"]   # the rest is the stage's own config
//! ```
//! This module checks only the frame (`[pipeline]`, a `kind` per stage);
//! each stage's own keys are checked by the stage factory, and upstream
//! names and cycles once the stages exist ([`super::plan`]). Stages keep
//! the order of the file, which breaks ties in the run order.

use std::path::{Path, PathBuf};

use super::{Error, Result};

/// One `[stages.NAME]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct StageSpec {
    pub name: String,
    pub kind: String,
    /// The table without `kind`: the stage's own config, for its factory.
    pub config: toml::Table,
}

/// A parsed pipeline file.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    pub name: String,
    pub seed: u64,
    /// The pipeline file, made absolute so the root it implies does not
    /// depend on the working directory later.
    pub path: PathBuf,
    /// In file order.
    pub stages: Vec<StageSpec>,
}

impl Spec {
    /// The directory holding the pipeline file, against which relative paths
    /// in stage configs are resolved.
    pub fn root(&self) -> PathBuf {
        self.path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    }
}

/// Reads and checks a pipeline file.
pub fn load(path: &Path) -> Result<Spec> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let abs = std::path::absolute(path).map_err(|source| Error::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, &abs)
}

/// Parses a pipeline file's text; `path` names it in errors, gives the
/// default name (its stem) and the root (its directory).
pub fn parse(text: &str, path: &Path) -> Result<Spec> {
    let doc: toml::Table = toml::from_str(text).map_err(|source| Error::Parse {
        path: path.to_path_buf(),
        source,
    })?;
    let spec_err = |msg: String| Error::Spec {
        path: path.to_path_buf(),
        msg,
    };

    for key in doc.keys() {
        if key != "pipeline" && key != "stages" {
            return Err(spec_err(format!(
                "unknown top-level key `{key}` (expected `[pipeline]` and `[stages.NAME]` tables)"
            )));
        }
    }

    let mut name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut seed = 0u64;
    if let Some(head) = doc.get("pipeline") {
        let head = head
            .as_table()
            .ok_or_else(|| spec_err("`pipeline` must be a table".into()))?;
        for (key, value) in head {
            match key.as_str() {
                "name" => match value.as_str() {
                    Some(s) if !s.is_empty() => name = s.to_string(),
                    _ => {
                        return Err(spec_err(
                            "`pipeline.name` must be a non-empty string".into(),
                        ));
                    }
                },
                "seed" => {
                    seed = value
                        .as_integer()
                        .and_then(|i| u64::try_from(i).ok())
                        .ok_or_else(|| {
                            spec_err("`pipeline.seed` must be a non-negative integer".into())
                        })?;
                }
                other => {
                    return Err(spec_err(format!(
                        "unknown key `pipeline.{other}` (expected `name`, `seed`)"
                    )));
                }
            }
        }
    }
    if name.is_empty() {
        return Err(spec_err(
            "the pipeline has no name (set `pipeline.name`)".into(),
        ));
    }

    let stages_table = match doc.get("stages") {
        Some(v) => v
            .as_table()
            .ok_or_else(|| spec_err("`stages` must be a table".into()))?,
        None => return Err(spec_err("no stages (add a `[stages.NAME]` table)".into())),
    };
    if stages_table.is_empty() {
        return Err(spec_err("no stages (add a `[stages.NAME]` table)".into()));
    }
    let mut stages = Vec::with_capacity(stages_table.len());
    for (stage, value) in stages_table {
        let mut config = value
            .as_table()
            .ok_or_else(|| Error::stage_spec(path, stage, "must be a table (`[stages.NAME]`)"))?
            .clone();
        let kind = match config.remove("kind") {
            Some(toml::Value::String(k)) if !k.is_empty() => k,
            Some(_) => return Err(Error::stage_spec(path, stage, "`kind` must be a string")),
            None => return Err(Error::stage_spec(path, stage, "no `kind`")),
        };
        stages.push(StageSpec {
            name: stage.clone(),
            kind,
            config,
        });
    }
    Ok(Spec {
        name,
        seed,
        path: path.to_path_buf(),
        stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_str(text: &str) -> Result<Spec> {
        parse(text, Path::new("/proj/pipelines/demo.toml"))
    }

    #[test]
    fn parses_header_stages_in_file_order_and_strips_kind() {
        let spec = parse_str(
            r#"
            [pipeline]
            seed = 7

            [stages.zeta]
            kind = "ingest"
            inputs = ["a.mcap"]

            [stages.alpha]
            kind = "fit"
            upstream = "zeta"
            epochs = 3
            "#,
        )
        .expect("valid spec");
        assert_eq!(spec.name, "demo");
        assert_eq!(spec.seed, 7);
        assert_eq!(spec.root(), Path::new("/proj/pipelines"));
        let names: Vec<&str> = spec.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["zeta", "alpha"]);
        assert_eq!(spec.stages[1].kind, "fit");
        assert!(!spec.stages[1].config.contains_key("kind"));
        let keys: Vec<&String> = spec.stages[1].config.keys().collect();
        assert_eq!(keys, ["upstream", "epochs"]);
    }

    #[test]
    fn explicit_name_wins_over_the_stem() {
        let spec = parse_str("[pipeline]\nname = \"x\"\n[stages.a]\nkind = \"k\"\n").expect("ok");
        assert_eq!(spec.name, "x");
    }

    #[test]
    fn frame_errors_name_the_file_and_the_stage() {
        let cases = [
            (
                "[pipeline]\nseeds = 1\n[stages.a]\nkind = \"k\"\n",
                "unknown key `pipeline.seeds`",
            ),
            (
                "[pipeline]\nseed = -1\n[stages.a]\nkind = \"k\"\n",
                "non-negative",
            ),
            (
                "[pipelin]\n[stages.a]\nkind = \"k\"\n",
                "unknown top-level key `pipelin`",
            ),
            ("[stages.a]\nepochs = 1\n", "stage `a`: no `kind`"),
            (
                "[stages.a]\nkind = 3\n",
                "stage `a`: `kind` must be a string",
            ),
            ("[pipeline]\nseed = 1\n", "no stages"),
            ("[stages]\na = 1\n", "stage `a`: must be a table"),
            ("[stages.a\n", "demo.toml"),
        ];
        for (text, want) in cases {
            let err = parse_str(text).expect_err(text);
            let msg = err.to_string();
            assert!(msg.contains("demo.toml"), "{msg}");
            assert!(msg.contains(want), "{text:?}: {msg}");
            assert!(err.is_bad_input());
        }
    }

    #[test]
    fn load_reports_a_missing_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let err = load(&dir.path().join("none.toml")).expect_err("missing");
        assert!(err.to_string().contains("none.toml"));
        assert!(err.is_bad_input());
    }
}
