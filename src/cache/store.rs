//! The entry store: finished entries under `<cache>/<key>/`, each holding a
//! stage's outputs plus `summary.json` and `record.json` (what made it).
//! An entry is built in `<cache>/tmp/<key>.<pid>.<random>/` and renamed into
//! place only once complete, so the existence of `<cache>/<key>/` means the
//! entry is whole; a failed run's temporary directory is removed when its
//! [`Pending`] drops (on error or unwinding). Finished entries are never
//! modified, so reading one needs no lock.

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::key::{self, HashMemo, InputHash, KeyParts, UpstreamKey};
use super::lock::EntryLock;
use super::{Error, Result};
use crate::progress::Progress;

/// Temporary directories older than this are from dead runs (a live run
/// also holds its entry's lock, which is checked before removing).
const STALE_AFTER: Duration = Duration::from_secs(24 * 60 * 60);

const RECORD: &str = "record.json";
const SUMMARY: &str = "summary.json";

/// What made an entry, stored as `record.json` beside the outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub key: String,
    /// The pipeline and stage name of the run that made the entry (another
    /// pipeline with an identical stage reuses it under its own names).
    pub pipeline: String,
    pub stage: String,
    pub kind: String,
    pub lvrep_version: String,
    /// The resolved config the key was made from.
    pub config: Value,
    /// Each external input's path as the stage gave it, and its sha256.
    pub inputs: Vec<InputHash>,
    /// Each upstream stage's name and key.
    pub upstream: Vec<UpstreamKey>,
    /// When the run started, RFC 3339 in UTC.
    pub started_at: String,
    pub seconds: f64,
    /// The stage's summary (also in `summary.json`).
    pub summary: Value,
}

impl Record {
    pub fn new(
        pipeline: &str,
        stage: &str,
        parts: &KeyParts,
        started: SystemTime,
        seconds: f64,
        summary: Value,
    ) -> Record {
        Record {
            key: parts.key(),
            pipeline: pipeline.to_string(),
            stage: stage.to_string(),
            kind: parts.kind.clone(),
            lvrep_version: parts.version.clone(),
            config: parts.config.clone(),
            inputs: parts.inputs.clone(),
            upstream: parts.upstream.clone(),
            started_at: rfc3339(started),
            seconds,
            summary,
        }
    }
}

/// What [`Cache::lookup`] found for a key.
#[derive(Debug)]
pub enum Lookup {
    Hit(Box<Record>),
    Missing,
    /// The entry directory exists but its record does not read back (someone
    /// edited the cache by hand); the caller rebuilds it.
    Damaged(String),
}

/// The last key computed for one (pipeline, stage), kept for `--explain`.
#[derive(Debug, Serialize, Deserialize)]
struct Last {
    key: String,
    parts: KeyParts,
}

/// A cache directory.
#[derive(Debug)]
pub struct Cache {
    root: PathBuf,
    memo: Mutex<HashMemo>,
}

impl Cache {
    /// Opens (creating it if needed) the cache at `root`, and removes
    /// temporary directories that dead runs left behind.
    pub fn open(root: &Path) -> Result<Cache> {
        for dir in [
            root.to_path_buf(),
            root.join("tmp"),
            root.join("locks"),
            root.join("last"),
        ] {
            fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        }
        // Marks the directory as regenerable for backup tools
        // (https://bford.info/cachedir/).
        let tag = root.join("CACHEDIR.TAG");
        if !tag.exists() {
            write_atomic(
                &tag,
                b"Signature: 8a477f597d28d172789f06886806bc55\n\
                  # This directory is an lvrep stage cache; it can be deleted.\n",
            )?;
        }
        let cache = Cache {
            memo: Mutex::new(HashMemo::load(&root.join("hashes.json"))),
            root: root.to_path_buf(),
        };
        cache.remove_stale_temps();
        Ok(cache)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Where the finished entry for `key` lives (whether or not it exists).
    pub fn entry_dir(&self, key: &str) -> PathBuf {
        self.root.join(key)
    }

    pub fn lookup(&self, key: &str) -> Lookup {
        let dir = self.entry_dir(key);
        if !dir.is_dir() {
            return Lookup::Missing;
        }
        let path = dir.join(RECORD);
        match fs::read(&path) {
            Ok(bytes) => match serde_json::from_slice::<Record>(&bytes) {
                Ok(record) => Lookup::Hit(Box::new(record)),
                Err(e) => Lookup::Damaged(format!("{}: {e}", path.display())),
            },
            Err(e) => Lookup::Damaged(format!("{}: {e}", path.display())),
        }
    }

    /// Takes the lock of `key`'s entry; hold it from checking for the entry
    /// until it is committed.
    pub fn lock(&self, key: &str) -> Result<EntryLock> {
        EntryLock::acquire(&self.lock_path(key))
    }

    fn lock_path(&self, key: &str) -> PathBuf {
        self.root.join("locks").join(format!("{key}.lock"))
    }

    /// Starts a new entry for `key` in a fresh temporary directory.
    pub fn begin(&self, key: &str) -> Result<Pending> {
        let tmp = self.root.join("tmp");
        let dir = tempfile::Builder::new()
            .prefix(&format!("{key}.{}.", std::process::id()))
            .tempdir_in(&tmp)
            .map_err(|e| Error::io(&tmp, e))?;
        Ok(Pending {
            dir,
            key: key.to_string(),
            root: self.root.clone(),
        })
    }

    /// The content hash of an external input (see [`key::hash_path`]),
    /// through the memo, which is saved right away so an interrupted run
    /// keeps what it learned.
    pub fn hash_input(&self, path: &Path, progress: &dyn Progress) -> Result<String> {
        // A panic elsewhere while holding the memo cannot leave it wrong in
        // a way that matters: at worst an entry is missing.
        let mut memo = self.memo.lock().unwrap_or_else(|e| e.into_inner());
        let sha = key::hash_path(path, &mut memo, progress)?;
        if memo.is_dirty() {
            let _guard = EntryLock::acquire(&self.root.join("locks").join("hashes.lock"))?;
            memo.save(&self.root.join("hashes.json"))?;
        }
        Ok(sha)
    }

    fn last_path(&self, pipeline: &str, stage: &str) -> PathBuf {
        self.root
            .join("last")
            .join(file_name(pipeline))
            .join(format!("{}.json", file_name(stage)))
    }

    /// The key components computed for this stage last time, if any.
    pub fn last(&self, pipeline: &str, stage: &str) -> Option<KeyParts> {
        let path = self.last_path(pipeline, stage);
        let bytes = fs::read(&path).ok()?;
        match serde_json::from_slice::<Last>(&bytes) {
            Ok(last) => Some(last.parts),
            Err(e) => {
                tracing::warn!("{}: ignoring unreadable record: {e}", path.display());
                None
            }
        }
    }

    /// Remembers the key components computed for this stage now.
    pub fn remember(&self, pipeline: &str, stage: &str, parts: &KeyParts) -> Result<()> {
        let path = self.last_path(pipeline, stage);
        if let Some(dir) = path.parent() {
            fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let last = Last {
            key: parts.key(),
            parts: parts.clone(),
        };
        let bytes = serde_json::to_vec_pretty(&last).map_err(|source| Error::Json {
            path: path.clone(),
            source,
        })?;
        write_atomic(&path, &bytes)
    }

    /// Removes temporary directories older than a day whose entry lock is
    /// free (a run that is still going holds it, however long it takes).
    /// Failures only leave litter, so they are logged, not returned.
    fn remove_stale_temps(&self) {
        let tmp = self.root.join("tmp");
        let Ok(entries) = fs::read_dir(&tmp) else {
            return;
        };
        let now = SystemTime::now();
        for entry in entries.flatten() {
            let path = entry.path();
            let old = entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| now.duration_since(t).ok())
                .is_some_and(|age| age > STALE_AFTER);
            if !old {
                continue;
            }
            let name = entry.file_name().to_string_lossy().into_owned();
            let key = name.split('.').next().unwrap_or_default();
            let _guard = if is_key(key) {
                match EntryLock::try_acquire(&self.lock_path(key)) {
                    Ok(Some(guard)) => Some(guard),
                    Ok(None) => continue,
                    Err(e) => {
                        tracing::warn!("{e}");
                        continue;
                    }
                }
            } else {
                None
            };
            let removed = if path.is_dir() {
                fs::remove_dir_all(&path)
            } else {
                fs::remove_file(&path)
            };
            match removed {
                Ok(()) => tracing::debug!("removed stale {}", path.display()),
                Err(e) => tracing::warn!("{}: cannot remove stale temporary: {e}", path.display()),
            }
        }
    }
}

/// An entry being written. Dropping it without [`Pending::commit`] removes
/// the temporary directory and everything in it.
#[derive(Debug)]
pub struct Pending {
    dir: tempfile::TempDir,
    key: String,
    root: PathBuf,
}

impl Pending {
    /// The (empty at first) directory the stage writes its outputs into.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Writes `summary.json` and `record.json` and renames the directory to
    /// `<cache>/<key>`, replacing an existing entry (a forced rerun or a
    /// damaged entry). Call with the entry's lock held.
    pub fn commit(self, record: &Record) -> Result<PathBuf> {
        let summary = serde_json::to_vec_pretty(&record.summary).map_err(|source| Error::Json {
            path: self.path().join(SUMMARY),
            source,
        })?;
        write_synced(&self.path().join(SUMMARY), &summary)?;
        let rec = serde_json::to_vec_pretty(record).map_err(|source| Error::Json {
            path: self.path().join(RECORD),
            source,
        })?;
        write_synced(&self.path().join(RECORD), &rec)?;

        let target = self.root.join(&self.key);
        // rename(2) will not replace a non-empty directory: move the old
        // entry aside first, then delete it once the new one is in place.
        let mut displaced = None;
        if target.exists() {
            let aside = self.root.join("tmp").join(format!(
                "{}.old.{}.{}",
                self.key,
                std::process::id(),
                unique()
            ));
            fs::rename(&target, &aside).map_err(|e| Error::io(&target, e))?;
            displaced = Some(aside);
        }
        fs::rename(self.dir.path(), &target).map_err(|e| Error::io(&target, e))?;
        let _ = self.dir.keep();
        if let Some(aside) = displaced
            && let Err(e) = fs::remove_dir_all(&aside)
        {
            tracing::warn!("{}: cannot remove replaced entry: {e}", aside.display());
        }
        // Makes the rename durable; some filesystems refuse to sync a
        // directory, which only weakens durability, so it is not an error.
        if let Ok(d) = fs::File::open(&self.root) {
            let _ = d.sync_all();
        }
        Ok(target)
    }
}

/// Writes a file by way of a temporary file in the same directory, so a
/// reader sees the old content or the new, never a mix.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::io::write_atomic(path, bytes).map_err(|(p, e)| Error::io(&p, e))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(bytes).map_err(|e| Error::io(path, e))?;
    f.sync_all().map_err(|e| Error::io(path, e))
}

fn is_key(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit())
}

fn unique() -> u64 {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or_default();
    (nanos << 16) ^ COUNTER.fetch_add(1, Ordering::Relaxed)
}

/// A pipeline or stage name as one safe file name: letters, digits, `-`
/// and `_` kept, everything else (including `.`, so `..` cannot escape)
/// percent-encoded.
fn file_name(name: &str) -> String {
    let mut out = String::new();
    for b in name.bytes() {
        if b.is_ascii_alphanumeric() || b == b'-' || b == b'_' {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    if out.is_empty() { "%".to_string() } else { out }
}

/// `t` as RFC 3339 UTC with milliseconds, e.g. `2026-05-01T12:00:00.000Z`
/// (civil-from-days after Howard Hinnant, to avoid a date crate).
pub(crate) fn rfc3339(t: SystemTime) -> String {
    let d = t.duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, sod) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z",
        sod / 3600,
        sod % 3600 / 60,
        sod % 60,
        d.subsec_millis()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn parts() -> KeyParts {
        KeyParts {
            kind: "ingest".into(),
            version: crate::VERSION.into(),
            revision: 1,
            config: json!({"x": 1}),
            inputs: vec![],
            upstream: vec![],
        }
    }

    fn record(parts: &KeyParts, summary: Value) -> Record {
        Record::new("p", "s", parts, SystemTime::now(), 0.5, summary)
    }

    fn temp_entries(cache: &Cache) -> usize {
        fs::read_dir(cache.root().join("tmp"))
            .expect("tmp dir")
            .count()
    }

    #[test]
    fn commit_renames_into_place_and_lookup_reads_the_record() {
        let dir = tempfile::tempdir().expect("temp dir");
        let cache = Cache::open(&dir.path().join("cache")).expect("open");
        let p = parts();
        let key = p.key();
        assert!(matches!(cache.lookup(&key), Lookup::Missing));

        let pending = cache.begin(&key).expect("begin");
        assert!(pending.path().starts_with(cache.root().join("tmp")));
        fs::write(pending.path().join("out.txt"), "hello").expect("write");
        let rec = record(&p, json!({"n": 1}));
        let at = pending.commit(&rec).expect("commit");
        assert_eq!(at, cache.entry_dir(&key));
        assert_eq!(
            fs::read_to_string(at.join("out.txt")).expect("read"),
            "hello"
        );
        let summary: Value =
            serde_json::from_slice(&fs::read(at.join("summary.json")).expect("read"))
                .expect("json");
        assert_eq!(summary, json!({"n": 1}));
        match cache.lookup(&key) {
            Lookup::Hit(r) => assert_eq!(*r, rec),
            other => panic!("expected a hit, got {other:?}"),
        }
        assert_eq!(temp_entries(&cache), 0);

        // A second commit (a forced rerun) replaces the entry.
        let pending = cache.begin(&key).expect("begin");
        fs::write(pending.path().join("out.txt"), "again").expect("write");
        pending
            .commit(&record(&p, json!({"n": 2})))
            .expect("commit");
        assert_eq!(
            fs::read_to_string(at.join("out.txt")).expect("read"),
            "again"
        );
        assert_eq!(temp_entries(&cache), 0);
    }

    #[test]
    fn dropped_pending_leaves_nothing() {
        let dir = tempfile::tempdir().expect("temp dir");
        let cache = Cache::open(dir.path()).expect("open");
        let key = parts().key();
        let pending = cache.begin(&key).expect("begin");
        fs::write(pending.path().join("partial"), "x").expect("write");
        drop(pending);
        assert_eq!(temp_entries(&cache), 0);
        assert!(matches!(cache.lookup(&key), Lookup::Missing));
    }

    #[test]
    fn entry_without_a_readable_record_is_damaged() {
        let dir = tempfile::tempdir().expect("temp dir");
        let cache = Cache::open(dir.path()).expect("open");
        let key = parts().key();
        fs::create_dir_all(cache.entry_dir(&key)).expect("mkdir");
        assert!(matches!(cache.lookup(&key), Lookup::Damaged(_)));
        fs::write(cache.entry_dir(&key).join(RECORD), "{").expect("write");
        assert!(matches!(cache.lookup(&key), Lookup::Damaged(_)));
    }

    #[test]
    fn open_removes_old_temporaries_unless_their_lock_is_held() {
        let dir = tempfile::tempdir().expect("temp dir");
        let root = dir.path().join("c");
        let cache = Cache::open(&root).expect("open");
        let (dead, live) = ("a".repeat(64), "b".repeat(64));
        let old = SystemTime::now() - Duration::from_secs(2 * 24 * 3600);
        let mut paths = Vec::new();
        for name in [
            format!("{dead}.1.x"),
            format!("{live}.2.y"),
            "junk".to_string(),
        ] {
            let p = root.join("tmp").join(name);
            fs::create_dir_all(&p).expect("mkdir");
            fs::File::open(&p)
                .and_then(|f| f.set_modified(old))
                .expect("mtime");
            paths.push(p);
        }
        let fresh = root.join("tmp").join(format!("{dead}.3.z"));
        fs::create_dir_all(&fresh).expect("mkdir");
        let _held = cache.lock(&live).expect("lock");

        Cache::open(&root).expect("reopen");
        assert!(!paths[0].exists(), "old and unlocked: removed");
        assert!(
            paths[1].exists(),
            "old but its run still holds the lock: kept"
        );
        assert!(!paths[2].exists(), "old and not an entry: removed");
        assert!(fresh.exists(), "recent: kept");
    }

    #[test]
    fn last_parts_round_trip_under_safe_names() {
        let dir = tempfile::tempdir().expect("temp dir");
        let cache = Cache::open(dir.path()).expect("open");
        assert!(cache.last("../p", "s/t").is_none());
        cache.remember("../p", "s/t", &parts()).expect("remember");
        assert_eq!(cache.last("../p", "s/t"), Some(parts()));
        assert!(dir.path().join("last/%2E%2E%2Fp/s%2Ft.json").is_file());
    }

    #[test]
    fn rfc3339_formats_utc() {
        assert_eq!(rfc3339(SystemTime::UNIX_EPOCH), "1970-01-01T00:00:00.000Z");
        let t = SystemTime::UNIX_EPOCH + Duration::from_millis(951_782_400_123); // leap day
        assert_eq!(rfc3339(t), "2000-02-29T00:00:00.123Z");
    }
}
