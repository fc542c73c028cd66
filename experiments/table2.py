"""Reproduce the paper's Table II; writes experiments/results/table2.json.

    python experiments/table2.py [--write-cases]

--write-cases also writes the four Table II grasps as JSON grasp cases under
configs/cases/ (and all four as one .jsonl), the files `jaxgrasp solve` reads.
"""

import argparse
import json
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

from jaxgrasp.paper import table2  # noqa: E402
from jaxgrasp.io.case import problem_to_case  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write-cases", action="store_true")
    args = parser.parse_args()
    result = table2.reproduce()
    out = ROOT / "experiments" / "results" / "table2.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(table2.format_table(result))
    print(f"\nwrote {out.relative_to(ROOT)}")
    if args.write_cases:
        lines = []
        for model, formulation in table2.COLUMNS:
            name = f"table2_{model}_{formulation}"
            case = problem_to_case(table2.table2_problem(model, formulation), name=name)
            path = ROOT / "configs" / "cases" / f"{name}.json"
            path.write_text(json.dumps(case, indent=1))
            lines.append(json.dumps(case))
            print(f"wrote {path.relative_to(ROOT)}")
        (ROOT / "configs" / "cases" / "table2_all.jsonl").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
