"""Validate traversability maps against the simulator's ground-truth failure map.

    python scripts/validate_traversability.py [--data datasets/kino_v1] [--terrains 4] [--scans 2]
        [--stride-m 0.32] [--runs 1] [--workers 2] [--cache runs/validate] [--out benchmarks/results/traversability_validation.md]

Maps: the held-out **test** terrains of the dataset the nets were trained on (the by-terrain
split of :func:`tnt_drake.data.dataset.split_terrains`, so no map here was seen in
training), and the shared **real rock-bed scans** (:func:`tnt_drake.paths.rockbed_scan_files`;
skipped with the reason when absent; unknown cells filled for the simulator, as
``tnt-drake probe --fill-unknown``).

Ground truth: :func:`tnt_drake.data.probe.probe_traversability` (Monte-Carlo drives in
the MuJoCo sim across probe cells) at eight headings (every 45 degrees: a planner may
cross a cell in any direction, and on the 1.3 m deep test-bed maps only the east-west
drives fit, so the label set's -90..90 alone leaves almost no counted run there), one
speed, ``--runs`` per (cell, heading).
Probe results are cached in ``--cache`` (keyed by the map's hash and the probe settings).

Predictors, all on the same grid with unknown cells costed from the filled heights
(``UnknownPolicy("fill")``, so only the terrain estimate is compared): ``tnt`` (shipped
encoder and ``traversability/default.toml``, or ``--weights``), ``tnt-labels`` (the same
14 channels computed directly by the labeller, :func:`tnt_drake.models.tnt.labels.label_map`
with the shipped dvel / dpose nets at the encoder's working stride, upsampled as the
encoder upsamples, normalised and weighted as ``tnt``: what the encoder learns to
reproduce, so ``tnt`` - ``tnt-labels`` is what the encoder costs), ``quasi-static``
(roll/pitch) and ``geometric`` (slope / roughness / step). A probe run crosses its cell and the next
~0.25 m, so each predictor's score for a probe cell is the mean of its cost over the
square of half-width ``--window-m`` (default 0.25 m) around the cell.

Each predictor is scored twice, like for like: as its **estimate** (the costmap itself) and
**as planned**, ``NAME+impassable``: with the impassable class that every costmap of the
planner's registry gets (:func:`tnt_drake.traversability.registry.with_impassable`: cells the
vehicle cannot stand on or step over cost 1). Until session 12 the ``quasi-static`` and
``geometric`` columns were the planned maps and the ``tnt`` columns the estimate, so the
comparison gave the analytic maps the impassable rule and TNT not.

Metrics: **AUROC** of the score for predicting a run's failure (each counted run is one
sample; Mann-Whitney U with average ranks for ties; 0.5 = chance) and **Spearman** rank
correlation between the score and the cell's failure probability (``scipy.stats``), per
map and pooled over all maps of a group. Paired bootstrap intervals of AUROC differences
resample the runs; a second interval resamples whole probe cells (all runs of a cell, every
heading, together). The runs of one cell share its terrain and score, so they are not
independent, and the by-cell interval is the more honest of the two.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage, stats

from tnt_drake.data.dataset import split_terrains
from tnt_drake.data.probe import ProbeConfig, probe_traversability
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.registry import COSTMAPS, with_impassable
from tnt_drake.vehicle.params import V4W

PREDICTORS = ("tnt", "tnt-labels", "quasi-static", "geometric")
PLANNED = tuple(f"{p}+impassable" for p in PREDICTORS)  # the same maps as the planner's registry builds them
HEADINGS_DEG = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for binary ``labels`` (1 = failure); NaN if one class is absent."""
    labels = np.asarray(labels, bool)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = stats.rankdata(scores)
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


TNT_WEIGHTS = ["default"]  # the channel-weights preset of the tnt predictor (--weights)


def predictor_cost(name: str, emap: ElevationMap) -> np.ndarray:
    """The cost ``[H, W]`` of predictor ``name`` on ``emap``: the estimate, or with ``+impassable``
    the map as the planner's registry builds it (module docstring)."""
    if name.endswith("+impassable"):
        raw = Costmap.on_grid_of(emap, predictor_cost(name.removesuffix("+impassable"), emap))
        return with_impassable(raw, emap).cost
    if name == "tnt":
        from tnt_drake.traversability.tnt import tnt_costmap

        return tnt_costmap(emap, UnknownPolicy("fill"), weights=TNT_WEIGHTS[0]).cost
    if name == "tnt-labels":
        return direct_labels_cost(emap)
    return COSTMAPS[name](emap, UnknownPolicy("fill"), V4W).cost


_NETS: list[object] = []  # the shipped dvel and dpose nets, once loaded (direct_labels_cost)


def direct_labels_cost(emap: ElevationMap, headings: list[float] | None = None) -> np.ndarray:
    """The ``tnt`` cost of the labeller's own channels (module docstring: ``tnt-labels``);
    ``headings`` (radians): label at these instead of the label set's eight."""
    import torch

    from tnt_drake.models.tnt.labels import label_map
    from tnt_drake.models.tnt.map_encoder import stride_grid_to_map
    from tnt_drake.models.tnt.uncertainty import load_uncertainty
    from tnt_drake.traversability.tnt import TntEstimator

    est = TntEstimator(weights=TNT_WEIGHTS[0])
    s = est.encoder.working_stride(emap.resolution_m)
    if not _NETS:  # loaded once per run, not once per map
        _NETS.extend(load_uncertainty(k)[0] for k in ("dvel", "dpose"))
    lab = label_map(emap, *_NETS, stride=s) if headings is None else label_map(emap, *_NETS, stride=s,
                                                                                 headings=headings)
    full = stride_grid_to_map(torch.from_numpy(lab), s, emap.shape).numpy()
    return est.costmap_from_channels(emap, full, UnknownPolicy("fill")).cost


def probe_config(emap: ElevationMap, spacing_m: float, max_cells: int, runs: int, speed: float,
                 seed: int = 0) -> ProbeConfig:
    """The probe settings of a map: cells ``spacing_m`` apart, widened so that the map has at
    most about ``max_cells`` of them (the validation, fitting and analysis scripts share it,
    and with it the probe cache)."""
    area = emap.shape[0] * emap.shape[1] * emap.resolution_m**2
    spacing = max(spacing_m, float(np.sqrt(area / max(1, max_cells))))
    return ProbeConfig(stride_cells=max(1, int(round(spacing / emap.resolution_m))), headings_deg=HEADINGS_DEG,
                       speeds_mps=(speed,), runs=runs, seed=seed)


def probe_cached(emap: ElevationMap, cfg: ProbeConfig, cache: Path, workers: int) -> dict[str, np.ndarray]:
    key = hashlib.sha256(np.ascontiguousarray(emap.heights).tobytes() + json.dumps(
        [emap.resolution_m, cfg.stride_cells, cfg.headings_deg, cfg.speeds_mps, cfg.runs, cfg.seed]).encode()
    ).hexdigest()[:16]
    path = cache / f"probe-{key}.npz"
    if path.is_file():
        with np.load(path) as d:
            return {k: d[k] for k in d.files}
    res = probe_traversability(emap, cfg, workers=workers, progress=True, fill_unknown=True)
    out = {"failures": res.failures.sum(axis=1), "runs": res.runs.sum(axis=1), "rows": res.probe_rows,
           "cols": res.probe_cols, "wall_s": np.float64(res.wall_s)}
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    return out


def evaluate_map(emap: ElevationMap, probe: dict[str, np.ndarray], window_m: float) -> dict[str, object]:
    """Per-run samples (score, failed) and per-cell (score, fail prob) for each predictor."""
    fails, runs = probe["failures"], probe["runs"]  # [K, Hp, Wp]
    rows, cols = probe["rows"], probe["cols"]
    half = max(0, int(round(window_m / emap.resolution_m)))
    out: dict[str, object] = {"runs": int(runs.sum()), "failures": int(fails.sum())}
    cells = runs.sum(axis=0) > 0
    p_cell = np.where(cells, fails.sum(axis=0) / np.maximum(runs.sum(axis=0), 1), np.nan)
    costs = {name: predictor_cost(name, emap) for name in PREDICTORS}
    for name in PREDICTORS:  # (the estimates computed once: the impassable class on top of each)
        planned = with_impassable(Costmap.on_grid_of(emap, costs[name]), emap)
        costs[f"{name}+impassable"] = planned.cost
        out["impassable_fraction"] = planned.meta["impassable_fraction"]
    from tnt_drake.models.tnt.labels import CHANNELS
    from tnt_drake.traversability.tnt import get_encoder, normalise_channels

    enc = get_encoder()
    norm = normalise_channels(enc.predict(emap), enc.label_lo.numpy(), enc.label_hi.numpy())
    costs.update({f"ch:{c}": norm[i] for i, c in enumerate(CHANNELS)})
    for name, raw in costs.items():
        cost = ndimage.uniform_filter(raw.astype(np.float64), 2 * half + 1, mode="nearest")
        score = cost[np.ix_(rows, cols)]  # [Hp, Wp]
        # one sample per counted run: each (cell, heading) contributes `runs` samples, `failures` of them failed
        s_runs = np.repeat(np.broadcast_to(score, runs.shape).ravel(), runs.ravel())
        f_runs = np.concatenate([np.zeros(0, bool)] + [np.r_[np.ones(f, bool), np.zeros(r - f, bool)]
                                                       for f, r in zip(fails.ravel(), runs.ravel(), strict=True)])
        out[name] = {"run_scores": s_runs, "run_fail": f_runs, "cell_scores": score[cells], "cell_p": p_cell[cells]}
    # each run's probe cell (row-major index on the probe grid), for the by-cell bootstrap
    cell_id = np.broadcast_to(np.arange(runs[0].size).reshape(runs.shape[1:]), runs.shape).ravel()
    out["run_cell"] = np.repeat(cell_id, runs.ravel().astype(np.int64))
    return out


def metrics(samples: list[dict[str, object]], name: str) -> dict[str, float]:
    s = np.concatenate([m[name]["run_scores"] for m in samples])  # type: ignore[index]
    f = np.concatenate([m[name]["run_fail"] for m in samples])  # type: ignore[index]
    cs = np.concatenate([m[name]["cell_scores"] for m in samples])  # type: ignore[index]
    cp = np.concatenate([m[name]["cell_p"] for m in samples])  # type: ignore[index]
    rho = stats.spearmanr(cs, cp).statistic if cs.size > 2 and np.ptp(cp) > 0 and np.ptp(cs) > 0 else float("nan")
    return {"auroc": auroc(s, f), "spearman": float(rho), "runs": int(f.size), "fail_rate": float(f.mean()) if f.size
            else float("nan"), "cells": int(cs.size)}


def bootstrap_diff(samples: list[dict[str, object]], a: str, b: str, n: int = 1000, seed: int = 0,
                   by_cell: bool = False) -> tuple[float, float]:
    """95 % interval of AUROC(a) - AUROC(b) over runs resampled with replacement (paired: same
    runs); ``by_cell``: whole probe cells resampled, each with all its runs (module docstring)."""
    sa = np.concatenate([m[a]["run_scores"] for m in samples])  # type: ignore[index]
    sb = np.concatenate([m[b]["run_scores"] for m in samples])  # type: ignore[index]
    f = np.concatenate([m[a]["run_fail"] for m in samples])  # type: ignore[index]
    groups: list[np.ndarray] | None = None
    if by_cell:  # run indices per (map, cell)
        groups, offset = [], 0
        for m in samples:
            cells = np.asarray(m["run_cell"])
            order = np.argsort(cells, kind="stable")
            starts = np.flatnonzero(np.r_[True, np.diff(cells[order]) != 0])
            groups += [offset + g for g in np.split(order, starts[1:])]
            offset += cells.size
    return paired_auroc_interval(sa, sb, f, n, seed, groups)


def paired_auroc_interval(sa: np.ndarray, sb: np.ndarray, failed: np.ndarray, n: int = 1000, seed: int = 0,
                          groups: list[np.ndarray] | None = None) -> tuple[float, float]:
    """95 % percentile interval of AUROC(sa) - AUROC(sb) for the runs' ``failed``, over ``n``
    paired resamples: of the runs, or of whole ``groups`` of run indices when given."""
    rng = np.random.default_rng(seed)
    f = failed
    diffs = []
    for _ in range(n):
        i = (np.concatenate([groups[j] for j in rng.integers(0, len(groups), len(groups))]) if groups is not None
             else rng.integers(0, f.size, f.size))
        d = auroc(sa[i], f[i]) - auroc(sb[i], f[i])
        if np.isfinite(d):
            diffs.append(d)
    if not diffs:
        return float("nan"), float("nan")
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(lo), float(hi)


def terrain_maps_dir(data: Path) -> Path | None:
    """The folder of ``DATA``'s terrain maps: ``DATA/terrains`` for a collected dataset
    (``tnt-drake collect``), else ``DATA`` itself when it holds ``*.npz`` maps (the encoder's
    maps, ``scripts/make_encoder_maps.py --out datasets/enc_v2``); None when neither."""
    if (data / "terrains").is_dir():
        return data / "terrains"
    if data.is_dir() and any(data.glob("*.npz")):
        return data
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)  # recorded in the report as the command
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("datasets/kino_v1"),
                    help="a collected dataset (its terrains/) or a folder of maps such as datasets/enc_v2")
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--split", choices=("test", "val"), default="test",
                    help="which held-out split's terrains (default test; val is for choosing channel weights)")
    ap.add_argument("--terrains", type=int, default=4, help="held-out test terrains to probe (default 4)")
    ap.add_argument("--scans", type=int, default=2, help="real rock-bed scans to probe (default 2)")
    ap.add_argument("--stride-m", type=float, default=0.2, help="probe cell spacing in metres (default 0.2)")
    ap.add_argument("--scan-stride-m", type=float, default=0.4,
                    help="probe cell spacing on the (larger) real scans in metres (default 0.4)")
    ap.add_argument("--max-cells", type=int, default=60,
                    help="widen the spacing so that a map has at most about this many probe cells (default 60)")
    ap.add_argument("--speed", type=float, default=0.6, help="probe speed m/s (default 0.6)")
    ap.add_argument("--runs", type=int, default=1, help="runs per (cell, heading) (default 1)")
    ap.add_argument("--window-m", type=float, default=0.25, help="score window half-width in metres (default 0.25)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("runs/validate"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/traversability_validation.md"))
    ap.add_argument("--probe-only", action="store_true", help="only fill the probe cache (no models needed)")
    ap.add_argument("--weights", default="default",
                    help="channel weights of the tnt predictor: a traversability/NAME.toml preset (default default)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT",
                    help="also write the pooled AUROC per predictor and group and the paired intervals as JSON")
    args = ap.parse_args(argv)
    TNT_WEIGHTS[0] = args.weights
    t0 = time.monotonic()
    gen_group = f"held-out generated terrains ({args.split} split)"
    groups: dict[str, list[tuple[str, ElevationMap]]] = {gen_group: [], "real rock-bed scans": []}
    notes: list[str] = []
    terr_dir = terrain_maps_dir(args.data)
    if terr_dir is not None:
        ids = sorted(p.stem for p in terr_dir.glob("*.npz"))
        test = split_terrains(ids, args.split_seed)[args.split]
        # spread over difficulties: sort by difficulty in the id, take evenly spaced ones
        test = sorted(test)
        pick = [test[int(i)] for i in np.linspace(0, len(test) - 1, min(args.terrains, len(test))).round()]
        groups[gen_group] = [(t, ElevationMap.load(terr_dir / f"{t}.npz")) for t in
                                                 dict.fromkeys(pick)]
    else:
        notes.append(f"held-out generated terrains skipped: no dataset at {args.data} (collect one with "
                     "`tnt-drake collect`)")
    from tnt_drake.paths import rockbed_scan_files

    scans = rockbed_scan_files()
    if not scans:
        notes.append("real rock-bed scans skipped: tnt_drake.paths.rockbed_scan_files() found none "
                     "(../shared/data/rockbed_scans or $TNT_DRAKE_SCANS)")
    elif args.scans > 0:
        from tnt_drake.terrain.scan import import_scan

        for p in [scans[int(i)] for i in np.linspace(0, len(scans) - 1, min(args.scans, len(scans))).round()]:
            groups["real rock-bed scans"].append((p.stem, import_scan(p)))
    results: dict[str, list[tuple[str, dict[str, object]]]] = {g: [] for g in groups}
    probe_s = 0.0
    for group, maps in groups.items():
        for name, emap in maps:
            spacing = args.scan_stride_m if group == "real rock-bed scans" else args.stride_m
            cfg = probe_config(emap, spacing, args.max_cells, args.runs, args.speed, args.seed)
            sys.stderr.write(f"validate: probing {name} ({emap.shape[0]} x {emap.shape[1]} at {emap.resolution_m} m, "
                             f"stride {cfg.stride_cells} cells)\n")
            probe = probe_cached(emap, cfg, args.cache, args.workers)
            probe_s += float(probe["wall_s"])
            if args.probe_only:
                continue
            results[group].append((name, evaluate_map(emap, probe, args.window_m)))
    if args.probe_only:
        sys.stderr.write(f"probe cache filled in {time.monotonic() - t0:.0f} s: {args.cache}\n")
        return 0
    lines = ["# Traversability validation: TNT vs quasi-static vs geometric against the simulator", "",
             f"- date: {dt.datetime.now().isoformat(timespec='seconds')}",
             "- command: `python scripts/validate_traversability.py" + (" " + " ".join(argv) if argv else "") + "`",
             f"- ground truth: `probe_traversability` (MuJoCo), headings {', '.join(f'{h:g}' for h in HEADINGS_DEG)} "
             f"deg, speed {args.speed} m/s, {args.runs} run(s) per cell and heading, probe spacing ~{args.stride_m} m "
             f"({args.scan_stride_m} m on the scans); "
             "failure = rollover, stuck or not across in time",
             f"- score of a probe cell: mean cost over +-{args.window_m} m around it; unknown cells costed from filled "
             "heights for every predictor",
             "- AUROC: per run (failure vs success), 0.5 = chance; Spearman: cell score vs cell failure probability",
             f"- wall time {time.monotonic() - t0:.0f} s (probe simulations {probe_s:.0f} s, cached in {args.cache})",
             "- the pooled numbers mix maps: they also reward ranking a hard map above an easy one; on the test-bed "
             "maps most drives fail before reaching the cell (inconclusive), so few runs count there", ""]
    lines += [f"- note: {n}" for n in notes]
    summary: dict[str, object] = {"command": "python scripts/validate_traversability.py" + (
        " " + " ".join(argv) if argv else ""), "models": str(os.environ.get("TNT_DRAKE_MODELS", "models")),
        "runs_per_cell_heading": args.runs, "tnt_weights": args.weights, "groups": {}}
    for group, res in results.items():
        if not res:
            continue
        lines += ["", f"## {group}", "", "| map | runs | failures | " + " | ".join(
            f"{p} AUROC | {p} Spearman" for p in PREDICTORS) + " |", "|---|---|---|" + "---|---|" * len(PREDICTORS)]
        for name, r in res:
            ms = {p: metrics([r], p) for p in PREDICTORS}
            lines.append(f"| {name} | {r['runs']} | {r['failures']} | " + " | ".join(
                f"{ms[p]['auroc']:.3f} | {ms[p]['spearman']:.3f}" for p in PREDICTORS) + " |")
        pooled = {p: metrics([r for _, r in res], p) for p in PREDICTORS}
        lines.append("| **pooled** | " + f"{pooled['tnt']['runs']} | "
                     f"{int(round(pooled['tnt']['fail_rate'] * pooled['tnt']['runs']))} | " + " | ".join(
                         f"**{pooled[p]['auroc']:.3f}** | **{pooled[p]['spearman']:.3f}**" for p in PREDICTORS) + " |")
        from tnt_drake.models.tnt.labels import CHANNELS

        chan = {c: metrics([r for _, r in res], f"ch:{c}") for c in CHANNELS}
        lines += ["", "Each TNT channel alone (normalised as in the costmap), pooled over this group's maps:", "",
                  "| channel | " + " | ".join(CHANNELS) + " |", "|---|" + "---|" * len(CHANNELS),
                  "| AUROC | " + " | ".join(f"{chan[c]['auroc']:.2f}" for c in CHANNELS) + " |",
                  "| Spearman | " + " | ".join(f"{chan[c]['spearman']:.2f}" for c in CHANNELS) + " |"]
        maps_ = [r for _, r in res]
        planned = {p: metrics(maps_, p) for p in PLANNED}
        frac = np.mean([float(r["impassable_fraction"]) for r in maps_])
        lines += ["", f"As planned: each map with the impassable class on top (mean impassable fraction of these maps "
                      f"{frac:.3f}), pooled:", "", "| | " + " | ".join(PLANNED) + " |", "|---|" + "---|" * len(PLANNED),
                  "| AUROC | " + " | ".join(f"{planned[p]['auroc']:.3f}" for p in PLANNED) + " |",
                  "| Spearman | " + " | ".join(f"{planned[p]['spearman']:.3f}" for p in PLANNED) + " |"]
        pairs = {"tnt-geometric": ("tnt", "geometric"), "tnt-quasi-static": ("tnt", "quasi-static"),
                 "tnt-tnt_labels": ("tnt", "tnt-labels"),
                 "tnt-quasi-static (as planned)": ("tnt+impassable", "quasi-static+impassable")}
        ci = {k: bootstrap_diff(maps_, a, b, seed=args.seed) for k, (a, b) in pairs.items()}
        ci_cell = {k: bootstrap_diff(maps_, a, b, seed=args.seed, by_cell=True) for k, (a, b) in pairs.items()}
        lines += ["", "Paired bootstrap 95 % intervals of AUROC differences (1000 resamples; of the runs, and of "
                      "whole probe cells with all their runs):", "", "| difference | runs resampled | cells resampled |",
                  "|---|--:|--:|"]
        lines += [f"| {k.replace('tnt_labels', 'tnt-labels')} | [{ci[k][0]:+.3f}, {ci[k][1]:+.3f}] | "
                  f"[{ci_cell[k][0]:+.3f}, {ci_cell[k][1]:+.3f}] |" for k in pairs]
        verdict = pooled["tnt"]["auroc"] > pooled["geometric"]["auroc"]
        lines += ["", f"TNT {'beats' if verdict else 'does NOT beat'} the geometric baseline on pooled AUROC here "
                      f"({pooled['tnt']['auroc']:.3f} vs {pooled['geometric']['auroc']:.3f}; quasi-static "
                      f"{pooled['quasi-static']['auroc']:.3f}; as planned {planned['tnt+impassable']['auroc']:.3f} "
                      f"against {planned['quasi-static+impassable']['auroc']:.3f})."]

        def rounded(pair: tuple[float, float]) -> list[float]:
            return [round(pair[0], 4), round(pair[1], 4)]

        summary["groups"][group] = {  # type: ignore[index]
            "maps": [name for name, _ in res], "runs": pooled["tnt"]["runs"],
            "auroc": {p: round(float(pooled[p]["auroc"]), 4) for p in PREDICTORS}
            | {p: round(float(planned[p]["auroc"]), 4) for p in PLANNED},
            "spearman": {p: round(float(pooled[p]["spearman"]), 4) for p in PREDICTORS}
            | {p: round(float(planned[p]["spearman"]), 4) for p in PLANNED},
            "impassable_fraction": round(float(frac), 4),
            "channel_auroc": {c: round(float(chan[c]["auroc"]), 4) for c in CHANNELS},
            "paired_95ci": {k: rounded(v) for k, v in ci.items()},
            "paired_95ci_by_cell": {k: rounded(v) for k, v in ci_cell.items()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    sys.stderr.write(f"wrote {args.out}\n")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
        sys.stderr.write(f"wrote {args.json}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
