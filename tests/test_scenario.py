"""Scenario files: the shipped ones load; each broken file gives its own, specific error."""

from pathlib import Path

import pytest

from uuvsim import scenario

#: A complete scenario file (the others extend it).
SIM2 = Path(str(scenario.resolve("sim2"))).read_text()


@pytest.mark.parametrize("name", scenario.shipped())
def test_shipped_scenarios_load(name):
    sc = scenario.load(name)
    assert sc.name == name
    assert sc.steps > 0 and sc.controller.horizon == 15 and sc.controller.h_max == 5


def test_shipped_names():
    assert {"sim1", "sim2", "smoke"} <= set(scenario.shipped())
    assert scenario.load("sim2").steps == 7500
    assert scenario.load("sim1").steps == 4000
    assert len(scenario.load("smoke").follower_ids) == 3


def test_paper_parameters_are_the_papers():
    c = scenario.load("sim2").controller
    assert c.q1 == (1, 3, 4, 6, 5) and c.r1 == (8, 8, 8, 2, 2) and c.q2 == (1, 1, 3, 3, 8)
    assert c.tau_max == (350, 350, 350, 150, 150) and c.feso.a1 == 0.85
    sc = scenario.load("sim2")
    assert sc.dt_s == 0.2 and sc.channel.t_max == 5 and sc.plant.perturbation == 0.15


BROKEN = [
    ("unknown top-level key", ("seed = 0", "seed = 0\ncolour = 'red'"), "colour: unknown key"),
    ("unknown nested key", ("hbar = 2.0", "hbar = 2.0\nhbarr = 3.0"),
     "controller.hbarr: unknown key"),
    ("wrong type", ("seed = 0", "seed = 'zero'"), "seed: expected an integer"),
    ("float for int", ("h_max = 5 ", "h_max = 5.5 "), "controller.h_max: expected an integer"),
    ("negative period", ("dt_s = 0.2", "dt_s = -0.2"), "dt_s: the control period must be"),
    ("H_max < 1", ("h_max = 5 ", "h_max = 0 "), "controller.h_max: must be >= 1"),
    ("H_max > N", ("h_max = 5 ", "h_max = 16 "), "controller.h_max: must not exceed horizon"),
    ("hbar < 1", ("hbar = 2.0", "hbar = 0.5"), "controller.hbar: must be >= 1"),
    ("short vector", ("q1 = [1.0, 3.0, 4.0, 6.0, 5.0]", "q1 = [1.0, 3.0]"),
     "controller.q1: expected 5 values, got 2"),
    ("bad choice", ('interval = "held"', 'interval = "sometimes"'),
     "controller.interval: must be one of"),
    ("offset of a missing vehicle", ("[2, 3], [4, 5]]", "[2, 3], [4, 5], [3, 9]]"),
     "names a vehicle that does not exist"),
    ("not a spanning tree", ("[2, 3], [4, 5]]", "[2, 3]]"),
     "followers [5] are not reachable from node 0"),
    ("leader hears", ("[2, 3], [4, 5]]", "[2, 3], [4, 5], [1, 0]]"), "the virtual leader hears"),
    ("duplicate follower", ("id = 3", "id = 2"), "duplicate follower id"),
    ("missing key", ("t_max = 5               # T_max\n", ""), "channel.t_max: missing key"),
    ("Routh-Hurwitz", ("b3 = 1.0", "b3 = 20.0"), "controller.feso.b3: must be < 2 b1 b2"),
    ("a1 out of range", ("a1 = 0.85", "a1 = 0.5"), "controller.feso.a1: must be in"),
    ("loss out of range", ("loss = 0.0", "loss = 1.5"), "channel.loss: must be in [0, 1)"),
    ("not TOML", ("seed = 0", "seed = = 0"), "not valid TOML"),
]


@pytest.mark.parametrize("case, edit, message", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_scenarios(tmp_path, case, edit, message):
    old, new = edit
    assert old in SIM2, f"test edit for {case} no longer applies"
    path = tmp_path / "broken.toml"
    path.write_text(SIM2.replace(old, new, 1))
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.load(str(path))
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_discontinuous_path(tmp_path):
    text = SIM2.replace(
        "start = [50.0, 0.0, 63.90486225480862]", "start = [51.0, 0.0, 63.90486225480862]")
    path = tmp_path / "gap.toml"
    path.write_text(text)
    with pytest.raises(scenario.ScenarioError, match=r"leader.segments\[1\]: starts 1 m away"):
        scenario.load(str(path))


def test_unknown_scenario_name():
    with pytest.raises(scenario.ScenarioError, match="no such scenario.*shipped: "):
        scenario.load("atlantis")


def test_overrides():
    sc = scenario.with_overrides(scenario.load("smoke"), seed=4, duration_s=10.0)
    assert (sc.seed, sc.steps) == (4, 50)
    with pytest.raises(scenario.ScenarioError, match="--duration"):
        scenario.with_overrides(scenario.load("smoke"), duration_s=1e6)


# --- extends --------------------------------------------------------------------------------


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def test_extends_merges_tables_and_replaces_arrays(tmp_path):
    path = _write(tmp_path, "mine.toml", 'extends = "smoke"\nname = "mine"\n'
                  "[controller]\nhbar = 3.0\n[controller.feso]\nb3 = 0.5\n")
    sc, smoke = scenario.load(str(path)), scenario.load("smoke")
    assert (sc.name, sc.controller.hbar, sc.controller.feso.b3) == ("mine", 3.0, 0.5)
    # everything else is smoke's, which is sim2's but for its fleet and duration
    assert sc.controller.q1 == smoke.controller.q1 and sc.controller.feso.b1 == 3.0
    assert sc.fleet == smoke.fleet and len(sc.fleet.followers) == 3
    assert scenario.load("sim2").fleet.followers != sc.fleet.followers    # replaced, not merged
    assert sc.leader == smoke.leader == scenario.load("sim2").leader


def test_shipped_variants_write_each_paper_parameter_once():
    folder = scenario.resolve("sim2").parent
    for name in scenario.shipped():
        if name != "sim2":
            text = (folder / f"{name}.toml").read_text()
            assert "extends" in text and "q1 =" not in text and "tau_max" not in text, name


def test_a_relative_extends_is_relative_to_the_file(tmp_path):
    (tmp_path / "sub").mkdir()
    _write(tmp_path, "base.toml", 'extends = "smoke"\nname = "base"\nseed = 7\n')
    path = _write(tmp_path / "sub", "top.toml", 'extends = "../base.toml"\nname = "top"\n')
    sc = scenario.load(str(path))
    assert (sc.name, sc.seed, sc.description) == ("top", 7, "top: ../base.toml with changes "
                                                  "(top.toml)")


def test_the_error_names_the_file_that_set_the_bad_key(tmp_path):
    base = _write(tmp_path, "base.toml", 'extends = "smoke"\nname = "base"\n'
                  "[controller]\nhbar = 0.5\n")
    top = _write(tmp_path, "top.toml", 'extends = "base.toml"\nname = "top"\nseed = 3\n')
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.load(str(top))
    assert str(err.value).startswith(f"{base}: controller.hbar: must be >= 1")
    _write(tmp_path, "top.toml", 'extends = "base.toml"\nname = "top"\n[controller]\n'
           "hbarr = 2.0\n")
    with pytest.raises(scenario.ScenarioError, match=f"^{top}: controller.hbarr: unknown key"):
        scenario.load(str(top))


@pytest.mark.parametrize("text, message", [
    ('extends = "atlantis"\nname = "x"\n', "extends: atlantis: no such scenario"),
    ('extends = "gone.toml"\nname = "x"\n', "extends: gone.toml: no such scenario file"),
    ('extends = 3\nname = "x"\n', "extends: expected a scenario name or path"),
    ('extends = "smoke"\nseed = 1\n', "name: a scenario that extends another needs its own"),
    ('extends = "loop.toml"\nname = "x"\n', "extends: a cycle"),
])
def test_bad_extends(tmp_path, text, message):
    path = _write(tmp_path, "loop.toml", text)
    with pytest.raises(scenario.ScenarioError, match=message) as err:
        scenario.load(str(path))
    assert str(path) in str(err.value)


def test_a_zero_delay_is_refused_with_its_reason():
    with pytest.raises(scenario.ScenarioError, match="channel.min_delay: 0 is not supported"):
        scenario.load("smoke", {"channel.min_delay": 0})


def test_set_lays_dotted_keys_over_the_file():
    base = scenario.load("smoke")
    assert base.controller.hbar != 3.0 and base.channel.loss == 0.0 and base.controller.feso.enabled
    sc = scenario.load("smoke", {"controller.hbar": 3, "channel.loss": 0.1,
                                 "controller.feso.enabled": False})
    assert sc.controller.hbar == 3.0 and sc.channel.loss == 0.1 and not sc.controller.feso.enabled
    assert sc.controller.h_max == base.controller.h_max


@pytest.mark.parametrize(("settings", "message"), [
    ({"controller.hbarr": 1}, "--set: controller.hbarr: unknown key"),
    ({"controller.hbar": "two"}, "--set: controller.hbar: expected a number"),
    ({"controller.hbar": 0.5}, "--set: controller.hbar: must be >= 1"),
    ({"fleet.followers.id": 1}, "--set fleet.followers.id: fleet.followers is not a table"),
    ({"controller..hbar": 1}, "not a dotted key"),
])
def test_set_errors_name_the_option_and_the_key(settings, message):
    with pytest.raises(scenario.ScenarioError, match=message.replace(".", r"\.")):
        scenario.load("smoke", settings)


@pytest.mark.parametrize(("text", "key", "values"), [
    ("controller.hbar=1.5,2,3", "controller.hbar", [1.5, 2, 3]),
    ("controller.q1=[1,2,3,4,5],[1, 1, 1, 1, 1]", "controller.q1",
     [[1, 2, 3, 4, 5], [1, 1, 1, 1, 1]]),
    ("controller.solver=ipopt,\"gauss-newton\"", "controller.solver", ["ipopt", "gauss-newton"]),
    ("plant.silent_thrust = hold", "plant.silent_thrust", ["hold"]),
])
def test_parse_setting(text, key, values):
    assert scenario.parse_setting(text) == (key, values)


@pytest.mark.parametrize("text", ["controller.hbar", "=2", "controller.hbar=", "a=1,,2"])
def test_parse_setting_refuses_malformed_options(text):
    with pytest.raises(scenario.ScenarioError, match="--set"):
        scenario.parse_setting(text)


@pytest.mark.parametrize("name", scenario.shipped())
def test_a_run_scenario_json_loads_back_to_the_same_scenario(name, tmp_path):
    sc = scenario.load(name)
    assert scenario.load(str(scenario.write_json(sc, tmp_path / "scenario.json"))) == sc


def test_a_broken_scenario_json_is_an_error(tmp_path):
    bad = tmp_path / "scenario.json"
    bad.write_text("{not json")
    with pytest.raises(scenario.ScenarioError, match="not valid JSON"):
        scenario.load(str(bad))
    bad.write_text("[1, 2]")
    with pytest.raises(scenario.ScenarioError, match="expected a JSON object"):
        scenario.load(str(bad))


def test_the_solvers_tunables_are_scenario_keys():
    """controller.tuning: checked, and a sweep can vary them (the defaults are the solvers')."""
    sc = scenario.load("smoke", {"controller.tuning.gn_step_tol": 1e-4,
                                 "controller.tuning.ipopt_max_iter": 50})
    assert sc.controller.tuning.gn_step_tol == 1e-4 and sc.controller.tuning.ipopt_max_iter == 50
    assert scenario.load("smoke").controller.tuning.compensation_share == 0.8
    for key, value, message in (("theta_limit", 2.0, "theta_limit: must be in"),
                                ("compensation_share", 1.5, "compensation_share"),
                                ("gn_min_step", 0.0, "gn_min_step"),
                                ("ipopt_max_iter", 0, "ipopt_max_iter")):
        with pytest.raises(scenario.ScenarioError, match=message):
            scenario.load("smoke", {f"controller.tuning.{key}": value})
