#!/usr/bin/env python3
"""Check a dataset Parquet file written by `lvrep ingest` against an expected.json.

    .venv/bin/python tests/python/check_parquet.py DATASET.parquet EXPECTED.json
    .venv/bin/python tests/python/check_parquet.py DATASET.parquet EXPECTED.json --expect-dropped REPORT.json

The file is read with BOTH pyarrow and polars. Checked:

* the schema, exactly: columns in this order
      episode UInt32, step UInt32,
      obs FixedSizeList<Float32, obs_dim>, action FixedSizeList<Float32, act_dim>,
      reward Float32, next_obs FixedSizeList<Float32, obs_dim>,
      terminated Boolean, truncated Boolean, timestamp_ns Int64
  with every field non-nullable except timestamp_ns (nullable);
* zstd compression on every column chunk of every row group, and the
  float columns encoded BYTE_STREAM_SPLIT;
* the key-value metadata `lvrep.dataset`: JSON with obs_dim, act_dim, env,
  source (list of {path, sha256, format}), episodes, transitions and
  lvrep_version, whose counts match the file and EXPECTED.json (a source path
  that exists as a file, as given or under --source-root, must hash to its
  sha256);
* every value, row by row in (episode, step) order, against EXPECTED.json:
  integers and booleans equal, floats equal as float32 (exactly), and
  timestamp_ns equal (null where the expected value is null).

With --expect-dropped REPORT.json, the drop counts of the report (its
"dropped" object, or the whole file when it is a plain {reason: count} object)
must equal EXPECTED.json's "dropped" (reasons with count 0 are ignored).

Exit status: 0 when everything matches, 1 on a mismatch (each one is printed),
2 when a file cannot be read.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

METADATA_KEY = b"lvrep.dataset"
MAX_VALUE_ERRORS = 20


class Checker:
    def __init__(self) -> None:
        self.errors: list[str] = []
        self.value_errors = 0

    def fail(self, msg: str) -> None:
        self.errors.append(msg)

    def value_fail(self, msg: str) -> None:
        self.value_errors += 1
        if self.value_errors <= MAX_VALUE_ERRORS:
            self.errors.append(msg)
        elif self.value_errors == MAX_VALUE_ERRORS + 1:
            self.errors.append(f"(more value mismatches not shown, stopping at {MAX_VALUE_ERRORS})")


def expected_columns(obs_dim: int, act_dim: int) -> list[tuple[str, str, int | None, bool]]:
    """(name, kind, list size, nullable)."""
    return [
        ("episode", "uint32", None, False),
        ("step", "uint32", None, False),
        ("obs", "fsl_f32", obs_dim, False),
        ("action", "fsl_f32", act_dim, False),
        ("reward", "float32", None, False),
        ("next_obs", "fsl_f32", obs_dim, False),
        ("terminated", "bool", None, False),
        ("truncated", "bool", None, False),
        ("timestamp_ns", "int64", None, True),
    ]


def describe(kind: str, size: int | None) -> str:
    return f"FixedSizeList<Float32, {size}>" if kind == "fsl_f32" else kind


# ---------------------------------------------------------------------------
# pyarrow
# ---------------------------------------------------------------------------


def arrow_type_matches(t: pa.DataType, kind: str, size: int | None) -> bool:
    if kind == "fsl_f32":
        return pa.types.is_fixed_size_list(t) and t.list_size == size and t.value_type == pa.float32()
    return t == {"uint32": pa.uint32(), "float32": pa.float32(), "bool": pa.bool_(), "int64": pa.int64()}[kind]


def check_arrow_schema(c: Checker, schema: pa.Schema, cols) -> None:
    names = [f.name for f in schema]
    want = [n for n, *_ in cols]
    if names != want:
        c.fail(f"pyarrow: columns are {names}, expected {want}")
    for name, kind, size, nullable in cols:
        if name not in names:
            continue
        f = schema.field(name)
        if not arrow_type_matches(f.type, kind, size):
            c.fail(f"pyarrow: column {name!r} has type {f.type}, expected {describe(kind, size)}")
        if f.nullable != nullable:
            c.fail(f"pyarrow: column {name!r} has nullable={f.nullable}, expected nullable={nullable}")


def check_compression(c: Checker, pf: pq.ParquetFile) -> None:
    md = pf.metadata
    if md.num_row_groups == 0 and md.num_rows > 0:
        c.fail("parquet: rows but no row group")
    bad = set()
    for rg in range(md.num_row_groups):
        for ci in range(md.num_columns):
            col = md.row_group(rg).column(ci)
            if col.compression != "ZSTD":
                bad.add((col.path_in_schema, col.compression))
            if col.physical_type == "FLOAT" and "BYTE_STREAM_SPLIT" not in col.encodings:
                bad.add((col.path_in_schema, "+".join(col.encodings)))
    for path, what in sorted(bad):
        c.fail(f"parquet: column chunk {path!r} is {what}, expected ZSTD and floats BYTE_STREAM_SPLIT")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_metadata(c: Checker, pf: pq.ParquetFile, expected: dict, nrows: int, source_root: Path | None) -> None:
    kv = pf.metadata.metadata or {}
    if METADATA_KEY not in kv:
        c.fail(f"parquet: key-value metadata {METADATA_KEY.decode()!r} is missing (keys: {sorted(k.decode() for k in kv)})")
        return
    try:
        meta = json.loads(kv[METADATA_KEY])
    except (ValueError, UnicodeDecodeError) as e:
        c.fail(f"metadata: {METADATA_KEY.decode()} is not JSON: {e}")
        return
    if not isinstance(meta, dict):
        c.fail(f"metadata: {METADATA_KEY.decode()} is not a JSON object")
        return
    for key in ("obs_dim", "act_dim", "env", "source", "episodes", "transitions", "lvrep_version"):
        if key not in meta:
            c.fail(f"metadata: key {key!r} is missing")
    for key, want in (
        ("obs_dim", expected["obs_dim"]),
        ("act_dim", expected["act_dim"]),
        ("episodes", expected["episodes"]),
        ("transitions", len(expected["transitions"])),
    ):
        if key in meta and meta[key] != want:
            c.fail(f"metadata: {key} = {meta[key]!r}, expected {want!r}")
    if "transitions" in meta and meta["transitions"] != nrows:
        c.fail(f"metadata: transitions = {meta['transitions']!r} but the file has {nrows} rows")
    if "env" in meta and not (meta["env"] is None or isinstance(meta["env"], str)):
        c.fail(f"metadata: env must be a string or null, got {meta['env']!r}")
    if "lvrep_version" in meta and not (isinstance(meta["lvrep_version"], str) and meta["lvrep_version"]):
        c.fail(f"metadata: lvrep_version must be a non-empty string, got {meta['lvrep_version']!r}")
    source = meta.get("source")
    if "source" in meta:
        if not isinstance(source, list) or not source:
            c.fail(f"metadata: source must be a non-empty list, got {source!r}")
            return
        for i, s in enumerate(source):
            if not isinstance(s, dict) or set(s) < {"path", "sha256", "format"}:
                c.fail(f"metadata: source[{i}] must be an object with path, sha256 and format, got {s!r}")
                continue
            if not isinstance(s["path"], str) or not s["path"]:
                c.fail(f"metadata: source[{i}].path must be a non-empty string")
            if not isinstance(s["format"], str) or not s["format"]:
                c.fail(f"metadata: source[{i}].format must be a non-empty string")
            if not isinstance(s["sha256"], str) or not re.fullmatch(r"[0-9a-f]{64}", s["sha256"]):
                c.fail(f"metadata: source[{i}].sha256 must be 64 lowercase hex digits, got {s['sha256']!r}")
                continue
            if isinstance(s["path"], str) and s["path"]:
                candidates = [Path(s["path"])]
                if source_root is not None:
                    candidates.append(source_root / s["path"])
                for p in candidates:
                    if p.is_file():
                        got = sha256_file(p)
                        if got != s["sha256"]:
                            c.fail(f"metadata: source[{i}] {p} has sha256 {got}, metadata says {s['sha256']}")
                        break


# ---------------------------------------------------------------------------
# Values
# ---------------------------------------------------------------------------


def expected_arrays(expected: dict) -> dict:
    t = expected["transitions"]
    obs_dim, act_dim = expected["obs_dim"], expected["act_dim"]

    def mat(key, dim):
        a = np.array([r[key] for r in t], dtype=np.float64).reshape(len(t), dim)
        return a.astype(np.float32)

    return {
        "episode": [r["episode"] for r in t],
        "step": [r["step"] for r in t],
        "obs": mat("obs", obs_dim),
        "action": mat("action", act_dim),
        "reward": np.array([r["reward"] for r in t], dtype=np.float64).astype(np.float32),
        "next_obs": mat("next_obs", obs_dim),
        "terminated": [bool(r["terminated"]) for r in t],
        "truncated": [bool(r["truncated"]) for r in t],
        "timestamp_ns": [r["timestamp_ns"] for r in t],
    }


def compare_values(c: Checker, reader: str, got: dict, want: dict, n: int) -> None:
    """got/want: column -> list (ints/bools/None) or float32 ndarray."""
    ep, st = want["episode"], want["step"]
    for col, w in want.items():
        g = got.get(col)
        if g is None:
            continue
        if len(g) != len(w):
            c.fail(f"{reader}: column {col!r} has {len(g)} values, expected {len(w)}")
            continue
        if isinstance(w, np.ndarray):
            g = np.asarray(g, dtype=np.float32).reshape(w.shape)
            with np.errstate(invalid="ignore"):
                eq = g == w
            if eq.ndim > 1:
                eq = eq.all(axis=1)
            for i in np.flatnonzero(~eq):
                c.value_fail(
                    f"{reader}: row {i} (expected episode {ep[i]}, step {st[i]}): {col} = {g[i].tolist()}, "
                    f"expected {w[i].tolist()}"
                )
        else:
            for i, (a, b) in enumerate(zip(g, w)):
                if a != b or (a is None) != (b is None):
                    c.value_fail(
                        f"{reader}: row {i} (expected episode {ep[i]}, step {st[i]}): {col} = {a!r}, expected {b!r}"
                    )


def arrow_values(table: pa.Table, cols) -> dict:
    out = {}
    for name, kind, size, _ in cols:
        if name not in table.column_names:
            continue
        col = table.column(name).combine_chunks()
        if kind == "fsl_f32" and pa.types.is_fixed_size_list(col.type) and col.type.list_size == size:
            if col.null_count or col.values.null_count:
                out[name] = [None] * len(col)  # forces a mismatch report
                continue
            out[name] = col.flatten().to_numpy(zero_copy_only=False).astype(np.float32).reshape(len(col), size)
        elif kind == "float32":
            out[name] = col.to_numpy(zero_copy_only=False).astype(np.float32)
        else:
            out[name] = col.to_pylist()
    return out


# ---------------------------------------------------------------------------
# polars
# ---------------------------------------------------------------------------


def polars_dtype(kind: str, size: int | None):
    return {
        "uint32": pl.UInt32,
        "float32": pl.Float32,
        "bool": pl.Boolean,
        "int64": pl.Int64,
        "fsl_f32": pl.Array(pl.Float32, size) if size else None,
    }[kind]


def check_polars(c: Checker, path: Path, cols, want: dict) -> None:
    try:
        df = pl.read_parquet(path)
    except Exception as e:  # noqa: BLE001
        c.fail(f"polars: cannot read the file: {e}")
        return
    names = df.columns
    want_names = [n for n, *_ in cols]
    if names != want_names:
        c.fail(f"polars: columns are {names}, expected {want_names}")
    got = {}
    for name, kind, size, nullable in cols:
        if name not in names:
            continue
        dt = df.schema[name]
        if dt != polars_dtype(kind, size):
            c.fail(f"polars: column {name!r} has dtype {dt}, expected {polars_dtype(kind, size)}")
            continue
        s = df.get_column(name)
        if not nullable and s.null_count():
            c.fail(f"polars: column {name!r} has {s.null_count()} nulls")
            continue
        if kind == "fsl_f32":
            got[name] = s.to_numpy().astype(np.float32).reshape(len(s), size)
        elif kind == "float32":
            got[name] = s.to_numpy().astype(np.float32)
        else:
            got[name] = s.to_list()
    compare_values(c, "polars", got, want, len(df))


# ---------------------------------------------------------------------------


def check_dropped(c: Checker, report_path: Path, expected: dict) -> None:
    report = json.loads(report_path.read_text())
    dropped = report.get("dropped", report) if isinstance(report, dict) else None
    if not isinstance(dropped, dict):
        c.fail(f"report {report_path}: no 'dropped' object")
        return
    got = {k: v for k, v in dropped.items() if v}
    want = {k: v for k, v in expected.get("dropped", {}).items() if v}
    if got != want:
        c.fail(f"report {report_path}: dropped = {dict(sorted(got.items()))}, expected {dict(sorted(want.items()))}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("parquet", type=Path)
    ap.add_argument("expected", type=Path)
    ap.add_argument("--expect-dropped", type=Path, metavar="REPORT.json", help="also compare the drop counts of this report")
    ap.add_argument(
        "--source-root",
        type=Path,
        help="directory that relative source paths in the metadata are relative to (default: the current directory)",
    )
    args = ap.parse_args()

    try:
        expected = json.loads(args.expected.read_text())
        pf = pq.ParquetFile(args.parquet)
        table = pf.read()
    except Exception as e:  # noqa: BLE001
        print(f"check_parquet: cannot read input: {e}", file=sys.stderr)
        return 2

    c = Checker()
    cols = expected_columns(expected["obs_dim"], expected["act_dim"])
    check_arrow_schema(c, pf.schema_arrow, cols)
    check_compression(c, pf)
    check_metadata(c, pf, expected, table.num_rows, args.source_root)
    n_want = len(expected["transitions"])
    if table.num_rows != n_want:
        c.fail(f"pyarrow: the file has {table.num_rows} rows, expected {n_want}")
    want = expected_arrays(expected)
    compare_values(c, "pyarrow", arrow_values(table, cols), want, table.num_rows)
    check_polars(c, args.parquet, cols, want)
    if args.expect_dropped is not None:
        try:
            check_dropped(c, args.expect_dropped, expected)
        except Exception as e:  # noqa: BLE001
            c.fail(f"report {args.expect_dropped}: cannot read: {e}")

    if c.errors:
        print(f"check_parquet: {args.parquet} does NOT match {args.expected}:", file=sys.stderr)
        for e in c.errors:
            print(f"  - {e}", file=sys.stderr)
        return 1
    print(
        f"check_parquet: OK {args.parquet}: {table.num_rows} transitions, {expected['episodes']} episodes, "
        f"obs_dim {expected['obs_dim']}, act_dim {expected['act_dim']} (pyarrow + polars)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
