"""Open-loop evaluation of kinodynamic models on recorded drives (held-out terrains).

For each start row of a split (every ``stride``-th, to thin out strongly correlated
neighbours), every model is rolled out from the recorded state over the recorded
commands for ``horizon`` steps, on the terrain's world map, and the predicted poses are
compared with the recorded ones (:func:`tnt_drake.models.kinodynamics.common.state_errors`):
3-D position (m), planar position (m), height (m), and wrapped |roll|, |pitch|, |yaw|
errors (rad), at step 1 and at step ``horizon``. Any model implementing the Dynamics
protocol can be evaluated (``set_map`` then repeated ``step``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from tnt_drake.models.kinodynamics.common import state_errors
from tnt_drake.models.kinodynamics.data import KinoSplit
from tnt_drake.vehicle.dynamics import Dynamics

METRICS = ("pos_m", "xy_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")


@torch.no_grad()
def rollout_dynamics(dyn: Dynamics, state0: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
    """``state0 [B, 12]``, ``controls [B, T, 2]`` -> ``[B, T, 12]`` (steps 1..T).

    Uses the model's whole-horizon ``rollout`` (``[B, T + 1, 12]``, state0 first, the
    convention of :func:`tnt_drake.vehicle.dynamics.rollout`) when it has one, else repeated ``step``.
    """
    whole = getattr(dyn, "rollout", None)
    if whole is not None:
        return whole(state0, controls)[:, 1:]
    out, x = [], state0
    for t in range(controls.shape[1]):
        x = dyn.step(x, controls[:, t])
        out.append(x)
    return torch.stack(out, dim=1)


@torch.no_grad()
def evaluate(models: Mapping[str, Dynamics], split: KinoSplit, horizon: int = 25, stride: int = 5,
             max_rows: int = 4000, batch_size: int = 1024) -> dict[str, Any]:
    """Errors of each model at step 1 and step ``horizon`` over the split's (thinned) start rows.

    Returns ``{"rows": n, "terrains": m, "horizon": k, "models": {name: {"step1": {metric:
    {"mean", "median", "p90"}}, "stepK": {...}}}}``.
    """
    horizon = min(int(horizon), split.horizon)
    sel = split.subset(max_rows, stride)
    errs: dict[str, dict[str, dict[str, list[np.ndarray]]]] = {
        name: {"step1": {k: [] for k in METRICS}, "stepK": {k: [] for k in METRICS}} for name in models}
    used_maps = 0
    for m, emap in enumerate(split.maps):
        rows_m = split.rows[sel[split.row_map[sel] == m]]
        if rows_m.numel() == 0:
            continue
        used_maps += 1
        for dyn in models.values():
            dyn.set_map(emap)
        for part in rows_m.split(batch_size):
            s0, ctrl, true = split.futures(part, horizon)
            for name, dyn in models.items():
                pred = rollout_dynamics(dyn, s0, ctrl)
                for key, t in (("step1", 0), ("stepK", horizon - 1)):
                    for metric, v in state_errors(pred[:, t], true[:, t]).items():
                        errs[name][key][metric].append(v.double().numpy())
    out: dict[str, Any] = {"rows": int(sel.numel()), "terrains": used_maps, "horizon": horizon, "stride": stride,
                           "models": {}}
    for name, per in errs.items():
        out["models"][name] = {}
        for key, metrics in per.items():
            stats = {}
            for metric, parts in metrics.items():
                v = np.concatenate(parts) if parts else np.zeros(0)
                stats[metric] = {"mean": float(v.mean()) if v.size else float("nan"),
                                 "median": float(np.median(v)) if v.size else float("nan"),
                                 "p90": float(np.quantile(v, 0.9)) if v.size else float("nan")}
            out["models"][name][key] = stats
    return out


def markdown_table(result: Mapping[str, Any], stat: str = "mean") -> str:
    """A markdown table of :func:`evaluate`'s result (one row per model and step)."""
    k = result["horizon"]
    head = "| model | step | position (m) | xy (m) | z (m) | yaw (rad) | roll (rad) | pitch (rad) |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for name, per in result["models"].items():
        for key, label in (("step1", "1"), ("stepK", str(k))):
            s = per[key]
            lines.append(f"| {name} | {label} | " + " | ".join(
                f"{s[m][stat]:.4f}" for m in ("pos_m", "xy_m", "z_m", "yaw_rad", "roll_rad", "pitch_rad")) + " |")
    return "\n".join(lines)
