"""The package's shape: layers without upward imports or cycles, every config key documented
where the reference is generated from, and the imports and example the README documents."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
from pathlib import Path

import grimp
import pytest
import yaml

from tests.helpers import es_ray_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.unit
def test_layers_contract_is_kept(monkeypatch):
    from importlinter.cli import lint_imports

    monkeypatch.chdir(ROOT)  # pyproject.toml's [tool.importlinter]
    assert lint_imports(no_cache=True, no_logo=True) == 0


def _cycle(graph) -> list[str] | None:
    """One import cycle among es_ray's modules (late imports included), or None."""
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(module, path):
        state[module] = 1
        for imported in sorted(graph.find_modules_directly_imported_by(module)):
            if state.get(imported) == 1:
                return path[path.index(imported) :] + [imported]
            if imported not in state and (found := visit(imported, path + [imported])):
                return found
        state[module] = 2
        return None

    for module in sorted(graph.modules):
        if module not in state and (found := visit(module, [module])):
            return found
    return None


@pytest.mark.unit
def test_no_import_cycles():
    graph = grimp.build_graph("es_ray")
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


@pytest.mark.unit
def test_cycle_finder_finds_a_cycle():
    graph = grimp.ImportGraph()
    for a, b in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        graph.add_import(importer=a, imported=b)
    assert _cycle(graph) == ["p.a", "p.b", "p.c", "p.a"]


@pytest.mark.unit
def test_every_config_key_and_strategy_parameter_is_documented():
    from es_ray.config import describe, describe_strategy
    from es_ray.registry import STRATEGIES

    rows = describe() + [r for name in STRATEGIES.names() for r in describe_strategy(name)]
    undocumented = [r.key for r in rows if not r.doc.strip()]
    assert not undocumented, f"keys without a doc line: {undocumented}"
    assert len(rows) > 60


def _flat_keys(data: dict, prefix: str = "") -> set[str]:
    """`section.key` (`section.sub.key` in a section's section: tracking.mlflow.uri) for every
    key; a key whose value is a mapping (env.kwargs: {}) is a key, not a section."""
    keys: set[str] = set()
    for k, v in data.items():
        if isinstance(v, dict) and v:
            keys |= _flat_keys(v, f"{prefix}{k}.")
        else:
            keys.add(f"{prefix}{k}")
    return keys


@pytest.mark.unit
def test_default_yaml_lists_exactly_the_schema_keys():
    """configs/default.yaml promises every key with its default: it must not drift either."""
    from es_ray.config import describe, describe_strategy, load_config

    default = yaml.safe_load((ROOT / "configs/default.yaml").read_text())
    schema = {r.key for r in describe()} | {r.key for r in describe_strategy(default["optimizer"]["name"])}
    assert _flat_keys(default) == schema
    config = load_config(ROOT / "configs/default.yaml")
    for row in describe():
        value = config
        for part in row.key.split("."):  # tracking.mlflow.uri: a section's section
            value = getattr(value, part)
        assert yaml.safe_load(row.default) == value, row.key  # the file's values are the defaults


def _docs_hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs/hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_generated_config_reference_names_every_key():
    from es_ray.config import describe, describe_strategy
    from es_ray.registry import STRATEGIES

    hooks = _docs_hooks()
    page = hooks.on_page_markdown(f"# Config keys\n\n{hooks.MARKER}\n", None, None, None)
    assert hooks.MARKER not in page
    for row in describe() + [r for name in STRATEGIES.names() for r in describe_strategy(name)]:
        assert f"| `{row.key}` |" in page, row.key
    for name in STRATEGIES.names():
        assert f"### `{name}`" in page


@pytest.mark.unit
def test_documented_imports_keep_working():
    from es_ray.optimizers import SNES, CanonicalES, NoiseTable, OpenAIES, SepCMAES, make_table, noise  # noqa: F401

    assert NoiseTable is noise.NoiseTable and make_table is noise.make_table
    with pytest.raises(ModuleNotFoundError):  # the 0.2 alias, removed in 0.4 as it promised
        importlib.import_module("es_ray.noise")


@pytest.mark.unit
def test_readme_library_example_runs(capsys):
    """The README's Python example, as written, minimises the sphere."""
    exec(compile(_readme_block("import numpy as np\n"), "README.md", "exec"), {})
    printed = float(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed < 1e-3


def _readme_block(first_line: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    found = [b for b in blocks if b.startswith(first_line)]
    assert found, f"the README has no python example starting {first_line!r}"
    return found[0]


def test_readme_api_example_runs(ray_local, tmp_path, monkeypatch, capsys):
    """The README's Python API example, as written (in a scratch folder: its run directory
    goes to runs/), trains CartPole until its callback stops it, evaluates it and acts with it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    exec(compile(_readme_block("import es_ray\n"), "README.md", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    stop, path, eval_return, shape = lines[-2].split(" ", 3)
    assert stop == "callback" and float(eval_return) >= 200 and Path(path).parent.name == "runs"
    mean, action = lines[-1].split()
    assert float(mean) > 100 and action in ("0", "1")


@pytest.mark.slow
def test_readme_plugins_file_trains_through_the_commands_it_shows(ray_local, tmp_path):
    """`my_plugins.py` from the README, and the two commands below it, as written (with a
    smaller noise table and the commands' other keys unchanged): the first on a Ray of its own,
    the second on the test run's (--address, the file reaching its workers through
    --runtime-env, as on a cluster)."""
    import shlex
    import subprocess

    (tmp_path / "my_plugins.py").write_text(_readme_block("# my_plugins.py\n"))
    text = (ROOT / "README.md").read_text()
    commands = re.findall(
        r"^(es-ray train --set optimizer\.name=my_plugins.*?)(?<!\\)$",
        text.replace("\\\n    ", ""),
        flags=re.M,
    )
    assert len(commands) == 2, commands
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    (tmp_path / "runtime_env.yaml").write_text(f"env_vars: {{PYTHONPATH: {tmp_path}}}\n")
    joined = [
        "--address",
        ray_local.get_runtime_context().gcs_address,
        "--runtime-env",
        str(tmp_path / "runtime_env.yaml"),
    ]
    for k, command in enumerate(commands):
        args = shlex.split(command)[2:] + ["--set", "noise.size=1000000", "--set", "stop.generations=20"]
        args += ["--set", "workers.num=1", "--set", "eval.num_cpus=0", "--out", str(tmp_path / f"run{k}")]
        args += joined if k == 1 else []
        proc = subprocess.run(
            [*es_ray_script(), "train", *args],
            capture_output=True,
            text=True,
            env=env,
            cwd=tmp_path,
            timeout=300,
        )
        assert proc.returncode == 0 and "stopped: " in proc.stdout, proc.stderr[-3000:]


def _resolves(dotted: str) -> bool:
    """`es_ray.a.b.Name` is an attribute path from the package, importing a module only where
    no attribute has the name (so that `es_ray.evaluate`, the API's function, is not replaced by
    the module of its `python -m` command)."""
    parts = dotted.split(".")
    obj = importlib.import_module(parts[0])
    for n in range(1, len(parts)):
        if hasattr(obj, parts[n]):
            obj = getattr(obj, parts[n])
            continue
        try:
            obj = importlib.import_module(".".join(parts[: n + 1]))
        except ImportError:
            return False
    return True


@pytest.mark.unit
@pytest.mark.parametrize("doc_page", sorted((ROOT / "docs/pages").rglob("*.md")), ids=lambda p: p.stem)
def test_docs_pages_name_no_module_that_does_not_exist(doc_page):
    """A page that names `es_ray/….py` or `es_ray.x.y` names something that exists (the layout moved)."""
    from es_ray import registry

    groups = {kind.group for kind in registry.KINDS}  # entry-point groups look like module names
    text = doc_page.read_text()
    for path in re.findall(r"es_ray/[\w/]+\.py", text):
        if "your_" in path:  # a how-to's placeholder
            continue
        assert (ROOT / path).is_file(), f"{doc_page.name}: {path}"
    for dotted in sorted(set(re.findall(r"\b(es_ray(?:\.[A-Za-z_]+)+)", text))):
        assert "your_" in dotted or dotted in groups or _resolves(dotted), f"{doc_page.name}: {dotted}"


@pytest.mark.unit
def test_config_dataclasses_are_frozen():
    from es_ray import config

    for cls in (config.Config, config.EnvConfig, config.PolicyConfig, config.WorkersConfig, config.StopConfig):
        assert cls.__dataclass_params__.frozen, cls
        assert all("doc" in f.metadata for f in dataclasses.fields(cls)), cls


def _architecture_tree() -> set[str]:
    """The module files the tree in docs/pages/architecture.md names, as paths under es_ray/."""
    text = (ROOT / "docs/pages/architecture.md").read_text()
    block = text.split("## Where each piece lives", 1)[1].split("```", 2)[1]
    folders: list[str] = []  # the open folder at each depth below es_ray/
    named = set()
    for line in block.splitlines()[1:]:
        if not line.strip() or not line.startswith("  "):  # es_ray/ itself, and configs/, docs/, … at the top
            folders = [] if line.strip() else folders
            continue
        depth = (len(line) - len(line.lstrip())) // 2 - 1
        names = re.split(r"\s{2,}", line.strip(), maxsplit=1)[0].split()
        folders = folders[:depth]
        if names[0].endswith("/"):
            folders.append(names[0].rstrip("/"))
            continue
        named |= {"/".join([*folders, n]) for n in names if n.endswith(".py")}
    return named


@pytest.mark.unit
def test_the_architecture_tree_names_every_module_and_only_those():
    """The tree of "How es_ray works" lists every module of the package (a newcomer's map does
    not drift as modules are added or moved), and no module that is not there."""
    package = ROOT / "es_ray"
    modules = {
        str(p.relative_to(package))
        for p in package.rglob("*.py")
        if p.name not in ("__init__.py", "__main__.py") and p.parent.name != "bench"  # bench: "one module per part"
    }
    named = _architecture_tree()
    assert modules - named == set(), "modules missing from docs/pages/architecture.md's tree"
    assert named - modules == set(), "the tree names modules that do not exist"


@pytest.mark.unit
def test_the_results_index_lists_every_results_file_and_only_those():
    """benchmarks/results/README.md names each file (or folder) of measured results there."""
    folder = ROOT / "benchmarks" / "results"
    index = (folder / "README.md").read_text()
    named = set()
    for cell in re.findall(r"^\| (`[^|]+?`) \|", index, flags=re.M):  # a table's first column
        for name in re.findall(r"`([^`]+)`", cell):
            head, brace, tail = re.match(r"([^{]*)(?:\{([^}]*)\})?(.*)", name).groups()
            named |= {f"{head}{part}{tail}".rstrip("/") for part in (brace.split(",") if brace else [""])}
    present = {p.name for p in folder.iterdir() if p.name != "README.md"}
    assert present - named == set(), "results files the index does not list"
    assert named - present == set(), "the index lists files that are not there"
