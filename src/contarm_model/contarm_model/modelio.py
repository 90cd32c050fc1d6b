"""Saving and loading models: weights as safetensors, everything else as JSON. No pickle.

MODEL_DIR/
  weights.safetensors   the network's tensors (float64)
  model.json            format, direction, spec (delays, form, layers, the inputs' dead
                        band and play operators), normalisation (of the inputs after them),
                        units, actuation mode, arm length, input/output names, data
                        hash, metrics, training record, sha256 of weights.safetensors,
                        and the output map if the network predicts mapped outputs
                        (an inverse model's section moments: contarm_model.outputmap)
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from contarm_model.data import DataError, Normaliser
from contarm_model.narx import DELAY_CONVENTION, NarxModel, NarxNet, NarxSpec, SpecError
from contarm_model.outputmap import OutputMapError, output_map_from_json

FORMAT = "contarm-narx/1"
DIRECTIONS = ("forward", "inverse")


class ModelError(ValueError):
    """A model directory is missing, damaged, or does not fit how it is used."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_model(model: NarxModel, directory: str | Path, *, direction: str, actuation_mode: str,
               arm_length: float, input_names: list[str], output_names: list[str], dt: float,
               data_hash: str, metrics: dict | None = None, training: dict | None = None,
               extra: dict | None = None, units: dict | None = None) -> Path:
    """`units` ({"inputs": ..., "outputs": ...}) for data that are not an arm's (tension or servo
    position inputs, positions in m: the default)."""
    if direction not in DIRECTIONS:
        raise ModelError(f"direction must be one of {DIRECTIONS}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / "weights.safetensors"
    tensors = {name: t.detach().contiguous() for name, t in model.net.state_dict().items()}
    save_file(tensors, str(weights), metadata={"format": FORMAT})
    meta = {
        "format": FORMAT,
        "direction": direction,
        "spec": model.spec.to_json(),
        "normalisation": {"u": model.u_norm.to_json(), "y": model.y_norm.to_json(),
                          "features": model.f_norm.to_json()},
        "units": units or {"inputs": "N" if direction == "forward" and actuation_mode == "tension" else
                  ("ticks" if direction == "forward" else "m"),
                  "outputs": "m" if direction == "forward" else ("N" if actuation_mode == "tension" else "ticks")},
        "actuation_mode": actuation_mode,
        "delay_convention": DELAY_CONVENTION,
        "arm_length": float(arm_length),
        "input_names": list(input_names),
        "output_names": list(output_names),
        "dt": float(dt),
        "data_hash": data_hash,
        "metrics": metrics or {},
        "training": training or {},
        "weights_sha256": _sha256(weights),
        "parameters": model.n_parameters,
    }
    if model.output_map is not None:
        if list(output_names) != model.output_map.tendon_names:
            raise ModelError(f"output names {list(output_names)} are not the output map's "
                             f"{model.output_map.tendon_names}")
        meta["output_map"] = model.output_map.to_json()
    if model.output_bounds is not None:
        meta["output_bounds"] = {"low": model.output_bounds[0].tolist(), "high": model.output_bounds[1].tolist()}
    if extra:
        meta.update(extra)
    (directory / "model.json").write_text(json.dumps(meta, indent=2) + "\n")
    return directory


def load_model(directory: str | Path, *, direction: str | None = None) -> tuple[NarxModel, dict]:
    """Load and check a model directory; raises ModelError naming what is wrong."""
    directory = Path(directory)
    meta_path, weights = directory / "model.json", directory / "weights.safetensors"
    if not meta_path.is_file() or not weights.is_file():
        raise ModelError(f"{directory}: not a model directory (need model.json and weights.safetensors)")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ModelError(f"{meta_path}: not valid JSON: {error}") from None
    if meta.get("format") != FORMAT:
        raise ModelError(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if direction is not None and meta.get("direction") != direction:
        raise ModelError(f"{directory} is a {meta.get('direction')} model, a {direction} model is needed")
    if meta.get("weights_sha256") != _sha256(weights):
        raise ModelError(f"{weights}: checksum does not match model.json (file changed or damaged)")
    try:
        spec = NarxSpec.from_json(meta["spec"])
        norms = meta["normalisation"]
        u_norm, y_norm, f_norm = (Normaliser.from_json(norms[k]) for k in ("u", "y", "features"))
        arm_length = float(meta["arm_length"])
        dt = float(meta["dt"])
        output_map = output_map_from_json(meta.get("output_map"))
    except (KeyError, TypeError, SpecError, DataError, OutputMapError, ValueError) as error:
        raise ModelError(f"{meta_path}: bad or missing metadata: {error}") from None
    if not (arm_length > 0 and math.isfinite(arm_length) and dt > 0):
        raise ModelError(f"{meta_path}: arm_length and dt must be > 0")
    if (len(u_norm.mean), len(y_norm.mean), len(f_norm.mean)) != (spec.n_inputs, spec.n_outputs, spec.n_features):
        raise ModelError(f"{meta_path}: normalisation sizes do not match the spec")
    if (len(meta.get("input_names", [])) != spec.n_inputs
            or len(meta.get("output_names", [])) != n_model_outputs(meta)):
        raise ModelError(f"{meta_path}: input/output names do not match the spec")
    if output_map is not None and (output_map.n_encoded != spec.n_outputs
                                   or output_map.tendon_names != meta["output_names"]):
        raise ModelError(f"{meta_path}: the output map ({output_map.n_encoded} moments of "
                         f"{output_map.tendon_names}) does not match the spec and output names")
    try:
        tensors = load_file(str(weights))
    except (SafetensorError, OSError) as error:
        raise ModelError(f"{weights}: cannot read: {error}") from None
    net = NarxNet(spec)
    expected = {name: tuple(t.shape) for name, t in net.state_dict().items()}
    got = {name: tuple(t.shape) for name, t in tensors.items()}
    if expected != got:
        raise ModelError(f"{weights}: tensors {got} do not match the spec's network {expected}")
    if any(t.dtype != torch.float64 or not torch.all(torch.isfinite(t)) for t in tensors.values()):
        raise ModelError(f"{weights}: tensors must be finite float64")
    net.load_state_dict(tensors)
    model = NarxModel(spec, u_norm, y_norm, f_norm, net=net, output_map=output_map)
    if "output_bounds" in meta:  # models saved before bounds existed run unbounded
        try:
            model.set_output_bounds(meta["output_bounds"]["low"], meta["output_bounds"]["high"])
        except (KeyError, TypeError, ValueError) as error:
            raise ModelError(f"{meta_path}: bad output_bounds: {error}") from None
    return model, meta


def check_compatible(meta: dict, *, n_inputs: int, n_outputs: int, actuation_mode: str | None = None,
                     dt: float | None = None) -> None:
    """Refuse data that does not fit the model (sizes, actuation mode, sample time)."""
    spec = meta["spec"]
    if spec["n_inputs"] != n_inputs or n_model_outputs(meta) != n_outputs:
        raise ModelError(f"the model maps {spec['n_inputs']} -> {n_model_outputs(meta)} channels, "
                         f"the data has {n_inputs} -> {n_outputs}")
    if actuation_mode is not None and meta["actuation_mode"] != actuation_mode:
        raise ModelError(f"the model was trained on {meta['actuation_mode']} inputs, the data has {actuation_mode}")
    if dt is not None and not np.isclose(meta["dt"], dt, rtol=1e-6):
        raise ModelError(f"the model's sample time is {meta['dt']} s, the data's {dt} s")


def n_model_outputs(meta: dict) -> int:
    """How many outputs the model gives (an output map's tensions, not the moments its network predicts)."""
    output_map = meta.get("output_map")
    if isinstance(output_map, dict) and "n_tendons" in output_map:
        return int(output_map["n_tendons"])
    return int(meta["spec"]["n_outputs"])
