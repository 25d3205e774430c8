"""Which lvrep binary a benchmark runs, and what made a run, written into
its run file so that runs of different code or machines can be told apart:
the lvrep binary and the checkout it was built from, and the processor. Used by bench_offline.py and
bench_online.py; only the standard library, so either script's Python runs it."""

import functools
import hashlib
import os
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def lvrep_exe():
    """The lvrep binary the benchmarks run: $LVREP, else the release build."""
    return Path(os.environ.get("LVREP", str(ROOT / "target/release/lvrep")))


@functools.cache
def file_sha256(path, mtime_ns, size):
    """The SHA-256 of the file at `path`, read once per version of it (its
    modification time and size): a benchmark of many runs hashes its
    binary once."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def lvrep_code():
    """The lvrep binary's (`lvrep_exe`) SHA-256 and modification time, and
    the checkout's commit with whether lvrep's sources then differed from it
    (a binary older than its checkout shows in the times)."""
    git = lambda *args: subprocess.run(["git", "-C", str(ROOT), *args],
                                       capture_output=True, text=True).stdout.strip()
    exe = lvrep_exe()
    st = exe.stat()
    built = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(st.st_mtime))
    return {"lvrep_sha256": file_sha256(exe, st.st_mtime_ns, st.st_size), "lvrep_built": built,
            "commit": git("rev-parse", "HEAD") or None,
            "sources_changed": bool(git("status", "--porcelain", "--", "src", "build.rs",
                                        "Cargo.toml", "Cargo.lock"))}


@functools.cache
def processor():
    """The processor this machine reports (model name, family and model from
    /proc/cpuinfo), so that CPU times are compared between runs on one kind
    of machine; None where it says nothing. Read once per process."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    info = {}
    for line in lines:
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
    if "model name" not in info:
        return None
    return f"{info['model name']} (family {info.get('cpu family', '?')}, model {info.get('model', '?')})"
