"""Process-wide runtime settings for the command line, scripts and tests.

Torch's intra-op thread pool spins while it waits; on a small machine shared with other
processes (MuJoCo workers, a second planner, CI), two spinning threads measured 50-70x
slower than one on the MPPI-sized lookups here (3,200 bicubic points: 157 ms vs 2.3 ms
with the machine loaded). One thread is the robust default; set ``TNT_DRAKE_TORCH_THREADS``
to use more on an idle machine. Library code never calls this on import: embedding
applications keep their own settings.
"""

from __future__ import annotations

import os


def configure_threads(default: int = 1) -> int:
    """Set torch's intra-op threads from ``$TNT_DRAKE_TORCH_THREADS`` (default ``default``)."""
    import torch

    try:
        n = int(os.environ.get("TNT_DRAKE_TORCH_THREADS", default))
    except ValueError:
        n = default
    n = max(1, n)
    torch.set_num_threads(n)
    return n
