"""The header that opens every log file: what wrote it, with which settings and models.

A header is a plain dict (msgpack map) so that readers in other languages need nothing but a
msgpack library. Its keys are listed in docs/log-format.md.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import platform
import secrets
import socket
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackd import __version__
from trackd.log.format import CRC_NAME, FORMAT_VERSION, schema
from trackd.model.records import SCHEMA_VERSION

if TYPE_CHECKING:
    from trackd.config import Config


def make_header(config: Config | None, **extra: Any) -> dict[str, Any]:
    """A fresh header for a run: format and schema, config, plugins, model hashes, salt, provenance.

    ``extra`` keys are added at the top level (e.g. ``course="paper-demo", seed=3``, or
    ``models={...}`` to name models that are not in the config); they override computed ones.
    """
    header: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "schema_version": SCHEMA_VERSION,
        "crc": CRC_NAME,
        "schema": schema(),
        "run_id": secrets.token_hex(8),
        #: Random per run, so that two runs with identical content still differ (dataset splits
        #: hash it; anonymised exports key on it).
        "salt": secrets.token_hex(16),
        "segment": 0,
        "config": config.to_dict() if config is not None else None,
        "plugins": plugin_versions(config),
        "models": model_hashes(config),
        "provenance": provenance(),
    }
    header.update(extra)
    return header


def provenance() -> dict[str, Any]:
    return {
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "argv": list(sys.argv),
        "python": platform.python_version(),
        "trackd": __version__,
        "msgpack": _msgpack_version(),
    }


def _msgpack_version() -> str:
    import msgpack

    return ".".join(str(p) for p in msgpack.version)


def plugin_versions(config: Config | None) -> dict[str, dict[str, Any]]:
    """Each loaded plugin's distribution and version; {} if the plugins cannot be listed."""
    try:
        from trackd.plugins import get_host

        host = get_host(config.plugins.allow, config.plugins.deny) if config else get_host()
        return {
            info.name: {"distribution": info.distribution, "version": info.version, "hooks": list(info.hooks)}
            for info in host.describe()
        }
    except Exception:  # a header must never stop a run from being logged
        return {}


def model_hashes(config: Config | None) -> dict[str, dict[str, Any]]:
    """sha256 of every model file the config's policies name (``options.model``), by mode."""
    out: dict[str, dict[str, Any]] = {}
    if config is None:
        return out
    for mode, slot in config.policies.items():
        model = slot.options.get("model") if isinstance(slot.options, dict) else None
        if not model:
            continue
        entry: dict[str, Any] = {"plugin": slot.plugin, "path": str(model)}
        entry.update(file_digest(config.resolve_path(str(model))))
        out[mode] = entry
    return out


def file_digest(path: Path) -> dict[str, Any]:
    """sha256 and size of a model file; a FIFO or device is not read (it would hang the run's start)."""
    from trackd.errors import InputError
    from trackd.inputfiles import POLICY, open_regular

    try:
        digest = hashlib.sha256()
        size = 0
        with open_regular(path, POLICY) as f:
            while size <= POLICY.limit:
                chunk = f.read(1 << 20)
                if not chunk:
                    break
                size += len(chunk)
                digest.update(chunk)
        if size > POLICY.limit:
            return {"sha256": None, "error": f"over the {POLICY.limit} bytes a policy file may have"}
        return {"sha256": digest.hexdigest(), "bytes": size}
    except InputError as exc:
        return {"sha256": None, "error": str(exc).removeprefix(f"{path}: ")}
    except OSError as exc:
        return {"sha256": None, "error": exc.strerror or str(exc)}
