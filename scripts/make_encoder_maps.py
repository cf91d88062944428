"""The generated maps the shipped v2 map encoder was trained on (``models/encoder.md``).

    python scripts/make_encoder_maps.py --out datasets/enc_v2
    tnt-drake label --data datasets/enc_v2
    tnt-drake train encoder --data datasets/enc_v2 --arch v2 ...   (the card has the exact command)

60 rock beds (difficulty 0.2-0.7, ten seeds each) and 18 outdoor maps (difficulty 0.4, 0.6,
0.8, six seeds each), seeds 1000 + i and 2000 + i; the by-name split of
``tnt_drake.data.dataset.split_terrains`` makes the train / val / test sets. Existing files
are kept (the command resumes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tnt_drake.terrain.generate import generate

ROCK_DIFFICULTIES = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
OUTDOOR_DIFFICULTIES = (0.4, 0.6, 0.8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("datasets/enc_v2"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    i = 0
    jobs = []
    for d in ROCK_DIFFICULTIES:
        for s in range(10):
            jobs.append(("rock_testbed", 1000 + i, d, args.out / f"rb_{d}_{s}.npz"))
            i += 1
    for d in OUTDOOR_DIFFICULTIES:
        for s in range(6):
            jobs.append(("outdoor", 2000 + i, d, args.out / f"od_{d}_{s}.npz"))
            i += 1
    for kind, seed, difficulty, path in jobs:
        if not path.exists():
            generate(kind, seed, difficulty).save(path)
    print(f"{len(jobs)} maps in {args.out}")


if __name__ == "__main__":
    main()
