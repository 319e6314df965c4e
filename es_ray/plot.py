"""`python -m es_ray.plot`: the command `es-ray plot` (es_ray.commands.plot), under its older name."""

import sys

from es_ray.commands.plot import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m es_ray.plot"))
