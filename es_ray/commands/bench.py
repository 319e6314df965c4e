"""`es-ray bench`: the benchmark of es_ray on this machine (es_ray.bench, also `python -m es_ray.bench`)."""

import sys


def main(argv=None, prog: str = "es-ray bench") -> int:
    from es_ray.bench.__main__ import main as bench  # the bench imports what it times: only when asked

    return bench(argv, prog)


if __name__ == "__main__":
    sys.exit(main())
