"""Reads a tenon recording (`--rerun FILE.rrd`) back with the rerun SDK from PyPI
(`rerun-sdk`, the version of the Rust SDK that wrote it) and prints what it found, one
`key value` line each, for tests/rerun_cli.rs to check:

- `steps`: the steps (rows of `/agent/action`); `episodes`: the episodes (distinct values of
  the `episode` timeline);
- for each temporal entity, its number of rows (`/camera/crop 52`);
- `q_values_len`: the length of the first Q-value bar chart; `crop_size`: the first crop's
  width x height;
- `actions`: the action indices, in the order of the `step` timeline.
"""

import sys
from collections import Counter

from rerun.experimental import RrdReader


def column(batch, name):
    """The column `name` of `batch` (a timeline, or `Scalars:scalars`)."""
    if name not in batch.schema.names:
        raise SystemExit(f"no column {name} in {batch.schema.names}")
    return batch.column(name).to_pylist()


def main(path):
    rows = Counter()
    episodes = set()
    actions = []
    q_len = None
    crop = None
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        entity = chunk.entity_path
        rows[entity] += chunk.num_rows
        batch = chunk.to_record_batch()
        if entity == "/world/tcp":
            episodes.update(column(batch, "episode"))
        elif entity == "/agent/action":
            for step, value in zip(column(batch, "step"), column(batch, "Scalars:scalars")):
                actions.append((step, int(value[0])))
        elif entity == "/agent/q_values" and q_len is None:
            q_len = len(column(batch, "BarChart:values")[0][0]["buffer"])
        elif entity == "/camera/crop" and crop is None:
            fmt = column(batch, "Image:format")[0][0]
            crop = f"{fmt['width']}x{fmt['height']}"
    print("steps", rows["/agent/action"])
    print("episodes", len(episodes))
    for entity, n in sorted(rows.items()):
        print(entity, n)
    print("q_values_len", q_len)
    print("crop_size", crop)
    print("actions", " ".join(str(a) for _, a in sorted(actions)))


if __name__ == "__main__":
    main(sys.argv[1])
