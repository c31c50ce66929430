"""Graph rewrites of the exported planner for onnxruntime's speed (docs/deploy.md "Latency").

* :func:`reorder_gelu_for_fusion` (always): the exporter writes GELU as
  ``x * (0.5 * (1 + erf(x / sqrt 2)))``, an ordering onnxruntime's GELU fusion does not match;
  ``(x * (1 + erf(x / sqrt 2))) * 0.5`` is the same number (scaling by 0.5 is exact) and is fused
  into one ``Gelu`` kernel: ~6 % off an encoder, the fused kernel's rounding ~3e-7 in the latent.
* :func:`fuse_member_encoders` (always, for two or more members): every member's encoder in one
  graph, ``latents`` (M, B, 64) in one ``run`` call: the same per-member nodes (the same numbers),
  ~10-15 % off a decision on one core (one session's memory plan and a warmer cache).
* :func:`quantize_encoder_int8` (opt-in, ``aquajepa export --quantize int8``): static QDQ of the
  encoders' convolutions, calibrated on observations of an episode store
  (:func:`calibration_observations`): ~1.7x on an encoder, and the numbers change (the deployed
  planner's tolerance for it is in docs/deploy.md).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.deploy.manifest import ENCODER_INPUTS, DeployError

FUSED_LATENTS = "latents"  # output of the fused encoders graph: (M, B, 64), members in manifest order
CALIBRATION_SAMPLES = 64  # observations the int8 calibration reads (evenly over the store's train split)
CALIBRATION_BATCH = 8
# The int8 encoders are compared with the float32 ones on the calibration observations; a larger
# |latent difference| than this means the quantization failed (seen ~0.01 on latents of scale ~1).
INT8_LATENT_LIMIT = 0.25
INT8_SCHEME = ("static QDQ of every Conv: int8 weights per output channel, uint8 activations, "
               "MinMax ranges over the calibration observations; everything else float32")


def reorder_gelu_for_fusion(model: Any) -> int:
    """Rewrite ``x * (0.5 * (1 + erf(x / sqrt 2)))`` as ``(x * (1 + erf(x / sqrt 2))) * 0.5`` in place.

    ``model`` is an ``onnx.ModelProto``; returns the number of GELUs rewritten. Only the two Mul
    nodes' inputs change, so names, shapes and outputs stay as exported.
    """
    graph = model.graph
    producer = {out: node for node in graph.node for out in node.output}
    consumers: dict[str, list[Any]] = collections.defaultdict(list)
    for node in graph.node:
        for name in node.input:
            consumers[name].append(node)

    def only_consumer(node: Any, op_type: str) -> Any | None:
        after = consumers[node.output[0]]
        return after[0] if len(after) == 1 and after[0].op_type == op_type else None

    rewritten = 0
    for erf in [node for node in graph.node if node.op_type == "Erf"]:
        scaled = producer.get(erf.input[0])
        one_plus = only_consumer(erf, "Add")
        half_of = one_plus and only_consumer(one_plus, "Mul")
        times_x = half_of and only_consumer(half_of, "Mul")
        if scaled is None or scaled.op_type != "Div" or one_plus is None or half_of is None or times_x is None:
            continue
        x = scaled.input[0]
        half = [name for name in half_of.input if name != one_plus.output[0]]
        if x not in times_x.input or len(half) != 1:
            continue
        half_of.input[:] = [x, one_plus.output[0]]
        times_x.input[:] = [half_of.output[0], half[0]]
        rewritten += 1
    return rewritten


def fuse_member_encoders(paths: Sequence[Path], out: Path) -> None:
    """One graph of every member's encoder (``paths``, in order) -> ``latents`` (M, B, 64) at ``out``.

    Each member's nodes and weights are copied under the prefix ``m<i>_``; the inputs are shared
    (the union of the members' inputs, in ``ENCODER_INPUTS`` order).
    """
    import onnx
    from onnx import compose, helper, numpy_helper

    members = [compose.add_prefix(onnx.load(str(p)), f"m{i}_", rename_inputs=False, rename_outputs=True)
               for i, p in enumerate(paths)]
    nodes, weights, infos, functions, inputs = [], [], [], [], {}
    latents = []
    for member in members:
        graph = member.graph
        nodes += graph.node
        weights += graph.initializer
        infos += graph.value_info
        functions += member.functions
        inputs.update({i.name: i for i in graph.input if i.name not in inputs})
        (output,) = graph.output
        nodes.append(helper.make_node("Unsqueeze", [output.name, "fused_axis0"], [output.name + "_member"]))
        latents.append(output.name + "_member")
    weights.append(numpy_helper.from_array(np.array([0], np.int64), "fused_axis0"))
    nodes.append(helper.make_node("Concat", latents, [FUSED_LATENTS], axis=0))
    batch, width = (d for d in members[0].graph.output[0].type.tensor_type.shape.dim)
    output = helper.make_tensor_value_info(FUSED_LATENTS, onnx.TensorProto.FLOAT,
                                           [len(members), batch.dim_param or batch.dim_value, width.dim_value])
    ordered = [inputs[name] for name in ENCODER_INPUTS if name in inputs]
    graph = helper.make_graph(nodes, "fused_encoders", ordered, [output], initializer=weights, value_info=infos)
    fused = helper.make_model(graph, opset_imports=members[0].opset_import, ir_version=members[0].ir_version)
    fused.functions.extend(functions)
    onnx.checker.check_model(fused, full_check=True)
    onnx.save(fused, str(out))


def calibration_observations(store_path: str | Path, camera_size: tuple[int, int], sonar_size: tuple[int, int],
                             samples: int = CALIBRATION_SAMPLES) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Up to ``samples`` encoder inputs from the train split of an episode store, evenly spaced.

    Returns the feeds (camera (N, H, W, 3) uint8, sonar (N, beams, bins), proprio (N, 15) physical,
    mask (N, 3), dvl_valid (N,) bool) and a description for the manifest. DeployError naming the
    store when it cannot be read, holds no training ticks or other sensor sizes than the export's.
    """
    from aquajepa.data.store import EpisodeStore, StoreError

    path = Path(store_path)
    try:
        store = EpisodeStore.open(path)
        episodes = store.episode_ids("train") or store.episode_ids()
        if not episodes:
            raise DeployError(f"--calibration {path}: the store holds no episodes")
        arrays = [store.read_arrays(e, ENCODER_INPUTS) for e in episodes]
    except (StoreError, OSError) as error:
        text = " ".join(str(error).split())
        raise DeployError(f"--calibration: {text}" if str(path) in text else f"--calibration {path}: {text}") from None
    for name, size in (("camera", camera_size), ("sonar", sonar_size)):
        got = tuple(arrays[0][name].shape[1:3])
        if got != tuple(size):
            raise DeployError(f"--calibration {path}: its {name} is {got[0]}x{got[1]}, the export's {name} size "
                              f"is {size[0]}x{size[1]} (calibrate on observations of the vehicle's sensors)")
    ticks = [(e, t) for e, a in enumerate(arrays) for t in range(len(a["proprio"]))]
    chosen = [ticks[i] for i in np.unique(np.linspace(0, len(ticks) - 1, min(samples, len(ticks))).astype(int))]
    feeds = {name: np.stack([arrays[e][name][t] for e, t in chosen]) for name in ENCODER_INPUTS}
    feeds["camera"] = feeds["camera"].astype(np.uint8)
    feeds["dvl_valid"] = feeds["dvl_valid"].astype(bool)
    for name in ("sonar", "proprio", "mask"):
        feeds[name] = feeds[name].astype(np.float32)
    about = {"store": str(path), "split": "train" if store.episode_ids("train") else "all",
             "episodes": len(episodes), "samples": len(chosen)}
    return feeds, about


def quantize_encoder_int8(fp32_path: Path, out: Path, feeds: Mapping[str, np.ndarray]) -> float:
    """Write the int8 (QDQ) version of the encoder graph ``fp32_path`` to ``out``, calibrated on ``feeds``.

    Returns the largest |latent_int8 - latent_fp32| over ``feeds``; DeployError above INT8_LATENT_LIMIT.
    """
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    count = len(next(iter(feeds.values())))
    batches = [{k: v[i:i + CALIBRATION_BATCH] for k, v in feeds.items()} for i in range(0, count, CALIBRATION_BATCH)]

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.pending = iter(batches)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.pending, None)

    prepared = out.with_suffix(".prepared.onnx")
    try:
        quant_pre_process(str(fp32_path), str(prepared))
        quantize_static(str(prepared), str(out), Reader(), quant_format=QuantFormat.QDQ, op_types_to_quantize=["Conv"],
                        per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    finally:
        prepared.unlink(missing_ok=True)
    onnx.checker.check_model(str(out), full_check=True)
    sessions = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (fp32_path, out)]
    worst = 0.0
    for batch in batches:
        fp32, int8 = (s.run(None, batch)[0] for s in sessions)
        worst = max(worst, float(np.max(np.abs(int8 - fp32))))
    if not worst <= INT8_LATENT_LIMIT:
        raise DeployError(f"{out.name}: the int8 encoder's latent differs from float32 by {worst:.3g} "
                          f"(> {INT8_LATENT_LIMIT}) on the calibration observations")
    return worst
