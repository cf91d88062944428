"""Choose the ``tnt`` costmap's planning weights in closed loop, on validation courses.

    python scripts/select_tnt_weights.py --fitted traversability/fitted.toml \
        --alphas 0,0.25,0.5,0.75,1 --courses 45 --seeds 2 --course-seed 1 --workers 2 \
        --out runs/evalsel --write traversability/default.toml

Why: ``scripts/fit_channel_weights.py`` fits the weights to *probe* failure (straight drives at
one speed); on its training terrains the learned channels out-rank the quasi-static roll and
pitch, so the fit gives roll and pitch weight 0. A planner also turns, slows and crosses side
slopes, and in closed loop that map rolled over more than the quasi-static map it is built
from (``benchmarks/results/evaluation/full_15_part1``). So the planning weights are one more
model-selection step:

    w(alpha) = (1 - alpha) * w_fitted + alpha * w_roll_pitch,   w_roll_pitch = roll 0.5, pitch 0.5

(both normalised to sum 1), one candidate per ``--alphas`` value, each driven by the
``--base`` preset (``tnt_mppi``: the analytic 6-DoF model, the cheapest TNT planner) on
**validation** courses: ``--course-seed 1`` by default, a course set disjoint from the report's
seed-0 courses and, like every evaluation course, from the training terrains
(:mod:`tnt_drake.eval.courses`). The ``--reference`` preset (``qs_mppi``) runs beside them for
context only; it takes no part in the choice.

Choice: the most successes; ties go to fewer rollovers + stuck, then to the smaller alpha
(closer to the fitted map). ``--write`` writes the chosen weights with a header that records
both stages. Results: ``OUT/selection.md`` and ``OUT/selection.json``. The episodes are resumable (``tnt-drake evaluate``'s folder); candidate presets are found by
name through ``$TNT_DRAKE_PLANNERS_PATH`` (``OUT/candidates``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shlex
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from tnt_drake.api.presets import PRESETS_PATH_ENV, load_preset
from tnt_drake.cli.main import main as cli_main
from tnt_drake.eval.closed_loop import load_episodes
from tnt_drake.eval.courses import SPENT_COURSE_SEEDS, VALIDATION_COURSE_SEEDS
from tnt_drake.models.tnt.labels import CHANNELS
from tnt_drake.traversability.tnt import ChannelWeights, blend_with_roll_pitch, load_weights


def blend(fitted: ChannelWeights, alpha: float) -> np.ndarray:
    return np.asarray(blend_with_roll_pitch(fitted, alpha).values)


def weights_toml(values: np.ndarray, description: str, header: list[str]) -> str:
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [f"description = {json.dumps(description)}", "", "[weights]"]
    lines += [f"{c} = {v:.4f}" for c, v in zip(CHANNELS, values, strict=True) if v > 0]
    return "\n".join(lines) + "\n"


def candidate_name(alpha: float) -> str:
    return f"val_tnt_a{int(round(alpha * 100)):03d}"


def write_candidates(folder: Path, base: str, fitted: ChannelWeights, alphas: list[float]) -> list[str]:
    """One weights file and one preset (``base`` with ``tnt_weights``) per alpha, in ``folder``."""
    (folder / "weights").mkdir(parents=True, exist_ok=True)
    base_text = Path(load_preset(base).source).read_text(encoding="utf-8")
    if 'costmap = "tnt"' not in base_text or "tnt_weights" in base_text:
        raise SystemExit(f"--base {base}: needs a preset with costmap = \"tnt\" and no tnt_weights of its own")
    names = []
    for alpha in alphas:
        name = candidate_name(alpha)
        (folder / "weights" / f"{name}.toml").write_text(weights_toml(
            blend(fitted, alpha), f"selection candidate: (1 - {alpha:g}) x fitted + {alpha:g} x roll/pitch", []))
        text = base_text.replace(f'name = "{base}"', f'name = "{name}"', 1).replace(
            'costmap = "tnt"', f'costmap = "tnt"\ntnt_weights = "weights/{name}.toml"', 1)
        (folder / f"{name}.toml").write_text(text, encoding="utf-8")
        names.append(name)
    return names


def summarise(episodes: list[dict], planners: list[str]) -> dict[str, dict]:
    out = {}
    for name in planners:
        eps = [e for e in episodes if e["planner"] == name and e.get("valid", True)]
        outcomes = Counter(e["outcome"] for e in eps)
        n = len(eps)
        ok = outcomes.get("goal_reached", 0)
        times = [e["time_s"] for e in eps if e["outcome"] == "goal_reached"]
        out[name] = {"episodes": n, "success": ok, "success_rate": ok / n if n else float("nan"),
                     "rollover": outcomes.get("rollover", 0), "stuck": outcomes.get("stuck", 0),
                     "outcomes": dict(outcomes), "mean_success_time_s": float(np.mean(times)) if times else None}
    return out


def choose(summary: dict[str, dict], alphas: list[float]) -> float:
    """Most successes; ties go to fewer rollovers + stuck, then to the smaller alpha."""
    def key(a: float) -> tuple[int, int, float]:
        s = summary[candidate_name(a)]
        return (-s["success"], s["rollover"] + s["stuck"], a)
    return min(alphas, key=key)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fitted", default="fitted", help="the probe-fitted weights (scenario name or .toml)")
    ap.add_argument("--alphas", default="0,0.25,0.5,0.75,1", help="blend factors toward roll/pitch")
    ap.add_argument("--base", default="tnt_mppi", help="the TNT preset that drives every candidate")
    ap.add_argument("--reference", default="qs_mppi", help="a preset run beside them for context ('' for none)")
    ap.add_argument("--courses", type=int, default=45)
    ap.add_argument("--difficulties", default="0.25,0.35,0.45")
    ap.add_argument("--course-seed", type=int, default=1, help="validation courses (the report uses seed 0)")
    ap.add_argument("--seeds", type=int, default=2, help="repeats per course")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--write", type=Path, default=None, help="write the chosen weights here")
    args = ap.parse_args(argv)
    if args.course_seed in SPENT_COURSE_SEEDS:
        raise SystemExit(f"--course-seed {args.course_seed} is a report course set ({SPENT_COURSE_SEEDS[args.course_seed]}): "
                         f"select on a validation seed ({', '.join(map(str, sorted(VALIDATION_COURSE_SEEDS)))})")
    alphas = [float(a) for a in args.alphas.split(",") if a.strip()]
    if not alphas or any(not 0.0 <= a <= 1.0 for a in alphas):
        raise SystemExit(f"--alphas must be values in [0, 1], got {args.alphas!r}")
    fitted = load_weights(args.fitted)

    folder = args.out / "candidates"
    names = write_candidates(folder, args.base, fitted, alphas)
    os.environ[PRESETS_PATH_ENV] = os.pathsep.join([str(folder.resolve()), os.environ.get(PRESETS_PATH_ENV, "")])
    planners = names + ([args.reference] if args.reference else [])
    cmd = ["evaluate", "--planners", ",".join(planners), "--courses", str(args.courses), "--difficulties",
           args.difficulties, "--no-shipped", "--course-seed", str(args.course_seed), "--seeds", str(args.seeds),
           "--wall-budget-factor", "5", "--workers", str(args.workers), "--no-plots", "--out", str(args.out)]
    sys.stderr.write("select: tnt-drake " + shlex.join(cmd) + "\n")
    code = cli_main(cmd)
    if code != 0:
        return code

    summary = summarise(load_episodes(args.out), planners)
    alpha = choose(summary, alphas)
    chosen = blend(fitted, alpha)
    rows = ["| candidate | alpha | episodes | success | rollover | stuck | mean time of successes (s) |",
            "|---|--:|--:|--:|--:|--:|--:|"]
    for name in planners:
        s = summary[name]
        a = next((f"{x:g}" for x in alphas if candidate_name(x) == name), "reference")
        t = f"{s['mean_success_time_s']:.1f}" if s["mean_success_time_s"] is not None else "-"
        mark = " **(chosen)**" if name == candidate_name(alpha) else ""
        rows.append(f"| `{name}`{mark} | {a} | {s['episodes']} | {s['success_rate']:.1%} | {s['rollover']} | "
                    f"{s['stuck']} | {t} |")
    command = "python scripts/select_tnt_weights.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    text = "\n".join([
        "# TNT planning weights, chosen in closed loop on validation courses", "",
        f"Command: `{command}`", "",
        f"Fitted weights: `{args.fitted}` ({fitted.description}). Candidates: (1 - alpha) x fitted + alpha x "
        f"(roll 0.5, pitch 0.5), driven by `{args.base}` on {args.courses} generated courses of course seed "
        f"{args.course_seed} (difficulties {args.difficulties}) x {args.seeds} repeats."
        + (f" `{args.reference}` ran beside them for context only." if args.reference else ""), "",
        *rows, "",
        f"Chosen: alpha = {alpha:g} (most successes; ties: fewer rollovers + stuck, then the smaller alpha).", ""])
    (args.out / "selection.md").write_text(text, encoding="utf-8")
    (args.out / "selection.json").write_text(json.dumps(
        {"command": command, "alphas": alphas, "chosen_alpha": alpha, "summary": summary,
         "chosen_weights": dict(zip(CHANNELS, chosen.tolist(), strict=True))}, indent=2) + "\n")
    print(text)
    if args.write is not None:
        s = summary[candidate_name(alpha)]
        header = [
            "Channel weights of the `tnt` costmap used by the planners, CHOSEN IN CLOSED LOOP",
            "(scripts/select_tnt_weights.py): (1 - alpha) x the probe-fitted weights",
            f"(traversability/{Path(str(args.fitted)).stem}.toml, scripts/fit_channel_weights.py) + alpha x",
            f"(roll 0.5, pitch 0.5), alpha = {alpha:g} chosen from {args.alphas} by success of `{args.base}` on",
            f"{args.courses} validation courses (course seed {args.course_seed}) x {args.seeds} repeats:",
            f"{s['success']}/{s['episodes']} reached the goal. The report's courses (course seed 0) and",
            "the real scans were not used. Table: benchmarks/results/evaluation/tnt_weight_selection/.",
            f"Command: {command}",
            f"Date: {dt.date.today().isoformat()}", "",
        ]
        args.write.write_text(weights_toml(chosen, f"Planning weights: fitted + {alpha:g} x roll/pitch, chosen in "
                                           f"closed loop on validation courses", header), encoding="utf-8")
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
