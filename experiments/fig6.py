"""The paper's Fig. 6 on the stand-in hand: `jaxgrasp fig6 --config configs/fig6.toml`.

    python experiments/fig6.py [--p-max 0,1,2,3] [--cm-max 20] [--cm-points 201] [--restart]

Writes experiments/results/fig6/fig6.csv, fig6.json, fig6.png and config.toml
and prints the paper's claims beside ours (jaxgrasp/paper/fig6.py explains the
method). Options given here override the config file; a rerun resumes.
"""

import sys
from pathlib import Path

from jaxgrasp.cli import main

if __name__ == "__main__":
    root = Path(__file__).resolve().parent.parent
    sys.exit(main(["fig6", "--config", str(root / "configs" / "fig6.toml"),
                   "--out", str(root / "experiments" / "results" / "fig6"), *sys.argv[1:]]))
