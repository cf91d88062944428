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

Integrity: the folder of shipped (or a user's own) weights holds ``MANIFEST.json`` with the
sha256 and size of every ``.pt`` file in it; :func:`load_model_file` checks a file of the
selected models folder (:func:`models_dir`: ``$TNT_DRAKE_MODELS``, set by ``--models DIR``,
or the shipped ``models/``) against it, and refuses NaN or inf parameters anywhere.
:func:`save_model_file` updates the manifest of a folder that has one, so retraining into
``models/`` keeps it current; to regenerate it by hand (after copying new weights in)::

    python -m tnt_drake.models.manifest [DIR]    # default: the selected models folder

Every problem a user can cause (missing file, not a model file, corrupt file, another
format version, another kind, weights whose shapes do not fit the model) raises
:class:`ModelFileError` (an :class:`~tnt_drake.errors.InvalidInputError`) with a message
saying what to do, never a raw torch traceback.
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from tnt_drake.atomic import atomic_write, file_sha256, finished_files
from tnt_drake.config import unknown_keys
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.paths import MODELS_DIR

T = TypeVar("T")

FORMAT_NAME = "tnt-drake-model"
FORMAT_VERSION = 1
MANIFEST_NAME = "MANIFEST.json"
MODELS_ENV = "TNT_DRAKE_MODELS"


class ModelFileError(InvalidInputError):
    """A model or checkpoint file is missing, corrupt, of another version or does not fit."""


# ---- models folder and manifest ------------------------------------------------------------------
def models_dir() -> Path:
    """The selected models folder: ``$TNT_DRAKE_MODELS`` (``--models DIR``) or the shipped ``models/``."""
    env = os.environ.get(MODELS_ENV)
    if not env:
        return MODELS_DIR
    folder = Path(env)
    if not folder.is_dir():
        raise ModelFileError(f"models folder {folder} (from --models / ${MODELS_ENV}) is not a folder")
    return folder


def resolve_model_path(path: str | os.PathLike[str]) -> Path:
    """A shipped default path (``models/NAME.pt``) moved into the selected models folder."""
    path = Path(path)
    folder = models_dir()
    if folder != MODELS_DIR and path.parent.resolve() == MODELS_DIR.resolve():
        return folder / path.name
    return path




def write_manifest(folder: str | os.PathLike[str] | None = None) -> Path:
    """(Re)write ``folder/MANIFEST.json`` with the sha256 and size of every ``*.pt`` in it."""
    folder = Path(folder) if folder is not None else models_dir()
    files = {p.name: {"sha256": file_sha256(p), "bytes": p.stat().st_size} for p in finished_files(folder, "*.pt")}
    text = json.dumps({"format": "tnt-drake-models-manifest", "files": files}, indent=2) + "\n"
    return atomic_write(folder / MANIFEST_NAME, lambda fh: fh.write(text.encode()))


def _read_manifest(folder: Path) -> dict[str, Any]:
    mpath = folder / MANIFEST_NAME
    try:
        data = json.loads(mpath.read_text(encoding="utf-8"))
        files = data["files"]
        if not isinstance(files, dict):
            raise TypeError("files is not an object")
        return files
    except FileNotFoundError:
        raise ModelFileError(f"models folder {folder} has no {MANIFEST_NAME}; record the weights' checksums with "
                             f"`python -m tnt_drake.models.manifest {folder}`") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{mpath} is unreadable or malformed ({exc}); regenerate it with "
                             f"`python -m tnt_drake.models.manifest {folder}`") from exc


def verify_checksum(path: str | os.PathLike[str]) -> None:
    """For a file of the selected models folder: its sha256 must match the manifest's."""
    path = Path(path)
    folder = models_dir()
    try:
        in_folder = path.parent.resolve() == folder.resolve()
    except OSError:
        in_folder = False
    if not in_folder:
        return
    entry = _read_manifest(folder).get(path.name)
    if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
        raise ModelFileError(f"{path} is not listed in {folder / MANIFEST_NAME}; regenerate it with "
                             f"`python -m tnt_drake.models.manifest {folder}` if the file is yours")
    digest = file_sha256(path)
    if digest != entry["sha256"]:
        raise ModelFileError(f"model file {path} is corrupt: sha256 {digest[:12]}... differs from "
                             f"{entry['sha256'][:12]}... in {folder / MANIFEST_NAME}; restore it from the repository")


def _update_manifest_entry(path: Path) -> None:
    """Keep an existing manifest of ``path``'s folder current after a save."""
    mpath = path.parent / MANIFEST_NAME
    if path.suffix != ".pt" or not mpath.is_file():
        return
    try:
        data = json.loads(mpath.read_text(encoding="utf-8"))
        files = data.setdefault("files", {})
    except (OSError, ValueError, AttributeError):
        write_manifest(path.parent)
        return
    files[path.name] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
    text = json.dumps(data, indent=2) + "\n"
    atomic_write(mpath, lambda fh: fh.write(text.encode()))


def check_finite_state(state_dict: Mapping[str, Any], source: str | Path) -> None:
    """Refuse NaN or inf in any floating-point tensor of ``state_dict``."""
    for key, value in state_dict.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ModelFileError(f"{source}: parameter {key} holds {bad} NaN/inf value(s); the file is damaged")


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
    out = atomic_write(path, lambda fh: torch.save(payload, fh))
    _update_manifest_entry(Path(out))
    return out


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
    verify_checksum(path)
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
    check_finite_state(payload["state_dict"], path)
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


def config_to_file_dict(config: Any) -> dict[str, Any]:
    """A model config dataclass as the plain dict stored in a model file (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}


def config_from_file_dict(cls: type[T], d: Mapping[str, Any], what: str) -> T:
    """``cls(**d)`` for the config dict of a model file; unknown keys (a file from another
    version) raise :class:`ModelFileError` naming them (``what``: the config's name in it)."""
    unknown = unknown_keys(cls, d)
    if unknown:
        raise ModelFileError(f"{what} config has unknown field(s) {', '.join(unknown)}; the file is from another "
                             "version")
    return cls(**d)


def file_size_bytes(path: str | os.PathLike[str]) -> int:
    return Path(path).stat().st_size


def load_frozen_net(path: str | Path, kind: str, config_cls: Any, net_cls: Any, what: str) -> tuple[Any, dict[str, Any]]:
    """The one loader of every shipped net: read the ``kind`` file at ``path``, rebuild its
    config (``config_cls.from_dict``) and net (``net_cls(config)``), load the checked state
    dict, and return ``(net in eval mode with frozen parameters, the file's meta)``.

    Raises :class:`ModelFileError` (what the net is called in messages: ``what``).
    """
    path = resolve_model_path(path)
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

