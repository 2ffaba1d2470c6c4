"""The one typed settings loader (sydebo.config): every settings class loads from YAML with its defaults,
round-trips, and bad values are reported with the file, the line, the key path, what was expected and
what was found."""

import dataclasses
import re
from pathlib import Path
from typing import Literal

import pytest

from sydebo.config import check_value, load, read_yaml, setting, to_mapping, validate
from sydebo.errors import ConfigError, SydeboError
from sydebo.planner import PlannerConfig
from sydebo.query import QueryConfig, load_query_config
from sydebo.records import RecordConfig
from sydebo.search import SearchConfig
from sydebo.sim import SimConfig
from sydebo.to import ADMMOptions, DDPOptions
from sydebo.to.contact import ContactConfig
from sydebo.viz import ReplayConfig

REPO = Path(__file__).resolve().parent.parent
SETTINGS = (PlannerConfig, SearchConfig, DDPOptions, ADMMOptions, SimConfig, ContactConfig, RecordConfig, ReplayConfig)


@dataclasses.dataclass(frozen=True)
class Inner:
    rate: float = setting("positive", default=1.0)
    mode: Literal["a", "b"] = "a"


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str
    inner: Inner = Inner()
    counts: tuple[int, ...] = (1, 2)
    pair: tuple[float, float] = (0.0, 1.0)
    weights: dict[str, float] = dataclasses.field(default_factory=dict)
    either: int | tuple[int, ...] = 3
    limit: float | None = setting("non_negative", default=None)

    def __post_init__(self):
        validate(self)


@pytest.mark.parametrize("cls", SETTINGS, ids=lambda c: c.__name__)
def test_every_settings_class_loads_its_defaults_and_round_trips(cls):
    default = cls()
    assert load(cls, None) == default and load(cls, {}) == default
    assert load(cls, to_mapping(default)) == default


def test_the_experiment_and_query_files_load(tmp_path):
    for name in ("planner_quick.yaml", "planner_paper.yaml"):
        config = load(PlannerConfig, REPO / "experiments" / "configs" / name)
        assert load(PlannerConfig, to_mapping(config)) == config
    quick = PlannerConfig.load(REPO / "experiments" / "configs" / "planner_quick.yaml")
    assert quick.dt == 0.05 and quick.ddp.max_iterations == 30 and quick.search.node_budget == 2000
    clutter = load_query_config("clutter")
    assert isinstance(clutter, QueryConfig) and load(QueryConfig, to_mapping(clutter)) == clutter


def test_annotations_convert_and_check():
    outer = load(Outer, {"name": "x", "inner": {"rate": 2, "mode": "b"}, "counts": [4], "pair": [1, 2],
                         "weights": {"k": 1}, "either": [5, 6], "limit": 0})
    assert outer == Outer("x", Inner(2.0, "b"), (4,), (1.0, 2.0), {"k": 1.0}, (5, 6), 0.0)
    assert isinstance(outer.inner.rate, float) and load(Outer, {"name": "y", "either": 7}).either == 7
    cases = [({"inner": {"rate": 0}}, "inner.rate: expected > 0, got 0"),
             ({"inner": {"mode": "c"}}, "inner.mode: expected one of ['a', 'b'], got 'c'"),
             ({"inner": {"mode": True}}, "inner.mode: expected one of ['a', 'b'], got True"),
             ({"counts": [1, 2.5]}, r"counts\[1\]: expected an integer, got 2.5"),
             ({"counts": 3}, "counts: expected a list, got 3"),
             ({"pair": [1]}, r"pair: expected a list of 2 values, got \[1\]"),
             ({"weights": {"k": "heavy"}}, "weights.k: expected a finite number, got 'heavy'"),
             ({"limit": float("nan")}, "limit: expected a finite number, got nan"),
             ({"limit": -1}, "limit: expected >= 0, got -1"),
             ({"nam": "x"}, r"nam: unknown key \['nam'\]; known: "),
             ({"inner": [1]}, r"inner: expected a mapping of Inner settings, got \[1\]")]
    for change, message in cases:
        with pytest.raises(ConfigError) as error:
            load(Outer, {"name": "x", **change})
        assert re.search(message, str(error.value)) or message in str(error.value), (message, str(error.value))
    with pytest.raises(ConfigError, match=r"name: missing \(required\)"):
        load(Outer, {})
    with pytest.raises(ConfigError, match="limit: expected >= 0, got -2"):  # built in code: checked by validate
        Outer("x", limit=-2)


def test_errors_name_the_file_and_the_line(tmp_path):
    path = tmp_path / "planner.yaml"
    path.write_text("dt: 0.05\nadmm:\n  eps_abs: 1.0e-4\n  max_iterations: 0\n")
    with pytest.raises(ConfigError) as error:
        PlannerConfig.load(path)
    assert str(error.value) == f"{path}, line 4: admm.max_iterations: expected >= 1, got 0"
    assert (error.value.source, error.value.line, error.value.key) == (str(path), 4, "admm.max_iterations")
    assert isinstance(error.value, SydeboError) and isinstance(error.value, ValueError)
    path.write_text("dt: 0.05\nsearch:\n  node_budget: [1\n")
    with pytest.raises(ConfigError, match=r"planner.yaml, line \d: not valid YAML"):
        PlannerConfig.load(path)
    with pytest.raises(ConfigError, match="nowhere.yaml: file not found"):
        PlannerConfig.load(tmp_path / "nowhere.yaml")
    path.write_text("refine: yes please\n")
    with pytest.raises(ConfigError, match="line 1: refine: expected true or false, got 'yes please'"):
        PlannerConfig.load(path)


def test_cross_field_rules_are_located():
    with pytest.raises(ConfigError, match="inline: admm.eps_abs/eps_rel: eps_abs and eps_rel must not both be 0"):
        PlannerConfig.from_dict({"admm": {"eps_abs": 0, "eps_rel": 0}}, source="inline")
    with pytest.raises(ConfigError, match=r"ddp.step_sizes: expected a non-empty list of step sizes in \(0, 1\]"):
        PlannerConfig.from_dict({"ddp": {"step_sizes": [2.0]}})


def test_read_yaml_keeps_lines(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text("a: 1\nb:\n  c: 2\n")
    data = read_yaml(path)
    assert data == {"a": 1, "b": {"c": 2}} and data.lines == {"a": 1, "b": 2} and data["b"].lines == {"c": 3}


def test_documents_and_files_that_are_not_settings(tmp_path):
    path = tmp_path / "planner.yaml"
    path.write_text("dt: 0.05\nrefine: false\ndt: 0.1\n")
    with pytest.raises(ConfigError, match=r"planner.yaml, line 3: not valid YAML: duplicate key 'dt' \(first at line 1\)"):
        PlannerConfig.load(path)
    path.write_text("planner_quick.yaml\n")  # a document that is a string is never taken for a path
    with pytest.raises(ConfigError, match="planner.yaml: expected a mapping of PlannerConfig settings, got 'planner_quick.yaml'"):
        PlannerConfig.load(path)
    with pytest.raises(ConfigError, match="is a folder, not a YAML file"):
        PlannerConfig.load(tmp_path)
    with pytest.raises(ConfigError, match=r"cannot be read \(File name too long\)"):
        PlannerConfig.load(tmp_path / ("x" * 300 + ".yaml"))
    with pytest.raises(ConfigError, match=r"search.node_budget: expected an integer in \[-2\*\*63, 2\*\*63\), got 1000000"):
        PlannerConfig.from_dict({"search": {"node_budget": 10**30}})


def test_check_value_checks_an_argument_as_a_field():
    assert check_value("seed", 3, int, "seed") == 3 and check_value("rate", 2, float, "positive") == 2.0
    for value, message in [(-1, r"seed: expected in \[0, 2\*\*63\), got -1"), (True, "seed: expected an integer, got True"),
                           (1.5, "seed: expected an integer, got 1.5")]:
        with pytest.raises(ConfigError, match=message):
            check_value("seed", value, int, "seed")
