"""`python -m es_ray.run`: the command `es-ray train` (es_ray.commands.train), under its older name."""

import sys


def __getattr__(name: str):
    if name == "main":  # es_ray.run.main, as before: imported when asked for
        from es_ray.commands.train import main

        return main
    raise AttributeError(name)


if __name__ == "__main__":
    try:  # a Ctrl-C while the libraries load: one line, as later in the run
        from es_ray.commands.train import main
    except KeyboardInterrupt:
        print("interrupted (SIGINT) before the run started: nothing to resume", file=sys.stderr)
        sys.exit(130)
    sys.exit(main(prog="python -m es_ray.run"))
