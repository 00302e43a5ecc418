"""The exported policy file: what the ``lstm`` policy plugin loads. numpy only, no torch.

An ``.npz`` archive (numpy's zip of arrays, read with ``allow_pickle=False``) holding the float32
weights (``lstm.{l}.w_ih_t``, ``lstm.{l}.w_hh_t``: the LSTM matrices transposed, the layout the
runtime multiplies by; ``lstm.{l}.b_ih``, ``lstm.{l}.b_hh``, ``fc.w``, ``fc.b``, ``norm.mean``,
``norm.std``, ``norm.fill``; see :class:`~trackd.learn.sliding.LstmWeights`) and one array
``__meta__``: UTF-8 JSON with

- ``format`` = "trackd-policy", ``format_version``;
- ``spec``: classes, window (m), hidden, layers, features (the observation feature names);
- ``mode``: the mission mode it was trained for (mobility / manipulation);
- ``primitives``: :meth:`trackd.actions.PrimitiveTable.fingerprint` of the table it was trained on;
- ``provenance``: training runs, their hashes, steps, seed, accuracies, ... (free-form);
- ``sha256``: hash of everything else (meta without this key, then each array by sorted name,
  with its dtype and shape), so a damaged or edited file is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trackd.errors import InputError
from trackd.learn.sliding import LstmWeights

FORMAT = "trackd-policy"
FORMAT_VERSION = 1
META_KEY = "__meta__"


@dataclass
class PolicyFile:
    path: str
    meta: dict[str, Any]
    weights: LstmWeights
    #: sha256 of the whole file's bytes, as a run's log header records it.
    file_sha256: str = ""
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def window(self) -> int:
        return int(self.meta["spec"]["window"])

    @property
    def classes(self) -> int:
        return int(self.meta["spec"]["classes"])

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(self.meta["spec"]["features"])

    @property
    def mode(self) -> str:
        return str(self.meta.get("mode", ""))

    @property
    def content_sha256(self) -> str:
        return str(self.meta["sha256"])


def content_hash(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    body = {k: v for k, v in meta.items() if k != "sha256"}
    digest.update(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        arr = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
        digest.update(memoryview(arr).cast("B"))  # no copy: paper-size weights are 30 MB
    return digest.hexdigest()


def write_policy_file(
    path: str | Path,
    weights: LstmWeights,
    *,
    window: int,
    mode: str,
    features: tuple[str, ...],
    primitives_fingerprint: list[dict[str, Any]],
    provenance: dict[str, Any] | None = None,
) -> str:
    """Write a policy file; returns its content hash (also stored inside)."""
    weights.check()
    arrays = weights.to_arrays()
    meta: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "spec": {
            "classes": weights.classes,
            "window": int(window),
            "hidden": weights.hidden,
            "layers": weights.layers,
            "features": list(features),
        },
        "mode": mode,
        "primitives": primitives_fingerprint,
        "provenance": provenance or {},
    }
    meta["sha256"] = content_hash(meta, arrays)
    payload = dict(arrays)
    payload[META_KEY] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **payload)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)  # never leave a half-written policy where the daemon would load it
    return str(meta["sha256"])


def load_policy_file(path: str | Path) -> PolicyFile:
    """Read and verify a policy file; any problem is one :class:`InputError` line."""
    path = Path(path)
    file_digest = hashlib.sha256()
    try:
        with path.open("rb") as f:  # streamed: the daemon should not hold the file twice
            for chunk in iter(lambda: f.read(1 << 20), b""):
                file_digest.update(chunk)
    except FileNotFoundError:
        raise InputError(f"{path}: no such policy file; export one with `trackd learn export`") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a policy file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read policy file: {exc.strerror}") from None
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise InputError(f"{path}: not a readable policy file (corrupt or not .npz: {exc}); re-export it") from None
    if META_KEY not in arrays:
        raise InputError(f"{path}: not a trackd policy file (no {META_KEY} entry); export one with `trackd learn export`")
    try:
        meta = json.loads(arrays.pop(META_KEY).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: policy metadata is damaged ({exc}); re-export it") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f"{path}: not a trackd policy file (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise InputError(
            f"{path}: policy format version {meta.get('format_version')!r}, this trackd reads {FORMAT_VERSION}; "
            "re-export it with this version"
        )
    if content_hash(meta, arrays) != meta.get("sha256"):
        raise InputError(f"{path}: content hash mismatch: the file was damaged or modified after export; re-export it")
    try:
        weights = LstmWeights.from_arrays(arrays)
        spec = meta["spec"]
        if int(spec["classes"]) != weights.classes or int(spec["hidden"]) != weights.hidden or len(spec["features"]) != weights.features:
            raise ValueError("spec disagrees with the weights")
        if int(spec["window"]) < 1:
            raise ValueError("window must be >= 1")
    except KeyError as exc:
        raise InputError(f"{path}: malformed policy file: no array or key {exc.args[0]!r}; re-export it") from None
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: malformed policy file: {exc}; re-export it") from None
    return PolicyFile(str(path), meta, weights, file_digest.hexdigest(), arrays)


def check_schema(
    policy: PolicyFile,
    *,
    features: tuple[str, ...],
    primitives_fingerprint: list[dict[str, Any]],
    window: int | None = None,
    mode: str | None = None,
) -> None:
    """Refuse a policy trained for another observation, action table, window or mode."""
    where = policy.path
    if policy.features != tuple(features):
        raise InputError(
            f"{where}: trained on features {list(policy.features)}, this trackd observes {list(features)}; retrain on current logs"
        )
    classes = 9 * len(primitives_fingerprint)
    if policy.classes != classes:
        raise InputError(
            f"{where}: has {policy.classes} action classes, the running primitive table gives {classes} "
            f"({', '.join(str(p['name']) for p in primitives_fingerprint)}); retrain with this table"
        )
    if policy.meta.get("primitives") != primitives_fingerprint:
        trained = ", ".join(str(p.get("name")) for p in policy.meta.get("primitives") or [])
        running = ", ".join(str(p["name"]) for p in primitives_fingerprint)
        raise InputError(
            f"{where}: trained for primitive table [{trained}] (names, joints, timings), the running table is "
            f"[{running}] and differs; retrain with this table"
        )
    if window is not None and policy.window != window:
        raise InputError(f"{where}: window m = {policy.window}, the config asks for m = {window}")
    if mode and policy.mode and policy.mode != mode:
        raise InputError(f"{where}: trained for mode {policy.mode!r}, configured for mode {mode!r}")
