"""The geometric baseline costmap TNT is compared against (the other baseline, quasi-static,
is :mod:`tnt_drake.traversability.quasi_static_costmap`).

Both return a :class:`~tnt_drake.traversability.costmap.Costmap` on the elevation map's
grid, cost in [0, 1] (0 = easy). Both compute their geometry on the map with unknown
cells filled (:func:`tnt_drake.terrain.unknown.fill_unknown`, the project's one rule) and
then apply the :class:`~tnt_drake.terrain.unknown.UnknownPolicy` to the unknown cells.

Geometric (:func:`geometric_costmap`), in the style of ETH's grid_map /
traversability_estimation filters:

* **slope**: the angle between the up axis and the normal of the least-squares plane
  ``z = a + b x + c y`` fitted over a square window around each cell;
* **roughness**: the RMS distance of the window's heights from that plane, measured
  along its normal;
* **step**: max - min height over a (smaller) square window;

each divided by its critical value; the cost is the weighted mean of the terms (each
capped at 1), and a cell where any term reaches its critical value costs 1 (and is
lethal if ``critical_lethal``). This is the baseline that calls big rocks non-traversable.
The plane fit uses window means of the moments (``scipy.ndimage.uniform_filter``,
``mode="nearest"``): no loop per cell. At the map's edge the window's out-of-map part
repeats the border cells *with their own coordinates*, so the fit there is a weighted
fit of real cells.

The quasi-static costmap is in :mod:`tnt_drake.traversability.quasi_static_costmap`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from tnt_drake.config import check_positive
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy, fill_unknown
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.params import V4W, VehicleParams

DEFAULT_POLICY = UnknownPolicy()


# ---- geometric ------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeometricConfig:
    """Critical values, windows and weights of the geometric costmap.

    Attributes:
        critical_slope_rad: slope that alone makes a cell cost 1 (default 30 deg).
        critical_roughness_m: plane-fit RMS residual that alone makes a cell cost 1.
        critical_step_m: max - min height in the step window that alone makes a cell cost 1;
            None: the vehicle's ground clearance (0.07 m for V4W).
        window_radius_m: half side of the square plane-fit window; None: half the
            footprint's width (0.15 m for V4W), the smallest distance from the vehicle's
            centre to its outline.
        step_window_radius_m: half side of the square step window; None: the wheel radius.
        weight_slope, weight_roughness, weight_step: non-negative weights of the terms
            (normalised by their sum, which must be positive).
        critical_lethal: mark cells where a term reaches its critical value as lethal.
    """

    critical_slope_rad: float = math.radians(30.0)
    critical_roughness_m: float = 0.03
    critical_step_m: float | None = None
    window_radius_m: float | None = None
    step_window_radius_m: float | None = None
    weight_slope: float = 0.4
    weight_roughness: float = 0.3
    weight_step: float = 0.3
    critical_lethal: bool = True

    def __post_init__(self) -> None:
        check_positive(self, ("critical_slope_rad", "critical_roughness_m"))
        check_positive(self, ("critical_step_m", "window_radius_m", "step_window_radius_m"), allow_none=True)
        check_positive(self, ("weight_slope", "weight_roughness", "weight_step"), allow_zero=True)
        if self.weight_slope + self.weight_roughness + self.weight_step <= 0:
            raise ConfigError("GeometricConfig weights must not all be zero")
        if self.critical_slope_rad >= math.pi / 2:
            raise ConfigError(f"critical_slope_rad must be below pi/2, got {self.critical_slope_rad}")

    def resolved(self, params: VehicleParams) -> GeometricConfig:
        """A copy with every None replaced by its vehicle-derived default."""
        return GeometricConfig(
            critical_slope_rad=self.critical_slope_rad,
            critical_roughness_m=self.critical_roughness_m,
            critical_step_m=params.ground_clearance_m if self.critical_step_m is None else self.critical_step_m,
            window_radius_m=0.5 * params.footprint_width_m if self.window_radius_m is None else self.window_radius_m,
            step_window_radius_m=(params.wheel_radius_m if self.step_window_radius_m is None
                                  else self.step_window_radius_m),
            weight_slope=self.weight_slope,
            weight_roughness=self.weight_roughness,
            weight_step=self.weight_step,
            critical_lethal=self.critical_lethal,
        )


@dataclass(frozen=True)
class GeometricTerms:
    """The raw per-cell quantities behind the geometric cost, each float64 [H, W].

    Attributes:
        slope_rad: angle of the fitted plane's normal from vertical.
        roughness_m: RMS distance of the window's heights from the plane, along its normal.
        step_m: max - min height in the step window.
    """

    slope_rad: np.ndarray
    roughness_m: np.ndarray
    step_m: np.ndarray


def _window_cells(radius_m: float, resolution_m: float) -> int:
    """Side (odd, >= 3) of the square window with half side ``radius_m``."""
    return 2 * max(1, int(round(radius_m / resolution_m))) + 1


def geometric_terms(emap: ElevationMap, config: GeometricConfig = GeometricConfig(),
                    params: VehicleParams = V4W) -> GeometricTerms:
    """Slope, roughness and step height at every cell (unknown cells filled first)."""
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"expected an ElevationMap, got {type(emap).__name__}")
    cfg = config.resolved(params)
    res = emap.resolution_m
    z = fill_unknown(emap.heights).astype(np.float64)
    z -= z.mean()  # keeps the second moments well conditioned
    h, w = z.shape
    # Coordinates in cells; the plane's gradient is converted to metres below.
    v, u = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij")
    size = _window_cells(cfg.window_radius_m, res)

    def mean(a: np.ndarray) -> np.ndarray:
        return ndimage.uniform_filter(a, size=size, mode="nearest")

    mu, mv, mz = mean(u), mean(v), mean(z)
    cuu = mean(u * u) - mu * mu
    cvv = mean(v * v) - mv * mv
    cuv = mean(u * v) - mu * mv
    cuz = mean(u * z) - mu * mz
    cvz = mean(v * z) - mv * mz
    czz = mean(z * z) - mz * mz
    # Normal equations of the weighted least-squares plane, solved in closed form per cell.
    # det > 0 everywhere: every window (even a corner one) holds non-collinear cells.
    det = cuu * cvv - cuv * cuv
    b = (cvv * cuz - cuv * cvz) / det  # dz/du, metres per cell
    c = (cuu * cvz - cuv * cuz) / det  # dz/dv
    grad = np.hypot(b, c) / res
    slope = np.arctan(grad)
    resid_var = np.maximum(czz - b * cuz - c * cvz, 0.0)  # vertical residual variance
    roughness = np.sqrt(resid_var) * np.cos(slope)  # vertical -> along the normal
    step_size = _window_cells(cfg.step_window_radius_m, res)
    step = (ndimage.maximum_filter(z, size=step_size, mode="nearest")
            - ndimage.minimum_filter(z, size=step_size, mode="nearest"))
    return GeometricTerms(slope, roughness, step)


def geometric_costmap(emap: ElevationMap, config: GeometricConfig = GeometricConfig(),
                      policy: UnknownPolicy = DEFAULT_POLICY, params: VehicleParams = V4W) -> Costmap:
    """The geometric baseline costmap (module docstring) on ``emap``'s grid."""
    cfg = config.resolved(params)
    terms = geometric_terms(emap, cfg, params)
    ratios = (terms.slope_rad / cfg.critical_slope_rad,
              terms.roughness_m / cfg.critical_roughness_m,
              terms.step_m / cfg.critical_step_m)
    weights = (cfg.weight_slope, cfg.weight_roughness, cfg.weight_step)
    cost = sum(wt * np.minimum(r, 1.0) for wt, r in zip(weights, ratios, strict=True)) / sum(weights)
    # A term counts as critical only where its weight is positive (a zero weight switches it off).
    critical = np.zeros(emap.shape, dtype=bool)
    for wt, r in zip(weights, ratios, strict=True):
        if wt > 0:
            critical |= r >= 1.0
    cost = np.where(critical, 1.0, np.clip(cost, 0.0, 1.0))
    lethal = critical if cfg.critical_lethal else np.zeros(emap.shape, dtype=bool)
    cost, lethal_unknown = policy.apply(cost, emap.unknown)
    return Costmap.on_grid_of(emap, cost, lethal | lethal_unknown, name="geometric",
                              config=asdict(cfg), policy=asdict(policy))
