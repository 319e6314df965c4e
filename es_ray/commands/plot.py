"""`python -m es_ray.plot`: figures as PNG.

    python -m es_ray.plot RUN_DIR... [--out FILE.png] [--smooth N]
    python -m es_ray.plot --algorithm NAME FILE... --algorithm NAME FILE... --random FILE... [--out FILE.png]

The first draws training curves like the paper's Fig. 4: evaluation return and train mean
against training frames and against wall-clock time, one line per run, read from each run's
metrics.jsonl. The second draws rliable's interval estimates (median, IQM, mean, optimality gap
of human-normalised scores, 95 % stratified-bootstrap CIs), the figure of `es_ray.compare
--algorithm` (see es_ray.analysis.aggregate).
"""

from __future__ import annotations

import sys
from pathlib import Path

from es_ray.analysis import aggregate
from es_ray.analysis.curves import plot
from es_ray.cli import ArgParser, fail
from es_ray.config import ConfigError
from es_ray.extras import require


def main(argv=None, prog: str = "es-ray plot") -> int:
    p = ArgParser(
        prog=prog,
        description="Plot training curves of runs, or interval estimates of algorithms over runs and games.",
    )
    p.add_argument("runs", nargs="*", help="run directories")
    p.add_argument("--out", help="PNG file (default: <first run>/curves.png; with --algorithm, intervals.png)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window in generations")
    aggregate.add_arguments(p)
    args = p.parse_args(argv)
    try:
        needs = ("matplotlib", "rliable") if args.algorithm else ("matplotlib",)
        require("analysis", "plot", f"drawing figures ({', '.join(needs)})", needs)
        if args.algorithm:
            if args.runs:
                raise ConfigError("runs", "given together with --algorithm", "either RUN_DIR... or --algorithm ...")
            out = aggregate.plot_intervals(
                aggregate.suite_from_args(args), Path(args.out or "intervals.png"), args.reps, args.seed
            )
            print(f"wrote {out}")
            return 0
        if not args.runs:
            raise ConfigError("runs", "none given", "one or more run directories, or --algorithm NAME FILE...")
        from es_ray.runs.storage import local_copy

        runs = [local_copy(r, str(r)) for r in args.runs]  # a URI's run: pulled into its local copy
        for r in runs:
            if not (r / "metrics.jsonl").is_file():
                raise ConfigError(str(r), "has no metrics.jsonl", "a run directory of es_ray.run")
        out = plot(runs, Path(args.out) if args.out else runs[0] / "curves.png", args.smooth)
    except ConfigError as exc:
        return fail(exc)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
