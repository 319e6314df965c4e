"""The `es-ray` command: one subcommand a module, each also a `python -m` form.

    es-ray train     [--config FILE] [--set KEY=VALUE]... [--out DIR]   (python -m es_ray.run)
    es-ray evaluate  RUN_DIR_OR_CHECKPOINT [--episodes 30]              (python -m es_ray.evaluate)
    es-ray tune      --config FILE --grid KEY=V1,V2 ...                 (python -m es_ray.tune)
    es-ray compare   A.json B.json ...                                  (python -m es_ray.compare)
    es-ray plot      RUN_DIR ...                                        (python -m es_ray.plot)
    es-ray bench     [--quick] [--parts LETTERS]                        (python -m es_ray.bench)

A subcommand's module is imported only when it runs, so that `es-ray train` does not import
the analysis libraries nor `es-ray compare` Ray's Tune.
"""

from __future__ import annotations

import importlib
import sys

# subcommand → (module, what it does): the order `es-ray --help` lists them in
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("es_ray.commands.train", "train a policy with ES on Ray (a new run, --resume or --fork)"),
    "evaluate": ("es_ray.commands.evaluate", "the paper's evaluation protocol for a trained θ"),
    "tune": ("es_ray.commands.tune", "a Ray Tune sweep (grid, ASHA or PBT) whose trials are ES runs"),
    "compare": ("es_ray.commands.compare", "evaluations side by side (Mann-Whitney U), or algorithms (rliable)"),
    "plot": ("es_ray.commands.plot", "training curves of runs, or interval estimates of algorithms"),
    "bench": ("es_ray.commands.bench", "benchmark es_ray on this machine"),
}


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = ["usage: es-ray SUBCOMMAND [ARGS]...  (es-ray SUBCOMMAND --help for its arguments)", "", "subcommands:"]
    lines += [f"  {name:<{width}}  {doc}" for name, (_, doc) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if args and args[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = (args[0], args[1:]) if args else ("", [])
    if name not in SUBCOMMANDS:
        given = f"unknown subcommand {name!r}" if name else "no subcommand given"
        print(f"error: {given} (allowed: {', '.join(SUBCOMMANDS)}; see es-ray --help)", file=sys.stderr)
        return 2
    try:  # a Ctrl-C while the libraries load: one line, as later in the command
        module = importlib.import_module(SUBCOMMANDS[name][0])
    except KeyboardInterrupt:
        print(f"interrupted (SIGINT) before es-ray {name} started", file=sys.stderr)
        return 130
    return module.main(rest, prog=f"es-ray {name}")
