"""Deploy a learned controller as one ONNX graph and run it without mpcq (docs/design.md §6).

Trains a tiny surrogate of the paper's MPC (N = 3) on a small generated dataset, or loads the
policy folder given as the argument, exports it with :func:`mpcq.deploy.onnx.export_onnx` and runs the
file with plain onnxruntime: raw ``x_qs``, ``x_ref`` and a channel mask in, the label out (the
features, the nearest quantised direction and the mask are inside the graph). It prints how often
the graph picks the Python policy's move on the paper's test split, with all channels and with one
channel dropped per row, and what one decision costs each way.

Run it with ``python examples/export_controller.py [MODEL] [--out controller.onnx]`` (10–30 s
with no MODEL, most of it the training).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

import mpcq
import mpcq.data as ds
from mpcq.deploy.onnx import export_onnx
from mpcq.learn.surrogate import TrainConfig, train_surrogate


def tiny_surrogate(folder: Path) -> mpcq.learn.mlp.MLPPolicy:
    """A small surrogate of the paper's MPC (1000 rows, 32x32, a few epochs): seconds, not minutes."""
    data = folder / "train.parquet"
    if not data.exists():
        ds.generate(ds.GenerationConfig(n=1000, steps=20, perturb=0.02), data, workers=1)
    policy, _ = train_surrogate(data, TrainConfig(hidden=(32, 32), epochs=4, lr=1e-2, batch=256, seed=0))
    return policy


def median_us(fn, count: int = 300) -> float:
    times = []
    for i in range(count):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", type=Path, help="a policy folder (default: train a tiny one)")
    parser.add_argument("--out", type=Path, default=Path("controller.onnx"), help="the ONNX file to write")
    args = parser.parse_args()

    work = Path("export-example")
    work.mkdir(exist_ok=True)
    policy = mpcq.load_policy(args.model) if args.model else tiny_surrogate(work)
    path = export_onnx(policy, args.out)
    print(f"{policy!r} -> {path} ({path.stat().st_size / 1024:.0f} KiB)")

    # the paper's test split of this scenario and horizon: states the MPC itself visits
    test = work / f"{policy.scenario.name}-test.parquet"
    if not test.exists():
        ds.generate(ds.test_split_config(policy.scenario.name, max(policy.horizon, 1)), test, workers=1)
    table, _ = ds.load_dataset(test)
    X = ds.vectors(table, "x_qs").astype(np.float32)  # the graph's inputs are float32
    Xr = ds.vectors(table, "x_ref").astype(np.float32)
    m = policy.scenario.m
    rng = np.random.default_rng(0)
    masks = np.ones((len(X), m), np.float32)
    masks[np.arange(len(X)), rng.integers(0, m, len(X))] = 0.0  # one dropped channel per row

    # plain onnxruntime: what a deployment runs, no mpcq involved
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    print("inputs:", [(i.name, i.shape) for i in session.get_inputs()])
    all_on = np.ones((1, m), np.float32)  # one mask row broadcasts over the batch
    labels, _ = session.run(["label", "logits"], {"x_qs": X, "x_ref": Xr, "available": all_on})
    dropped, _ = session.run(["label", "logits"], {"x_qs": X, "x_ref": Xr, "available": masks})
    want = policy.act_batch(X.astype(float), Xr.astype(float))
    want_dropped = policy.act_batch(X.astype(float), Xr.astype(float), available=masks.astype(bool))
    print(
        f"agreement on the {len(X)} test rows: {np.mean(labels == want):.2%} with all channels, "
        f"{np.mean(dropped == want_dropped):.2%} with one channel dropped per row"
    )

    def onnx_one(i: int) -> None:
        session.run(
            ["label"], {"x_qs": X[i % len(X)][None], "x_ref": Xr[i % len(X)][None], "available": all_on}
        )

    def python_one(i: int) -> None:
        policy.act(X[i % len(X)].astype(float), Xr[i % len(X)].astype(float))

    feeds = {"x_qs": X, "x_ref": Xr, "available": all_on}
    batch = median_us(lambda i: session.run(["label"], feeds), count=7) / len(X)
    print(
        f"one decision: onnxruntime {median_us(onnx_one):.1f} µs, mpcq's compiled act "
        f"{median_us(python_one):.1f} µs; onnxruntime batched {batch:.2f} µs per row"
    )


if __name__ == "__main__":
    main()
