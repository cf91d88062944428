"""Fit the ``tnt`` costmap's channel weights to simulated failure: non-negative logistic
regression on training terrains, the regularisation chosen on validation terrains.

    python scripts/make_encoder_maps.py --out datasets/enc_v2      # the encoder's 78 maps
    python scripts/fit_channel_weights.py --data datasets/enc_v2 --train-terrains 16 \
        --val-terrains 8 --out traversability/fitted.toml

(``datasets/enc_v2_eval``, named in older weight files, was a ``terrains/`` folder of these
same maps: the command above on ``datasets/enc_v2`` reproduces the session-5 fit to the
digit, 334 training runs and 32 validation runs.)

Data: the by-terrain split of :func:`tnt_drake.data.dataset.split_terrains` over
``DATA/terrains/*.npz``: the fit sees only **train** terrains, the choice of the L2 strength
only **val** terrains; the test terrains and the real scans are left for
``scripts/validate_traversability.py`` (the report), so nothing reported is tuned on.

Samples: one per counted probe run (``tnt_drake.data.probe``, the same probe settings and
cache as the validation script): the 14 channels of the shipped encoder, normalised as the
costmap normalises them and averaged over the +-``--window-m`` square around the probe cell,
against the run's failure. The model is ``P(fail) = sigmoid(b + w . x)`` with ``w >= 0``
(a cost must not fall where a channel says harder) and an L2 penalty; the weights written
are ``w / sum(w)`` (the costmap is a weighted mean, so the scale does not matter and the
ranking - what AUROC measures - is that of ``w . x``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import numpy as np
from scipy import optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from validate_traversability import auroc, evaluate_map, probe_cached, probe_config, terrain_maps_dir  # noqa: E402

from tnt_drake.data.dataset import split_terrains  # noqa: E402
from tnt_drake.models.tnt.labels import CHANNELS  # noqa: E402
from tnt_drake.terrain.elevation_map import ElevationMap  # noqa: E402

L2_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)


def samples(maps: list[tuple[str, ElevationMap]], args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """([N, 14] channel scores, [N] failed) over the counted probe runs of ``maps``."""
    xs, ys = [], []
    for name, emap in maps:
        cfg = probe_config(emap, args.stride_m, args.max_cells, args.runs, args.speed, args.seed)
        sys.stderr.write(f"fit weights: probing {name}\n")
        res = evaluate_map(emap, probe_cached(emap, cfg, args.cache, args.workers), args.window_m)
        xs.append(np.stack([res[f"ch:{c}"]["run_scores"] for c in CHANNELS], 1))
        ys.append(res[f"ch:{CHANNELS[0]}"]["run_fail"])
    return np.concatenate(xs), np.concatenate(ys)


def fit_nonneg_logistic(x: np.ndarray, y: np.ndarray, l2: float) -> tuple[np.ndarray, float]:
    """argmin mean NLL + l2 |w|^2 over w >= 0 and a free bias b; returns (w, b)."""
    n, d = x.shape
    yy = y.astype(np.float64)

    def f(theta: np.ndarray) -> tuple[float, np.ndarray]:
        w, b = theta[:d], theta[d]
        z = x @ w + b
        nll = np.mean(np.logaddexp(0.0, z) - yy * z)
        p = 1.0 / (1.0 + np.exp(-z))
        g = np.concatenate([x.T @ (p - yy) / n + 2 * l2 * w, [np.mean(p - yy)]])
        return float(nll + l2 * w @ w), g

    theta0 = np.concatenate([np.full(d, 0.1), [0.0]])
    res = optimize.minimize(f, theta0, jac=True, method="L-BFGS-B", bounds=[(0.0, None)] * d + [(None, None)])
    return res.x[:d], float(res.x[d])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="the encoder's maps: a folder of *.npz (datasets/enc_v2) or a dataset with terrains/*.npz")
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--train-terrains", type=int, default=16, help="training terrains to probe (spread by name)")
    ap.add_argument("--val-terrains", type=int, default=8, help="validation terrains to probe")
    ap.add_argument("--stride-m", type=float, default=0.2)
    ap.add_argument("--max-cells", type=int, default=16)
    ap.add_argument("--speed", type=float, default=0.6)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--window-m", type=float, default=0.25)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("runs/validate"))
    ap.add_argument("--out", type=Path, default=Path("traversability/fitted.toml"))
    args = ap.parse_args(argv)
    terr = terrain_maps_dir(args.data)
    ids = sorted(p.stem for p in terr.glob("*.npz")) if terr is not None else []
    if not ids:
        sys.stderr.write(f"error: no maps in {args.data} or {args.data / 'terrains'}\n")
        return 2
    split = split_terrains(ids, args.split_seed)

    def pick(names: list[str], k: int) -> list[tuple[str, ElevationMap]]:
        names = sorted(names)
        chosen = dict.fromkeys(names[int(i)] for i in np.linspace(0, len(names) - 1, min(k, len(names))).round())
        return [(n, ElevationMap.load(terr / f"{n}.npz")) for n in chosen]

    x_tr, y_tr = samples(pick(split["train"], args.train_terrains), args)
    x_va, y_va = samples(pick(split["val"], args.val_terrains), args)
    single = {c: auroc(x_tr[:, i], y_tr) for i, c in enumerate(CHANNELS)}
    fits = []
    for l2 in L2_GRID:
        w, b = fit_nonneg_logistic(x_tr, y_tr, l2)
        if not (w > 0).any():
            continue
        fits.append((auroc(x_va @ w, y_va), l2, w, b, auroc(x_tr @ w, y_tr)))
    if not fits:
        sys.stderr.write("error: every fit gave all-zero weights; probe more terrains\n")
        return 3
    val_auc, l2, w, b, tr_auc = max(fits, key=lambda t: (t[0], -t[1]))
    w = w / w.sum()
    # A channel keeps a weight only if it predicts failure on its own on the training terrains.
    dropped = [c for i, c in enumerate(CHANNELS) if w[i] > 0 and not single[c] > 0.5]
    for c in dropped:
        w[CHANNELS.index(c)] = 0.0
    w = w / w.sum()
    command = "python scripts/fit_channel_weights.py" + (" " + " ".join(argv) if argv else " " + " ".join(sys.argv[1:]))
    lines = [
        "# Channel weights of the `tnt` costmap, FITTED (scripts/fit_channel_weights.py): non-negative",
        "# logistic regression of simulated failure (tnt-drake probe, the new crawler) on the 14 normalised",
        f"# channels, on {len(y_tr)} probe runs ({int(y_tr.sum())} failed) over TRAIN terrains of {args.data}; L2 = {l2:g}",
        f"# chosen on {len(y_va)} runs ({int(y_va.sum())} failed) over VAL terrains (AUROC there {val_auc:.3f}; on train",
        f"# {tr_auc:.3f}). Test terrains",
        "# and the real scans were not used. Channels whose own training AUROC is <= 0.5 weigh 0"
        + (f" (dropped: {', '.join(dropped)})." if dropped else "."),
        f"# Command: {command}",
        f"# Date: {dt.date.today().isoformat()}",
        "# Each channel's own AUROC on the training runs: "
        + ", ".join(f"{c} {single[c]:.2f}" for c in CHANNELS),
        f'description = "Fitted to simulated failure on training terrains (val AUROC {val_auc:.3f})"',
        "",
        "[weights]",
        *[f"{c} = {w[i]:.4f}" for i, c in enumerate(CHANNELS) if w[i] > 0],
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
