//! Ingest throughput: a generated MCAP log of JSON transitions (zstd chunks,
//! obs 17, action 6) into Parquet, three ways in the same run:
//! - lvrep's ingest (the library call `lvrep ingest` makes),
//! - the Python peer `scripts/bench_ingest.py ingest` (mcap + json + pyarrow),
//! - the floor: reading the file's bytes and decompressing its chunks.
//!
//! Then the same transitions as protobuf and CDR (ROS 2) logs (written once
//! by `lvrep export`'s code), the three ways again (the Python peer decodes
//! them with mcap-protobuf-support and mcap-ros2-support).
//!
//! Writes `reports/bench/ingest.json`. `LVREP_BENCH_TRANSITIONS` sets the
//! log size (default 1,000,000); the logs are generated once (the JSON one
//! by the Python writer) and kept in `target/bench-data/`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use lvrep::dataset::ingest::{IngestSpec, ingest};
use lvrep::dataset::mcap_log::{Encoding, export};
use lvrep::progress::NoProgress;
use mcap::read::LinearReader;
use mcap::records::Record;

/// The package root. Read at run time (cargo sets it for benches): a build
/// shared between checkouts may have been compiled in another one.
fn root() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from("."), PathBuf::from)
}

fn python() -> PathBuf {
    std::env::var_os("LVREP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"))
}

fn script() -> PathBuf {
    root().join("scripts/bench_ingest.py")
}

/// Reads the bytes and decompresses every chunk: what any reader must do.
fn floor(path: &Path) -> (f64, u64) {
    let start = Instant::now();
    let bytes = std::fs::read(path).expect("read the log");
    let mut uncompressed = 0u64;
    for rec in LinearReader::new(&bytes).expect("an MCAP file") {
        if let Record::Chunk { header, data } = rec.expect("a record") {
            let n = header.uncompressed_size as usize;
            let out = match header.compression.as_str() {
                "zstd" => zstd::bulk::decompress(&data, n).expect("zstd chunk"),
                "" => data.to_vec(),
                other => panic!("the bench log uses zstd, found {other}"),
            };
            uncompressed += out.len() as u64;
        }
    }
    (start.elapsed().as_secs_f64(), uncompressed)
}

fn python_ingest(log: &Path, out: &Path) -> f64 {
    let res = Command::new(python())
        .arg(script())
        .arg("ingest")
        .arg(log)
        .arg(out)
        .output()
        .expect("run python");
    assert!(
        res.status.success(),
        "python ingest failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let line = String::from_utf8_lossy(&res.stdout);
    let v: serde_json::Value =
        serde_json::from_str(line.trim().lines().last().unwrap_or("")).expect("python JSON line");
    v["seconds"].as_f64().expect("seconds")
}

/// Our ingest's output in the data folder (the source of the other
/// encodings' logs).
const OURS: &str = "ours.parquet";

/// Seconds of `repeats` tries at `log`, each running (floor, ours, Python)
/// back to back: (ours, floors, python), and the floor's uncompressed bytes.
fn tries(log: &Path, n: u64, repeats: usize, label: &str) -> (Vec<f64>, Vec<f64>, Vec<f64>, u64) {
    let data = log.parent().expect("the log's folder");
    let (out_rs, out_py) = (data.join(OURS), data.join("python.parquet"));
    let spec = IngestSpec {
        inputs: vec![log.to_path_buf()],
        ..Default::default()
    };
    let (mut ours, mut floors, mut py) = (vec![], vec![], vec![]);
    let mut uncompressed = 0;
    for r in 0..repeats {
        let (f, u) = floor(log);
        floors.push(f);
        uncompressed = u;
        let start = Instant::now();
        let report = ingest(&spec, &out_rs, &NoProgress).expect("ingest");
        ours.push(start.elapsed().as_secs_f64());
        assert_eq!(report.meta.transitions, n);
        py.push(python_ingest(log, &out_py));
        eprintln!(
            "{label}repeat {r}: ours {:.3}s floor {:.3}s python {:.3}s",
            ours[r], floors[r], py[r]
        );
    }
    (ours, floors, py, uncompressed)
}

fn best(xs: &[f64]) -> f64 {
    xs.iter().cloned().fold(f64::INFINITY, f64::min)
}

fn main() {
    let n: u64 = std::env::var("LVREP_BENCH_TRANSITIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let data = root().join("target/bench-data");
    std::fs::create_dir_all(&data).unwrap();
    let log = data.join(format!("transitions-{n}.mcap"));
    if !log.exists() {
        eprintln!("generating {} with the Python mcap writer", log.display());
        let st = Command::new(python())
            .arg(script())
            .args(["gen"])
            .arg(&log)
            .args(["--transitions", &n.to_string()])
            .status()
            .expect("run python");
        assert!(st.success());
    }
    let file_bytes = std::fs::metadata(&log).unwrap().len();
    // This VM's wall times swing by 2× within minutes (the host's load),
    // so each side gets several tries, its best counts, and the three are
    // also compared try by try (each try runs them back to back).
    let (ours, floors, py, uncompressed) = tries(&log, n, 5, "");
    // The other encodings: the same rows, exported from our Parquet file.
    let mut by_encoding = serde_json::Map::new();
    let (meta, rows) = lvrep::dataset::parquet::load(&data.join(OURS)).expect("load our dataset");
    for encoding in [Encoding::Protobuf, Encoding::Cdr] {
        let name = encoding.to_string();
        let log = data.join(format!("transitions-{n}-{name}.mcap"));
        if !log.exists() {
            eprintln!("writing {}", log.display());
            let stride = std::num::NonZeroU64::MIN;
            export(&log, encoding, &meta, "bench", &rows, stride).expect("export");
        }
        let (ours, floors, py, _) = tries(&log, n, 3, &format!("{name} "));
        let (o, f, p) = (best(&ours), best(&floors), best(&py));
        by_encoding.insert(
            name,
            serde_json::json!({
                "file_bytes": std::fs::metadata(&log).unwrap().len(),
                "repeats": {"ours": ours, "floor": floors, "python": py},
                "best_seconds": {"ours": o, "floor": f, "python": p},
                "transitions_per_second": {"ours": n as f64 / o, "python": n as f64 / p},
                "speedup_vs_python": p / o,
                "ratio_to_floor": o / f,
            }),
        );
    }
    let (o, f, p) = (best(&ours), best(&floors), best(&py));
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let paired =
        |num: &[f64], den: &[f64]| median(num.iter().zip(den).map(|(a, b)| a / b).collect());
    let result = serde_json::json!({
        "bench": "ingest",
        "what": "MCAP (JSON transitions, zstd chunks, obs 17, action 6) -> zstd Parquet, sorted by (episode, step)",
        "transitions": n,
        "file_bytes": file_bytes,
        "uncompressed_bytes": uncompressed,
        "threads": rayon::current_num_threads(),
        "repeats": {"ours": ours, "floor": floors, "python": py},
        "best_seconds": {"ours": o, "floor": f, "python": p},
        "transitions_per_second": {"ours": n as f64 / o, "python": n as f64 / p},
        "speedup_vs_python": p / o,
        "ratio_to_floor": o / f,
        "median_of_tries": {"speedup_vs_python": paired(&py, &ours), "ratio_to_floor": paired(&ours, &floors)},
        "aims": {"speedup_vs_python": ">= 10", "ratio_to_floor": "<= 3"},
        "other_encodings": by_encoding,
        "lvrep_version": lvrep::VERSION,
    });
    let dir = root().join("reports/bench");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("ingest.json"),
        serde_json::to_string_pretty(&result).unwrap() + "\n",
    )
    .unwrap();
    println!("{}", serde_json::to_string_pretty(&result).unwrap());
}
