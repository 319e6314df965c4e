"""`python -m es_ray.compare`: evaluations side by side.

    python -m es_ray.compare A.json B.json [...]
    python -m es_ray.compare --algorithm canonical C1.json C2.json ... --algorithm openai O1.json ... \
                             --random R_PONG.json R_QBERT.json ... [--human GAME=SCORE] [--reps 50000]

The first form is the paper's Table 1: mean ± std of every evaluation, the best mean in bold,
and for every evaluation after the first the two-sided Mann–Whitney U test against the first
(scipy.stats.mannwhitneyu); p < 0.05 is marked †. The second compares algorithms over several
runs and games as Agarwal et al. (2021) recommend (`es_ray.analysis.aggregate`, with rliable), and adds
the paper's row-wise per-game table.
"""

from __future__ import annotations

import sys

from es_ray.analysis import aggregate
from es_ray.analysis.evaluations import load_eval, table
from es_ray.cli import ArgParser, fail
from es_ray.config import ConfigError
from es_ray.extras import require


def main(argv=None, prog: str = "es-ray compare") -> int:
    p = ArgParser(
        prog=prog,
        description="Compare evaluations (paper Table 1 form), or "
        "algorithms over runs and games (IQM, probability of improvement).",
    )
    p.add_argument("files", nargs="*", help="evaluation JSON files from es_ray.evaluate")
    aggregate.add_arguments(p)
    args = p.parse_args(argv)
    try:
        if args.algorithm:
            require("analysis", "--algorithm", "comparing algorithms over runs and games (rliable)", ("rliable",))
            if args.files:
                raise ConfigError(
                    "files", "given together with --algorithm", "either FILE... or --algorithm NAME FILE..."
                )
            suite = aggregate.suite_from_args(args)
            print(aggregate.report(suite, args.reps, args.reps_improvement, args.seed))
            return 0
        if len(args.files) < 2:
            raise ConfigError("files", f"{len(args.files)} given", "two or more evaluation files")
        evals = [load_eval(f) for f in args.files]
    except ConfigError as exc:
        return fail(exc)
    print(table(evals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
