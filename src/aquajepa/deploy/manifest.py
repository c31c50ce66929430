"""The exported planner's folder and its ``manifest.json`` (shared by the export and the runtime).

An export folder (``aquajepa export --out DIR``) holds::

    manifest.json          what the runtime needs besides the graphs (this module's format)
    encoder_seed<S>.onnx   one per ensemble member: raw sensors -> latent z (B, 64)
    encoders.onnx          (two or more members) every member's encoder in one graph -> latents (M, B, 64)
    scorer.onnx            every member's transition + heads over the candidate library, and the cost

The manifest records the format version, the method, the sensor sizes the encoders take, the
model image size, horizon and replan interval, the cost weights, the candidate library, the
residual constants, the execution, each member's proprio normalization, the quantization (absent
or ``{"mode": "none"}``: float32) and the SHA-256 digests of the source checkpoint files and of
every graph. :func:`read_manifest` checks all of it and
names the file or field at fault. Torch-free (numpy is not even needed).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

FORMAT = "aquajepa-onnx-planner"
FORMAT_VERSION = 1
MANIFEST_FILE = "manifest.json"
SCORER_FILE = "scorer.onnx"
FUSED_ENCODERS_FILE = "encoders.onnx"

# Graph input and output names (the export writes them, the runtime feeds and reads them).
ENCODER_INPUTS = ("camera", "sonar", "proprio", "mask", "dvl_valid")
ENCODER_OUTPUTS = ("latent",)
SCORER_INPUTS = ("latents", "goal_body", "previous_command", "base_velocity", "residual")
SCORER_OUTPUTS = ("candidates", "dv", "sonar_profile", "costs")

REQUIRED_FIELDS = ("method", "seeds", "image_size", "camera_size", "sonar_size", "horizon", "replan_every",
                   "num_candidates", "execution", "residual", "needs_images", "members", "scorer")


class DeployError(ValueError):
    """An export folder, or an input given to the deployed planner, is unusable; the message names
    the file or field."""


def encoder_file(seed: int) -> str:
    """File name of one member's observation encoder graph."""
    return f"encoder_seed{int(seed)}.onnx"


def sha256_file(path: str | Path) -> str:
    """``sha256:<hex>`` of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return f"sha256:{digest.hexdigest()}"


def _size(manifest: Mapping[str, Any], field: str, path: Path) -> tuple[int, int]:
    value = manifest[field]
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and v > 0 for v in value)):
        raise DeployError(f"{path}: field {field!r} must be two positive integers, got {value!r}")
    return int(value[0]), int(value[1])


def read_manifest(directory: str | Path, verify_digests: bool = True) -> dict[str, Any]:
    """Read and check ``DIR/manifest.json``; returns it with ``image_size``, ``camera_size`` and
    ``sonar_size`` as tuples.

    Raises :class:`DeployError` naming the file or field: no manifest, not JSON, another format
    or version, a missing field, a missing graph file, or (``verify_digests``) a graph whose
    bytes are not the ones exported.
    """
    directory = Path(directory)
    path = directory / MANIFEST_FILE
    if not directory.is_dir():
        raise DeployError(f"{directory}: no such export folder")
    if not path.is_file():
        raise DeployError(f"{path}: not found (is {directory} an `aquajepa export` folder?)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DeployError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise DeployError(f"{path}: format {got!r} is not {FORMAT!r}")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DeployError(f"{path}: format_version {version!r}; this aquajepa reads format_version "
                          f"{FORMAT_VERSION} (export the models again with this version)")
    missing = [f for f in REQUIRED_FIELDS if f not in manifest]
    if missing:
        raise DeployError(f"{path}: missing field(s) {missing}")
    for field in ("image_size", "camera_size", "sonar_size"):
        manifest[field] = _size(manifest, field, path)
    members = manifest["members"]
    if not isinstance(members, list) or not members:
        raise DeployError(f"{path}: field 'members' must list at least one ensemble member")
    graphs = [(f"members[{i}]", m) for i, m in enumerate(members)] + [("scorer", manifest["scorer"])]
    if "fused_encoders" in manifest:
        graphs.append(("fused_encoders", manifest["fused_encoders"]))
    for label, entry in graphs:
        if not isinstance(entry, dict) or "file" not in entry or "sha256" not in entry:
            raise DeployError(f"{path}: field {label} needs 'file' and 'sha256'")
        graph = directory / str(entry["file"])
        if not graph.is_file():
            raise DeployError(f"{graph}: missing ({label} of {path})")
        if verify_digests and sha256_file(graph) != entry["sha256"]:
            raise DeployError(f"{graph}: contents differ from the digest in {path} (a file from another export?)")
    return manifest
