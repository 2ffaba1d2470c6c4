"""Fuzzing settings: every settings class of the package from mutated mappings (its defaults and the
project's YAML files, corrupted) and from mappings of random keys and values. Each gives settings that
write back to themselves with finite numbers, or a `ConfigError` naming the key."""

import dataclasses
import json
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from sydebo.config import build, read_yaml, to_mapping
from sydebo.errors import ConfigError
from sydebo.planner import PlannerConfig
from sydebo.query import QueryConfig, QueryConfigError
from sydebo.records import RecordConfig
from sydebo.scenes import load_scene
from sydebo.search import SearchConfig
from sydebo.sim import Disturbance, SimConfig
from sydebo.sweep import SweepConfig
from sydebo.to import ADMMOptions, DDPOptions
from sydebo.to.contact import ContactConfig
from sydebo.viz import ReplayConfig

from .harness import assert_finite, examples, outcome
from .mutations import VALUES, mutated

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "experiments" / "configs"


def _plain(document):
    """A YAML document as plain mappings and lists (no line numbers)."""
    return json.loads(json.dumps(document))


# settings class -> the error it raises and the mappings it is fuzzed from
CLASSES = {
    PlannerConfig: (ConfigError, [to_mapping(PlannerConfig())] + [_plain(read_yaml(CONFIGS / f"planner_{name}.yaml"))
                                                                  for name in ("quick", "paper")]),
    QueryConfig: (QueryConfigError, [_plain(read_yaml(REPO / "data" / "query" / f"{name}.yaml"))
                                     for name in ("clutter", "conveyor")]),
    **{cls: (ConfigError, [to_mapping(cls())]) for cls in (SearchConfig, DDPOptions, ADMMOptions, SimConfig, RecordConfig,
                                                           ReplayConfig, ContactConfig)},
    Disturbance: (ConfigError, [to_mapping(Disturbance(belt_delay=0.2, box_offsets={"box_0": (0.01, 0.0, 0.1)}))]),
}
SWEEPS = [_plain(read_yaml(path)) for path in sorted(CONFIGS.glob("scalability*.yaml"))]
CLUTTER = load_scene("clutter")


def _random_mapping(cls) -> st.SearchStrategy:
    keys = st.sampled_from([f.name for f in dataclasses.fields(cls)]) | st.text(max_size=8)
    return st.dictionaries(keys, VALUES, max_size=5)


@st.composite
def settings_data(draw):
    cls = draw(st.sampled_from(list(CLASSES)))
    error, bases = CLASSES[cls]
    data = draw(st.sampled_from(bases).flatmap(mutated) | _random_mapping(cls))
    return cls, error, data


@given(settings_data())
@examples(500)
def test_settings_load_or_name_the_key(case):
    cls, error, data = case
    result = outcome("settings", build, cls, data, "fuzzed.yaml", error)
    assert isinstance(result, (cls, error)), result
    if isinstance(result, cls):
        mapping = to_mapping(result)
        assert_finite(mapping)
        assert build(cls, mapping, error=error) == result
        if isinstance(result, Disturbance):
            outcome(None, result.check_scene, CLUTTER)
    else:
        assert str(result).startswith("fuzzed.yaml"), result


@given(st.sampled_from(SWEEPS).flatmap(mutated) | _random_mapping(SweepConfig))
@examples(200)
def test_sweep_configs_resolve_or_name_the_key(data):
    result = outcome("sweeps", SweepConfig.from_dict, data, CONFIGS, CONFIGS / "fuzzed.yaml")
    assert isinstance(result, (SweepConfig, ConfigError)), result
    if isinstance(result, SweepConfig):
        for point in outcome(None, result.points):
            assert PlannerConfig.from_dict(point.planner) == result.planner
            assert isinstance(point.id, str) and point.name
