"""How much does the driving direction tell about simulated failure? A measurement for the
TNT issue's "heading information kept" (issue 11), before anyone builds a heading-dependent map.

Every probe run crosses its cell at one heading (``tnt_drake.data.probe``). Today's maps are
heading-free: the ``quasi-static`` costmap averages the paper's five headings, and the TNT
labels average eight. This script scores each run twice for each of two predictors:

- ``qs-mean``: the quasi-static costmap as the validation script uses it;
- ``qs-heading``: the same costmap computed at the run's own heading alone
  (``QuasiStaticConfig(headings_rad=(h,))``). Roll and pitch magnitudes are the same for a
  heading and its opposite, so this knows the slope's direction, not uphill from downhill;
- ``labels-mean``: the ``tnt`` cost of the labeller's own 14 channels (8-heading mean, the
  shipped dvel / dpose nets and channel weights): the validation script's ``tnt-labels``;
- ``labels-heading``: the same channels labelled at the run's heading alone
  (``label_map(..., headings=[h])``). The learned channels see the patch as the car meets
  it, so they can tell uphill from downhill.

Scores are windowed as in ``scripts/validate_traversability.py`` (mean cost over +-0.25 m),
from the same probe cache. Training and validation terrains (the fit's own settings) and
the real scans (the report's settings) are reported as separate groups, with paired
bootstrap intervals. Nothing is fitted or chosen here: the weights are the shipped ones.

    python scripts/heading_information.py --data datasets/enc_v2 --cache runs/validate \
        --out benchmarks/results/heading_information.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parent))
from validate_traversability import (  # noqa: E402
    HEADINGS_DEG,
    auroc,
    direct_labels_cost,
    paired_auroc_interval,
    probe_cached,
    probe_config,
    terrain_maps_dir,
)

from tnt_drake.data.dataset import split_terrains  # noqa: E402
from tnt_drake.terrain.elevation_map import ElevationMap  # noqa: E402
from tnt_drake.terrain.unknown import UnknownPolicy  # noqa: E402
from tnt_drake.traversability.quasi_static_costmap import QuasiStaticConfig, quasi_static_costmap  # noqa: E402

PREDICTORS = ("qs-mean", "qs-heading", "labels-mean", "labels-heading")
PAIRS = (("qs-heading", "qs-mean"), ("labels-heading", "labels-mean"), ("labels-mean", "qs-mean"),
         ("labels-heading", "qs-heading"), ("labels-heading", "qs-mean"))


def run_samples(emap: ElevationMap, probe: dict[str, np.ndarray], window_m: float) -> dict[str, np.ndarray]:
    """One sample per counted probe run: each predictor's score and the run's failure."""
    fails, runs = probe["failures"], probe["runs"]  # [K, Hp, Wp]
    rows, cols = probe["rows"], probe["cols"]
    half = max(0, int(round(window_m / emap.resolution_m)))

    def windowed(cost: np.ndarray) -> np.ndarray:
        return ndimage.uniform_filter(cost.astype(np.float64), 2 * half + 1, mode="nearest")[np.ix_(rows, cols)]

    fill = UnknownPolicy("fill")
    qs_mean = windowed(quasi_static_costmap(emap, policy=fill).cost)
    lab_mean = windowed(direct_labels_cost(emap))
    scores: dict[str, list[np.ndarray]] = {p: [] for p in PREDICTORS}
    failed: list[np.ndarray] = []
    for k, hdeg in enumerate(HEADINGS_DEG):
        h = math.radians(hdeg)
        r, f = runs[k].ravel(), fails[k].ravel()
        if not r.any():
            continue
        per_heading = {
            "qs-mean": qs_mean,
            "qs-heading": windowed(quasi_static_costmap(emap, QuasiStaticConfig(headings_rad=(h,)), fill).cost),
            "labels-mean": lab_mean,
            "labels-heading": windowed(direct_labels_cost(emap, headings=[h])),
        }
        for p in PREDICTORS:
            scores[p].append(np.repeat(per_heading[p].ravel(), r))
        failed.append(np.concatenate([np.zeros(0, bool)] + [np.r_[np.ones(a, bool), np.zeros(b - a, bool)]
                                                            for a, b in zip(f, r, strict=True)]))
    out = {p: np.concatenate(v) if v else np.zeros(0) for p, v in scores.items()}
    out["failed"] = np.concatenate(failed) if failed else np.zeros(0, bool)
    return out


def paired_interval(s: dict[str, np.ndarray], a: str, b: str) -> tuple[float, float]:
    """95 % paired bootstrap interval of AUROC(a) - AUROC(b) over the runs (1000 resamples)."""
    return paired_auroc_interval(s[a], s[b], s["failed"])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("datasets/enc_v2"), help="the encoder's maps (terrains)")
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--train-terrains", type=int, default=32, help="as the shipped fit (fitted.toml's command)")
    ap.add_argument("--val-terrains", type=int, default=7)
    ap.add_argument("--fit-max-cells", type=int, default=48, help="the fit's probe density on terrains")
    ap.add_argument("--scans", type=int, default=12)
    ap.add_argument("--scan-stride-m", type=float, default=0.4)
    ap.add_argument("--scan-max-cells", type=int, default=16, help="the report's probe density on the scans")
    ap.add_argument("--scan-runs", type=int, default=3, help="the report's runs per (cell, heading) on the scans")
    ap.add_argument("--speed", type=float, default=0.6)
    ap.add_argument("--window-m", type=float, default=0.25)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=Path("runs/validate"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/heading_information.md"))
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    groups: dict[str, list[tuple[str, ElevationMap, float, int, int]]] = {}
    terr_dir = terrain_maps_dir(args.data)
    if terr_dir is not None:
        ids = sorted(p.stem for p in terr_dir.glob("*.npz"))
        split = split_terrains(ids, args.split_seed)
        for name, key, n in (("training terrains", "train", args.train_terrains),
                             ("validation terrains", "val", args.val_terrains)):
            names = sorted(split[key])
            pick = [names[int(i)] for i in np.linspace(0, len(names) - 1, min(n, len(names))).round()]
            groups[name] = [(t, ElevationMap.load(terr_dir / f"{t}.npz"), 0.2, args.fit_max_cells, 1)
                            for t in dict.fromkeys(pick)]
    from tnt_drake.paths import rockbed_scan_files

    scans = rockbed_scan_files()
    if scans and args.scans > 0:
        from tnt_drake.terrain.scan import import_scan

        picks = [scans[int(i)] for i in np.linspace(0, len(scans) - 1, min(args.scans, len(scans))).round()]
        groups["real rock-bed scans"] = [(p.stem, import_scan(p), args.scan_stride_m, args.scan_max_cells,
                                          args.scan_runs) for p in picks]
    results: dict[str, dict[str, np.ndarray]] = {}
    for group, maps in groups.items():
        parts = []
        for name, emap, spacing, max_cells, runs in maps:
            sys.stderr.write(f"heading information: {group}: {name}\n")
            cfg = probe_config(emap, spacing, max_cells, runs, args.speed)
            probe = probe_cached(emap, cfg, args.cache, args.workers)
            parts.append(run_samples(emap, probe, args.window_m))
        results[group] = {k: np.concatenate([p[k] for p in parts]) for k in (*PREDICTORS, "failed")}
    lines = ["# Heading information: heading-aware against heading-mean predictors of simulated failure", "",
             f"- date: {dt.datetime.now().isoformat(timespec='seconds')}; wall time {time.monotonic() - t0:.0f} s",
             "- command: `python scripts/heading_information.py" + (" " + " ".join(argv) if argv else "") + "`",
             "- samples: one per counted probe run (the validation / fitting scripts' probe cache and settings); "
             "score: mean cost over +-0.25 m around the probe cell; AUROC per run; intervals: 95 % paired "
             "bootstrap over runs (1000 resamples)",
             "- nothing is fitted or chosen here: the shipped nets and channel weights (`traversability/default.toml`)",
             "", "| group | runs | failures | " + " | ".join(PREDICTORS) + " |", "|---|--:|--:|" + "--:|" * len(PREDICTORS)]
    summary: dict[str, object] = {"command": lines[3], "groups": {}}
    for group, s in results.items():
        au = {p: auroc(s[p], s["failed"]) for p in PREDICTORS}
        lines.append(f"| {group} | {s['failed'].size} | {int(s['failed'].sum())} | "
                     + " | ".join(f"{au[p]:.3f}" for p in PREDICTORS) + " |")
        summary["groups"][group] = {"runs": int(s["failed"].size), "failures": int(s["failed"].sum()),  # type: ignore[index]
                                    "auroc": {p: round(au[p], 4) for p in PREDICTORS},
                                    "paired_95ci": {f"{a} - {b}": [round(v, 4) for v in paired_interval(s, a, b)]
                                                    for a, b in PAIRS}}
    lines += ["", "Paired 95 % intervals of the AUROC differences:", "",
              "| group | " + " | ".join(f"{a} - {b}" for a, b in PAIRS) + " |", "|---|" + "--:|" * len(PAIRS)]
    for group in results:
        ci = summary["groups"][group]["paired_95ci"]  # type: ignore[index]
        lines.append(f"| {group} | " + " | ".join(f"[{ci[f'{a} - {b}'][0]:+.3f}, {ci[f'{a} - {b}'][1]:+.3f}]"
                                                  for a, b in PAIRS) + " |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    sys.stderr.write(f"wrote {args.out} and {args.out.with_suffix('.json')}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
