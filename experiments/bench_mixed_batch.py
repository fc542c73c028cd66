"""A mixed batch of grasp cases, cold and warm, beside a plain numpy + scipy loop.

    python experiments/bench_mixed_batch.py [--count 200] [--seed 1]
        [--solvers highs ipm pdhg auto] [--skip-demo] [--tag ""]

What a user meets who solves a file of many kinds of grasps
(`experiments/mixed_cases.py`: FPC and soft finger, 3-5 contacts, 4/6/8
facets, both formulations, both n_mu options, 1-9 REWS vertices or a load
with a CM box, 6-20 joints), each run a new process:

- plain loops: `experiments/numpy_reference.py` over the file (numpy builds
  each LP (29) / (6) uncollapsed, scipy's HiGHS solves it), with the soft
  finger's |phi| by sign enumeration (`--signs`: the same LPs as jaxgrasp's
  builder, uncollapsed; the time to beat, CPU/plain) and by auxiliary
  variables (fewer rows); the first is the independent reference;
- per solver: `jaxgrasp solve FILE --json --solver S`, cold (an empty
  program cache, JAXGRASP_CACHE pointing to a new folder) and warm (the
  cache that the cold run filled); statuses against the reference and
  max |rho - rho_ref| / max(1, |rho_ref|) where both have rho*;
- `make demo`'s two commands (`jaxgrasp table2`, `jaxgrasp fig6 --config
  configs/fig6.toml --restart`, into a temporary folder), cold and warm.

Wall and CPU seconds (user + system of the child process, `os.wait4`), and
the programs the cold run stored (exported traced programs and compiled
executables). Then, in this process once warm, the single-LP HiGHS path:
per Table II case (`configs/cases/table2_all.jsonl`), the median seconds of
`jaxgrasp.solve(problem)` and of its steps (`step_seconds`: building the LP,
HiGHS's solve, the readout) over --repeats calls. Writes experiments/results/bench_mixed_batch_<platform><tag>.json
and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import mixed_cases  # noqa: E402 (numpy only)


def run(command, env=None, stdout=None) -> dict:
    """Run a command in a new process: wall and CPU seconds, exit status."""
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        proc = subprocess.Popen(command, cwd=ROOT, env={**os.environ, **(env or {})},
                                stdout=stdout or subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = code = os.waitstatus_to_exitcode(status)
        err.seek(0)
        stderr = err.read().decode(errors="replace")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "exit": code, "stderr_tail": stderr[-400:] if code else ""}


def stored_programs(cache: pathlib.Path) -> dict:
    exported = list((cache / "exported").glob("*.bin"))
    compiled = list((cache / "xla").glob("*-cache"))
    return {"exported": len(exported), "compiled": len(compiled)}


def read_lines(path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def agreement(records, reference) -> dict:
    same = sum(r["status"] == ref["status"] for r, ref in zip(records, reference))
    diffs = [abs(r["rho"] - ref["rho"]) / max(1.0, abs(ref["rho"]))
             for r, ref in zip(records, reference)
             if r.get("rho") is not None and ref.get("rho") is not None]
    return {"records": len(records), "status_equal": same,
            "max_rho_diff": max(diffs) if diffs else None}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--solvers", nargs="+", default=["highs", "ipm", "pdhg", "auto"])
    parser.add_argument("--skip-demo", action="store_true")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--tag", default="")
    args = parser.parse_args()
    python = sys.executable
    rows = []
    with tempfile.TemporaryDirectory(prefix="jaxgrasp-bench-") as tmp:
        tmp = pathlib.Path(tmp)
        cases = tmp / "cases.jsonl"
        mixed_cases.write(cases, mixed_cases.mixed_cases(args.count, args.seed))
        with open(tmp / "reference.jsonl", "w") as out:
            plain = run([python, "experiments/numpy_reference.py", "--signs", str(cases)],
                        stdout=out)
        reference = read_lines(tmp / "reference.jsonl")
        rows.append({"run": "plain numpy + scipy loop (same LPs)", **plain,
                     "statuses": {s: sum(r["status"] == s for r in reference)
                                  for s in sorted({r["status"] for r in reference})}})
        with open(tmp / "reference_aux.jsonl", "w") as out:
            aux = run([python, "experiments/numpy_reference.py", str(cases)], stdout=out)
        rows.append({"run": "plain loop, |phi| by auxiliary variables", **aux,
                     **agreement(read_lines(tmp / "reference_aux.jsonl"), reference)})
        for solver in args.solvers:
            cache = tmp / f"cache-{solver}"
            for temperature in ("cold", "warm"):
                path = tmp / f"{solver}-{temperature}.jsonl"
                with open(path, "w") as out:
                    timing = run([python, "-m", "jaxgrasp", "solve", str(cases), "--json",
                                  "--solver", solver], env={"JAXGRASP_CACHE": str(cache)},
                                 stdout=out)
                row = {"run": f"jaxgrasp solve --solver {solver}, {temperature}", **timing,
                       **agreement(read_lines(path), reference)}
                if temperature == "cold":
                    row["stored"] = stored_programs(cache)
                rows.append(row)
        if not args.skip_demo:
            cache = tmp / "cache-demo"
            for temperature in ("cold", "warm"):
                env = {"JAXGRASP_CACHE": str(cache)}
                table2 = run([python, "-m", "jaxgrasp", "table2"], env=env)
                fig6 = run([python, "-m", "jaxgrasp", "fig6", "--config", "configs/fig6.toml",
                            "--restart", "--quiet", "--out", str(tmp / "fig6")], env=env)
                row = {"run": f"make demo (table2 + fig6), {temperature}",
                       "wall_s": table2["wall_s"] + fig6["wall_s"],
                       "cpu_s": table2["cpu_s"] + fig6["cpu_s"],
                       "exit": table2["exit"] or fig6["exit"],
                       "stderr_tail": table2["stderr_tail"] + fig6["stderr_tail"]}
                if temperature == "cold":
                    row["stored"] = stored_programs(cache)
                rows.append(row)
    base = rows[0]["cpu_s"]
    for row in rows:
        row["cpu_vs_plain"] = row["cpu_s"] / base
    single = single_lp_steps(args.repeats)
    import jax

    path = ROOT / "experiments" / "results" / f"bench_mixed_batch_{jax.default_backend()}{args.tag}.json"
    path.write_text(json.dumps({
        "command": " ".join(["python", "experiments/bench_mixed_batch.py"] + sys.argv[1:]),
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(), "python": platform.python_version()},
        "date": time.strftime("%Y-%m-%d"), "cases": args.count, "seed": args.seed,
        "rows": rows, "single_lp": single}, indent=1))
    print(f"{'run':46s} {'wall s':>8s} {'CPU s':>8s} {'CPU/plain':>9s} {'exit':>4s} "
          f"{'status = ref':>12s} {'max drho':>9s} {'stored':>14s}")
    for row in rows:
        stored = row.get("stored")
        stored = f"{stored['exported']} + {stored['compiled']}" if stored else ""
        same = f"{row['status_equal']}/{row['records']}" if "records" in row else ""
        diff = f"{row['max_rho_diff']:.1e}" if row.get("max_rho_diff") is not None else ""
        print(f"{row['run']:46s} {row['wall_s']:8.1f} {row['cpu_s']:8.1f} "
              f"{row['cpu_vs_plain']:9.2f} {row['exit']:4d} {same:>12s} {diff:>9s} {stored:>14s}")
    print(f"\nsingle LP, HiGHS, warm (median of {args.repeats}) [ms]:")
    print(f"{'case':28s} {'solve()':>9s} {'build LP':>9s} {'HiGHS':>9s} {'readout':>9s}")
    for row in single:
        print(f"{row['case']:28s} {1e3 * row['solve_s']:9.3f} {1e3 * row['program_s']:9.3f} "
              f"{1e3 * row['highs_s']:9.3f} {1e3 * row['readout_s']:9.3f}")
    print(f"wrote {path.relative_to(ROOT)}")


def single_lp_steps(repeats: int) -> list[dict]:
    """Median seconds of `solve` of one Table II case and of its steps, warm."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import jaxgrasp
    from jaxgrasp.io.case import decode, parse_case

    jaxgrasp.enable_cache()
    out = []
    for line in (ROOT / "configs" / "cases" / "table2_all.jsonl").read_text().splitlines():
        case = decode(line)
        problem = parse_case(case)
        jaxgrasp.solve(problem)  # compile (or load)
        totals, steps = [], []
        for _ in range(repeats):
            seconds = {}
            start = time.perf_counter()
            jaxgrasp.solve(problem, step_seconds=seconds)
            totals.append(time.perf_counter() - start)
            steps.append(seconds)
        out.append({"case": case["name"], "solve_s": float(np.median(totals)),
                    **{f"{name}_s": float(np.median([s.get(step, 0.0) for s in steps]))
                       for name, step in (("program", "program"), ("highs", "solve"),
                                          ("readout", "readout"))}})
    return out


if __name__ == "__main__":
    main()
