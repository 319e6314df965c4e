"""`python -m es_ray.evaluate`: the command `es-ray evaluate` (es_ray.commands.evaluate), under its older name.
Run it, do not import it: `es_ray.evaluate` is the Python API's function (es_ray.api.evaluate), which
importing this module would shadow."""

import sys

from es_ray.commands.evaluate import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m es_ray.evaluate"))
