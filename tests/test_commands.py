"""The `es-ray` command and its subcommands, in both forms (`es-ray train`, `python -m es_ray.run`),
and the one line a missing extra gives."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

from es_ray.commands import SUBCOMMANDS
from es_ray.commands import main as es_ray_main
from tests.helpers import es_ray_script

ROOT = Path(__file__).resolve().parents[1]
# subcommand → its older `python -m` module, which stays a working command
OLDER_FORMS = {
    "train": "es_ray.run",
    "evaluate": "es_ray.evaluate",
    "tune": "es_ray.tune",
    "compare": "es_ray.compare",
    "plot": "es_ray.plot",
    "bench": "es_ray.bench",
}


def test_the_console_script_lists_every_subcommand():
    scripts = {e.name: e.value for e in importlib.metadata.entry_points(group="console_scripts")}
    assert scripts.get("es-ray") == "es_ray.commands:main"
    out = subprocess.run([*es_ray_script(), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    listed = re.findall(r"^  (\w+)  ", out.stdout, flags=re.M)
    assert listed == list(SUBCOMMANDS) == list(OLDER_FORMS)


@pytest.mark.unit
@pytest.mark.parametrize("name", list(OLDER_FORMS))
def test_each_subcommand_answers_help(name, capsys):
    with pytest.raises(SystemExit) as done:
        es_ray_main([name, "--help"])
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: es-ray {name} ")


@pytest.mark.parametrize("module", list(OLDER_FORMS.values()))
def test_each_older_form_answers_help(module):
    """`python -m es_ray.run --help` and the others, run as a user runs them (importing
    es_ray.evaluate in this process would shadow the API's function of that name)."""
    out = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert out.returncode == 0 and out.stdout.startswith(f"usage: python -m {module} "), out.stderr


@pytest.mark.unit
@pytest.mark.parametrize(("argv", "said"), [([], "no subcommand given"), (["frob"], "unknown subcommand 'frob'")])
def test_a_bad_subcommand_is_one_error_line(argv, said, capsys):
    assert es_ray_main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {said} (allowed: train, evaluate, tune,")


@pytest.mark.unit
def test_readme_commands_name_subcommands_that_exist():
    """Every `es-ray X` and `python -m es_ray.Y` in the README's code blocks is a command."""
    text = (ROOT / "README.md").read_text()
    blocks = "\n".join(re.findall(r"```bash\n(.*?)```", text, flags=re.S))
    used = re.findall(r"\bes-ray (\w+)", blocks)
    assert used, "the README shows no es-ray command"
    assert set(used) <= set(SUBCOMMANDS), set(used) - set(SUBCOMMANDS)
    for module in re.findall(r"python -m (es_ray[\w.]*)", blocks):
        assert module in OLDER_FORMS.values() or module.startswith("es_ray.bench"), module


# ------------------------------------------------------------------------------ a missing extra


def _without(monkeypatch, *modules: str) -> None:
    """This Python, as if `modules` were not installed (for es_ray.extras' look-up)."""
    from es_ray import extras

    real = extras._findable
    monkeypatch.setattr(extras, "_findable", lambda module: module not in modules and real(module))


@pytest.mark.unit
@pytest.mark.parametrize(
    ("sets", "module", "extra"),
    [
        (["env.id=ALE/Pong-v5"], "ale_py", "atari"),
        (["env.id=HalfCheetah-v5"], "mujoco", "mujoco"),
        (["llm.model=./no-model"], "transformers", "llm"),
        (["run.tensorboard=true"], "tensorboardX", "analysis"),
    ],
)
def test_a_config_that_needs_a_missing_extra_is_one_line_naming_it(sets, module, extra, monkeypatch, capsys, tmp_path):
    from es_ray.commands.train import main as train

    _without(monkeypatch, module)
    out = tmp_path / "run"
    assert train([*[f"--set={s}" for s in sets], "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("error: ") and f"needs the [{extra}] extra" in err and f"pip install 'es_ray[{extra}]'" in err
    assert not out.exists()  # refused before anything is written


@pytest.mark.unit
def test_analysis_commands_name_their_extra(monkeypatch, capsys, tmp_path):
    from es_ray.commands.plot import main as plot

    _without(monkeypatch, "matplotlib")
    assert plot([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: plot: ") and "[analysis] extra" in err and err.count("\n") == 1


@pytest.mark.unit
def test_without_tensorboardx_a_run_writes_its_metrics_only(monkeypatch, tmp_path):
    from es_ray.runs import metrics
    from es_ray.runs.rundir import RunDir

    run = RunDir(tmp_path)
    real = metrics.importlib.util.find_spec
    monkeypatch.setattr(metrics.importlib.util, "find_spec", lambda m: None if m == "tensorboardX" else real(m))
    log = metrics.MetricsLog(run, tensorboard=None)
    assert log.scalars is None
    log.close()
    assert not (tmp_path / "tensorboard").exists()


@pytest.mark.unit
def test_a_feature_needs_only_its_own_modules_of_an_extra(monkeypatch):
    """TensorBoard scalars need tensorboardX alone (Ray's Tune installs it), not rliable."""
    from es_ray.config import load_config

    _without(monkeypatch, "rliable", "matplotlib")
    assert load_config(None, ["run.tensorboard=true"]).run.tensorboard is True
