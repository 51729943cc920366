"""The generic typed-config mechanism (racbf.config) on the project's own config dataclasses."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
import yaml

from racbf.barrier import BarrierConfig
from racbf.config import (
    _show,
    config_from_mapping,
    config_to_mapping,
    config_to_yaml,
    load_config,
    read_yaml,
    replace_from_mapping,
    validate_finite,
)
from racbf.constraints import InputBounds
from racbf.control.filter import FilterConfig
from racbf.data.fitting import FitConfig
from racbf.errors import RacbfError
from racbf.forensics.rss import RssConfig
from racbf.forensics.verdict import VerdictConfig


@dataclass(frozen=True)
class Inner:
    scale: float = 1.0
    names: tuple[str, ...] = ("a", "b")


@dataclass(frozen=True)
class Kinds:
    """Every field type the mechanism promises to read."""

    flag: bool = False
    count: int = 3
    ratio: float = 0.5
    label: str = "x"
    where: Path = Path("out")
    mode: Literal["fast", "exact"] = "fast"
    limit: float | None = None
    address: str | None = None
    pair: tuple[float, float] = (1.0, 2.0)
    widths: tuple[int, ...] = (4,)
    inner: Inner = field(default_factory=Inner)
    maybe_inner: Inner | None = None


NON_DEFAULT = [
    FilterConfig(
        mode="worst_case",
        alpha=0.7,
        bounds=InputBounds((-4.0, 2.5), (-0.3, 0.3)),
        slack_penalty=123.0,
        barrier=BarrierConfig(horizon=2.0, saturation=0.0),
        solver="osqp",
        input_weights=(1.0, 4.0),
        heading_margin=0.05,
    ),
    VerdictConfig(
        window=2.5,
        alpha=0.3,
        barrier=BarrierConfig(d_min=0.1),
        unclear_margin=0.1,
        min_violation=0.0,
    ),
    RssConfig(response_time=0.5, brake_max=-7.5, same_direction_deg=30.0),
    FitConfig(degree=5, window_s=1.3, fold_yaw_flips=False),
    Kinds(
        flag=True,
        count=-2,
        ratio=3,
        label="y",
        where=Path("a/b"),
        mode="exact",
        limit=2.5,
        address="ray://x",
        pair=(0.1, -0.2),
        widths=(),
        inner=Inner(2.0, ()),
        maybe_inner=Inner(scale=-1.0),
    ),
]


@pytest.mark.parametrize("config", NON_DEFAULT, ids=lambda c: type(c).__name__)
def test_project_configs_round_trip_through_yaml(tmp_path, config):
    file = tmp_path / "c.yaml"
    file.write_text(config_to_yaml(config))
    assert load_config(type(config), file) == config
    raw = yaml.safe_load(file.read_text())  # the file itself holds the values, as plain YAML
    first = next(iter(raw))
    assert raw[first] == config_to_mapping(config)[first]
    assert json.loads(json.dumps(config_to_mapping(config))) == raw  # plain data: JSON-able
    assert config_from_mapping(type(config), raw, "raw") == config


def test_values_reach_the_right_fields(tmp_path):
    file = tmp_path / "f.yaml"
    file.write_text(
        "mode: learned\nbounds: {accel: [-2, 3]}\nbarrier: {horizon: 1.5}\ninput_weights: [2, 1]\n"
    )
    cfg = load_config(FilterConfig, file)
    assert cfg.mode == "learned" and cfg.bounds.accel == (-2.0, 3.0)
    assert isinstance(cfg.bounds.accel[0], float) and cfg.barrier.horizon == 1.5
    assert cfg.bounds.yaw_rate == (-math.pi / 4, math.pi / 4)  # untouched default
    assert cfg.barrier.d_min == 0.4 and cfg.input_weights == (2.0, 1.0)
    file.write_text("")
    assert load_config(VerdictConfig, file) == VerdictConfig()


def test_optional_literal_and_path_fields():
    got = config_from_mapping(
        Kinds,
        {"limit": None, "address": "h:1", "maybe_inner": {}, "where": "x/y", "mode": "exact"},
        "src",
    )
    assert got.limit is None and got.address == "h:1" and got.maybe_inner == Inner()
    assert got.where == Path("x/y") and got.mode == "exact"
    assert config_from_mapping(Kinds, {"limit": 4}, "src").limit == 4.0
    assert config_from_mapping(Kinds, {"maybe_inner": None}, "src").maybe_inner is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("alpha: .inf\n", "'alpha': must be a finite number, got inf"),
        ("alpha: -.inf\n", "'alpha': must be a finite number, got -inf"),
        ("alpha: .nan\n", "'alpha': must be a finite number, got nan"),
        ("alpha: 1.0e+400\n", "'alpha': must be a finite number, got inf"),
        ("alpha: " + "9" * 400 + "\n", "'alpha': must be a finite number"),
        ("barrier: {d_min: .nan}\n", "'barrier.d_min': must be a finite number, got nan"),
        ("bounds: {accel: [-9.0, .inf]}\n", "'bounds.accel[1]': must be a finite number, got inf"),
        ("input_weights: [.nan, 1]\n", "'input_weights[0]': must be a finite number, got nan"),
        ("alpha: '0.5'\n", "'alpha': expected float, got '0.5'"),
        ("alpha: true\n", "'alpha': expected float, got True"),
        ("input_weights: [1, 2, 3]\n", "'input_weights': expected 2 values, got 3"),
        ("bounds: 3\n", "'bounds': expected a mapping, got 3"),
        ("mode: learnt\n", "unknown filter mode 'learnt'"),
        ("alpha: 0.5\nalpha: 0.7\n", "duplicate key 'alpha'"),
        ("alfa: 0.5\n", "unknown key 'alfa'"),
        ("- 1\n", "top level: expected a mapping"),
    ],
)
def test_bad_values_are_one_line_errors_naming_file_and_key(tmp_path, text, message):
    file = tmp_path / "filter.yaml"
    file.write_text(text)
    with pytest.raises(RacbfError) as err:
        load_config(FilterConfig, file)
    assert str(err.value).startswith(f"{file}: ") and "\n" not in str(err.value)
    assert message in str(err.value)


def test_the_exact_finite_message(tmp_path):
    file = tmp_path / "run.yaml"
    file.write_text("loss:\n  lambda1: .inf\n")
    from racbf.learn.config import TrainConfig

    with pytest.raises(RacbfError) as err:
        load_config(TrainConfig, file)
    assert str(err.value) == f"{file}: 'loss.lambda1': must be a finite number, got inf"


def test_scalar_types_are_not_coerced():
    for key, value in (
        ("count", 2.0),
        ("count", True),
        ("flag", 1),
        ("label", 3),
        ("mode", "slow"),
        ("mode", True),
        ("pair", 1.0),
        ("widths", [1.5]),
        ("limit", "none"),
        ("maybe_inner", 3),
    ):
        with pytest.raises(RacbfError, match=f"src: '{key}"):
            config_from_mapping(Kinds, {key: value}, "src")


def test_validate_finite_on_configs_built_in_python():
    assert validate_finite(FilterConfig()) == FilterConfig()
    with pytest.raises(RacbfError) as err:
        validate_finite(Kinds(maybe_inner=Inner(scale=-math.inf)), "the filter")
    assert str(err.value) == "the filter: 'maybe_inner.scale': must be a finite number, got -inf"
    # the project's configs check themselves when built (their __post_init__)
    cases = [
        (
            lambda: FilterConfig(input_weights=(1.0, math.inf)),
            "FilterConfig: 'input_weights[1]'",
            "inf",
        ),
        (
            lambda: FilterConfig(bounds=InputBounds(accel=(-9.0, math.nan))),
            "FilterConfig: 'bounds.accel[1]'",
            "nan",
        ),
        (lambda: RssConfig(accel_max=math.nan), "RssConfig: 'accel_max'", "nan"),
    ]
    for build, key, value in cases:
        with pytest.raises(RacbfError) as err:
            build()
        assert str(err.value) == f"{key}: must be a finite number, got {value}"


def test_post_init_refuses_non_finite_and_out_of_range_barrier():
    for kwargs in (
        {"horizon": math.inf},
        {"dt": math.nan},
        {"d_min": math.nan},
        {"softmin_kappa": math.inf},
        {"saturation": math.nan},
    ):
        with pytest.raises(RacbfError, match="BarrierConfig: '.*': must be a finite number"):
            BarrierConfig(**kwargs)
    for kwargs in ({"horizon": 0.0}, {"dt": -0.01}, {"chunk_size": 0}, {"backend": "cuda"}):
        with pytest.raises(ValueError):
            BarrierConfig(**kwargs)
    # the same rules when a file builds it
    with pytest.raises(RacbfError, match="src: barrier: chunk_size must be ≥ 1"):
        config_from_mapping(VerdictConfig, {"barrier": {"chunk_size": 0}}, "src")


def test_replace_from_mapping_overrides_only_the_named_keys():
    base = FilterConfig(alpha=0.9, barrier=BarrierConfig(horizon=2.0, d_min=0.2))
    got = replace_from_mapping(base, {"barrier": {"d_min": 0.3}, "solver": "osqp"}, "--set")
    assert got.barrier == BarrierConfig(horizon=2.0, d_min=0.3)
    assert (got.alpha, got.solver, got.mode) == (0.9, "osqp", base.mode)
    whole = replace_from_mapping(base, {"barrier": BarrierConfig()}, "--set")
    assert whole.barrier == BarrierConfig()
    for mapping, message in (
        (
            {"barrier": {"d_min": math.inf}},
            "--set: 'barrier.d_min': must be a finite number, got inf",
        ),
        ({"alpha": -1.0}, "--set: alpha and slack_penalty must be > 0"),
        ({"barrier": {"horizonn": 1}}, "--set: unknown key 'barrier.horizonn'"),
        ({"alpha": "1"}, "--set: 'alpha': expected float, got '1'"),
    ):
        with pytest.raises(RacbfError) as err:
            replace_from_mapping(base, mapping, "--set")
        assert str(err.value).startswith(message)


def test_file_errors(tmp_path):
    with pytest.raises(RacbfError, match="config file not found"):
        load_config(RssConfig, tmp_path / "nope.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(RacbfError, match="bin.yaml: not a readable YAML file"):
        load_config(RssConfig, tmp_path / "bin.yaml")
    (tmp_path / "code.yaml").write_text("!!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(RacbfError, match="code.yaml: not a readable YAML file"):
        load_config(RssConfig, tmp_path / "code.yaml")
    with pytest.raises(TypeError):
        config_to_mapping(RssConfig)


def test_non_finite_defaults_are_refused_too():
    @dataclass(frozen=True)
    class Unbounded:
        limit: float = math.inf

    with pytest.raises(RacbfError) as err:
        config_from_mapping(Unbounded, {}, "defaults.yaml")
    assert str(err.value) == "defaults.yaml: 'limit': must be a finite number, got inf"
    assert config_from_mapping(Unbounded, {"limit": 3.0}, "defaults.yaml").limit == 3.0


def test_a_partial_nested_section_keeps_the_fields_own_default(tmp_path):
    """A file naming one key of ``filter`` keeps the evaluation's filter default (its cost is
    ``"acceleration"``, not FilterConfig's ``"input"``) for every other key."""
    from racbf.pipelines.evaluate import EVAL_COST, EvaluationConfig

    assert FilterConfig().cost != EVAL_COST  # the two defaults differ: the case at stake
    (tmp_path / "e.yaml").write_text("filter:\n  keep_braking: false\nworkers: 3\n")
    got = load_config(EvaluationConfig, tmp_path / "e.yaml")
    assert got.filter.cost == EVAL_COST == "acceleration"
    assert (got.filter.keep_braking, got.workers) == (False, 3)
    assert got.filter.road == EvaluationConfig().filter.road
    # a full config read back is the config (what every run writes to OUT/config.yaml)
    (tmp_path / "full.yaml").write_text(config_to_yaml(got))
    assert load_config(EvaluationConfig, tmp_path / "full.yaml") == got
    (tmp_path / "bad.yaml").write_text("filter:\n  keep_brakin: false\n")
    with pytest.raises(RacbfError, match="bad.yaml: unknown key 'filter.keep_brakin'"):
        load_config(EvaluationConfig, tmp_path / "bad.yaml")


def billion_laughs(levels: int = 9) -> str:
    """The classic alias bomb: ``levels`` lists of nine aliases of the one before (9**levels
    strings once expanded) in a few hundred bytes."""
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    names = "abcdefghijklmnopqrstuvwxyz"
    for k in range(1, levels):
        lines.append(f"{names[k]}: &{names[k]} [{', '.join([f'*{names[k - 1]}'] * 9)}]")
    lines.append(f"alpha: *{names[levels - 1]}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (billion_laughs(), "its aliases expand to more than 100000 nodes"),
        ("alpha: " + "[" * 20_000 + "]" * 20_000 + "\n", "nested deeper than 64 levels"),
        ("a: &a [1, *a]\n", "an alias refers to a node that contains it"),
        ("alpha: " + "x" * (1 << 20) + "\n", "larger than the 1048576 bytes a config file"),
    ],
    ids=["alias-bomb", "deep", "recursive-alias", "oversized"],
)
def test_hostile_yaml_is_one_line_refused_within_bounds(tmp_path, text, message):
    file = tmp_path / "hostile.yaml"
    file.write_text(text)
    with pytest.raises(RacbfError) as err:
        load_config(FilterConfig, file)
    assert str(err.value).startswith(f"{file}: ")
    assert message in str(err.value)
    assert "\n" not in str(err.value) and len(str(err.value)) < 500


def test_aliases_within_the_bound_and_merge_keys_still_work(tmp_path):
    file = tmp_path / "merge.yaml"
    file.write_text(
        "base: &base {horizon: 2.0, d_min: 0.5}\nalpha: 1.5\nx: {<<: *base, d_min: 0.7}\n"
    )
    data = read_yaml(file)
    assert data["x"] == {"horizon": 2.0, "d_min": 0.7}
    file.write_text(billion_laughs(levels=4))  # 9**4 strings in alpha and in d: within bounds
    assert len(read_yaml(file)["alpha"]) == 9


def test_error_lines_never_render_a_huge_value_whole(tmp_path):
    """A wrong-typed value of 10**5 elements is shown as a bounded repr."""
    file = tmp_path / "list.yaml"
    file.write_text("alpha: &l [" + ", ".join(["1"] * 30_000) + "]\n")
    with pytest.raises(RacbfError) as err:
        load_config(FilterConfig, file)
    assert str(err.value).startswith(f"{file}: 'alpha': expected float, got [1, 1, 1")
    assert len(str(err.value)) < 200
    deep = [[[[[[list(range(10**5))]]]]]]
    assert _show(deep) == "[[[...]]]"


def test_only_regular_files_are_read(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)  # reading it would block for ever
    for path in (fifo, Path("/dev/zero"), tmp_path):
        with pytest.raises(RacbfError) as err:
            load_config(FilterConfig, path)
        assert str(err.value) == f"{path}: not a regular file"
