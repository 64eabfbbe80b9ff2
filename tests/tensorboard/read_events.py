"""Prints the scalars of the TensorBoard event files in a directory as JSON,
read with TensorBoard's own reader (EventAccumulator):
{"tag": [[step, value], ...], ...}.

    read_events.py DIR
"""
import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main(path):
    ea = EventAccumulator(path, size_guidance={"scalars": 0})
    ea.Reload()
    out = {tag: [[e.step, e.value] for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
