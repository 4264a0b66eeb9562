"""Reads a TensorBoard event file with TensorBoard's own reader and prints its scalars as
JSON: {tag: [[step, value], ...]}. The agent's tests use it as an independent peer."""
import json
import sys

from tensorboard.backend.event_processing import event_accumulator

acc = event_accumulator.EventAccumulator(sys.argv[1])
acc.Reload()
print(json.dumps({t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}))
