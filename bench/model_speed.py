"""NARX identification: training time, accuracy, DDS latency, and sysidentpy side by side.

On 6000 samples of roboarm.yaml from datagen (seed 1, the defaults), 90/10 split:
- our forward model with RECIPE (one network per axis, LM): training time on
  one core, free-run test metrics;
- `forward_kinematics` round trip over Fast DDS to narx_node (one input), p50/p99;
- sysidentpy 0.9 on the same data and split: NARXNN (torch, Adam; free run with
  steps_ahead=None) and FROLS polynomial NARX, one MISO model per axis.
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SAMPLES, SEED = 6000, 1
RECIPE = {"na": 2, "nb": 0, "hidden": 40, "per_output": True, "epochs": 600, "max_fail": 25, "weight_decay": 1e-3}


def _exe(package: str, name: str) -> str:
    from contarm_common.executables import find_executable

    return str(find_executable(package, name))


def _axis_rmse_mm(estimate, measured):
    return [round(float(np.sqrt(np.mean((estimate[:, k] - measured[:, k]) ** 2))) * 1000, 4) for k in range(3)]


def _axis_max_pct(estimate, measured, length):
    return [round(float(np.max(np.abs(estimate[:, k] - measured[:, k]))) / length * 100, 4) for k in range(3)]


def _sysidentpy(data, split) -> dict:
    """sysidentpy's FROLS (degree 2) and NARXNN (40 tanh units, Adam) with lags 2, as
    identification.py runs them (one MISO model per axis)."""
    import torch
    from identification import frols, narxnn

    torch.set_num_threads(1)
    fit_end = split.validation.stop
    x_fit, y_fit = data.u[:fit_end], data.y[:fit_end]
    x_test, y_test = data.u[split.test], data.y[split.test]
    lag, out = 2, {}
    for key, call, extra in (("frols_polynomial", lambda: frols(x_fit, y_fit, x_test, y_test, lag, 2),
                              {"degree": 2, "lags": lag}),
                             ("narxnn_adam", lambda: narxnn(x_fit, y_fit, x_test, y_test, lag, 40),
                              {"epochs": 200, "hidden": 40})):
        try:
            estimate, seconds = call()
        except Exception as error:  # report it beside the other results
            out[key] = {"error": repr(error)}
            continue
        out[key] = {"seconds": round(seconds, 2), **extra,
                    "test_free_run_rmse_mm": _axis_rmse_mm(estimate, y_test[lag:]),
                    "test_free_run_max_pct_L": _axis_max_pct(estimate, y_test[lag:], data.arm_length)}
    return out


def _fk_latency(model_dir: Path) -> dict:
    from contarm_common.domains import use_own_domain

    use_own_domain()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from contarm_interfaces.msg import TendonCommand
    from contarm_interfaces.srv import ForwardKinematics

    node_proc = subprocess.Popen([_exe("contarm_model", "narx_node"), "--ros-args", "-p",
                                  f"forward_model:={model_dir}"], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    rclpy.init()
    try:
        node = rclpy.create_node("fk_latency_bench")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        client = node.create_client(ForwardKinematics, "forward_kinematics")
        deadline = time.monotonic() + 60
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise TimeoutError("narx_node did not come up")
            executor.spin_once(timeout_sec=0.05)
        request = ForwardKinematics.Request(inputs=[TendonCommand(values=[0.5, 0.05, 0.05, 0.05, 0.3, 0.05])])
        samples = []
        for i in range(550):
            start = time.perf_counter()
            future = client.call_async(request)
            while not future.done():
                executor.spin_once(timeout_sec=0.001)
            if not future.result().success:
                raise RuntimeError(future.result().message)
            if i >= 50:
                samples.append(time.perf_counter() - start)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        node_proc.terminate()
        node_proc.wait(10)
    ms = sorted(s * 1000 for s in samples)
    return {"n": len(ms), "p50_ms": round(statistics.median(ms), 3), "p99_ms": round(ms[int(0.99 * (len(ms) - 1))], 3),
            "max_ms": round(ms[-1], 3)}


def run() -> dict:
    from contarm_model.data import contiguous_split, load_npz

    work = Path(tempfile.mkdtemp(prefix="contarm_model_bench_"))
    data_path = work / "data.npz"
    subprocess.run([_exe("contarm_sim", "datagen"), "--config", "roboarm", "--samples", str(SAMPLES), "--seed",
                    str(SEED), "--out", str(data_path), "--quiet"], check=True)
    model_dir = work / "fk"
    started = time.perf_counter()
    subprocess.run([_exe("contarm_model", "train"), "--data", str(data_path), "--direction", "forward", "--out",
                    str(model_dir), "--na", str(RECIPE["na"]), "--nb", str(RECIPE["nb"]), "--hidden",
                    str(RECIPE["hidden"]), "--epochs", str(RECIPE["epochs"]), "--max-fail", str(RECIPE["max_fail"]),
                    "--weight-decay", str(RECIPE["weight_decay"])] + (["--per-output"] if RECIPE["per_output"] else [])
                   + ["--quiet"], check=True)
    train_wall = time.perf_counter() - started
    meta = json.loads((model_dir / "model.json").read_text())
    free = meta["metrics"]["test"]["free_run"]
    ours = {"recipe": RECIPE, "training_seconds": meta["training"]["seconds"], "train_command_wall_s": round(train_wall, 2),
            "epochs": meta["training"]["epochs"], "parameters": meta["parameters"],
            "test_free_run_rmse_mm": [round(free[a]["rmse"] * 1000, 4) for a in "xyz"],
            "test_free_run_max_pct_L": [round(free[a]["max_pct_L"], 4) for a in "xyz"]}
    data = load_npz(data_path)
    split = contiguous_split(len(data))
    result = {"data": {"config": "roboarm", "samples": SAMPLES, "seed": SEED}, "contarm_forward": ours,
              "forward_kinematics_round_trip": _fk_latency(model_dir),
              "goals": {"training_seconds_max": 60, "fk_p99_ms_max": 5, "rmse_mm_max": 0.7, "max_pct_L_max": 0.3}}
    try:
        result["sysidentpy"] = _sysidentpy(data, split)
    except Exception as error:  # report, do not hide the rest
        result["sysidentpy"] = {"error": repr(error)}
    print(json.dumps(result, indent=2), file=sys.stderr)
    return result
