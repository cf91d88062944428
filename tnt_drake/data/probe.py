"""Ground-truth traversability by Monte-Carlo driving in the simulator (``tnt-drake probe``).

For a terrain, a coarse grid of **probe cells** (every ``stride_cells``-th cell of the
map, starting half a stride in), a set of headings and a few speeds: from a settled
start ``lead_m`` before the cell, facing the heading, drive straight across the cell
(pure pursuit along the line through the cell centre) until the body centre is
``past_m`` beyond it. Each run is perturbed a little (start position and yaw, speed,
steering noise), all drawn from seeds derived from the probe seed.

Outcome of one run:

* **failure** - the sim ends it with ``rollover`` or ``stuck``, or the vehicle has not
  passed the cell within the time limit (``timeout_factor`` x the planned drive time
  + 1 s): it could not get across;
* **success** - the centre got ``past_m`` beyond the cell (the whole footprint has
  crossed it) without either;
* **inconclusive** (not counted) - the start could not be settled (off the map, rolled over
  while settling), the vehicle failed before its front bumper reached the cell (that
  says nothing about the cell), left the map, or the physics blew up (``numerical``).

Crossing a cell means driving over the next half vehicle length too, so a failure
probability describes the cell *and* the ~0.25 m beyond it in the heading's direction.

A (cell, heading) whose start or end pose does not fit on the map gets no runs (NaN).

The failure probability of a (cell, heading, speed) is failures / counted runs. The
output ``.npz`` (:func:`save_probe`) keeps the coarse grid with its own cell centres and,
for overlaying on the map, ``fail_prob_grid`` upsampled to the terrain's grid (each map
cell takes the value of its nearest probe cell).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake import shutdown
from tnt_drake.config import check_number, check_numbers, unknown_keys
from tnt_drake.data.progress import Progress
from tnt_drake.data.shards import atomic_savez
from tnt_drake.data.teleop import pure_pursuit_steering
from tnt_drake.data.terrains import check_simulable, map_sha256
from tnt_drake.data.workers import check_backend, limit_torch_threads, report, run_tasks
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W

PROBE_FORMAT = "tnt-drake-probe"
PROBE_VERSION = 1
FAIL_EVENTS = ("rollover", "stuck")
INCONCLUSIVE_EVENTS = ("out_of_map", "numerical", "goal_reached")


@dataclass(frozen=True)
class ProbeConfig:
    """How to probe (see the module docstring). Angles in degrees, speeds in m/s.

    ``sim`` overrides :class:`tnt_drake.sim.SimConfig` fields; by default the settling time
    is halved (0.5 s), which is enough for a start on known ground and halves the cost of
    the many short runs.
    """

    stride_cells: int = 25
    headings_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
    speeds_mps: tuple[float, ...] = (0.4, 0.8)
    runs: int = 2  # per (cell, heading, speed)
    lead_m: float = 0.7  # start this far before the cell (body centre)
    past_m: float = 0.3  # success once the body centre is this far beyond the cell (the rear bumper is past it)
    position_jitter_m: float = 0.02  # std of the start position perturbation
    yaw_jitter_deg: float = 4.0  # std of the start yaw perturbation
    speed_jitter: float = 0.1  # relative std of the commanded speed
    steering_noise: float = 0.05  # std of the per-step steering noise (normalised)
    timeout_factor: float = 2.0
    seed: int = 0
    sim: dict[str, Any] = field(default_factory=lambda: {"settle_time_s": 0.5})

    def __post_init__(self) -> None:
        p = "ProbeConfig"
        check_number(self, "stride_cells", prefix=p, integer=True, ge=1)
        check_numbers(self, "headings_deg", prefix=p)
        check_numbers(self, "speeds_mps", prefix=p, gt=0, le=V4W.max_speed_mps)  # the vehicle's top speed
        check_number(self, "runs", prefix=p, integer=True, ge=1)
        for name in ("lead_m", "past_m", "timeout_factor"):
            check_number(self, name, prefix=p, gt=0)
        for name in ("position_jitter_m", "yaw_jitter_deg", "speed_jitter", "steering_noise"):
            check_number(self, name, prefix=p, ge=0)
        check_number(self, "seed", prefix=p, integer=True, ge=0)
        object.__setattr__(self, "headings_deg", tuple(float(h) for h in self.headings_deg))
        object.__setattr__(self, "speeds_mps", tuple(float(v) for v in self.speeds_mps))

    @property
    def drive_m(self) -> float:
        return self.lead_m + self.past_m


@dataclass(frozen=True)
class ProbeResult:
    """Counts and probabilities on the probe grid. Shapes: K headings, S speeds, Hp x Wp probe cells.

    ``failures``, ``runs`` (counted), ``inconclusive``: int32 [K, S, Hp, Wp].
    ``probe_rows`` [Hp], ``probe_cols`` [Wp]: the probe cells' indices on the terrain grid.
    """

    failures: np.ndarray
    runs: np.ndarray
    inconclusive: np.ndarray
    probe_rows: np.ndarray
    probe_cols: np.ndarray
    emap: ElevationMap
    config: ProbeConfig
    wall_s: float = 0.0

    @property
    def fail_prob_speed(self) -> np.ndarray:
        """[K, S, Hp, Wp] failures / runs; NaN where no run counted."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.runs > 0, self.failures / np.maximum(self.runs, 1), np.nan).astype(np.float32)

    @property
    def fail_prob(self) -> np.ndarray:
        """[K, Hp, Wp] per heading, pooled over speeds (all counted runs); NaN where none."""
        f, r = self.failures.sum(axis=1), self.runs.sum(axis=1)
        return np.where(r > 0, f / np.maximum(r, 1), np.nan).astype(np.float32)

    @property
    def fail_prob_mean(self) -> np.ndarray:
        """[Hp, Wp] the mean over the headings that have runs (each heading weighted equally)."""
        p = self.fail_prob
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(p)
            out = np.where(valid, p, 0.0).sum(axis=0) / np.maximum(valid.sum(axis=0), 1)
        return np.where(valid.any(axis=0), out, np.nan).astype(np.float32)

    def fail_prob_grid(self) -> np.ndarray:
        """[H, W] :attr:`fail_prob_mean` on the terrain grid: each cell takes its nearest probe cell."""
        h, w = self.emap.shape
        ri = _nearest_index(self.probe_rows, h)
        ci = _nearest_index(self.probe_cols, w)
        return self.fail_prob_mean[np.ix_(ri, ci)]


def _nearest_index(centres: np.ndarray, n: int) -> np.ndarray:
    """For each of n grid indices, the index of the nearest probe centre (ties go to the lower)."""
    grid = np.arange(n)
    return np.abs(grid[:, None] - centres[None, :]).argmin(axis=1)


def probe_cells(shape: tuple[int, int], stride: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows [Hp], cols [Wp]): every ``stride``-th cell, starting half a stride in."""
    h, w = shape
    return np.arange(stride // 2, h, stride), np.arange(stride // 2, w, stride)


def _run_seed(seed: int, r: int, c: int, k: int, s: int, n: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(r, c, k, s, n)))


def probe_row_task(task: dict[str, Any]) -> dict[str, Any]:
    """All runs for one row of probe cells (a worker task). Returns count arrays [Wp, K, S]."""
    # lazy: MuJoCo loads only where physics runs (tnt_drake.data imports neither it nor torch)
    from tnt_drake.sim import SimConfig, VehicleSim
    from tnt_drake.sim.events import out_of_map_cause

    limit_torch_threads()
    cfg = ProbeConfig(**{**task["config"], "headings_deg": tuple(task["config"]["headings_deg"]),
                         "speeds_mps": tuple(task["config"]["speeds_mps"])})
    emap = ElevationMap(np.asarray(task["heights"], dtype=np.float32), task["resolution"], tuple(task["origin"]))
    sim_cfg = SimConfig(**cfg.sim)
    sim = VehicleSim(emap, params=V4W, config=sim_cfg)
    dt = sim_cfg.control_period_s
    bounds = _surface_bounds(sim, emap)
    margin = sim_cfg.out_of_map_margin_m
    row = int(task["row"])
    cols = [int(c) for c in task["cols"]]
    n_k, n_s = len(cfg.headings_deg), len(cfg.speeds_mps)
    failures = np.zeros((len(cols), n_k, n_s), dtype=np.int32)
    counted = np.zeros_like(failures)
    inconclusive = np.zeros_like(failures)
    for ci, col in enumerate(cols):
        cx, cy = (float(v) for v in emap.cell_center(row, col))
        for k, hdeg in enumerate(cfg.headings_deg):
            yaw0 = math.radians(hdeg)
            ux, uy = math.cos(yaw0), math.sin(yaw0)
            sx, sy = cx - cfg.lead_m * ux, cy - cfg.lead_m * uy
            ex, ey = cx + cfg.past_m * ux, cy + cfg.past_m * uy
            # Leave room for the start jitter: a pose that does not fit is not probed at all.
            slack = 3.0 * cfg.position_jitter_m + margin
            if out_of_map_cause(sx, sy, yaw0, bounds, slack, V4W) or out_of_map_cause(ex, ey, yaw0, bounds, margin, V4W):
                report(row, n_s * cfg.runs)
                continue
            for s, speed in enumerate(cfg.speeds_mps):
                for n in range(cfg.runs):
                    rng = _run_seed(cfg.seed, row, col, k, s, n)
                    outcome = _one_run(sim, rng, cfg, (cx, cy), yaw0, speed, dt)
                    if outcome is None:
                        inconclusive[ci, k, s] += 1
                    else:
                        counted[ci, k, s] += 1
                        failures[ci, k, s] += int(outcome)
                    report(row, 1)
    return {"row_index": int(task["row_index"]), "failures": failures, "runs": counted, "inconclusive": inconclusive}


def _surface_bounds(sim: Any, emap: ElevationMap) -> tuple[float, float, float, float]:
    """The simulated surface's (x0, x1, y0, y1): the hull of the cell centres."""
    bounds = getattr(sim, "surface_bounds", None)
    if bounds is not None:
        return tuple(float(b) for b in bounds)  # type: ignore[return-value]
    x0, x1, y0, y1 = emap.bounds
    half = 0.5 * emap.resolution_m
    return (x0 + half, x1 - half, y0 + half, y1 - half)


def _one_run(sim: Any, rng: np.random.Generator, cfg: ProbeConfig, cell: tuple[float, float], yaw0: float,
             speed: float, dt: float) -> bool | None:
    """True on failure, False on success, None when inconclusive (see the module docstring)."""
    ux, uy = math.cos(yaw0), math.sin(yaw0)
    cx, cy = cell
    jx, jy = rng.normal(0.0, cfg.position_jitter_m, size=2)
    yaw = yaw0 + math.radians(float(rng.normal(0.0, cfg.yaw_jitter_deg)))
    v = speed * max(0.2, 1.0 + float(rng.normal(0.0, cfg.speed_jitter)))
    throttle = float(V4W.speed_to_throttle(v))
    try:
        obs = sim.reset(cx - cfg.lead_m * ux + jx, cy - cfg.lead_m * uy + jy, yaw, seed=int(rng.integers(2**31 - 1)))
    except OutOfMapError:
        return None
    if obs.event is not None or not obs.valid:
        return None
    t_max = cfg.drive_m / speed * cfg.timeout_factor + 1.0
    reach = -cfg.lead_m  # the farthest the body centre got along the line, relative to the cell
    front = 0.5 * V4W.footprint_length_m
    while obs.t < t_max:
        x, y = float(obs.pose[0]), float(obs.pose[1])
        along = (x - cx) * ux + (y - cy) * uy  # signed progress past the cell centre
        reach = max(reach, along)
        if along >= cfg.past_m:
            return False
        # Pure pursuit on a point of the line through the cell, 0.4 m ahead of the projection.
        look = along + 0.4
        steer = pure_pursuit_steering(x, y, float(obs.pose[5]), (cx + look * ux, cy + look * uy), V4W)
        steer = float(np.clip(steer + rng.normal(0.0, cfg.steering_noise), -1.0, 1.0))
        obs = sim.step(throttle, steer)
        if obs.event is not None:
            if obs.event.kind in FAIL_EVENTS:
                # A failure before the front bumper reached the cell says nothing about the cell.
                return True if reach + front >= 0.0 else None
            return None
    return True if reach + front >= 0.0 else None  # did not get across in time


def partial_path(out: str | Path) -> Path:
    """Where a probe into ``out`` keeps its finished rows until it completes (``NAME.partial.npz``)."""
    out = Path(out)
    return out.with_name(f"{out.stem}.partial.npz")


def _partial_fingerprint(emap: ElevationMap, cfg: ProbeConfig) -> str:
    payload = json.dumps({"version": PROBE_VERSION, "config": asdict(cfg), "map": map_sha256(emap)}, sort_keys=True,
                         default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _load_partial(path: Path, fingerprint: str, shape: tuple[int, ...]) -> dict[str, np.ndarray] | None:
    """The rows a stopped probe finished, if ``path`` holds them for this map and config."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["fingerprint"]) != fingerprint or tuple(z["failures"].shape) != shape:
                return None
            return {k: np.array(z[k]) for k in ("failures", "runs", "inconclusive", "done_rows")}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None


def probe_traversability(emap: ElevationMap, config: ProbeConfig | None = None, workers: int = 1,
                         progress: bool = False, fill_unknown: bool = False,
                         checkpoint: str | Path | None = None, backend: str = "local",
                         address: str | None = None) -> ProbeResult:
    """Monte-Carlo failure probabilities over ``emap`` (see the module docstring).

    ``checkpoint``: a ``.npz`` that keeps every finished row of probe cells (rewritten as
    each finishes), so a stopped or killed probe resumes from it when run again with the
    same map and config (a file for another map or config is replaced). The caller deletes
    it once the result is saved. Rows are independent and seeded per run, so the resumed
    result equals an uninterrupted one, on any number of workers and either ``backend``
    (``"local"`` or ``"ray"``, see :func:`tnt_drake.data.workers.run_tasks`).
    """
    cfg = config or ProbeConfig()
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"probe needs an ElevationMap, got {type(emap).__name__}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"--workers must be a positive integer, got {workers!r}")
    check_backend(backend, address)
    # lazy: MuJoCo loads only where physics runs (tnt_drake.data imports neither it nor torch)
    from tnt_drake.sim import SimConfig

    bad = unknown_keys(SimConfig, cfg.sim)
    if bad:
        raise ConfigError(f"unknown sim setting(s) {', '.join(bad)}")
    emap = check_simulable(emap, "probe map", fill_unknown)
    rows, cols = probe_cells(emap.shape, int(cfg.stride_cells))
    if rows.size == 0 or cols.size == 0:
        raise InvalidInputError(f"--stride-cells {cfg.stride_cells} leaves no probe cell on a {emap.shape} map")
    t0 = time.monotonic()
    n_k, n_s = len(cfg.headings_deg), len(cfg.speeds_mps)
    shape = (n_k, n_s, rows.size, cols.size)
    failures = np.zeros(shape, dtype=np.int32)
    counted = np.zeros(shape, dtype=np.int32)
    inconclusive = np.zeros(shape, dtype=np.int32)
    done_rows = np.zeros(rows.size, dtype=bool)
    ckpt = Path(checkpoint) if checkpoint is not None else None
    fingerprint = _partial_fingerprint(emap, cfg)
    if ckpt is not None and ckpt.exists():
        kept = _load_partial(ckpt, fingerprint, shape)
        if kept is None:
            sys.stderr.write(f"probe: {ckpt} holds rows of another map or config; starting over\n")
        else:
            failures, counted, inconclusive = kept["failures"], kept["runs"], kept["inconclusive"]
            done_rows = kept["done_rows"].astype(bool)
            sys.stderr.write(f"probe: resuming: {int(done_rows.sum())}/{rows.size} probe rows finished in {ckpt}\n")
    cfg_json = asdict(cfg)
    tasks = [{"config": cfg_json, "heights": emap.heights, "resolution": emap.resolution_m, "origin": emap.origin_xy,
              "row": int(r), "row_index": i, "cols": cols.tolist()} for i, r in enumerate(rows) if not done_rows[i]]
    per_row = cols.size * n_k * n_s * cfg.runs
    bar = Progress(rows.size * per_row, "runs", "probe", done=float(done_rows.sum() * per_row), enabled=progress)

    def on_result(_i: int, res: dict[str, Any]) -> None:
        i = res["row_index"]
        failures[:, :, i, :] = np.transpose(res["failures"], (1, 2, 0))
        counted[:, :, i, :] = np.transpose(res["runs"], (1, 2, 0))
        inconclusive[:, :, i, :] = np.transpose(res["inconclusive"], (1, 2, 0))
        done_rows[i] = True
        if ckpt is not None:
            atomic_savez(ckpt, {"failures": failures, "runs": counted, "inconclusive": inconclusive,
                                "done_rows": done_rows, "fingerprint": np.asarray(fingerprint)})

    shutdown.describe(lambda: f"{int(done_rows.sum())}/{rows.size} probe rows finished"
                              + (f", kept in {ckpt}" if ckpt is not None else " (not kept: no checkpoint)"))
    try:
        run_tasks(probe_row_task, tasks, int(workers), on_result, lambda _k, amount: bar.update(amount),
                  backend=backend, address=address)
    finally:
        bar.close()
    return ProbeResult(failures, counted, inconclusive, rows, cols, emap, cfg, time.monotonic() - t0)


def check_out_path(path: str | Path) -> Path:
    """The ``.npz`` path ``path`` will be written to (``.npz`` added to a name without an
    extension); :class:`InvalidInputError` if it has another extension or its folder is not writable.

    Called before probing, so a bad ``--out`` fails in a second rather than after the runs.
    """
    path = Path(path)
    if path.suffix not in ("", ".npz"):  # no extension gets .npz, as numpy's savez does; another one is a mistake
        raise InvalidInputError(f"--out must name a .npz file, got {str(path)!r}")
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    if path.is_dir():
        raise InvalidInputError(f"--out {path} is a folder; give a file name ending in .npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.parent / f".tmp-write-check-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise InvalidInputError(f"cannot write --out {path}: {exc.strerror or exc}; choose a writable path") from exc
    return path


def save_probe(result: ProbeResult, path: str | Path, source: str = "") -> Path:
    """Write the probe result as ``.npz`` atomically (fields in ``docs/dataset.md``)."""
    path = check_out_path(path)
    emap, cfg = result.emap, result.config
    cx, _ = emap.cell_center(np.zeros_like(result.probe_cols), result.probe_cols)
    _, cy = emap.cell_center(result.probe_rows, np.zeros_like(result.probe_rows))
    meta = {"format": PROBE_FORMAT, "version": PROBE_VERSION, "config": asdict(cfg), "source": source,
            "map_sha256": map_sha256(emap), "wall_s": result.wall_s,
            "outcomes": "failure = rollover or stuck or not across in time; out_of_map/numerical/unsettled starts "
                        "are inconclusive and not counted"}
    arrays = {
        "fail_prob": result.fail_prob, "fail_prob_speed": result.fail_prob_speed,
        "fail_prob_mean": result.fail_prob_mean, "fail_prob_grid": result.fail_prob_grid(),
        "failures": result.failures, "runs": result.runs, "inconclusive": result.inconclusive,
        "probe_rows": result.probe_rows.astype(np.int64), "probe_cols": result.probe_cols.astype(np.int64),
        "centers_x": np.asarray(cx, dtype=np.float64), "centers_y": np.asarray(cy, dtype=np.float64),
        "headings_rad": np.radians(np.asarray(cfg.headings_deg, dtype=np.float64)),
        "speeds_mps": np.asarray(cfg.speeds_mps, dtype=np.float64),
        "resolution": np.float64(emap.resolution_m), "origin": np.asarray(emap.origin_xy, dtype=np.float64),
        "map_shape": np.asarray(emap.shape, dtype=np.int64), "meta": np.asarray(json.dumps(meta, default=str)),
    }
    try:
        atomic_savez(path, arrays)
    except OSError as exc:
        raise InvalidInputError(f"cannot write --out {path}: {exc.strerror or exc}; choose a writable path") from exc
    return path
