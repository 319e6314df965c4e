"""`python -m es_ray.run`: the command `es-ray train` (es_ray.commands.train), under its older name."""

import sys

from es_ray.commands.train import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m es_ray.run"))
