import pytest

from sil.errors import ConfigError
from sil.scenario import builtin_names, load_scenario, parse_scenario

GOOD = """\
[scenario]
name = "t"
seed = 3

[initial]
kind = "hover"
height_m = 10.0

[params]
Q_RLL_P = 1.5

[[step]]
action = "arm"

[[step]]
action = "test"
axis = "roll"
signal = "sweep"
amplitude = 0.05
"""


def test_parse_good():
    s = parse_scenario(GOOD, "t.toml")
    assert s.name == "t" and s.seed == 3
    assert s.initial.kind == "hover" and s.initial.height_m == 10.0
    assert s.params == {"Q_RLL_P": 1.5}
    assert [st.action for st in s.steps] == ["arm", "test"]
    assert s.steps[1].axis == "roll" and s.steps[1].amplitude == 0.05
    assert s.steps[1].line == 15
    assert s.steps[1].timeout_s > 60


@pytest.mark.parametrize("name", builtin_names())
def test_builtins_parse(name):
    s = load_scenario(name)
    assert s.steps[0].action == "arm"
    assert s.steps[-1].action == "land"


def test_builtin_set_is_complete():
    assert set(builtin_names()) >= {"hover", "transition", "sweep-quad", "sweep-transition",
                                    "sweep-fw", "collect", "step-roll", "step-pitch"}


@pytest.mark.parametrize(
    "patch, line, words",
    [
        (('signal = "sweep"', 'signal = "chirp"'), 18, "signal must be one of"),
        (('amplitude = 0.05', 'amplitud = 0.05'), 19, "unknown key 'amplitud' in step 2 (test)"),
        (('height_m = 10.0', 'height_m = -1.0'), 7, "height_m must be >= 0"),
        (('kind = "hover"', 'kind = "orbit"'), 6, "kind must be one of"),
        (('seed = 3', 'seed = "x"'), 3, "seed must be an integer"),
        (('Q_RLL_P = 1.5', 'Q_RLL_P = "big"'), 10, "Q_RLL_P must be a number"),
        (('axis = "roll"', 'axis = "roll"\nfoo = 1'), 18, "unknown key 'foo'"),
    ],
)
def test_errors_name_file_line_and_key(patch, line, words):
    text = GOOD.replace(*patch)
    with pytest.raises(ConfigError) as err:
        parse_scenario(text, "bad.toml")
    msg = str(err.value)
    assert msg.startswith(f"bad.toml:{line}:"), msg
    assert words in msg
    assert "\n" not in msg


def test_unknown_table_and_missing_steps():
    with pytest.raises(ConfigError, match="unknown table or key 'wnd'"):
        parse_scenario(GOOD + "\n[wnd]\nnorth_mps = 1\n", "x.toml")
    with pytest.raises(ConfigError, match="at least one"):
        parse_scenario("[scenario]\nname='x'\n", "x.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_scenario("[[step]\n", "x.toml")
    with pytest.raises(ConfigError, match="takeoff needs height_m"):
        parse_scenario('[[step]]\naction = "takeoff"\n', "x.toml")


def test_unknown_builtin():
    with pytest.raises(ConfigError, match="no scenario 'nope'"):
        load_scenario("nope")
