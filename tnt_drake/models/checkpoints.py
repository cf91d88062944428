"""Model files: one versioned format for shipped weights and for resumable training state.

A model file is a ``torch.save`` of a plain dict (no pickled classes), read back with
``torch.load(..., weights_only=True)``::

    format          "tnt-drake-model"
    format_version  FORMAT_VERSION (an int; bumped when the layout changes)
    kind            which model class the weights belong to ("tal", "wmvct", ...)
    config          the model's constructor arguments (JSON-like: numbers, strings, lists)
    state_dict      the module's state dict (tensors only)
    meta            provenance: dataset, command, metrics, date (JSON-like)
    training        optional, only in resumable checkpoints: optimizer state, epoch, ...

Every problem a user can cause (missing file, not a model file, corrupt file, another
format version, another kind, weights whose shapes do not fit the model) raises
:class:`ModelFileError` (an :class:`~tnt_drake.errors.InvalidInputError`) with a message
saying what to do, never a raw torch traceback.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tnt_drake.atomic import atomic_write
from tnt_drake.errors import ConfigError, InvalidInputError

FORMAT_NAME = "tnt-drake-model"
FORMAT_VERSION = 1


class ModelFileError(InvalidInputError):
    """A model or checkpoint file is missing, corrupt, of another version or does not fit."""


def save_model_file(path: str | os.PathLike[str], kind: str, config: Mapping[str, Any],
                    state_dict: Mapping[str, torch.Tensor], meta: Mapping[str, Any] | None = None,
                    training: Mapping[str, Any] | None = None) -> Path:
    """Write a model file atomically (temp file in the same folder, then ``os.replace``).

    Args:
        kind: model kind name, checked again on load.
        config: constructor arguments of the model (JSON-like values only).
        state_dict: ``module.state_dict()``; tensors are detached and moved to the CPU.
        meta: provenance for the model card.
        training: resumable state (optimizer state dict, epoch, ...), or None for a shipped file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "kind": str(kind),
        "config": dict(config),
        "state_dict": {k: v.detach().to("cpu").clone() for k, v in state_dict.items()},
        "meta": dict(meta or {}),
    }
    if training is not None:
        payload["training"] = dict(training)
    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_model_file(path: str | os.PathLike[str], kind: str | None = None) -> dict[str, Any]:
    """Read and check a model file; return its dict (keys as in the module docstring).

    Raises:
        ModelFileError: missing, unreadable or corrupt file; not a tnt-drake model file;
            another ``format_version``; ``kind`` given and different.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"model file not found: {path} (train one with `tnt-drake train ...` or give the "
                             "path of a shipped model in models/)")
    if path.is_dir():
        raise ModelFileError(f"model path is a folder, not a .pt file: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError,
            AttributeError, TypeError, KeyError, IndexError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"cannot read model file {path}: it is corrupt or not a torch file ({first[:200]}); "
                             "re-train it or restore it from the repository") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_NAME:
        raise ModelFileError(f"{path} is not a tnt-drake model file (no format={FORMAT_NAME!r} entry)")
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelFileError(f"{path} has model format version {version!r}, but this tnt-drake reads version "
                             f"{FORMAT_VERSION}; re-train the model with this version")
    for key, typ in (("kind", str), ("config", dict), ("state_dict", dict), ("meta", dict)):
        if not isinstance(payload.get(key), typ):
            raise ModelFileError(f"{path}: entry {key!r} is missing or not a {typ.__name__}; the file is damaged")
    if kind is not None and payload["kind"] != kind:
        raise ModelFileError(f"{path} holds a {payload['kind']!r} model, expected {kind!r}; give the right file")
    if not all(isinstance(v, torch.Tensor) for v in payload["state_dict"].values()):
        raise ModelFileError(f"{path}: state_dict holds non-tensor entries; the file is damaged")
    return payload


def load_state_checked(module: nn.Module, state_dict: Mapping[str, torch.Tensor], source: str | Path) -> None:
    """``module.load_state_dict`` with the shape, missing and unexpected keys checked first.

    Raises:
        ModelFileError: naming the first few mismatching entries (and where they came from).
    """
    own = module.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    wrong = [f"{k} {tuple(state_dict[k].shape)} (model needs {tuple(v.shape)})"
             for k, v in own.items() if k in state_dict and tuple(state_dict[k].shape) != tuple(v.shape)]
    problems = []
    if wrong:
        problems.append("wrong shapes: " + ", ".join(wrong[:4]) + (" ..." if len(wrong) > 4 else ""))
    if missing:
        problems.append("missing: " + ", ".join(missing[:4]) + (" ..." if len(missing) > 4 else ""))
    if unexpected:
        problems.append("unexpected: " + ", ".join(unexpected[:4]) + (" ..." if len(unexpected) > 4 else ""))
    if problems:
        raise ModelFileError(f"{source}: the weights do not fit the model described by its config "
                             f"({'; '.join(problems)}); the file is damaged or from another model version")
    module.load_state_dict(state_dict, strict=True)


def file_size_bytes(path: str | os.PathLike[str]) -> int:
    return Path(path).stat().st_size


def load_frozen_net(path: str | Path, kind: str, config_cls: Any, net_cls: Any, what: str) -> tuple[Any, dict[str, Any]]:
    """The one loader of every shipped net: read the ``kind`` file at ``path``, rebuild its
    config (``config_cls.from_dict``) and net (``net_cls(config)``), load the checked state
    dict, and return ``(net in eval mode with frozen parameters, the file's meta)``.

    Raises :class:`ModelFileError` (what the net is called in messages: ``what``).
    """
    payload = load_model_file(path, kind)
    try:
        cfg = config_cls.from_dict(payload["config"])
    except (TypeError, ConfigError) as exc:
        raise ModelFileError(f"{path}: invalid {what} config ({exc}); the file is damaged or from another "
                             "version") from exc
    net = net_cls(cfg)
    load_state_checked(net, payload["state_dict"], path)
    net.eval().requires_grad_(False)
    return net, payload["meta"]
