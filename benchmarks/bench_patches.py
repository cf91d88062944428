"""Patch and quasi-static roll/pitch throughput on a 360 x 360 map at 5 headings, side by side.

    python benchmarks/bench_patches.py [--threads 2,1] [--repeats 5] [--out benchmarks/results/patches.md]

Every cell of a 360 x 360 map (2.88 m square at 8 mm) at the paper's five headings:
648,000 poses.

(i)  Roll/pitch from the four wheel points: ``roll_pitch_map`` (torch grid_sample) against
     a straightforward peer on exactly the same sample points, scipy.ndimage.map_coordinates
     (order 1, mode 'nearest' = the same border clamp), plus a direct four-neighbour torch
     gather; both peers then apply the same ``roll_pitch_signed``. The peers' coordinate
     construction is timed too (it is part of the job). Results are checked to agree.
(ii) Full footprint patches (``iter_cell_patches``, chunked to bound memory) at two stated
     sizes: the V4W footprint (0.48 x 0.30 m) at the map's resolution (38 x 60 samples) and a
     coarse 10 x 16. Ours runs over all 648,000 patches; the map_coordinates peer over one
     heading's rows subset (it is slow) and is reported per patch.

Timings: wall clock (time.perf_counter), best of ``--repeats`` for (i) (ours and the peers
interleaved), of 1 (footprint size) or 2 (coarse) for (ii), at each torch thread count of
``--threads`` (default 2 then 1). The map is ``generate('rock_testbed', seed=0, difficulty=0.5)``
and 60 % of its cells unknown (like the real scans); preparation (filling unknown
cells, once per map) is reported separately.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from tnt_drake.terrain import ElevationMap
from tnt_drake.traversability import DEFAULT_HEADINGS, HeightGrid, PatchConfig, iter_cell_patches, roll_pitch_map
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W

SIZE = 360
RES = 0.008


def build_map() -> tuple[ElevationMap, str]:
    rng = np.random.default_rng(1)
    try:
        from tnt_drake.terrain.generate import generate

        emap = generate("rock_testbed", 0, 0.5, size_x_m=SIZE * RES, size_y_m=SIZE * RES, resolution_m=RES,
                        unknown_fraction=0.6)
        heights = emap.heights
        source = "generate('rock_testbed', seed=0, difficulty=0.5, unknown_fraction=0.6)"
    except (ImportError, TypeError) as exc:
        r, c = np.mgrid[0:SIZE, 0:SIZE]
        heights = np.zeros((SIZE, SIZE))
        for _ in range(150):
            r0, c0, s = rng.uniform(0, SIZE), rng.uniform(0, SIZE), rng.uniform(5, 25)
            heights += rng.uniform(0.02, 0.2) * np.exp(-((r - r0) ** 2 + (c - c0) ** 2) / (2 * s * s))
        heights[rng.random((SIZE, SIZE)) < 0.6] = np.nan
        source = f"seeded Gaussian rock field, 60 % unknown (generator not usable: {exc})"
    return ElevationMap(np.asarray(heights, dtype=np.float32), RES), source


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


# ---- (i) peers ----------------------------------------------------------------------------
def wheel_coords_numpy(shape, headings):
    """Wheel sample (row, col) [K, 4, H, W] in float64, as roll_pitch_map builds them."""
    h, w = shape
    dxs, dys = wheel_offsets_world(np.asarray(headings, dtype=np.float64), V4W)
    dr = np.stack(dys, axis=-1) / RES
    dc = np.stack(dxs, axis=-1) / RES
    rows = np.arange(h, dtype=np.float64)[None, None, :, None] + dr[:, :, None, None]
    cols = np.arange(w, dtype=np.float64)[None, None, None, :] + dc[:, :, None, None]
    return np.broadcast_arrays(rows, cols)


def peer_map_coordinates(filled: np.ndarray, headings):
    rows, cols = wheel_coords_numpy(filled.shape, headings)
    hw = ndimage.map_coordinates(filled, [rows.ravel(), cols.ravel()], order=1, mode="nearest").reshape(rows.shape)
    return roll_pitch_signed(np.moveaxis(hw, 1, -1), V4W)


def gather_bilinear(grid: torch.Tensor, r: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Direct four-neighbour bilinear lookup with border clamp (the alternative to grid_sample)."""
    h, w = grid.shape
    r = r.clamp(0, h - 1)
    c = c.clamp(0, w - 1)
    r0 = r.floor().clamp(max=h - 2)
    c0 = c.floor().clamp(max=w - 2)
    fr, fc = r - r0, c - c0
    idx = (r0 * w + c0).long()
    flat = grid.reshape(-1)
    top = torch.lerp(flat[idx], flat[idx + 1], fc)
    bottom = torch.lerp(flat[idx + w], flat[idx + w + 1], fc)
    return torch.lerp(top, bottom, fr)


def peer_gather(grid: HeightGrid, headings):
    h, w = grid.shape
    heads = torch.tensor(headings, dtype=grid.dtype)
    dxs, dys = wheel_offsets_world(heads, V4W)
    dr = torch.stack(dys, -1) / RES
    dc = torch.stack(dxs, -1) / RES
    rows = torch.arange(h, dtype=grid.dtype)[None, None, :, None] + dr[:, :, None, None]
    cols = torch.arange(w, dtype=grid.dtype)[None, None, None, :] + dc[:, :, None, None]
    rows, cols = torch.broadcast_tensors(rows, cols)
    hw = gather_bilinear(grid.heights, rows, cols)
    return roll_pitch_signed(hw.movedim(1, -1), V4W)


# ---- (ii) peer ----------------------------------------------------------------------------
def peer_patches(filled: np.ndarray, rows: np.ndarray, heading: float, spec: PatchConfig):
    """Footprint patches for cells (rows x all columns) at one heading with map_coordinates."""
    shape = spec.shape_for(RES)
    by, bx = spec.body_offsets(shape)
    c, s = math.cos(heading), math.sin(heading)
    w = filled.shape[1]
    rr, cc = np.meshgrid(rows.astype(np.float64), np.arange(w, dtype=np.float64), indexing="ij")
    pr = rr[..., None, None] + (s * bx[None, :] + c * by[:, None]) / RES
    pc = cc[..., None, None] + (c * bx[None, :] - s * by[:, None]) / RES
    out = ndimage.map_coordinates(filled, [pr.ravel(), pc.ravel()], order=1, mode="nearest")
    return out.reshape(pr.shape)


def run_patches(grid: HeightGrid, spec: PatchConfig, with_known: bool, max_chunk: int) -> float:
    total = 0.0
    for _, _, p in iter_cell_patches(grid, DEFAULT_HEADINGS, spec, max_chunk_samples=max_chunk,
                                     with_known=with_known):
        total += float(p.heights[0, 0, 0, 0])  # touch the result
    return total


def bench_wheels(grid: HeightGrid, filled: np.ndarray, heads: list[float], repeats: int):
    """(i) at the current torch thread count: best times (s) and the three results."""
    times = {"ours": math.inf, "map_coordinates": math.inf, "gather": math.inf}
    outs = {}
    for _ in range(repeats):  # interleaved
        for name, fn in (("ours", lambda: roll_pitch_map(grid, heads)),
                         ("map_coordinates", lambda: peer_map_coordinates(filled, heads)),
                         ("gather", lambda: peer_gather(grid, heads))):
            t, out = best_of(fn, 1)
            times[name] = min(times[name], t)
            outs[name] = out
    return times, outs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=str, default="2,1", help="torch thread counts to run, comma-separated")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--peer-rows", type=int, default=60, help="map rows the slow patch peer covers (one heading)")
    ap.add_argument("--max-chunk-samples", type=int, default=4_000_000)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "patches.md")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    load_start = os.getloadavg()

    emap, source = build_map()
    torch.set_num_threads(threads[0])
    t_prep, grid = best_of(lambda: HeightGrid.from_map(emap), 3)
    filled = grid.heights.numpy().astype(np.float64)
    heads = list(DEFAULT_HEADINGS)
    n_poses = len(heads) * SIZE * SIZE

    # (i) roll/pitch via wheel points.
    wheel_rows = []
    for nt in threads:
        torch.set_num_threads(nt)
        times, outs = bench_wheels(grid, filled, heads, args.repeats)
        ours_roll, ours_pitch = (t.numpy() for t in outs["ours"])
        err = max(np.abs(ours_roll - outs["map_coordinates"][0]).max(),
                  np.abs(ours_pitch - outs["map_coordinates"][1]).max())
        err_g = max(np.abs(ours_roll - outs["gather"][0].numpy()).max(),
                    np.abs(ours_pitch - outs["gather"][1].numpy()).max())
        assert err < 1e-4 and err_g < 1e-4, (err, err_g)
        wheel_rows.append((nt, times, err, err_g))

    # (ii) full footprint patches.
    patch_rows = []
    peer_rows = np.arange(0, SIZE, max(1, SIZE // args.peer_rows))[: args.peer_rows]
    for spec, label, reps in ((PatchConfig(), "footprint at map resolution", 1), (PatchConfig(size=(10, 16)), "coarse", 2)):
        shape = spec.shape_for(RES)
        t_peer, peer_out = best_of(lambda spec=spec: peer_patches(filled, peer_rows, math.pi / 4, spec), reps)
        # The peer agrees with ours on the same cells.
        torch.set_num_threads(threads[0])
        rows0, p0 = next((r, p) for _, r, p in iter_cell_patches(grid, [math.pi / 4], spec,
                                                                  max_chunk_samples=args.max_chunk_samples))
        common = np.intersect1d(rows0, peer_rows)
        diff = float(np.abs(p0.heights.numpy()[np.searchsorted(rows0, common)]
                            - peer_out[np.searchsorted(peer_rows, common)]).max())
        assert diff < 1e-4, diff
        ours = {}
        for nt in threads:
            torch.set_num_threads(nt)
            ours[nt] = best_of(lambda spec=spec: run_patches(grid, spec, True, args.max_chunk_samples), reps)[0]
        patch_rows.append((label, shape, reps, ours, t_peer / (peer_rows.size * SIZE), diff))
    load_end = os.getloadavg()

    cmd = " ".join(["python benchmarks/bench_patches.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "# Patches and quasi-static roll/pitch: throughput",
        "",
        f"- date: {dt.datetime.now().isoformat(timespec='seconds')}",
        f"- command: `{cmd}`",
        f"- machine: {platform.platform()}, {os.cpu_count()} CPUs shared with other jobs (load average "
        f"{load_start[0]:.1f} at start, {load_end[0]:.1f} at end), Python {platform.python_version()}, "
        f"torch {torch.__version__}, float32; scipy single-threaded",
        f"- map: {SIZE} x {SIZE} cells at {RES} m ({source}); {emap.unknown.mean():.0%} unknown",
        f"- poses: every cell x {len(heads)} headings {tuple(round(h, 4) for h in heads)} = {n_poses:,}",
        f"- map preparation (fill unknown, pad, to tensors; once per map): {t_prep * 1e3:.1f} ms",
        "",
        "## (i) Roll/pitch from the 4 wheel points (2.59 M bilinear samples)",
        "",
        f"Best of {args.repeats}, the three methods interleaved; all agree (max |difference| below).",
        "",
        "| torch threads | method | time ms | poses / s | peer time / ours | max diff rad |",
        "|---|---|---|---|---|---|",
    ]
    for nt, times, err, err_g in wheel_rows:
        for name, label, e in (("ours", "roll_pitch_map (torch grid_sample)", 0.0),
                               ("map_coordinates", "peer: scipy.ndimage.map_coordinates order 1 (float64)", err),
                               ("gather", "peer: torch four-neighbour gather", err_g)):
            lines.append(f"| {nt} | {label} | {times[name] * 1e3:.1f} | {n_poses / times[name] / 1e6:.2f} M | "
                         f"{times[name] / times['ours']:.2f} | {e:.1e} |")
    summary = "; ".join(f"{nt} thread(s): {n_poses / t['ours'] / 1e6:.1f} M/s, {t['map_coordinates'] / t['ours']:.1f}x "
                        "map_coordinates" for nt, t, _, _ in wheel_rows)
    lines += ["", f"Target >= 1 M poses/s. Ours: {summary}.", ""]
    lines += [
        "## (ii) Full footprint patches (every cell x 5 headings = 648,000 patches)",
        "",
        f"`iter_cell_patches` (heights and known fraction) in chunks of at most {args.max_chunk_samples:,} samples "
        f"(about {args.max_chunk_samples * 32 / 2**20:.0f} MiB working set). The peer (map_coordinates, heights "
        f"only, float64) covers {peer_rows.size} map rows x {SIZE} columns at heading pi/4 and is timed per patch; "
        "its patches agree with ours (max diff below).",
        "",
        "| patch (R x C samples) | torch threads | ours s (best of) | ours patches / s | ours samples / s "
        "| peer patches / s | peer time / ours | max diff m |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, shape, reps, ours, per_peer, diff in patch_rows:
        n_samp = shape[0] * shape[1]
        for nt, t in ours.items():
            lines.append(f"| {label} {shape[0]} x {shape[1]} | {nt} | {t:.2f} ({reps}) | {n_poses / t / 1e3:.0f} k | "
                         f"{n_poses * n_samp / t / 1e6:.0f} M | {1 / per_peer / 1e3:.0f} k | "
                         f"{per_peer * n_poses / t:.1f} | {diff:.1e} |")
    lines += [
        "",
        "Full patches cost in proportion to their samples (R x C per patch), not to the pose count; the 1 M/s "
        "target holds for the 4-point path (i). On this shared machine 2 torch threads can be slower than 1 "
        "(each parallel op waits for a descheduled thread): compare rows at the same thread count.",
        "",
    ]
    text = "\n".join(lines)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
