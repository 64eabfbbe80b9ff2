"""Runs an ONNX policy with onnxruntime on the observations of an npz file
and prints its outputs as JSON (the ONNX test, tests/tests/onnx.rs).

    python tests/onnx_run.py MODEL.onnx OBS.npz
"""
import json
import sys

import numpy as np
import onnxruntime as ort

model, obs_file = sys.argv[1], sys.argv[2]
sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
obs = np.load(obs_file)["obs"].astype(np.float32)
names = [o.name for o in sess.get_outputs()]
outs = sess.run(names, {"obs": obs})
print(json.dumps({
    "inputs": [(i.name, i.shape) for i in sess.get_inputs()],
    "outputs": {n: o.astype(np.float64).ravel().tolist() for n, o in zip(names, outs)},
}))
