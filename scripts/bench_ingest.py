#!/usr/bin/env python3
"""Python peer of `lvrep ingest` for benchmarks (transition layout MCAP).

    .venv/bin/python scripts/bench_ingest.py gen    OUT.mcap --transitions N [--expected-json OUT.json]
    .venv/bin/python scripts/bench_ingest.py ingest IN.mcap OUT.parquet
    .venv/bin/python scripts/bench_ingest.py read   IN.mcap

gen     writes a transition-layout MCAP: topic /lvrep/transition, message
        encoding json (jsonschema schema), zstd chunks, obs_dim 17, act_dim 6,
        episodes of 1000 steps (the last one may be shorter), values exact in
        float32. With --expected-json it also writes the expected.json that
        tests/python/check_parquet.py takes (only sensible for small N).
ingest  reads a transition-layout MCAP with the mcap library (JSON messages by
        json.loads, protobuf and ROS 2 CDR ones by mcap-protobuf-support's and
        mcap-ros2-support's decoders), builds Arrow arrays with
        lvrep's dataset schema (FixedSizeList<Float32> obs/action/next_obs),
        sorts by (episode, step), renumbers episodes densely, and writes a
        zstd Parquet file with pyarrow, with the `lvrep.dataset` metadata.
read    only reads and decompresses every chunk (the I/O floor).

ingest and read print one JSON line: {"transitions": N, "seconds": S}, where S
is measured inside the script (imports and interpreter start excluded).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

TOPIC = "/lvrep/transition"
OBS_DIM, ACT_DIM, EPISODE_LEN = 17, 6, 1000
T0 = 1_717_000_000_000_000_000

JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "lvrep.Transition",
    "type": "object",
    "properties": {
        "episode": {"type": "integer", "minimum": 0},
        "step": {"type": "integer", "minimum": 0},
        "obs": {"type": "array", "items": {"type": "number"}},
        "action": {"type": "array", "items": {"type": "number"}},
        "reward": {"type": "number"},
        "next_obs": {"type": "array", "items": {"type": "number"}},
        "terminated": {"type": "boolean"},
        "truncated": {"type": "boolean"},
    },
    "required": ["episode", "step", "obs", "action", "reward", "next_obs", "terminated", "truncated"],
}


def dataset_schema(obs_dim: int, act_dim: int) -> pa.Schema:
    def fsl(n: int) -> pa.DataType:
        return pa.list_(pa.field("item", pa.float32(), nullable=False), n)

    return pa.schema(
        [
            pa.field("episode", pa.uint32(), nullable=False),
            pa.field("step", pa.uint32(), nullable=False),
            pa.field("obs", fsl(obs_dim), nullable=False),
            pa.field("action", fsl(act_dim), nullable=False),
            pa.field("reward", pa.float32(), nullable=False),
            pa.field("next_obs", fsl(obs_dim), nullable=False),
            pa.field("terminated", pa.bool_(), nullable=False),
            pa.field("truncated", pa.bool_(), nullable=False),
            pa.field("timestamp_ns", pa.int64(), nullable=True),
        ]
    )


# ---------------------------------------------------------------------------


def cmd_gen(out: Path, n: int, expected_json: Path | None) -> None:
    rng = np.random.default_rng(12345)
    # Values are k/256; their shortest repr is exact and parses back exactly.
    table = [repr(k / 256.0) for k in range(-1024, 1024)]  # index i -> (i - 1024) / 256
    transitions = []
    with open(out, "wb") as f:
        w = McapWriter(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="lvrep bench_ingest.py")
        sid = w.register_schema("lvrep.Transition", "jsonschema", json.dumps(JSON_SCHEMA).encode())
        cid = w.register_channel(TOPIC, "json", sid)
        i = 0
        episode = 0
        while i < n:
            steps = min(EPISODE_LEN, n - i)
            obs_idx = rng.integers(0, 2048, size=(steps + 1, OBS_DIM))
            act_idx = rng.integers(256 * 3, 256 * 5, size=(steps, ACT_DIM))  # [-1, 1)
            rew_idx = rng.integers(512, 1536, size=steps)  # [-2, 2)
            obs_str = ["[" + ",".join([table[v] for v in row]) + "]" for row in obs_idx.tolist()]
            act_str = ["[" + ",".join([table[v] for v in row]) + "]" for row in act_idx.tolist()]
            rew_list = rew_idx.tolist()
            terminated_ep = episode % 2 == 0 and steps == EPISODE_LEN
            for k in range(steps):
                last = k == steps - 1
                term = last and terminated_ep
                trunc = last and not terminated_ep
                data = (
                    f'{{"episode":{episode},"step":{k},"obs":{obs_str[k]},"action":{act_str[k]},'
                    f'"reward":{table[rew_list[k]]},"next_obs":{obs_str[k + 1]},'
                    f'"terminated":{"true" if term else "false"},"truncated":{"true" if trunc else "false"}}}'
                )
                t = T0 + i * 1_000_000
                w.add_message(cid, log_time=t, data=data.encode(), publish_time=t, sequence=i)
                if expected_json is not None:
                    transitions.append(
                        {
                            "episode": episode,
                            "step": k,
                            "obs": json.loads(obs_str[k]),
                            "action": json.loads(act_str[k]),
                            "reward": json.loads(table[rew_list[k]]),
                            "next_obs": json.loads(obs_str[k + 1]),
                            "terminated": term,
                            "truncated": trunc,
                            "timestamp_ns": t,
                        }
                    )
                i += 1
            episode += 1
        w.finish()
    if expected_json is not None:
        expected = {
            "obs_dim": OBS_DIM,
            "act_dim": ACT_DIM,
            "episodes": episode,
            "transitions": transitions,
            "dropped": {},
        }
        expected_json.write_text(json.dumps(expected) + "\n")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


FIELDS = ("episode", "step", "obs", "action", "reward", "next_obs", "terminated", "truncated")


def transitions(src: Path):
    """(fields, log_time) of every message on TOPIC: JSON by json.loads, protobuf
    and ROS 2 CDR by the mcap-protobuf-support and mcap-ros2-support decoders."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    loads = json.loads
    with open(src, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), Ros2DecoderFactory()])
        encodings = {c.message_encoding for c in reader.get_summary().channels.values() if c.topic == TOPIC}
        if encodings == {"json"}:
            for _schema, _channel, message in reader.iter_messages(topics=[TOPIC], log_time_order=False):
                yield loads(message.data), message.log_time
        else:
            for _schema, _channel, message, m in reader.iter_decoded_messages(
                topics=[TOPIC], log_time_order=False
            ):
                yield {k: getattr(m, k) for k in FIELDS}, message.log_time



def cmd_ingest(src: Path, out: Path) -> int:
    episodes, steps, rewards, terms, truncs, times = [], [], [], [], [], []
    obs, act, nxt = [], [], []
    for d, log_time in transitions(src):
        episodes.append(d["episode"])
        steps.append(d["step"])
        obs.extend(d["obs"])
        act.extend(d["action"])
        nxt.extend(d["next_obs"])
        rewards.append(d["reward"])
        terms.append(d["terminated"])
        truncs.append(d["truncated"])
        times.append(log_time)
    n = len(steps)
    if n == 0:
        raise SystemExit(f"{src}: no message on {TOPIC}")
    obs_dim, act_dim = len(obs) // n, len(act) // n
    if len(obs) != n * obs_dim or len(nxt) != n * obs_dim or len(act) != n * act_dim:
        raise SystemExit(f"{src}: inconsistent obs/action lengths")

    episode_src = np.asarray(episodes, dtype=np.int64)
    step = np.asarray(steps, dtype=np.uint32)
    dense_ids, episode = np.unique(episode_src, return_inverse=True)
    order = np.lexsort((step, episode))

    def fsl(values: list, dim: int) -> pa.Array:
        flat = np.asarray(values, dtype=np.float32).reshape(n, dim)[order].reshape(-1)
        return pa.FixedSizeListArray.from_arrays(pa.array(flat), dim)

    schema = dataset_schema(obs_dim, act_dim)
    meta = {
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "env": None,
        "source": [{"path": str(src), "sha256": sha256_file(src), "format": "mcap"}],
        "episodes": int(len(dense_ids)),
        "transitions": n,
        "lvrep_version": "bench_ingest.py",
    }
    arrays = [
        pa.array(episode.astype(np.uint32)[order]),
        pa.array(step[order]),
        fsl(obs, obs_dim),
        fsl(act, act_dim),
        pa.array(np.asarray(rewards, dtype=np.float32)[order]),
        fsl(nxt, obs_dim),
        pa.array(np.asarray(terms, dtype=bool)[order]),
        pa.array(np.asarray(truncs, dtype=bool)[order]),
        pa.array(np.asarray(times, dtype=np.int64)[order]),
    ]
    arrays = [a.cast(f.type) for a, f in zip(arrays, schema)]
    table = pa.Table.from_arrays(arrays, schema=schema.with_metadata({"lvrep.dataset": json.dumps(meta)}))
    pq.write_table(table, out, compression="zstd")
    return n


def cmd_read(src: Path) -> int:
    import lz4.frame
    import zstandard

    zstd = zstandard.ZstdDecompressor()
    total = 0
    with open(src, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                if record.compression == "zstd":
                    data = zstd.decompress(record.data, max_output_size=record.uncompressed_size)
                elif record.compression == "lz4":
                    data = lz4.frame.decompress(record.data)
                else:
                    data = record.data
                if len(data) != record.uncompressed_size:
                    raise SystemExit(f"{src}: chunk decompressed to {len(data)} bytes, expected {record.uncompressed_size}")
                total += len(data)
    with open(src, "rb") as f:
        summary = make_reader(f).get_summary()
        stats = summary.statistics
        ids = [c.id for c in summary.channels.values() if c.topic == TOPIC]
        return sum(stats.channel_message_counts.get(i, 0) for i in ids)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("gen", help="write a transition-layout JSON MCAP")
    g.add_argument("out", type=Path)
    g.add_argument("--transitions", type=int, required=True)
    g.add_argument("--expected-json", type=Path, help="also write the expected.json for check_parquet.py")
    i = sub.add_parser("ingest", help="MCAP -> Parquet, timed")
    i.add_argument("src", type=Path)
    i.add_argument("out", type=Path)
    r = sub.add_parser("read", help="read + decompress all chunks, timed")
    r.add_argument("src", type=Path)
    args = ap.parse_args()

    start = time.perf_counter()
    if args.cmd == "gen":
        cmd_gen(args.out, args.transitions, args.expected_json)
        return 0
    n = cmd_ingest(args.src, args.out) if args.cmd == "ingest" else cmd_read(args.src)
    seconds = time.perf_counter() - start
    print(json.dumps({"transitions": n, "seconds": round(seconds, 6)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
