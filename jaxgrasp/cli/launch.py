"""`jaxgrasp launch`: one process of a sweep spread over several processes or hosts.

  jaxgrasp launch --coordinator HOST:PORT --num-processes N --process-id P [--timeout S] \\
      SWEEP [OPTIONS ...]
  srun -N 4 --ntasks-per-node 1 jaxgrasp launch SWEEP [OPTIONS ...]     # ids from SLURM

SWEEP is fig6, candidates, rank, score or search with its usual options and a
--out folder that every process sees. The command line is checked first (a bad
one exits 2 at once, before any waiting), then the processes meet and start
jax.distributed (runtime/distributed.py), then each runs its share of the
chunks; the process that finishes the last chunk writes the results. Exit
status 3: the launch could not start (a peer that did not come within
--timeout, a mismatch between the processes, the port in use).
"""

from __future__ import annotations

import argparse
import sys

SWEEPS = ("fig6", "candidates", "rank", "score", "search")
LAUNCH_FAILED = 3


def add_parser(sub) -> None:
    from jaxgrasp.runtime.distributed import DEFAULT_TIMEOUT, SLURM_PORT_BASE

    p = sub.add_parser(
        "launch", help="run a sweep as one of several processes (jax.distributed; hosts "
        "sharing the --out folder)", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="process 0's host and a free port (default: from SLURM)")
    p.add_argument("--num-processes", metavar="N", help="processes in the launch")
    p.add_argument("--process-id", metavar="P", help="this process, 0 to N-1")
    p.add_argument("--port", type=int, help="the coordinator's port under SLURM (default "
                   f"{SLURM_PORT_BASE} + SLURM_JOB_ID %% 10000)")
    p.add_argument("--bind", metavar="ADDRESS", help="the address process 0 listens on "
                   "(default: the coordinator host if it is a loopback address, else every "
                   "interface)")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT,
                   help=f"seconds a process waits for its peers (default {DEFAULT_TIMEOUT:g})")
    p.add_argument("sweep", nargs=argparse.REMAINDER, metavar="SWEEP ...",
                   help="the sweep command and its options: " + ", ".join(SWEEPS))
    p.set_defaults(func=cmd_launch)


def cmd_launch(args) -> int:
    from jaxgrasp.cli import main
    from jaxgrasp.runtime import distributed

    inner = args.sweep[1:] if args.sweep[:1] == ["--"] else list(args.sweep)
    if not inner or inner[0] not in SWEEPS:
        got = repr(inner[0]) if inner else "nothing"
        print(f"error: launch: expected a sweep command ({', '.join(SWEEPS)}) after the "
              f"launch options, got {got}", file=sys.stderr)
        return 2
    try:
        launch = distributed.resolve(args.coordinator, args.num_processes, args.process_id,
                                     port=args.port, bind=args.bind, timeout=args.timeout)
    except distributed.LaunchOptionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if "--restart" in inner and launch.num_processes > 1:  # (sweeps.py refuses it too)
        from jaxgrasp.cli.sweeps import RESTART_WITH_PEERS

        print(f"error: --restart: {RESTART_WITH_PEERS}", file=sys.stderr)
        return 2
    return main(inner, before_sweep=lambda sweep_args: _start(launch, sweep_args))


def _start(launch, args) -> int:
    """Before the sweep's chunks run (its options checked, its inputs loaded):
    meet the peers, start jax.distributed; an exit status, 0 to go on."""
    from jaxgrasp.io import config as config_lib
    from jaxgrasp.io.sweep import config_hash
    from jaxgrasp.runtime import distributed

    # Every option, display ones too: the processes must agree on the products.
    digest = config_hash(config_lib.resolved(args.parser, args, args.command))
    try:
        started = distributed.start(launch, digest)
    except distributed.LaunchError as e:
        print(f"error: {e}", file=sys.stderr)
        return LAUNCH_FAILED
    where = "" if launch.num_processes == 1 else f" (coordinator {launch.coordinator})"
    print(f"launch: {started.describe()}{where}", file=sys.stderr)
    return 0
