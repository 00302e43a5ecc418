"""Distributed training entry point: ``torchrun --nproc-per-node N -m trackd.learn.distributed ARGS``.

ARGS are those of ``trackd learn train``. torchrun sets RANK, WORLD_SIZE, LOCAL_RANK and the
rendezvous address; the process group uses nccl when training on GPUs (``--device cuda``, one
GPU per rank) and gloo on CPU. ``trackd learn train`` itself also joins a group when started by
torchrun, so either command works. Every rank draws its own batches, DistributedDataParallel
averages the gradients, and rank 0 alone prints, writes checkpoints, reports and exports.
docs/learning.md (section "Bigger runs: torchrun") shows it in the whole teach loop.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence


def init_from_environment(device: str = "cpu") -> bool:
    """Join the torchrun process group if this process was started by torchrun; True if joined."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    import torch.distributed as dist

    if dist.is_initialized():
        return True
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if backend == "nccl":
        import torch

        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group(backend=backend)
    import atexit

    atexit.register(_leave)
    return True


def _leave() -> None:
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()


def is_main_process() -> bool:
    try:
        import torch.distributed as dist
    except ImportError:  # pragma: no cover
        return True
    return not (dist.is_available() and dist.is_initialized()) or dist.get_rank() == 0


def main(argv: Sequence[str] | None = None) -> int:
    from trackd.cli import main as trackd_main

    return trackd_main(["learn", "train", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
