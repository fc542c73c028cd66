"""Posture search over the friction-infeasible and over-limit candidates of 2048
sampled grasps: `jaxgrasp search --config configs/search.toml`.

    python experiments/search.py [--n 2048] [--steps 200] [--restart]

Writes experiments/results/search/search_summary.json (fraction rescued, median
steps, seconds), search.png (rho* against step for a sample) and config.toml;
search.jsonl (every candidate's record) is not committed.
"""

import sys
from pathlib import Path

from jaxgrasp.cli import main

if __name__ == "__main__":
    root = Path(__file__).resolve().parent.parent
    sys.exit(main(["search", "--config", str(root / "configs" / "search.toml"),
                   "--out", str(root / "experiments" / "results" / "search"), *sys.argv[1:]]))
