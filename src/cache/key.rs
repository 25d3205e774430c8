//! Cache keys: what determines a stage's output, encoded canonically and
//! hashed with BLAKE3. Only content goes in (stage kind, lvrep version, the
//! stage's output revision, resolved config, sha256 of each external input,
//! upstream keys); paths and modification times never do, so a copied or
//! moved project keeps its cache.
//! The same components, kept from the last run, let [`explain`] say in words
//! why a key changed. Content hashing of inputs lives here too, with a memo
//! (by path, size and mtime) that only saves re-reading unchanged files.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use serde_json::Value;
use sha2::{Digest, Sha256};

use super::{Error, Result};
use crate::progress::Progress;

/// Bumped when the encoding below changes, so old entries are not mistaken
/// for new ones even within one lvrep version.
const KEY_SCHEMA: u64 = 2;

/// One external input as the stage listed it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputHash {
    /// The path as the stage gave it (for records and explanations only).
    pub path: String,
    /// Hex sha256 of the content (for a directory, of its files; see
    /// [`hash_path`]).
    pub sha256: String,
}

/// One upstream stage as the stage listed it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpstreamKey {
    /// The upstream stage's name (for records and explanations only).
    pub name: String,
    pub key: String,
}

/// Everything a key is made from, plus the names and paths that make it
/// readable (those are left out of the hash).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyParts {
    pub kind: String,
    pub version: String,
    /// The stage's output revision (see `Stage::revision`); 0 in the parts an
    /// older build remembered, which had none.
    #[serde(default)]
    pub revision: u32,
    pub config: Value,
    pub inputs: Vec<InputHash>,
    pub upstream: Vec<UpstreamKey>,
}

impl KeyParts {
    /// The BLAKE3 hex digest of the canonical encoding of the parts that
    /// determine the output.
    pub fn key(&self) -> String {
        let hashed = serde_json::json!({
            "schema": KEY_SCHEMA,
            "kind": self.kind,
            "version": self.version,
            "revision": self.revision,
            "config": self.config,
            "inputs": self.inputs.iter().map(|i| i.sha256.as_str()).collect::<Vec<_>>(),
            "upstream": self.upstream.iter().map(|u| u.key.as_str()).collect::<Vec<_>>(),
        });
        blake3::hash(canonical_json(&hashed).as_bytes())
            .to_hex()
            .to_string()
    }
}

/// JSON with object keys sorted (by their UTF-8 bytes) and no whitespace.
/// Written by hand rather than trusting `serde_json::Map` order, which
/// changes if any crate in the build turns on `preserve_order`.
pub fn canonical_json(value: &Value) -> String {
    let mut out = String::new();
    write_canonical(value, &mut out);
    out
}

fn write_canonical(value: &Value, out: &mut String) {
    match value {
        Value::Null | Value::Bool(_) | Value::Number(_) | Value::String(_) => {
            // Scalars have one serde_json spelling already (ryu for floats).
            out.push_str(&value.to_string());
        }
        Value::Array(items) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(item, out);
            }
            out.push(']');
        }
        Value::Object(map) => {
            let mut entries: Vec<(&String, &Value)> = map.iter().collect();
            entries.sort_by(|a, b| a.0.as_bytes().cmp(b.0.as_bytes()));
            out.push('{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push(':');
                write_canonical(v, out);
            }
            out.push('}');
        }
    }
}

/// Why the key `cur` differs from the one computed last time (`prev`), in
/// words a user can act on. Empty when nothing differs.
pub fn explain(prev: &KeyParts, cur: &KeyParts) -> Vec<String> {
    let mut why = Vec::new();
    if prev.version != cur.version {
        why.push(format!(
            "lvrep version changed {} → {}",
            prev.version, cur.version
        ));
    }
    if prev.kind != cur.kind {
        why.push(format!("stage kind changed: {} → {}", prev.kind, cur.kind));
    } else if prev.revision != cur.revision {
        why.push(format!(
            "the {} stage's output changed in this build (revision {} → {})",
            cur.kind, prev.revision, cur.revision
        ));
    }
    diff_config("", &prev.config, &cur.config, &mut why);
    explain_inputs(&prev.inputs, &cur.inputs, &mut why);
    explain_upstream(&prev.upstream, &cur.upstream, &mut why);
    if why.is_empty() && prev.key() != cur.key() {
        why.push("cache key format changed".to_string());
    }
    why
}

/// Longest rendering of a config value in an explanation; a changed weight
/// vector should not fill the terminal.
const MAX_SHOWN: usize = 60;

fn show(value: &Value) -> String {
    let s = value.to_string();
    if s.chars().count() <= MAX_SHOWN {
        s
    } else {
        let head: String = s.chars().take(MAX_SHOWN - 1).collect();
        format!("{head}…")
    }
}

fn diff_config(path: &str, prev: &Value, cur: &Value, why: &mut Vec<String>) {
    let join = |k: &str| {
        if path.is_empty() {
            k.to_string()
        } else {
            format!("{path}.{k}")
        }
    };
    match (prev, cur) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => diff_config(&join(k), x, y, why),
                    (Some(x), None) => {
                        why.push(format!("config `{}` removed (was {})", join(k), show(x)))
                    }
                    (None, Some(y)) => why.push(format!("config `{}` added: {}", join(k), show(y))),
                    (None, None) => {}
                }
            }
        }
        _ if prev == cur => {}
        _ if path.is_empty() => {
            why.push(format!("config changed: {} → {}", show(prev), show(cur)));
        }
        _ => why.push(format!(
            "config `{path}` changed: {} → {}",
            show(prev),
            show(cur)
        )),
    }
}

fn explain_inputs(prev: &[InputHash], cur: &[InputHash], why: &mut Vec<String>) {
    let prev_paths: Vec<&str> = prev.iter().map(|i| i.path.as_str()).collect();
    let cur_paths: Vec<&str> = cur.iter().map(|i| i.path.as_str()).collect();
    let added: Vec<&str> = cur_paths
        .iter()
        .copied()
        .filter(|p| !prev_paths.contains(p))
        .collect();
    let removed: Vec<&str> = prev_paths
        .iter()
        .copied()
        .filter(|p| !cur_paths.contains(p))
        .collect();
    why.extend(added_removed("inputs changed", &added, &removed));
    for c in cur {
        if let Some(p) = prev.iter().find(|p| p.path == c.path)
            && p.sha256 != c.sha256
        {
            why.push(format!("input `{}` content changed", c.path));
        }
    }
    // The key is order-sensitive (a stage may concatenate its inputs), so a
    // reordering alone is a reason too.
    if added.is_empty() && removed.is_empty() && prev_paths != cur_paths {
        why.push("inputs reordered".to_string());
    }
}

/// "LABEL: added `a`, removed `b`", when anything was added or removed.
fn added_removed(label: &str, added: &[&str], removed: &[&str]) -> Option<String> {
    let mut parts = Vec::new();
    if !added.is_empty() {
        parts.push(format!("added {}", quoted_list(added)));
    }
    if !removed.is_empty() {
        parts.push(format!("removed {}", quoted_list(removed)));
    }
    (!parts.is_empty()).then(|| format!("{label}: {}", parts.join(", ")))
}

fn explain_upstream(prev: &[UpstreamKey], cur: &[UpstreamKey], why: &mut Vec<String>) {
    let added: Vec<&str> = cur
        .iter()
        .filter(|c| !prev.iter().any(|p| p.name == c.name))
        .map(|c| c.name.as_str())
        .collect();
    let removed: Vec<&str> = prev
        .iter()
        .filter(|p| !cur.iter().any(|c| c.name == p.name))
        .map(|p| p.name.as_str())
        .collect();
    why.extend(added_removed("upstream stages changed", &added, &removed));
    for c in cur {
        if let Some(p) = prev.iter().find(|p| p.name == c.name)
            && p.key != c.key
        {
            why.push(format!("upstream `{}` changed", c.name));
        }
    }
}

fn quoted_list(items: &[&str]) -> String {
    items
        .iter()
        .map(|s| format!("`{s}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A file modified this recently is not memoised: a write landing within
/// the filesystem's timestamp granularity after we hashed it would keep the
/// same (size, mtime) and be missed (git's "racily clean" problem). Two
/// seconds covers the coarsest common granularity (FAT).
const RACY_WINDOW: Duration = Duration::from_secs(2);

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct MemoEntry {
    size: u64,
    mtime_ns: u64,
    sha256: String,
}

/// Content hashes of files already read, by canonical absolute path, valid
/// while size and mtime are unchanged. It only ever saves work: a miss
/// re-reads the file, and nothing in it enters a key.
#[derive(Debug, Default)]
pub struct HashMemo {
    entries: BTreeMap<String, MemoEntry>,
    /// Entries added or replaced since the memo was loaded, to merge into
    /// the file on save (another process may have added its own meanwhile).
    fresh: BTreeMap<String, MemoEntry>,
}

impl HashMemo {
    /// Reads the memo; a missing or unreadable one is an empty memo, since
    /// losing it costs only time.
    pub fn load(path: &Path) -> HashMemo {
        let entries = match fs::read(path) {
            Ok(bytes) => match serde_json::from_slice(&bytes) {
                Ok(entries) => entries,
                Err(e) => {
                    tracing::warn!("{}: ignoring unreadable hash memo: {e}", path.display());
                    BTreeMap::new()
                }
            },
            Err(_) => BTreeMap::new(),
        };
        HashMemo {
            entries,
            fresh: BTreeMap::new(),
        }
    }

    /// True when there is something to save.
    pub fn is_dirty(&self) -> bool {
        !self.fresh.is_empty()
    }

    /// Merges the new entries into whatever is in the file now and writes it
    /// back atomically. Entries for files that no longer exist are dropped so
    /// the memo does not grow forever. The caller serialises concurrent
    /// savers (the cache holds a lock around this).
    pub fn save(&mut self, path: &Path) -> Result<()> {
        let mut merged = HashMemo::load(path).entries;
        merged.append(&mut self.fresh.clone());
        merged.retain(|p, _| Path::new(p).exists());
        let bytes = serde_json::to_vec(&merged).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            source,
        })?;
        super::store::write_atomic(path, &bytes)?;
        self.entries = merged;
        self.fresh.clear();
        Ok(())
    }

    fn lookup(&self, canon: &str, size: u64, mtime_ns: u64) -> Option<&str> {
        self.entries
            .get(canon)
            .filter(|e| e.size == size && e.mtime_ns == mtime_ns)
            .map(|e| e.sha256.as_str())
    }

    fn insert(&mut self, canon: String, entry: MemoEntry) {
        self.entries.insert(canon.clone(), entry.clone());
        self.fresh.insert(canon, entry);
    }
}

/// The hex sha256 of a file's content, or for a directory the sha256 of its
/// files in sorted relative-path order: for each file, its `/`-separated
/// relative path, a NUL, its content sha256 and a newline (so renaming a
/// file inside the directory changes the hash, and moving the directory
/// does not). Symbolic links are followed.
pub fn hash_path(path: &Path, memo: &mut HashMemo, progress: &dyn Progress) -> Result<String> {
    let meta = fs::metadata(path).map_err(|source| Error::input(path, source))?;
    if !meta.is_dir() {
        return hash_file(path, &meta, memo, progress);
    }
    let mut files = Vec::new();
    let mut visited = Vec::new();
    collect_files(path, &mut Vec::new(), &mut files, &mut visited)?;
    files.sort_by(|a, b| a.0.cmp(&b.0));
    let mut dir_hash = Sha256::new();
    for (rel, abs) in files {
        let meta = fs::metadata(&abs).map_err(|source| Error::input(&abs, source))?;
        let sha = hash_file(&abs, &meta, memo, progress)?;
        dir_hash.update(&rel);
        dir_hash.update([0u8]);
        dir_hash.update(sha.as_bytes());
        dir_hash.update(b"\n");
    }
    Ok(hex(&dir_hash.finalize()))
}

/// Files below `dir`, each as (relative path bytes joined by `/`, full path).
/// `visited` holds canonical directories on the current walk, so a symbolic
/// link back up the tree is reported rather than followed forever.
fn collect_files(
    dir: &Path,
    rel: &mut Vec<Vec<u8>>,
    files: &mut Vec<(Vec<u8>, PathBuf)>,
    visited: &mut Vec<PathBuf>,
) -> Result<()> {
    let canon = fs::canonicalize(dir).map_err(|source| Error::input(dir, source))?;
    if visited.contains(&canon) {
        return Err(Error::Input {
            path: dir.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "symbolic link loop in input directory",
            ),
        });
    }
    visited.push(canon);
    let entries = fs::read_dir(dir).map_err(|source| Error::input(dir, source))?;
    for entry in entries {
        let entry = entry.map_err(|source| Error::input(dir, source))?;
        let path = entry.path();
        let meta = fs::metadata(&path).map_err(|source| Error::input(&path, source))?;
        rel.push(entry.file_name().as_encoded_bytes().to_vec());
        if meta.is_dir() {
            collect_files(&path, rel, files, visited)?;
        } else {
            files.push((rel.join(&b'/'), path));
        }
        rel.pop();
    }
    visited.pop();
    Ok(())
}

fn hash_file(
    path: &Path,
    meta: &fs::Metadata,
    memo: &mut HashMemo,
    progress: &dyn Progress,
) -> Result<String> {
    let canon = fs::canonicalize(path).map_err(|source| Error::input(path, source))?;
    let canon = canon.to_string_lossy().into_owned();
    let size = meta.len();
    let mtime = meta.modified().ok();
    let mtime_ns = mtime
        .and_then(|t| t.duration_since(SystemTime::UNIX_EPOCH).ok())
        .and_then(|d| u64::try_from(d.as_nanos()).ok());
    if let Some(ns) = mtime_ns
        && let Some(sha) = memo.lookup(&canon, size, ns)
    {
        return Ok(sha.to_string());
    }

    let mut file = fs::File::open(path).map_err(|source| Error::input(path, source))?;
    let task = progress.task(&format!("hashing {}", path.display()), Some(size));
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file
            .read(&mut buf)
            .map_err(|source| Error::input(path, source))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        task.inc(n as u64);
    }
    task.finish();
    let sha = hex(&hasher.finalize());

    let settled = mtime
        .and_then(|t| SystemTime::now().duration_since(t).ok())
        .is_some_and(|age| age >= RACY_WINDOW);
    if let Some(ns) = mtime_ns
        && settled
    {
        memo.insert(
            canon,
            MemoEntry {
                size,
                mtime_ns: ns,
                sha256: sha.clone(),
            },
        );
    }
    Ok(sha)
}

fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        // Writing to a String cannot fail.
        let _ = write!(s, "{b:02x}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::NoProgress;
    use serde_json::json;

    fn parts() -> KeyParts {
        KeyParts {
            kind: "ingest".into(),
            version: "0.1.0".into(),
            revision: 1,
            config: json!({"max_gap_ms": 50, "align": {"mode": "latest", "tol": 0.5}}),
            inputs: vec![InputHash {
                path: "a.mcap".into(),
                sha256: "aa".into(),
            }],
            upstream: vec![UpstreamKey {
                name: "dataset".into(),
                key: "k1".into(),
            }],
        }
    }

    #[test]
    fn canonical_json_sorts_keys_and_drops_whitespace() {
        let v: Value = serde_json::from_str(r#"{ "b": [1, {"z": 1, "a": 2}], "a": "x\"y" }"#)
            .expect("literal JSON");
        assert_eq!(canonical_json(&v), r#"{"a":"x\"y","b":[1,{"a":2,"z":1}]}"#);
    }

    #[test]
    fn key_ignores_names_and_paths_but_not_content() {
        let base = parts();
        let mut renamed = base.clone();
        renamed.inputs[0].path = "/elsewhere/b.mcap".into();
        renamed.upstream[0].name = "data".into();
        assert_eq!(base.key(), renamed.key());

        let mut changes: Vec<KeyParts> = Vec::new();
        let mut p = base.clone();
        p.kind = "fit".into();
        changes.push(p);
        let mut p = base.clone();
        p.version = "0.2.0".into();
        changes.push(p);
        let mut p = base.clone();
        p.revision = 2;
        changes.push(p);
        let mut p = base.clone();
        p.config["align"]["tol"] = json!(0.25);
        changes.push(p);
        let mut p = base.clone();
        p.inputs[0].sha256 = "ab".into();
        changes.push(p);
        let mut p = base.clone();
        p.upstream[0].key = "k2".into();
        changes.push(p);
        let mut p = base.clone();
        p.inputs.clear();
        changes.push(p);
        for c in changes {
            assert_ne!(base.key(), c.key(), "{c:?}");
        }
        assert_eq!(base.key().len(), 64);
    }

    #[test]
    fn explain_names_each_difference() {
        let prev = parts();
        let mut cur = prev.clone();
        cur.version = "0.2.0".into();
        cur.config["max_gap_ms"] = json!(20);
        cur.config["align"]["mode"] = json!("linear");
        cur.config["new"] = json!(true);
        cur.inputs[0].sha256 = "bb".into();
        cur.inputs.push(InputHash {
            path: "b.mcap".into(),
            sha256: "cc".into(),
        });
        cur.upstream[0].key = "k2".into();
        let why = explain(&prev, &cur);
        assert_eq!(
            why,
            vec![
                "lvrep version changed 0.1.0 → 0.2.0",
                "config `align.mode` changed: \"latest\" → \"linear\"",
                "config `max_gap_ms` changed: 50 → 20",
                "config `new` added: true",
                "inputs changed: added `b.mcap`",
                "input `a.mcap` content changed",
                "upstream `dataset` changed",
            ]
        );
        assert!(explain(&prev, &prev).is_empty());
    }

    #[test]
    fn explain_names_a_new_output_revision_and_reads_parts_without_one() {
        let prev = parts();
        let mut cur = prev.clone();
        cur.revision = 2;
        assert_eq!(
            explain(&prev, &cur),
            ["the ingest stage's output changed in this build (revision 1 → 2)"]
        );
        // Parts that a build before revisions remembered read as revision 0.
        let mut old = serde_json::to_value(&prev).expect("to JSON");
        old.as_object_mut().map(|m| m.remove("revision"));
        let old: KeyParts = serde_json::from_value(old).expect("parts without a revision");
        assert_eq!(old.revision, 0);
        assert_eq!(
            explain(&old, &prev),
            ["the ingest stage's output changed in this build (revision 0 → 1)"]
        );
    }

    #[test]
    fn explain_reports_removals_and_reordering() {
        let mut prev = parts();
        prev.inputs.push(InputHash {
            path: "b.mcap".into(),
            sha256: "bb".into(),
        });
        let mut cur = prev.clone();
        cur.inputs.reverse();
        assert_eq!(explain(&prev, &cur), vec!["inputs reordered"]);
        cur.inputs.truncate(1);
        cur.upstream.clear();
        cur.config.as_object_mut().map(|m| m.remove("max_gap_ms"));
        assert_eq!(
            explain(&prev, &cur),
            vec![
                "config `max_gap_ms` removed (was 50)",
                "inputs changed: removed `a.mcap`",
                "upstream stages changed: removed `dataset`",
            ]
        );
    }

    #[test]
    fn file_hash_is_sha256_and_memoised_only_when_settled() {
        let dir = tempfile::tempdir().expect("temp dir");
        let f = dir.path().join("x.bin");
        fs::write(&f, b"abc").expect("write");
        let mut memo = HashMemo::default();
        let sha = hash_path(&f, &mut memo, &NoProgress).expect("hash");
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        // Just written: too fresh to trust its mtime.
        assert!(!memo.is_dirty());

        let old = SystemTime::now() - Duration::from_secs(3600);
        fs::File::options()
            .write(true)
            .open(&f)
            .and_then(|h| h.set_modified(old))
            .expect("mtime");
        hash_path(&f, &mut memo, &NoProgress).expect("hash");
        assert!(memo.is_dirty());
        let memo_path = dir.path().join("hashes.json");
        memo.save(&memo_path).expect("save");

        // The memo is trusted while size and mtime hold, even if the content
        // was swapped behind its back...
        fs::write(&f, b"abd").expect("write");
        fs::File::options()
            .write(true)
            .open(&f)
            .and_then(|h| h.set_modified(old))
            .expect("mtime");
        let mut memo = HashMemo::load(&memo_path);
        assert_eq!(hash_path(&f, &mut memo, &NoProgress).expect("hash"), sha);
        // ...and re-read once the mtime moves.
        let older = old - Duration::from_secs(1);
        fs::File::options()
            .write(true)
            .open(&f)
            .and_then(|h| h.set_modified(older))
            .expect("mtime");
        assert_ne!(hash_path(&f, &mut memo, &NoProgress).expect("hash"), sha);
    }

    #[test]
    fn directory_hash_depends_on_relative_paths_and_content_only() {
        let a = tempfile::tempdir().expect("temp dir");
        let b = tempfile::tempdir().expect("temp dir");
        for root in [a.path(), b.path()] {
            fs::create_dir_all(root.join("d/sub")).expect("mkdir");
            fs::write(root.join("d/one.txt"), b"1").expect("write");
            fs::write(root.join("d/sub/two.txt"), b"2").expect("write");
        }
        let mut memo = HashMemo::default();
        let ha = hash_path(&a.path().join("d"), &mut memo, &NoProgress).expect("hash");
        let hb = hash_path(&b.path().join("d"), &mut memo, &NoProgress).expect("hash");
        assert_eq!(ha, hb);

        fs::rename(
            b.path().join("d/sub/two.txt"),
            b.path().join("d/sub/three.txt"),
        )
        .expect("rename");
        let hb = hash_path(&b.path().join("d"), &mut memo, &NoProgress).expect("hash");
        assert_ne!(ha, hb);
    }

    #[test]
    fn missing_input_is_bad_input_naming_the_path() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("nope.mcap");
        let err = hash_path(&missing, &mut HashMemo::default(), &NoProgress).unwrap_err();
        assert!(err.is_bad_input());
        assert!(err.to_string().contains("nope.mcap"), "{err}");
    }
}
