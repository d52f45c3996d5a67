import pytest

from kernel.errors import ConfigError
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


@pytest.mark.parametrize(
    "table, line, words",
    [
        ('[initial]\nkind = "cruise"\nheight_m = 50.0\nairspeed_mps = 70.0\n', 4,
         "[initial] initial condition airspeed_mps 70.0 is outside 5..60 m/s"),
        ('[initial]\nkind = "hover"\nheight_m = 0.0\n', 3, "[initial] a hover initial condition needs 0 < height_m"),
        ('[initial]\nkind = "hover"\n', 1, "needs 0 < height_m"),  # no height at all: the table's line
        ('[wind]\neast_mps = -60.0\n', 2, "[wind] wind east_mps must be finite and within +-50 m/s"),
    ],
)
def test_initial_condition_and_wind_limits_are_file_line_errors(table, line, words):
    # the flight's own limits, checked where the scenario is read (not as an
    # exit code of the flight process later)
    with pytest.raises(ConfigError) as err:
        parse_scenario(table + '\n[[step]]\naction = "arm"\n', "ic.toml")
    msg = str(err.value)
    assert msg.startswith(f"ic.toml:{line}: ") and words in msg, msg


def test_initial_and_wind_are_the_flight_classes():
    from kernel.state import InitialCondition, Wind
    from sil.fdm import InitialCondition as FdmIC
    from sil.fdm import Wind as FdmWind

    assert FdmIC is InitialCondition and FdmWind is Wind
    s = parse_scenario('[initial]\nkind = "cruise"\nheight_m = 40\nairspeed_mps = 17.25\nheading_deg = -90\n'
                       '[wind]\nnorth_mps = -1.5\nturbulence = "light"\n[[step]]\naction = "arm"\n', "w.toml")
    assert s.initial == InitialCondition("cruise", height_m=40.0, airspeed_mps=17.25, heading_deg=-90.0)
    assert s.wind == Wind(north_mps=-1.5, turbulence="light")
    assert parse_scenario('[[step]]\naction = "arm"\n').initial == InitialCondition("ground")


@pytest.mark.parametrize("seed", [2**31, -1, True])
def test_seed_range_is_the_flights(seed):
    with pytest.raises(ConfigError, match=r"seed must be an integer in 0\.\.2147483647"):
        parse_scenario(f"[scenario]\nseed = {str(seed).lower()}\n[[step]]\naction = 'arm'\n", "s.toml")
    assert parse_scenario(f"[scenario]\nseed = {2**31 - 1}\n[[step]]\naction = 'arm'\n").seed == 2**31 - 1


def test_tail_defines_where_a_lockstep_session_ends():
    assert parse_scenario(GOOD, "t.toml").tail_s == 1.0
    s = parse_scenario(GOOD.replace("seed = 3", "seed = 3\ntail_s = 2.5"), "t.toml")
    assert s.tail_s == 2.5
    for bad in ("-1", "601", '"x"'):
        with pytest.raises(ConfigError, match="t.toml:.*tail_s"):
            parse_scenario(GOOD.replace("seed = 3", f"seed = 3\ntail_s = {bad}"), "t.toml")
