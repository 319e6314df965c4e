"""`python -m es_ray.compare`: the command `es-ray compare` (es_ray.commands.compare), under its older name."""

import sys

from es_ray.commands.compare import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m es_ray.compare"))
