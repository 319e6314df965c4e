"""`python -m es_ray.tune`: the command `es-ray tune` (es_ray.commands.tune), under its older name."""

import sys

from es_ray.commands.tune import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m es_ray.tune"))
