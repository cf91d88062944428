"""Collected interaction data arranged for the kinodynamic models (one split, as tensors).

Built on :mod:`tnt_drake.data.dataset`: the split (by terrain, :func:`split_terrains`)
and the start rows (those with ``horizon`` commanded transitions left in their episode)
are exactly :class:`~tnt_drake.data.dataset.TransitionDataset`'s. Instead of one item per
row, a :class:`KinoSplit` keeps the whole split in tensors (states, commands, world maps)
so that training can batch rollouts and look terrain up at *predicted* poses, which a
patch cut at the recorded pose cannot give.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tnt_drake.data.dataset import CollectedData, TransitionDataset, dataset_summary
from tnt_drake.models.kinodynamics.terrain_features import map_heights_tensor
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import S


@dataclass
class KinoSplit:
    """One split of a collected dataset.

    Attributes:
        name: ``train``, ``val``, ``test`` or ``all``.
        states: [N, 12] every row of the dataset (pose + body twist), float32.
        cmds: [N, 2] the command applied at each row.
        rows: [n] start rows of this split (each has ``horizon`` future rows in its episode).
        row_map: [n] index into ``maps`` of each start row's terrain.
        maps: the split's world maps; ``heights``: the same as filled ``[1, 1, H, W]`` tensors.
        terrain_ids: ids of ``maps``.
        horizon: future steps available from every start row.
        dt_s: control period.
    """

    name: str
    states: torch.Tensor
    cmds: torch.Tensor
    rows: torch.Tensor
    row_map: torch.Tensor
    maps: list[ElevationMap]
    heights: list[torch.Tensor]
    terrain_ids: list[str]
    horizon: int
    dt_s: float
    summary: dict

    @property
    def n(self) -> int:
        return int(self.rows.shape[0])

    def futures(self, rows: torch.Tensor, horizon: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(state0 [B, 12], controls [B, k, 2], true [B, k, 12])`` for start rows ``[B]``."""
        k = self.horizon if horizon is None else int(horizon)
        steps = torch.arange(k)
        idx = rows[:, None] + steps[None]
        return self.states[rows], self.cmds[idx], self.states[idx + 1]

    def subset(self, max_rows: int, stride: int = 1) -> torch.Tensor:
        """Every ``stride``-th start row, at most ``max_rows`` of them evenly spread (deterministic)."""
        rows = torch.arange(0, self.n, max(1, int(stride)))
        if rows.numel() > max_rows:
            rows = rows[torch.linspace(0, rows.numel() - 1, max_rows).round().long()]
        return rows


def load_split(data: str | Path | CollectedData, split: str, horizon: int = 25, split_seed: int = 0) -> KinoSplit:
    """The rows, commands and world maps of one split (see :class:`KinoSplit`)."""
    data = data if isinstance(data, CollectedData) else CollectedData.open(data)
    ds = TransitionDataset(data, split=split, horizon=horizon, split_seed=split_seed)
    local = {t: i for i, t in enumerate(ds.terrains)}  # dataset terrain index -> index into maps
    rows = np.asarray(ds.rows, dtype=np.int64)
    row_map = np.array([local[int(t)] for t in data.terrain[rows]], dtype=np.int64)
    maps = [data.terrain_map(t) for t in ds.terrains]
    return KinoSplit(name=split, states=torch.from_numpy(data.states), cmds=torch.from_numpy(data.cmd.astype(np.float32)),
                     rows=torch.from_numpy(rows), row_map=torch.from_numpy(row_map), maps=maps,
                     heights=[map_heights_tensor(m) for m in maps], terrain_ids=ds.terrain_ids, horizon=int(horizon),
                     dt_s=float(data.dt_s), summary=dataset_summary(data))


# ---- mirror augmentation ------------------------------------------------------------------------
# The vehicle is left-right symmetric, so a drive reflected in the map's x axis (y -> -y) is an
# equally valid drive on the reflected terrain: roll, yaw, vy, wx, wz and the steering change
# sign (angular velocity is a pseudovector: under diag(1, -1, 1) it maps to (-wx, wy, -wz));
# x, z, pitch, vx, vz, wy and the throttle do not.
MIRROR_SIGNS = torch.ones(12)
MIRROR_SIGNS[[S.Y, S.ROLL, S.YAW, S.VY, S.WX, S.WZ]] = -1.0


def mirror_states(states: torch.Tensor) -> torch.Tensor:
    """States ``[..., 12]`` reflected in the map's x axis (y -> -y)."""
    return states * MIRROR_SIGNS.to(states.dtype)


def mirror_cmds(cmds: torch.Tensor) -> torch.Tensor:
    """Commands ``[..., 2]`` (throttle, steering) of the reflected drive: steering flips."""
    return cmds * torch.tensor([1.0, -1.0], dtype=cmds.dtype)


def mirror_map(emap: ElevationMap) -> ElevationMap:
    """The map reflected in the x axis: row i -> H - 1 - i, origin y -> -(y0 + H * res)."""
    h = emap.heights
    ox, oy = emap.origin_xy
    return ElevationMap(np.ascontiguousarray(h[::-1]), emap.resolution_m, (ox, -(oy + h.shape[0] * emap.resolution_m)),
                        {**emap.meta, "mirrored": True})


def with_mirrored(split: KinoSplit) -> KinoSplit:
    """The split plus its reflection (twice the rows and maps; ids of mirrored maps end in ``~m``)."""
    n, m = split.states.shape[0], len(split.maps)
    maps = [mirror_map(e) for e in split.maps]
    return KinoSplit(name=split.name, states=torch.cat([split.states, mirror_states(split.states)]),
                     cmds=torch.cat([split.cmds, mirror_cmds(split.cmds)]), rows=torch.cat([split.rows, split.rows + n]),
                     row_map=torch.cat([split.row_map, split.row_map + m]), maps=[*split.maps, *maps],
                     heights=[*split.heights, *[map_heights_tensor(e) for e in maps]],
                     terrain_ids=[*split.terrain_ids, *[f"{t}~m" for t in split.terrain_ids]], horizon=split.horizon,
                     dt_s=split.dt_s, summary=split.summary)
