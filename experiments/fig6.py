"""The paper's Fig. 6 on the stand-in hand: `jaxgrasp fig6` with its defaults.

    python experiments/fig6.py [--p-max 0,1,2,3] [--cm-max 20] [--cm-points 201]

Writes experiments/results/fig6.csv, fig6.json and fig6.png and prints the
paper's claims beside ours (jaxgrasp/fig6.py explains the method).
"""

import sys
from pathlib import Path

from jaxgrasp.cli import main

if __name__ == "__main__":
    out = str(Path(__file__).resolve().parent / "results")
    sys.exit(main(["fig6", "--out", out, *sys.argv[1:]]))
