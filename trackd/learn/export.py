"""Export a trained network to the policy file the ``lstm`` plugin loads."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trackd.errors import InputError
from trackd.inference.policyfile import write_policy_file
from trackd.learn.model import PolicyNet
from trackd.model.actions import PrimitiveTable


def export_policy(net: PolicyNet, path: str | Path, *, mode: str, primitives: PrimitiveTable,
                  provenance: dict[str, Any] | None = None) -> str:
    """Write ``net`` as a policy file; returns its content hash."""
    if net.spec.classes != primitives.num_classes:
        raise InputError(
            f"the model has {net.spec.classes} classes, the primitive table {primitives.num_classes} "
            f"({', '.join(primitives.names)}); export with the table it was trained for"
        )
    return write_policy_file(
        path,
        net.to_weights(),
        window=net.spec.window,
        mode=mode,
        features=net.spec.features,
        primitives_fingerprint=primitives.fingerprint(),
        provenance=provenance,
    )


def load_init_weights(path: str | Path) -> Any:
    """LSTM weights to start from: an exported policy file (.npz) or a training checkpoint (.pt)."""
    path = Path(path)
    if path.suffix == ".pt":
        from trackd.learn.train import net_from_checkpoint

        return net_from_checkpoint(path).to_weights()
    from trackd.inference.policyfile import load_policy_file

    return load_policy_file(path).weights
