#!/usr/bin/env python3
"""Read a musclespace samples.mcap (schema v1, docs/mcap.md) with the official
`mcap` package and numpy: per frame, an array of shape (samples, actuators).

    pip install mcap numpy
    python3 docs/read_samples.py samples.mcap [--dump out.json]
"""
import argparse
import json
import struct
from collections import defaultdict

import numpy as np
from mcap.reader import make_reader

HEADER = struct.Struct("<IIQIIB")  # frame, chain, first_step, n_rows, n_cols, dtype
DTYPES = {1: np.dtype("<f4"), 2: np.dtype("<f8")}


def read_samples(path):
    """Returns (run metadata dict, {frame_idx: array (samples, actuators)}).
    Rows are ordered by (chain_idx, first_step), as SampleReader.frame_batches."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        run = next(m for m in reader.iter_metadata() if m.name == "musclespace.run")
        meta = json.loads(run.metadata["run_json"])
        batches = defaultdict(list)
        for _schema, channel, message in reader.iter_messages(topics=["/samples"]):
            assert channel.message_encoding == "musclespace.samples.v1"
            frame, chain, first_step, n_rows, n_cols, dtype = HEADER.unpack_from(message.data)
            rows = np.frombuffer(message.data, DTYPES[dtype], n_rows * n_cols, HEADER.size)
            batches[frame].append((chain, first_step, rows.reshape(n_rows, n_cols)))
    frames = {
        frame: np.concatenate([rows for _c, _s, rows in sorted(bs, key=lambda b: b[:2])])
        for frame, bs in sorted(batches.items())
    }
    return meta, frames


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path")
    parser.add_argument("--dump", help="write {actuator_names, frames: {idx: rows}} as JSON")
    args = parser.parse_args()
    meta, frames = read_samples(args.path)
    names = meta["actuator_names"]
    print(f"{args.path}: schema v{meta['schema_version']}, seed {meta['seed']}, "
          f"{len(names)} actuators ({meta['n_muscles']} muscles), precision {meta['precision']}")
    for frame, a in frames.items():
        mean = ", ".join(f"{n}={m:.3f}" for n, m in zip(names[:3], a.mean(axis=0)))
        print(f"  frame {frame}: {a.shape[0]} samples x {a.shape[1]} actuators, dtype {a.dtype}, "
              f"mean {mean}{', ...' if len(names) > 3 else ''}")
    if args.dump:
        # float(np.float32) is exact, and Python's repr round-trips.
        out = {"actuator_names": names,
               "frames": {str(k): a.astype(float).tolist() for k, a in frames.items()}}
        with open(args.dump, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main()
