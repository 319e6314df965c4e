"""`python -m es_ray.commands`: the `es-ray` command, where its script is not on PATH."""

import sys

from es_ray.commands import main

sys.exit(main())
