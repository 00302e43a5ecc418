"""Run by the LeRobot environment's Python: load a dataset directory with LeRobot's own classes and
print, as one JSON object, what LeRobot reads from it (every frame, the metadata, the policy
features, a chunked and a batched read) and the statistics LeRobot computes from those frames.

    python load_with_lerobot.py DATASET_DIR
"""

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

try:
    import torchvision  # noqa: F401
    STAND_IN = False
except Exception:  # none installed, or a CUDA build that cannot load against a CPU torch
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]
    sys.path.insert(0, str(HERE / "stand_in"))
    STAND_IN = True

import lerobot  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.datasets.utils import dataset_to_policy_features  # noqa: E402


def plain(value):
    if isinstance(value, torch.Tensor):
        value = value.tolist()
    if isinstance(value, (np.ndarray, np.generic)):
        value = value.tolist()
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def lerobot_stats(frames, features):
    """LeRobot's statistics of the frames: compute_episode_stats per episode, aggregate_stats over
    them. A feature holding NaN anywhere is computed column by column over the finite values
    alone (what trackd documents; LeRobot's would be NaN)."""
    numeric = {k: ft for k, ft in features.items() if ft["dtype"] not in ("string", "image", "video")}
    per_episode = {}
    for frame in frames:
        per_episode.setdefault(frame["episode_index"], []).append(frame)
    arrays = [{k: np.stack([np.asarray(r[k] if r[k] is not None else np.nan, dtype=ft["dtype"]) for r in rows])
               for k, ft in numeric.items()} for rows in per_episode.values()]
    with_nan = {k for data in arrays for k, v in data.items() if np.isnan(v.astype(np.float64)).any()}
    out = aggregate_stats([compute_episode_stats({k: v for k, v in data.items() if k not in with_nan}, features)
                           for data in arrays])
    for key in with_nan:
        width = arrays[0][key].reshape(len(arrays[0][key]), -1).shape[1]
        columns = []
        for i in range(width):
            stats = []
            for data in arrays:
                column = data[key].reshape(len(data[key]), -1)[:, i]
                finite = column[np.isfinite(column)]
                if finite.size:
                    stats.append(compute_episode_stats({key: finite.reshape(-1, 1)}, {key: features[key]}))
            columns.append(aggregate_stats(stats)[key])
        out[key] = {name: [c[name].reshape(-1)[0] for c in columns] for name in columns[0]}
    return plain(out)


def main(root):
    dataset = LeRobotDataset("local/trackd", root=root)
    meta = dataset.meta
    frames = [plain(dataset[i]) for i in range(len(dataset))]
    horizon = [i / dataset.fps for i in range(3)]  # an action chunk ahead, as ACT-like policies ask
    chunked = LeRobotDataset("local/trackd", root=root, delta_timestamps={"action": horizon})
    last = chunked[len(chunked) - 1]
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=8, shuffle=False)))
    print(json.dumps({
        "lerobot": lerobot.__version__,
        "torchvision_stand_in": STAND_IN,
        "fps": meta.fps, "robot_type": meta.robot_type,
        "total_episodes": meta.total_episodes, "total_frames": meta.total_frames,
        "tasks": list(meta.tasks.index), "task_indices": meta.tasks["task_index"].tolist(),
        "episodes": [[e["episode_index"], e["dataset_from_index"], e["dataset_to_index"]] for e in meta.episodes],
        "policy_features": {k: [v.type.name, list(v.shape)] for k, v in dataset_to_policy_features(meta.features).items()},
        "stats": plain(meta.stats),
        "computed_stats": lerobot_stats(frames, meta.features),
        "frames": frames,
        "last_chunk": {"action": plain(last["action"]), "action_is_pad": plain(last["action_is_pad"])},
        "batch_shapes": {k: list(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)},
    }))


if __name__ == "__main__":
    main(sys.argv[1])
