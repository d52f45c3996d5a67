"""The README's promises that code can check: the two first commands, the
parameter table (every autopilot parameter, as the code defines it), the
verbs and the built-in scenarios."""

from pathlib import Path

from autopilot.config import PARAMS, params_markdown
from qpsil.cli import VERBS
from sil.scenario import builtin_names

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def test_readme_opens_with_the_two_commands():
    head = README.split("\n## ")[0]
    assert head.index("make demo") < head.index("make test")


def test_parameter_table_matches_the_code():
    assert params_markdown().strip() in README
    for spec in PARAMS:
        assert f"`{spec.name}`" in README, spec.name


def test_every_verb_and_builtin_scenario_is_documented():
    for verb in VERBS:
        assert f"qpsil {verb}" in README, verb
    for name in builtin_names():
        assert f"`{name}`" in README, name
