"""TNT inference cost: encoder pass, the whole `tnt` costmap, labelling, side by side with the baselines.

    python benchmarks/bench_tnt.py [--threads 2,1] [--repeats 15] [--out benchmarks/results/tnt.md]

On one 320 x 260 map (the paper's output size) from ``generate('rock_testbed', seed=0,
difficulty=0.5)`` at 8 mm (2.56 x 2.08 m; the encoder works at 1.6 cm, so 160 x 130
working cells) and the same map at 1.6 cm (5.12 x 4.16 m, 320 x 260 working cells):

* encoder ``predict`` (map -> 14 channels on the 320 x 260 grid), target <= 10 ms;
* the full ``tnt`` costmap (encoder + normalise + weighted sum + unknown policy);
* the peers on the same map: the geometric and the quasi-static costmaps (ratio = peer
  time / tnt time; > 1 means tnt is faster);
* labelling (``label_map``, stride 4: what training needs per map) and the uncertainty
  nets' throughput in patches per second.

Shipped weights (``models/encoder.pt``, ``dvel.pt``, ``dpose.pt``) are used when present,
else freshly initialised nets of the same architecture (the cost does not depend on the
weights); the report says which. Median of ``--repeats`` (interleaved), wall clock.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tnt_drake.models.tnt.labels import LABEL_HEADINGS, LABEL_SPEEDS, label_map
from tnt_drake.models.tnt.map_encoder import DEFAULT_WEIGHTS as ENC_PATH
from tnt_drake.models.tnt.map_encoder import MapEncoder, load_encoder
from tnt_drake.models.tnt.uncertainty import DEFAULT_WEIGHTS as UNC_PATHS
from tnt_drake.models.tnt.uncertainty import UncertaintyConfig, UncertaintyNet, load_uncertainty
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.geometric import geometric_costmap
from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap
from tnt_drake.traversability.tnt import TntEstimator


def build_maps() -> dict[str, ElevationMap]:
    from tnt_drake.terrain.generate import generate

    base = generate("rock_testbed", 0, 0.5, size_x_m=260 * 0.008, size_y_m=320 * 0.008, resolution_m=0.008)
    h = np.ascontiguousarray(base.heights[:320, :260])
    return {"320x260 @ 8 mm": ElevationMap(h, 0.008), "320x260 @ 16 mm": ElevationMap(h * 2.0, 0.016)}


def timeit(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def plain_pipeline(est: TntEstimator):
    """The costmap through the all-channel path, for the side-by-side column: the encoder's
    ``predict`` (all 14 channels upsampled to the map and denormalised), then normalised and
    weighted (:meth:`TntEstimator.costmap_from_channels`). For a v1 encoder, the path of
    before issue 13 (an NCHW copy of the encoder)."""
    import copy

    import torch.nn.functional as F

    from tnt_drake.models.tnt.map_encoder import MapEncoderV2

    if isinstance(est.encoder, MapEncoderV2):
        return lambda emap: est.costmap_from_channels(emap, est.encoder.predict(emap), UnknownPolicy())
    net = copy.deepcopy(est.encoder).to(memory_format=torch.contiguous_format).eval()

    def run(emap: ElevationMap):
        with torch.no_grad():
            x, (h, w) = net.input_tensor(emap.heights.astype(np.float32), emap.resolution_m)
            y = net(x.contiguous())[:, :, : h // 2, : w // 2]
            ch = net.denormalise(F.interpolate(y, size=emap.shape, mode="bilinear", align_corners=False)[0]).numpy()
        return est.costmap_from_channels(emap, ch, UnknownPolicy())

    return run


BASELINE_SNIPPET = r"""
import json, statistics, sys, time
import numpy as np, torch
torch.set_num_threads(int(sys.argv[5]))
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.tnt import TntEstimator
d = np.load(sys.argv[1])
emap = ElevationMap(d["heights"], float(d["resolution_m"]))
est = TntEstimator(sys.argv[2], weights=sys.argv[3])
def run():
    for name in ("_last", "_last_channels", "_last_stride_grid"):  # whichever caches that tree has
        if hasattr(est, name):
            setattr(est, name, None)
    return est.costmap(emap, UnknownPolicy())
cost = run().cost
ts = []
for _ in range(int(sys.argv[4])):
    t = time.perf_counter()
    run()
    ts.append(time.perf_counter() - t)
np.save(sys.argv[6], cost)
print(json.dumps({"median_s": statistics.median(ts)}))
"""


def baseline_costmap(tree: Path, emap: ElevationMap, weights: Path, repeats: int, threads: int,
                     work: Path) -> tuple[float, np.ndarray]:
    """The ``tnt`` costmap of ``emap`` by another checkout's code (its whole ``tnt_drake``, in a
    subprocess run in ``tree`` with ``PYTHONPATH=tree``), with this tree's encoder weights and channel weights:
    (median seconds, cost). A before/after row, timed between two passes of this tree's (their
    mean is the row's figure for this tree)."""
    import subprocess

    m, out = work / "map.npz", work / "cost.npy"
    np.savez(m, heights=emap.heights, resolution_m=emap.resolution_m)
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    res = subprocess.run([sys.executable, "-c", BASELINE_SNIPPET, str(m), str(ENC_PATH.resolve()),
                          str(weights.resolve()), str(repeats), str(threads), str(out)],
                         env=env, cwd=tree, capture_output=True, text=True, check=True)
    return float(json.loads(res.stdout.strip().splitlines()[-1])["median_s"]), np.load(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="2,1")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/tnt.md"))
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout: its whole costmap code (this tree's encoder and channel weights) timed "
                         "between two passes of this tree's, as 'baseline tree'")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    maps = build_maps()
    shipped = ENC_PATH.is_file()
    encoder = load_encoder()[0] if shipped else MapEncoder().eval()
    nets = {}
    for kind in ("dvel", "dpose"):
        nets[kind] = (load_uncertainty(kind)[0] if UNC_PATHS[kind].is_file()
                      else UncertaintyNet(UncertaintyConfig(kind=kind)).eval())
    est = TntEstimator(ENC_PATH) if shipped else None
    weights_file = Path(__file__).resolve().parents[1] / "traversability" / "default.toml"
    t_load = float("nan")
    if shipped:
        from tnt_drake.traversability.tnt import _cached_encoder, get_encoder

        _cached_encoder.cache_clear()
        t = time.perf_counter()
        get_encoder(ENC_PATH)
        t_load = time.perf_counter() - t  # read + check + build, once per process
        t = time.perf_counter()
        get_encoder(ENC_PATH)
        t_cached = time.perf_counter() - t
    rows = []
    for threads in [int(t) for t in args.threads.split(",")]:
        torch.set_num_threads(threads)
        for name, emap in maps.items():
            t_enc = timeit(lambda e=emap: encoder.predict(e), args.repeats)
            if est is not None:
                def tnt(e=emap):
                    est.clear_cache()  # no cache hit: time the whole pipeline
                    return est.costmap(e, UnknownPolicy())
                plain = plain_pipeline(est)
                t_tnt = timeit(tnt, args.repeats)
                t_plain = timeit(lambda e=emap, f=plain: f(e), args.repeats)
                diff = float(np.abs(tnt().cost - plain(emap).cost).max())
                t_base = diff_base = float("nan")
                if args.baseline is not None:
                    import tempfile

                    with tempfile.TemporaryDirectory() as work:
                        t_base, base_cost = baseline_costmap(args.baseline.resolve(), emap, weights_file,
                                                             args.repeats, threads, Path(work))
                    # again, after: load drifts. The mean of the passes before and after, not the
                    # faster one (which favoured this tree; bench_tnt_ab.py alternates fresh processes)
                    t_tnt = 0.5 * (t_tnt + timeit(tnt, args.repeats))
                    diff_base = float(np.abs(tnt().cost - base_cost).max())
            else:
                t_tnt = t_plain = diff = t_base = diff_base = float("nan")
            t_geo = timeit(lambda e=emap: geometric_costmap(e), max(3, args.repeats // 3))
            t_qs = timeit(lambda e=emap: quasi_static_costmap(e), max(3, args.repeats // 3))
            rows.append((threads, name, t_enc, t_tnt, t_geo, t_qs, t_plain, diff, t_base, diff_base))
            sys.stderr.write(f"threads {threads} {name}: encoder {1e3 * t_enc:.1f} ms, tnt {1e3 * t_tnt:.1f} ms, "
                             f"geometric {1e3 * t_geo:.1f} ms, quasi-static {1e3 * t_qs:.1f} ms\n")
    torch.set_num_threads(1)  # the `tnt-drake label` default
    emap = maps["320x260 @ 8 mm"]
    t_label = timeit(lambda: label_map(emap, nets["dvel"], nets["dpose"], stride=4), 1)
    patches = torch.randn(16384, nets["dvel"].config.patch_rows, nets["dvel"].config.patch_cols) * 0.03
    t_net = timeit(lambda: nets["dvel"].predict(patches), 3)
    load1 = os.getloadavg()[0]
    lines = [
        "# TNT inference cost", "",
        f"- date: {dt.datetime.now().isoformat(timespec='seconds')}",
        "- command: `python benchmarks/bench_tnt.py" + (" " + " ".join(argv) if argv else "") + "`",
        f"- machine: {platform.platform()}, {os.cpu_count()} CPUs shared with other jobs (load average "
        f"{load0:.1f} at start, {load1:.1f} at end), torch {torch.__version__}",
        f"- weights: {'shipped models/encoder.pt' if shipped else 'freshly initialised encoder (no models/encoder.pt)'}"
        f"; uncertainty nets {'shipped' if UNC_PATHS['dvel'].is_file() else 'freshly initialised'}",
        f"- map: 320 x 260 cells from generate('rock_testbed', seed=0, difficulty=0.5); encoder parameters "
        f"{sum(p.numel() for p in encoder.parameters()):,}",
        f"- loading the shipped encoder: {1e3 * t_load:.1f} ms the first time in a process, "
        f"{1e6 * t_cached if shipped else float('nan'):.0f} us when cached (`tnt_drake.traversability.tnt.get_encoder`)",
        "", "## Map -> 14 channels and costmaps (median wall time)", "",
        "Target: encoder <= 10 ms for a 320 x 260 output. Ratio = peer time / tnt costmap time. The encoder column "
        "runs at the row's thread count; the tnt costmap runs its encoder pass at `TntEstimator.threads` (1) "
        "whatever the caller's setting, and the rest of the pipeline at the row's count.", "",
        "The tnt costmap computes and upsamples only the channels of non-zero weight and normalises them on "
        "the working grid before upsampling (an affine map per channel commutes with bilinear upsampling); the "
        "v2 encoder low-passes the map only at its stride grid. 'plain pipeline' is the same costmap through "
        "the encoder's all-channel `predict` (14 channels upsampled and denormalised, then normalised), timed in "
        "the same loop; 'baseline tree' (with `--baseline`) is the costmap by another checkout's code (all of "
        "its tnt_drake, in a subprocess) with this tree's encoder and channel weights, timed between two passes "
        "of this tree's (their mean; `bench_tnt_ab.py` alternates fresh processes instead); max |diff| is the "
        "largest difference from the tnt costmap.", "",
        "| torch threads | map | encoder ms | tnt costmap ms | plain pipeline ms (ratio) | max abs diff | "
        "baseline tree ms (ratio) | max abs diff | geometric ms (ratio) | quasi-static ms (ratio) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for threads, name, t_enc, t_tnt, t_geo, t_qs, t_plain, diff, t_base, diff_base in rows:
        lines.append(f"| {threads} | {name} | {1e3 * t_enc:.1f} | {1e3 * t_tnt:.1f} | {1e3 * t_plain:.1f} "
                     f"({t_plain / t_tnt:.2f}) | {diff:.1e} | {1e3 * t_base:.1f} ({t_base / t_tnt:.2f}) | "
                     f"{diff_base:.1e} | {1e3 * t_geo:.1f} "
                     f"({t_geo / t_tnt:.2f}) | {1e3 * t_qs:.1f} ({t_qs / t_tnt:.2f}) |")
    lines += ["", "## Labelling (training-time cost, 1 thread)", "",
              f"- `label_map` of the 320 x 260 @ 8 mm map at stride 4 (80 x 65 cells x {len(LABEL_HEADINGS)} headings = "
              f"{80 * 65 * len(LABEL_HEADINGS):,} patches per net, each at {len(LABEL_SPEEDS)} commands, plus "
              f"roll/pitch): {t_label:.2f} s",
              f"- one uncertainty net, {patches.shape[1]} x {patches.shape[2]} patches in batches of 16,384: "
              f"{16384 / t_net:,.0f} patches/s", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    def num(x: float) -> float | None:  # JSON has no NaN: a figure not measured (no --baseline) is null
        return None if math.isnan(x) else x

    figures = {"load_average": f"{load0:.1f} -> {load1:.1f}", "rows": [
        {"threads": r[0], "map": r[1], "encoder_predict_ms": 1e3 * r[2], "tnt_costmap_ms": num(1e3 * r[3]),
         "plain_pipeline_ms": num(1e3 * r[6]), "ratio_plain_over_tnt": num(r[6] / r[3]), "max_abs_diff": num(r[7]),
         "baseline_tree_ms": num(1e3 * r[8]), "max_abs_diff_baseline": num(r[9])} for r in rows]}
    args.out.with_suffix(".json").write_text(json.dumps(figures, indent=2) + "\n")
    sys.stderr.write(f"wrote {args.out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
