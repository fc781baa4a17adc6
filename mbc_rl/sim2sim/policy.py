"""The exported network: (proprio, proprio_history, heightmap, last_a_percep) -> (joint_targets, actions, a_percep),
through onnxruntime (controller.onnx) or TorchScript (controller.pt), in float32 numpy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

INPUTS = ("proprio", "proprio_history", "heightmap", "last_a_percep")
OUTPUTS = ("joint_targets", "actions", "a_percep")
FORMATS = ("onnx", "torchscript")


class OnnxPolicy:
    def __init__(self, path: str | Path, threads: int = 1):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads  # one core per worker process: the physics gets the others
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        names = [i.name for i in self.session.get_inputs()]
        if names != list(INPUTS):
            raise ValueError(f"{path}: inputs {names}, expected {list(INPUTS)} (fix: re-export with mbc_rl.export)")

    def __call__(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(self.session.run(list(OUTPUTS), {k: np.ascontiguousarray(a, np.float32)
                                                      for k, a in zip(INPUTS, args)}))


class TorchScriptPolicy:
    def __init__(self, path: str | Path, threads: int = 1):
        import torch

        torch.set_num_threads(threads)
        self.torch = torch
        self.module = torch.jit.load(str(path), map_location="cpu").eval()

    def __call__(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        with self.torch.no_grad():
            out = self.module(*(self.torch.from_numpy(np.ascontiguousarray(a, np.float32)) for a in args))
        return tuple(o.numpy() for o in out)


def load_policy(directory: str | Path, fmt: str = "onnx", threads: int = 1):
    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {FORMATS}, got {fmt!r}")
    path = Path(directory) / ("controller.onnx" if fmt == "onnx" else "controller.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (fix: python -m mbc_rl.export --checkpoint PATH --out {directory})")
    return OnnxPolicy(path, threads) if fmt == "onnx" else TorchScriptPolicy(path, threads)
