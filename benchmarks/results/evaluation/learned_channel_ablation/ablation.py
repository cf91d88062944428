"""The learned-channel ablation's pairs (session 21, course seed 9), from the run's results.csv,
with the same rows as the clean runs' pooled table (``../clean_pooled/pooled.py``):

    python benchmarks/results/evaluation/learned_channel_ablation/ablation.py \
        benchmarks/results/evaluation/learned_channel_ablation/results.csv
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "clean_pooled"))
import pooled  # noqa: E402

PAIRS = (("tnt_mppi", "tnt_rp_mppi"), ("tnt_rp_mppi", "qs_mppi"), ("tnt_mppi", "qs_mppi"))


def main(argv: list[str]) -> int:
    episodes = pooled.episodes_of(argv[0])
    print("| pair | courses | episode pairs | A - B [pts] | 95 % interval (courses) | courses A / B better (Wilcoxon p) "
          "| only A / only B | McNemar p | time A / B | |roll| A / B [deg] | |pitch| A / B [deg] |")
    print("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for a, b in PAIRS:
        print(pooled.row(episodes, a, b, "all"))
        for g in ("easy", "medium", "hard", "scans"):
            print(pooled.row([e for e in episodes if pooled.group(e) == g], a, b, g))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
