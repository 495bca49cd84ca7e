"""Checkpoint and policy files: msgpack (flax.serialization), written atomically, no pickle.

A file is a msgpack map with ``format`` (``hybridlane-checkpoint`` or ``hybridlane-policy``),
``format_version``, ``package_version`` and the payload (NumPy arrays, numbers, strings,
nested maps). ``write_msgpack`` writes to a temporary file in the same directory, flushes
and fsyncs it, then renames it over the target, so a reader sees the old file or the new
one, never half of one. Any unreadable, truncated or foreign file raises ``UsageError``
with one line.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

from hybridlane.experiments import UsageError

FORMAT_VERSION = 1
CHECKPOINT_FORMAT = "hybridlane-checkpoint"
POLICY_FORMAT = "hybridlane-policy"
CHECKPOINT_NAME = "checkpoint.msgpack"
POLICY_NAME = "policy.msgpack"
BEST_POLICY_NAME = "best_policy.msgpack"  # train.keep_best: the best check's policy (policy.msgpack is then the same)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a run's files are ordinary outputs
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_msgpack(path: Path, kind: str, payload: dict[str, Any]) -> None:
    from hybridlane import __version__

    doc = {"format": kind, "format_version": FORMAT_VERSION, "package_version": __version__, **payload}
    atomic_write_bytes(Path(path), serialization.msgpack_serialize(_plain(doc)))


def read_msgpack(path: Path, kind: str) -> dict[str, Any]:
    """The payload of a file written by ``write_msgpack`` with this ``kind``; UsageError otherwise."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UsageError(f"no such file: {path}") from None
    except OSError as err:
        raise UsageError(f"cannot read {path}: {err.strerror}") from None
    try:
        doc = serialization.msgpack_restore(raw)
    except Exception as err:  # msgpack raises several types for truncated or foreign data
        raise UsageError(f"{path}: not a readable {kind} file (corrupt or truncated: {type(err).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != kind:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise UsageError(f"{path}: not a {kind} file (format {found!r})")
    if doc.get("format_version") != FORMAT_VERSION:
        raise UsageError(f"{path}: {kind} format version {doc.get('format_version')!r}, this hybridlane reads {FORMAT_VERSION}")
    return doc


def restore_tree(template: Any, state: Any, what: str, path: Path) -> Any:
    """``flax.serialization.from_state_dict`` with shape checks; a mismatch is one UsageError line."""
    try:
        restored = serialization.from_state_dict(template, state)
    except (ValueError, KeyError, TypeError) as err:
        raise UsageError(f"{path}: {what} does not match this configuration ({str(err).splitlines()[0]})") from None
    import jax

    for a, b in zip(jax.tree.leaves(template), jax.tree.leaves(restored)):
        if np.shape(a) != np.shape(b):
            raise UsageError(f"{path}: {what} does not match this configuration (an array of shape {np.shape(b)}, "
                             f"expected {np.shape(a)})")
    return restored


def _plain(obj: Any) -> Any:
    """Nested dicts/lists of NumPy/JAX arrays and Python scalars, as msgpack_serialize wants them."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return {str(i): _plain(v) for i, v in enumerate(obj)}
    if isinstance(obj, (bool, int, float, str, bytes)) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    return np.asarray(obj)
