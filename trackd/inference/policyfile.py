"""The exported policy file: what the ``lstm`` policy plugin loads. numpy only, no torch.

An ``.npz`` archive (numpy's zip of arrays; read by :mod:`trackd.npzinput`, which bounds every
member before it is inflated and never loads a pickle) holding the float32
weights (``lstm.{l}.w_ih_t``, ``lstm.{l}.w_hh_t``: the LSTM matrices transposed, the layout the
runtime multiplies by; ``lstm.{l}.b_ih``, ``lstm.{l}.b_hh``, ``fc.w``, ``fc.b``, ``norm.mean``,
``norm.std``, ``norm.fill``; see :class:`~trackd.inference.sliding.LstmWeights`) and one array
``__meta__``: UTF-8 JSON with

- ``format`` = "trackd-policy", ``format_version``;
- ``spec``: classes, window (m), hidden, layers, features (the observation feature names);
- ``mode``: the mission mode it was trained for (mobility / manipulation);
- ``primitives``: :meth:`trackd.model.actions.PrimitiveTable.fingerprint` of the table it was trained on;
- ``provenance``: training runs, their hashes, steps, seed, accuracies, ... (free-form);
- ``sha256``: hash of everything else (meta without this key, then each array by sorted name,
  with its dtype and shape), so a damaged or edited file is refused.

Before the hash is checked, the metadata's size, nesting and numbers are (a spec within
:data:`MAX_WINDOW`, :data:`MAX_HIDDEN`, :data:`MAX_LAYERS`, :data:`MAX_TICK_WORK`, ...): a file can
be signed by anyone, so nothing in it may shape an array or a loop before it is bounded.

A hash proves only that the file is the one exported, not that it is fit to drive. So loading
also refuses, each with one line naming the file and the array or key: an array missing, extra,
misshapen or disagreeing with ``spec``; a value that is not finite or beyond what a trained LSTM
has (:data:`~trackd.inference.sliding.WEIGHT_LIMIT`, :data:`~trackd.inference.sliding.NORM_LIMIT`); and a
probe (:func:`probe`: full windows of zeros, typical values, the training mean, no readings, and
each feature at both ends of its range, in the runtime's float32) whose logits are not finite.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trackd.errors import InputError
from trackd.inference.sliding import LstmWeights, UnfitWeights
from trackd.inputfiles import POLICY, nesting_depth, open_regular
from trackd.npzinput import read_npz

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
        digest.update(arr.data.cast("B"))  # no copy: paper-size weights are 30 MB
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
    np.savez(buf, allow_pickle=False, **payload)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)  # never leave a half-written policy where the daemon would load it
    return str(meta["sha256"])


def load_policy_file(path: str | Path) -> PolicyFile:
    """Read and verify a policy file; any problem is one :class:`InputError` line.

    The file is opened once, as a regular file within :data:`trackd.inputfiles.POLICY`'s bound, and
    its archive read with every member bounded before it is inflated (:mod:`trackd.npzinput`)."""
    path = Path(path)
    file_digest = hashlib.sha256()
    with open_regular(path, POLICY) as f:
        try:
            for chunk in iter(lambda: f.read(1 << 20), b""):  # streamed: the daemon should not hold the file twice
                file_digest.update(chunk)
            f.seek(0)
        except OSError as exc:
            raise InputError(f"{path}: cannot read policy file: {exc.strerror}") from None
        arrays = read_npz(f, path, "policy file", max_members=MAX_MEMBERS, max_bytes=POLICY.limit)
    if META_KEY not in arrays:
        raise InputError(f"{path}: not a trackd policy file (no {META_KEY} entry); export one with `trackd learn export`")
    meta = _read_meta(path, arrays.pop(META_KEY))
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: not a trackd policy file (format {_clip(meta.get('format'))})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise InputError(
            f"{path}: policy format version {_clip(meta.get('format_version'))}, this trackd reads {FORMAT_VERSION}; "
            "re-export it with this version"
        )
    problem = _meta_problem(meta)
    if problem:
        raise InputError(f"{path}: malformed policy file: {problem}; re-export it with `trackd learn export` or retrain")
    if content_hash(meta, arrays) != meta.get("sha256"):
        raise InputError(f"{path}: content hash mismatch: the file was damaged or modified after export; re-export it")
    try:
        weights = LstmWeights.from_arrays(arrays)
        spec = meta["spec"]
        declared = {"classes": weights.classes, "hidden": weights.hidden, "layers": weights.layers}
        for key, actual in declared.items():
            if int(spec[key]) != actual:
                raise ValueError(f"spec {key} = {spec[key]!r}, the weights have {actual}")
        if len(spec["features"]) != weights.features:
            raise ValueError(f"spec lists {len(spec['features'])} features, the weights take {weights.features}")
        if not 1 <= int(spec["window"]) <= MAX_WINDOW:
            raise ValueError(f"spec window = {spec['window']!r}, expected 1..{MAX_WINDOW}")
        extra = sorted(set(arrays) - set(weights.to_arrays()))
        if extra:
            raise ValueError(f"unexpected array {extra[0]!r} (this format has none of that name)")
    except KeyError as exc:
        raise InputError(f"{path}: malformed policy file: no array or key {exc.args[0]!r}; re-export it") from None
    except UnfitWeights as exc:
        raise InputError(f"{path}: unfit policy file: {exc}; re-export it with `trackd learn export` or retrain") from None
    except (ValueError, TypeError, OverflowError) as exc:
        raise InputError(f"{path}: malformed policy file: {exc}; re-export it with `trackd learn export` or retrain") from None
    problem = probe(weights, int(spec["window"]), tuple(spec["features"]))
    if problem:
        raise InputError(f"{path}: unfit policy file: {problem}; re-export it with `trackd learn export` or retrain")
    return PolicyFile(str(path), meta, weights, file_digest.hexdigest(), arrays)


#: The longest window a file may declare: the runtime keeps m windows in flight (m x hidden
#: floats per layer), and the config's own `window` option stops at the same bound.
MAX_WINDOW = 10_000
#: Bounds on what a file's spec may declare, checked before any array is shaped by it.
MAX_HIDDEN = 4096
MAX_LAYERS = 8
MAX_FEATURES = 64
MAX_PRIMITIVES = 64
#: Each tick advances m windows through every layer: about window x layers x hidden^2 multiply-adds
#: x 8. Four times the paper-size network's (m = 25, 2 layers, 800 units) is as much as a 10 Hz
#: tick can hold on the robot's CPU; beyond it the load-time probe alone would take minutes.
MAX_TICK_WORK = 4 * 25 * 2 * 800 * 800
#: The archive: 4 arrays per layer, 5 others and the metadata.
MAX_MEMBERS = 4 * MAX_LAYERS + 6
#: The metadata (JSON): its size and how deep its lists and objects nest.
MAX_META_BYTES = 4 << 20
MAX_META_DEPTH = 32


def _clip(value: Any, n: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def _read_meta(path: Path, raw: np.ndarray) -> dict[str, Any]:
    """The ``__meta__`` array as a JSON object, bounded in size and nesting; else one line."""
    if raw.dtype != np.uint8 or raw.ndim != 1 or raw.size > MAX_META_BYTES:
        raise InputError(f"{path}: policy metadata is damaged ({META_KEY} is {raw.dtype} of shape {raw.shape}, "
                         f"expected at most {MAX_META_BYTES} bytes of UTF-8 JSON); re-export it")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except RecursionError:
        raise InputError(f"{path}: policy metadata nests deeper than {MAX_META_DEPTH} levels; re-export it") from None
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError, and ints past Python's digit limit
        raise InputError(f"{path}: policy metadata is damaged ({_clip(str(exc), 80)}); re-export it") from None
    if nesting_depth(meta, MAX_META_DEPTH) > MAX_META_DEPTH:
        raise InputError(f"{path}: policy metadata nests deeper than {MAX_META_DEPTH} levels; re-export it")
    if not isinstance(meta, dict):
        raise InputError(f"{path}: not a trackd policy file (its metadata is a {type(meta).__name__}, not an object)")
    return meta


def _meta_problem(meta: dict[str, Any]) -> str:
    """What in the metadata's structure or numbers no export writes ("" when all is in range):
    checked before a number of it shapes an array or a loop."""
    spec = meta.get("spec")
    if not isinstance(spec, dict):
        return f"spec is {_clip(spec)}, expected an object"
    bounds = {"classes": 9 * MAX_PRIMITIVES, "window": MAX_WINDOW, "hidden": MAX_HIDDEN, "layers": MAX_LAYERS}
    for key, high in bounds.items():
        value = spec.get(key)
        if type(value) is not int or not 1 <= value <= high:
            return f"spec {key} = {_clip(value)}, expected 1..{high}"
    features = spec.get("features")
    if (not isinstance(features, list) or not 1 <= len(features) <= MAX_FEATURES
            or not all(isinstance(f, str) and 0 < len(f) <= 64 for f in features)):
        return f"spec features = {_clip(features)}, expected 1..{MAX_FEATURES} names"
    work = spec["window"] * spec["layers"] * spec["hidden"] ** 2
    if work > MAX_TICK_WORK:
        return (f"spec window x layers x hidden^2 = {work:.3g}, over the {MAX_TICK_WORK:.3g} a 10 Hz tick holds "
                "(4x the paper-size network's); train a smaller network")
    primitives = meta.get("primitives")
    if (not isinstance(primitives, list) or len(primitives) > MAX_PRIMITIVES
            or not all(isinstance(p, dict) and isinstance(p.get("name"), str) for p in primitives)):
        return f"primitives = {_clip(primitives)}, expected up to {MAX_PRIMITIVES} objects with a name"
    for key, kind in (("mode", str), ("provenance", dict), ("sha256", str)):
        if key in meta and not isinstance(meta[key], kind):
            return f"{key} = {_clip(meta[key])}, expected {'a string' if kind is str else 'an object'}"
    return ""

#: Each observation feature's physical range: the probe drives the policy at both ends of it.
FEATURE_RANGES: dict[str, tuple[float, float]] = {
    "yaw_rel_deg": (-180.0, 180.0),
    "pitch_deg": (-90.0, 90.0),
    "roll_deg": (-180.0, 180.0),
    "distance_cm": (0.0, 1000.0),  # the sonar's max_cm is at most 1000
}
#: Level, on course, a metre from an obstacle: what the shipped course mostly observes.
TYPICAL = {"yaw_rel_deg": 0.0, "pitch_deg": 0.0, "roll_deg": 0.0, "distance_cm": 100.0}


def probe_observations(weights: LstmWeights, features: tuple[str, ...]) -> list[tuple[str, np.ndarray]]:
    """(label, observation) pairs the load-time probe runs: zeros, typical, each range's ends, no echo."""
    mean = weights.mean.astype(np.float64)
    probes = [
        ("zeros", np.zeros(len(features))),
        ("typical", np.array([TYPICAL.get(f, 0.0) for f in features])),
        ("the training mean", mean),
        ("no readings (NaN)", np.full(len(features), np.nan)),
    ]
    for i, name in enumerate(features):
        for end, value in zip(("min", "max"), FEATURE_RANGES.get(name, (-1000.0, 1000.0))):
            obs = mean.copy()
            obs[i] = value
            probes.append((f"{name} at its {end} {value:g}", obs))
    probes.append(("every feature at its min", np.array([FEATURE_RANGES.get(f, (-1000.0, 0))[0] for f in features])))
    probes.append(("every feature at its max", np.array([FEATURE_RANGES.get(f, (0, 1000.0))[1] for f in features])))
    return probes


def probe(weights: LstmWeights, window: int, features: tuple[str, ...]) -> str:
    """Run full windows of constant probe observations in float32; "" or what was not finite."""
    from trackd.inference.sliding import window_logits

    probes = probe_observations(weights, features)
    windows = np.stack([np.broadcast_to(obs, (window, len(obs))) for _, obs in probes])
    with np.errstate(all="ignore"):  # overflow is the finding, reported below, not a warning
        logits = window_logits(weights, windows, dtype=np.float32)
    bad = ~np.isfinite(logits).all(axis=1)
    if not bad.any():
        return ""
    first = int(np.argmax(bad))
    return (
        f"its logits are not finite for the probe observation {probes[first][0]} "
        f"({int(bad.sum())} of {len(probes)} probes)"
    )


def check_schema(
    policy: PolicyFile,
    *,
    features: tuple[str, ...],
    primitives_fingerprint: list[dict[str, Any]],
    window: int | None = None,
    mode: str | None = None,
) -> np.ndarray:
    """Refuse a policy trained for another observation, window or mode, or one that uses an arm
    primitive the running table lacks or defines otherwise. Returns the policy's class → running
    action ID map: classes map by primitive name, so a plugin adding a primitive (which may
    renumber those after it) leaves a trained policy working."""
    where = policy.path
    if policy.features != tuple(features):
        raise InputError(
            f"{where}: trained on features {list(policy.features)}, this trackd observes {list(features)}; retrain on current logs"
        )
    class_map = class_mapping(policy, primitives_fingerprint)
    if window is not None and policy.window != window:
        raise InputError(f"{where}: window m = {policy.window}, the config asks for m = {window}")
    if mode and policy.mode and policy.mode != mode:
        raise InputError(f"{where}: trained for mode {policy.mode!r}, configured for mode {mode!r}")
    return class_map


def class_mapping(policy: PolicyFile, running: list[dict[str, Any]]) -> np.ndarray:
    """Each class of ``policy`` (u_a·9 + steer/move) as the running table's action ID."""
    where = policy.path
    trained = policy.meta.get("primitives") or []
    if not isinstance(trained, list) or not all(isinstance(p, dict) and "name" in p for p in trained):
        raise InputError(f"{where}: its primitive table is unreadable; re-export it with `trackd learn export`")
    if policy.classes != 9 * len(trained):
        raise InputError(
            f"{where}: has {policy.classes} action classes for {len(trained)} arm primitives (9 each); "
            "re-export it with `trackd learn export`"
        )
    by_name = {str(p["name"]): (index, p) for index, p in enumerate(running)}
    running_names = ", ".join(str(p["name"]) for p in running)
    arm_index = []
    for prim in trained:
        name = str(prim["name"])
        if name not in by_name:
            raise InputError(
                f"{where}: uses arm primitive {name!r}, which the running primitive table [{running_names}] lacks; "
                "install the plugin that adds it, or retrain without it"
            )
        index, current = by_name[name]
        if current != prim:
            raise InputError(
                f"{where}: arm primitive {name!r} differs from the running table's (trained {_timing(prim)}, "
                f"running {_timing(current)}); retrain with this table"
            )
        arm_index.append(index)
    classes = np.arange(policy.classes)
    return (np.asarray(arm_index, dtype=np.int64)[classes // 9] * 9 + classes % 9).astype(np.int64)


def _timing(prim: dict[str, Any]) -> str:
    return f"joints {prim.get('joints')}, moving {prim.get('moving_time_s')} s, lasting {prim.get('duration_s')} s"
