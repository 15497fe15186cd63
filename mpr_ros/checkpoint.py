"""Checkpoints: safetensors weights plus JSON metadata in one file, written atomically.

safetensors holds raw tensors and a string header, so loading never executes pickled code. The
metadata (method, env, config, d2, opponent labels, reference representations) travels as one JSON
string in the header, so the study, the nodes and the trainer read the same file the same way.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import struct
import tempfile
from pathlib import Path
from typing import Sequence

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as load_tensors
from safetensors.torch import save_file

FORMAT = "mpr_ros.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read as one of ours."""


class UntrustedCheckpoint(CheckpointError):
    """A checkpoint path outside the directories a node loads from (trusted_path)."""


def check_path_form(path: str, allowed: Sequence[Path]) -> list[Path]:
    """trusted_path's checks of the name alone (absolute, no ``..``), for a path that names no file here (a
    checkpoint that comes as bytes); returns the allowed directories' real paths."""
    roots = [Path(os.path.realpath(d)) for d in allowed]
    where = ", ".join(str(r) for r in roots) or "(none)"
    if not os.path.isabs(path):
        raise UntrustedCheckpoint(f"checkpoint path {path!r} is relative; expected an absolute path under "
                                  f"the checkpoint_dir {where}")
    if ".." in Path(path).parts:
        raise UntrustedCheckpoint(f"checkpoint path {path} contains '..'; expected a path under the "
                                  f"checkpoint_dir {where} without it")
    return roots


def trusted_path(path: str, allowed: Sequence[Path]) -> Path:
    """The real path of ``path`` when it lies under one of the ``allowed`` directories.

    A node loads what any participant of the DDS domain announces, so it reads files only from where its
    operator said checkpoints come from. The path must be absolute and free of ``..`` (refused even when it
    would resolve inside: an announcement that climbs is not one a trainer writes); symlinks are resolved
    (realpath), so a link under an allowed directory to a file elsewhere is refused too. Returns the
    resolved path, which is what the caller should open. UntrustedCheckpoint names what was wrong.
    """
    roots = check_path_form(path, allowed)
    where = ", ".join(str(r) for r in roots) or "(none)"
    real = Path(os.path.realpath(path))
    if not any(real.is_relative_to(r) for r in roots):
        shown = path if str(real) == path else f"{path} (real path {real})"
        raise UntrustedCheckpoint(f"checkpoint {shown} is outside the checkpoint_dir {where}")
    return real


def atomic_write(path: Path, write) -> None:
    """Call write(tmp_path) on a temporary file beside path, then rename it over path.

    A reader sees either the old file or the complete new one, never a half-written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], metadata: dict) -> None:
    """Write weights and JSON-serialisable metadata to path atomically."""
    header = {"format": FORMAT, "metadata": json.dumps(metadata, sort_keys=True)}
    contiguous = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}

    def write(tmp):
        try:
            save_file(contiguous, tmp, metadata=header)
        except SafetensorError as e:  # safetensors reports a failed write (a full disk) as its own error
            raise OSError(f"writing {tmp}: {e}") from e
    atomic_write(Path(path), write)


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """Read (tensors, metadata) from a checkpoint written by save_checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a regular file" if path.exists()
                              else f"checkpoint {path} does not exist")
    try:
        with safe_open(path, framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} is not a readable safetensors file: {e}") from e
    return tensors, _metadata(header, path)


def load_checkpoint_bytes(data: bytes, name: str) -> tuple[dict[str, torch.Tensor], dict]:
    """load_checkpoint of a checkpoint file's bytes (received over DDS; ``name`` for messages): safetensors
    only, parsed without pickle, with the same checks."""
    try:
        (size,) = struct.unpack_from("<Q", data)
        header = json.loads(bytes(data[8:8 + size])).get("__metadata__") or {}
        tensors = load_tensors(bytes(data))
    except (struct.error, json.JSONDecodeError, UnicodeDecodeError, AttributeError, SafetensorError,
            ValueError) as e:
        raise CheckpointError(f"checkpoint {name} ({len(data)} bytes) is not a readable safetensors file: "
                              f"{e}") from e
    return tensors, _metadata(header, name)


def _metadata(header: dict, name) -> dict:
    if header.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {name} has format {header.get('format')!r}, expected {FORMAT!r}")
    try:
        return json.loads(header["metadata"])
    except (KeyError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {name} has no readable metadata: {e}") from e


def file_sha256(path: Path) -> str:
    """The SHA-256 hex digest of a file's bytes (what a checkpoint announcement carries)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def versioned_path(output: Path, n: int) -> Path:
    """Version n of output: <stem>_<n>.safetensors beside it, a new name per version, so that a reader keeps
    the file it loaded while the next one is written."""
    return output.with_name(f"{output.stem}_{n}{output.suffix or '.safetensors'}")


def _versions(output: Path) -> dict[int, Path]:
    pattern = re.compile(rf"^{re.escape(output.stem)}_(\d+){re.escape(output.suffix or '.safetensors')}$")
    return {int(m.group(1)): p for p in output.parent.glob(f"{output.stem}_*")
            if (m := pattern.match(p.name))}


def next_version(output: Path) -> int:
    """1 + the highest version already written beside output, so that nothing is written over."""
    return max(_versions(output), default=0) + 1


def latest_version(output: Path) -> Path | None:
    """The highest version written beside output (where a restarted trainer goes on from), or None."""
    found = _versions(output)
    return found[max(found)] if found else None


def remove_temporaries(output: Path) -> list[Path]:
    """Delete the temporary files atomic_write left beside output's versions when its process was killed
    mid-write (no reader opens them: they are never announced); returns those removed."""
    gone = []
    for p in output.parent.glob(f".{output.stem}_*.tmp"):
        p.unlink(missing_ok=True)
        gone.append(p)
    return gone
