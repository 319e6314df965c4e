"""Run kinds (es_ray.play.kinds): what a run plays, chosen by the key that claims it, each a
class of one protocol in es_ray.registry.RUN_KINDS."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from es_ray.config import ConfigError, load_config
from es_ray.play.kinds import EnvironmentRun, LanguageModelRun, ObjectiveRun, RunKind, check_run_kind_class, kind_of
from es_ray.registry import RUN_KINDS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.unit


def test_each_kind_is_chosen_by_the_key_that_claims_it():
    assert kind_of(load_config(None)) is EnvironmentRun
    assert kind_of(load_config(None, ["objective.function=sphere", "objective.dim=3"])) is ObjectiveRun
    assert kind_of(load_config(None, ["llm.model=./some-model"])) is LanguageModelRun
    assert {RUN_KINDS.get(n) for n in RUN_KINDS.names()} == {EnvironmentRun, ObjectiveRun, LanguageModelRun}


def test_a_config_claimed_by_two_kinds_is_one_error_naming_both_keys():
    with pytest.raises(ConfigError, match=r"llm.model: set together with objective.function") as refused:
        load_config(None, ["llm.model=./some-model", "objective.function=sphere", "objective.dim=3"])
    assert refused.value.allowed.startswith("one of objective.function, llm.model")


def test_what_each_kind_declares():
    assert [k.facts_on_driver for k in (EnvironmentRun, ObjectiveRun, LanguageModelRun)] == [False, True, False]
    assert [k.has_policy for k in (EnvironmentRun, ObjectiveRun, LanguageModelRun)] == [True, False, False]
    assert ObjectiveRun.plays(load_config(None, ["objective.function=sphere", "objective.dim=3"])) == "sphere"
    for kind in (EnvironmentRun, ObjectiveRun, LanguageModelRun):
        check_run_kind_class(kind)


def test_a_run_kind_plugin_must_keep_the_protocol():
    class HalfAKind(RunKind):
        claimed_by = "objective.function"

        @classmethod
        def plays(cls, config):
            return "half"

    with pytest.raises(TypeError, match="HalfAKind does not define check"):
        check_run_kind_class(HalfAKind)
    with pytest.raises(TypeError, match="is not a subclass of es_ray.play.kinds.RunKind"):
        check_run_kind_class(object)


def test_no_module_chooses_between_kinds_by_which_sections_are_set():
    """Only the kinds themselves (and a section's own validation) read the claiming keys."""
    claiming = re.compile(r"(objective\.function|llm\.model) (is not None|is None|or |and )")
    offenders = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in (ROOT / "es_ray").rglob("*.py")
        if path.name != "kinds.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if claiming.search(line)
    ]
    assert offenders == []
