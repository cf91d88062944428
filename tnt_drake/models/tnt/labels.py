"""Patch-wise traversability labels: 14 channels per cell of an elevation map (TNT, eq. labels).

For every (strided) cell (m, n) of a map and every heading psi in :data:`LABEL_HEADINGS`
(eight, every 45 deg), the patch ``g(E, m, n, psi)`` under the footprint gives

* the quasi-static roll and pitch **magnitudes** (:func:`heading_mean_roll_pitch`: the
  heading average of ``roll_pitch_map(..., magnitude=True)``; signed angles of mirrored
  headings would cancel in the average);
* ``mu`` and ``sigma`` of the velocity gap (dv, domega) from ``dvel(p, cmd)`` and of the
  pose gap (dx, dy, droll, dpitch) from ``dpose(p, cmd)`` (:mod:`tnt_drake.models.tnt.uncertainty`),
  at each forward command of :data:`LABEL_SPEEDS`.

Each channel is averaged over the headings (and speeds) into one map ``[14, H', W']``
(H' = ceil(H / stride), W' = ceil(W / stride); entry [c, i, j] describes cell
(i * stride, j * stride)).

Why these headings and speeds (label version 2; version 1 averaged the paper's five
east-facing headings {-pi/2 .. pi/2} at one 0.6 m/s command):

* **Headings: the mean over all eight.** A planner's path crosses a cell in any direction,
  and the probe's failure probability of a cell is the mean over its eight approach
  headings, so the mean over the same eight is the heading summary that predicts it. The
  set is closed under 90-degree rotations and mirror images, so the labels of a rotated or
  mirrored map are the rotated or mirrored labels: the encoder can be trained with
  rotation and flip augmentation. (Heading-resolved output would keep more; it would also
  need 8x the channels.)
* **Speeds: fixed commands spanning the driver's.** The gaps grow with what was asked, and
  the scripted driver chooses its speed by the terrain (crawling on rocks), so a gap
  measured at the driver's own speed mostly measures the driver: the old sigma channels
  ranked failure backwards (AUROC 0.07-0.44 on training terrains). The nets take the
  command as an input, and the labels evaluate them at the same commands everywhere: three
  speeds evenly spanning the collected forward commands' 10th to 90th percentile (0.24 to
  0.54 m/s in ``datasets/v2``). The 0.6 m/s of version 1 was outside the data on every
  terrain.

The ``mu`` channels average ``|mu|``: a gap's sign flips between mirrored headings (a
lateral slip to the left facing north-east is one to the right facing south-east), and
for a cost only its size matters. Sigma channels average sigma.

Channel order is :data:`CHANNELS`.

Files (one per labelled map). For a dataset folder ``DIR`` (``tnt-drake collect``), the
maps are ``DIR/terrains/<id>.npz`` and the labels ``DIR/labels/<id>.npz``; for a plain
folder of maps ``DIR/<name>.npz`` they are ``DIR/labels/<name>.npz``. A label file holds

    format "tnt-drake-labels", version 2
    labels     float32 [14, H', W']
    channels   str [14]              (:data:`CHANNELS`)
    stride     int                   cell stride of the label grid
    headings   float64 [K]           radians
    speeds     float64 [S]           m/s forward commands
    map_shape  int [2]               (H, W) of the labelled map
    resolution float, origin [2]     the labelled map's grid
    map_sha256, dvel_sha256, dpose_sha256   content hashes: a label is reused (resume)
                                     only if the map, the stride, the headings, the
                                     speeds and both nets are the same.
"""

from __future__ import annotations

import math
import os
import sys
import time
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from tnt_drake import shutdown
from tnt_drake.atomic import file_sha256, finished_files
from tnt_drake.data.progress import Progress
from tnt_drake.data.shards import atomic_savez
from tnt_drake.data.terrains import map_sha256
from tnt_drake.data.workers import check_backend, run_tasks
from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.geometry.patches import HeightGrid, check_stride, iter_cell_patches
from tnt_drake.geometry.roll_pitch import heading_mean_roll_pitch
from tnt_drake.models.tnt.uncertainty import DEFAULT_WEIGHTS, OUTPUTS, UncertaintyNet, load_uncertainty
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W, VehicleParams

LABEL_FORMAT = "tnt-drake-labels"
LABEL_VERSION = 2
LABEL_HEADINGS: tuple[float, ...] = tuple(k * math.pi / 4 for k in range(8))  # module docstring
LABEL_SPEEDS: tuple[float, ...] = (0.24, 0.39, 0.54)  # m/s forward commands (module docstring)
CHANNELS: tuple[str, ...] = ("roll", "pitch",
                             *(f"{name}_{stat}" for name in OUTPUTS["dvel"] for stat in ("mu", "sigma")),
                             *(f"{name}_{stat}" for name in OUTPUTS["dpose"] for stat in ("mu", "sigma")))
N_CHANNELS = len(CHANNELS)
assert N_CHANNELS == 14
LABELS_DIR = "labels"




def label_grid_shape(map_shape: tuple[int, int], stride: int) -> tuple[int, int]:
    """(H', W') of the label grid of a map ``(H, W)`` at ``stride``."""
    h, w = map_shape
    return math.ceil(h / stride), math.ceil(w / stride)


def speed_commands(speeds: Sequence[float]) -> torch.Tensor:
    """``[S, 2]`` commands (v, omega = 0) of the label speeds; raises for an empty or non-finite set."""
    cmds = torch.tensor([[float(v), 0.0] for v in speeds], dtype=torch.float32).reshape(-1, 2)
    if cmds.shape[0] == 0 or not bool(torch.isfinite(cmds).all()):
        raise InvalidInputError(f"speeds must hold at least one finite forward command (m/s), got {list(speeds)!r}")
    return cmds


def _uncertainty_channels(grid: HeightGrid, net: UncertaintyNet, headings: torch.Tensor, cmds: torch.Tensor,
                          stride: int, batch: int, max_chunk_samples: int) -> torch.Tensor:
    """``[2 n, H', W']``: heading- and speed-mean |mu| then mean sigma, interleaved per output
    (mu_0, sigma_0, ...)."""
    hp, wp = label_grid_shape(grid.shape, stride)
    n = net.n_out
    acc = torch.zeros((2 * n, hp, wp), dtype=torch.float32)
    spec = net.config.patch_spec
    for _k, rows, patches in iter_cell_patches(grid, headings, spec, stride, max_chunk_samples, with_known=False):
        rb, wq = patches.heights.shape[:2]
        mu, sigma = net.predict_at_commands(patches.heights.reshape(rb * wq, *patches.heights.shape[2:]), cmds,
                                            batch=batch)  # [S, rb * wq, n]
        li = torch.as_tensor(rows // stride)
        acc[0::2, li] += mu.abs().mean(0).T.reshape(n, rb, wq)
        acc[1::2, li] += sigma.mean(0).T.reshape(n, rb, wq)
    return acc / headings.numel()


def label_map(emap: ElevationMap | HeightGrid, dvel: UncertaintyNet, dpose: UncertaintyNet, stride: int = 1,
              headings: Sequence[float] = LABEL_HEADINGS, params: VehicleParams = V4W, batch: int = 16384,
              max_chunk_samples: int = 4_000_000, speeds: Sequence[float] = LABEL_SPEEDS) -> np.ndarray:
    """The 14-channel label map of ``emap`` (module docstring): float32 ``[14, H', W']``.

    Args:
        emap: the map (NaN cells filled by the project's rule, as for every patch).
        dvel, dpose: the uncertainty nets (their configs fix the patch geometry).
        stride: label every ``stride``-th row and column (cells ``0, stride, ...``).
        headings: [K] yaw angles averaged over (radians).
        speeds: [S] forward commands (m/s) the nets are evaluated at and averaged over.
        batch: patches per network call; ``max_chunk_samples`` bounds patch memory.
    """
    stride = check_stride(stride)
    if dvel.config.kind != "dvel" or dpose.config.kind != "dpose":
        raise InvalidInputError(f"label_map needs a dvel and a dpose net, got {dvel.config.kind!r} and "
                                f"{dpose.config.kind!r}")
    grid = emap if isinstance(emap, HeightGrid) else HeightGrid.from_map(emap)
    heads = torch.as_tensor(headings, dtype=grid.dtype).reshape(-1)
    if heads.numel() == 0 or not bool(torch.isfinite(heads).all()):
        raise InvalidInputError("headings must hold at least one finite yaw angle (radians)")
    cmds = speed_commands(speeds)
    out = [heading_mean_roll_pitch(grid, heads, stride, params).to(torch.float32)]
    out.append(_uncertainty_channels(grid, dvel, heads, cmds, stride, batch, max_chunk_samples))
    out.append(_uncertainty_channels(grid, dpose, heads, cmds, stride, batch, max_chunk_samples))
    labels = torch.cat(out).numpy()
    if labels.shape[0] != N_CHANNELS:  # guards the channel bookkeeping against a changed OUTPUTS table
        raise AssertionError(f"label map has {labels.shape[0]} channels, expected {N_CHANNELS}")
    return labels


# ---- files -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LabelFile:
    """A read label file (fields as in the module docstring)."""

    labels: np.ndarray
    stride: int
    headings: np.ndarray
    speeds: np.ndarray
    map_shape: tuple[int, int]
    resolution_m: float
    origin_xy: tuple[float, float]
    fingerprint: dict[str, str]
    path: Path

    def sample_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows [H'], cols [W']): the map cells the label grid's entries describe."""
        return np.arange(0, self.map_shape[0], self.stride), np.arange(0, self.map_shape[1], self.stride)


def _fingerprint(map_sha: str, stride: int, headings: Sequence[float], dvel_sha: str, dpose_sha: str,
                 speeds: Sequence[float] = LABEL_SPEEDS) -> dict[str, str]:
    return {"map_sha256": map_sha, "dvel_sha256": dvel_sha, "dpose_sha256": dpose_sha, "stride": str(int(stride)),
            "headings": ",".join(f"{float(h):.9f}" for h in headings),
            "speeds": ",".join(f"{float(v):.9f}" for v in speeds)}


def save_labels(path: str | os.PathLike[str], labels: np.ndarray, emap: ElevationMap, stride: int,
                headings: Sequence[float], dvel_sha: str, dpose_sha: str,
                speeds: Sequence[float] = LABEL_SPEEDS) -> Path:
    path = Path(path)
    expect = (N_CHANNELS, *label_grid_shape(emap.shape, stride))
    if labels.shape != expect:
        raise InvalidInputError(f"labels have shape {labels.shape}, expected {expect} for this map and stride")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savez(path, {
        "format": np.asarray(LABEL_FORMAT), "version": np.asarray(LABEL_VERSION),
        "labels": labels.astype(np.float32), "channels": np.asarray(CHANNELS), "stride": np.asarray(int(stride)),
        "headings": np.asarray(headings, dtype=np.float64), "speeds": np.asarray(speeds, dtype=np.float64),
        "map_shape": np.asarray(emap.shape, dtype=np.int64),
        "resolution": np.asarray(emap.resolution_m), "origin": np.asarray(emap.origin_xy, dtype=np.float64),
        "map_sha256": np.asarray(map_sha256(emap)), "dvel_sha256": np.asarray(dvel_sha),
        "dpose_sha256": np.asarray(dpose_sha),
    })
    return path


def load_labels(path: str | os.PathLike[str]) -> LabelFile:
    """Read a label file; :class:`MapFormatError` saying what is wrong on any problem."""
    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"label file not found: {path} (make it with `tnt-drake label --data DIR`)")
    try:
        with np.load(path, allow_pickle=False) as d:
            if "format" not in d.files or str(d["format"]) != LABEL_FORMAT:
                raise MapFormatError(f"{path} is not a tnt-drake label file")
            if int(d["version"]) != LABEL_VERSION:
                raise MapFormatError(f"{path} has label version {int(d['version'])}, this tnt-drake reads "
                                     f"{LABEL_VERSION}; re-run `tnt-drake label`")
            channels = tuple(str(c) for c in d["channels"])
            if channels != CHANNELS:
                raise MapFormatError(f"{path} has channels {channels}, expected {CHANNELS}; re-run `tnt-drake label`")
            out = LabelFile(
                labels=np.asarray(d["labels"], dtype=np.float32), stride=int(d["stride"]),
                headings=np.asarray(d["headings"], dtype=np.float64),
                speeds=np.asarray(d["speeds"], dtype=np.float64),
                map_shape=tuple(int(v) for v in d["map_shape"]),  # type: ignore[arg-type]
                resolution_m=float(d["resolution"]), origin_xy=tuple(float(v) for v in d["origin"]),  # type: ignore[arg-type]
                fingerprint=_fingerprint(str(d["map_sha256"]), int(d["stride"]), d["headings"].tolist(),
                                         str(d["dvel_sha256"]), str(d["dpose_sha256"]), d["speeds"].tolist()),
                path=path)
    except MapFormatError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise MapFormatError(f"cannot read label file {path}: {exc}; delete it and re-run `tnt-drake label`") from exc
    if out.labels.shape != (N_CHANNELS, *label_grid_shape(out.map_shape, out.stride)):
        raise MapFormatError(f"{path}: labels of shape {out.labels.shape} do not fit map {out.map_shape} at stride "
                             f"{out.stride}; the file is damaged")
    return out


def map_files(root: str | os.PathLike[str]) -> list[Path]:
    """The maps a folder holds: ``root/terrains/*.npz`` (a dataset) or else ``root/*.npz``."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidInputError(f"--data must be a dataset folder or a folder of .npz maps, got {root}")
    terrains = root / "terrains"
    files = finished_files(terrains if terrains.is_dir() else root, "*.npz")  # not a killed writer's .tmp-*
    if not files:
        raise InvalidInputError(f"{root} holds no elevation maps (.npz in {root}/terrains or {root})")
    return files


def label_path(root: str | os.PathLike[str], map_file: Path) -> Path:
    return Path(root) / LABELS_DIR / map_file.name


_NETS: dict[tuple[str, str, str], UncertaintyNet] = {}  # nets a worker process has loaded (kind, path, sha256)


def _cached_net(kind: str, path: str, sha: str) -> UncertaintyNet:
    key = (kind, path, sha)
    if key not in _NETS:
        _NETS[key] = load_uncertainty(kind, path)[0]
    return _NETS[key]


def label_map_task(task: dict[str, Any]) -> str:
    """Label one map file and write its label file (a worker task: plain data in); return the file."""
    dvel = _cached_net("dvel", task["dvel"], task["dvel_sha"])
    dpose = _cached_net("dpose", task["dpose"], task["dpose_sha"])
    emap = ElevationMap.load(task["map"])
    labels = label_map(emap, dvel, dpose, task["stride"], task["headings"], speeds=task["speeds"])
    return str(save_labels(task["dest"], labels, emap, task["stride"], task["headings"], task["dvel_sha"],
                           task["dpose_sha"], task["speeds"]))


def label_folder(root: str | os.PathLike[str], stride: int = 2, dvel_path: str | Path | None = None,
                 dpose_path: str | Path | None = None, headings: Sequence[float] = LABEL_HEADINGS,
                 only: Iterable[str] | None = None, threads: int = 1, stream: TextIO | None = None,
                 force: bool = False, workers: int = 1, backend: str = "local",
                 address: str | None = None, speeds: Sequence[float] = LABEL_SPEEDS) -> dict[str, Any]:
    """Label every map of a folder (:func:`map_files`) into ``root/labels/`` with progress.

    Resumable: a map whose label file exists with the same fingerprint (map, stride,
    headings, speeds, both nets) is skipped, so an interrupted run continues where it stopped.
    ``only``: restrict to these map stems. ``force``: relabel everything. ``workers``,
    ``backend``, ``address``: one map per task on worker processes or Ray
    (:func:`tnt_drake.data.workers.run_tasks`; workers use one torch thread each and
    write the label files themselves). ``threads``: torch threads when labelling in-process.

    Returns counts ``{"maps", "labelled", "skipped", "seconds"}``.
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InvalidInputError(f"--workers must be a positive integer, got {workers!r}")
    check_backend(backend, address)
    stride = check_stride(stride)
    torch.set_num_threads(max(1, int(threads)))
    dvel_file = Path(dvel_path) if dvel_path else DEFAULT_WEIGHTS["dvel"]
    dpose_file = Path(dpose_path) if dpose_path else DEFAULT_WEIGHTS["dpose"]
    load_uncertainty("dvel", dvel_file)  # a bad model file fails here, before any work
    load_uncertainty("dpose", dpose_file)
    dvel_sha, dpose_sha = file_sha256(dvel_file), file_sha256(dpose_file)
    files = map_files(root)
    if only is not None:
        keep = set(only)
        files = [f for f in files if f.stem in keep]
    out = stream if stream is not None else sys.stderr
    prog = Progress(len(files), "maps", "label", stream=out)
    t0 = time.monotonic()
    counts = {"labelled": 0, "skipped": 0}
    tasks = []
    for f in files:
        emap = ElevationMap.load(f)
        dest = label_path(root, f)
        want = _fingerprint(map_sha256(emap), stride, headings, dvel_sha, dpose_sha, speeds)
        if dest.is_file() and not force:
            try:
                if load_labels(dest).fingerprint == want:
                    counts["skipped"] += 1
                    prog.update(1)
                    continue
            except MapFormatError:
                pass  # damaged or outdated: label again
        tasks.append({"map": str(f), "dest": str(dest), "stride": int(stride), "headings": [float(h) for h in headings],
                      "speeds": [float(v) for v in speeds],
                      "dvel": str(dvel_file), "dpose": str(dpose_file), "dvel_sha": dvel_sha, "dpose_sha": dpose_sha})
    shutdown.describe(lambda: f"{counts['labelled'] + counts['skipped']}/{len(files)} maps labelled "
                              f"({counts['skipped']} before this run), each in {Path(root) / LABELS_DIR}")

    def on_result(_i: int, path: str) -> None:
        if not Path(path).is_file():  # a Ray worker on another node wrote it to its own disk
            raise InvalidInputError(f"{path} was written by a worker but is not visible here: with --backend ray, "
                                    "--data must be on a filesystem every node mounts")
        counts["labelled"] += 1
        prog.update(1)

    try:
        run_tasks(label_map_task, tasks, int(workers), on_result, backend=backend, address=address)
    finally:
        prog.close()
    return {"maps": len(files), **counts, "seconds": time.monotonic() - t0}
