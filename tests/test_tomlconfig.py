"""The one TOML loader (dino_explorer/companion/tomlconfig.py) on a schema of its own: every rule it promises."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.tomlconfig import Where, build, leaf_keys, override, rng


@dataclass(frozen=True)
class Inner:
    span: tuple[float, float] = field(metadata=rng(0.0, 10.0))  # required: no default
    kind: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    inner: Inner  # a required sub-table
    n: int = field(default=3, metadata=rng(1, 5))
    x: float = field(default=0.5, metadata=rng(0.0, None))
    ids: tuple[int, ...] = field(default=(), metadata=rng(1, 255))
    note: str = field(default="-", metadata={"internal": True})

    def __post_init__(self) -> None:
        if self.n == 4:
            raise ValueError("n = 4 is reserved")


def _err(data: object, env: dict[str, str] | None = None) -> str:
    if isinstance(data, dict) and "inner" not in data:
        data = {"inner": {"span": [1, 2]}, **data}
    with pytest.raises(UserError) as err:
        build(Outer, data, Where("f.toml"), env=env, env_prefix="P_")
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_values_defaults_and_types() -> None:
    got = build(Outer, {"n": 2, "x": 7, "ids": [1, 255], "inner": {"span": [0, 10]}}, Where("f.toml"))
    assert got == Outer(n=2, x=7.0, ids=(1, 255), inner=Inner((0.0, 10.0), "a"))
    assert isinstance(got.x, float) and isinstance(got.inner.span[0], float)  # TOML ints for floats


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"m": 1}, "f.toml: unknown key 'm'; valid keys: inner, n, x, ids"),
        ({"inner": {"span": [1, 2], "size": 1}}, "f.toml: unknown key 'inner.size'; valid keys: span, kind"),
        ({"inner": {}}, "f.toml: inner.span: missing key"),
        ({"inner": 5}, "f.toml: inner must be a table, got 5"),
        ({"n": 6}, "f.toml: n = 6 is out of range [1, 5]"),
        ({"n": True}, "f.toml: n = True must be an integer"),
        ({"x": -1}, "f.toml: x = -1.0 is out of range [0.0, None]"),
        ({"x": float("inf")}, "f.toml: x = inf must be a finite number"),
        ({"x": "1"}, "f.toml: x = '1' must be a number"),
        ({"ids": [1, 0]}, "f.toml: ids = [1, 0] is out of range [1, 255]"),
        ({"ids": [1, 2.5]}, "f.toml: ids[1] = 2.5 must be an integer"),
        ({"ids": 3}, "f.toml: ids = 3 must be a list"),
        ({"inner": {"span": [3, 1]}}, "f.toml: inner.span = [3, 1]: min is larger than max"),
        ({"inner": {"span": [1, 11]}}, "f.toml: inner.span = [1.0, 11.0] is out of range [0.0, 10.0]"),
        ({"inner": {"span": [1]}}, "f.toml: inner.span = [1] must be a [min, max] pair of numbers"),
        ({"inner": {"span": [1, 2], "kind": "c"}}, "f.toml: inner.kind = 'c' is not valid; choose one of 'a', 'b'"),
        ({"n": 4}, "f.toml: <top level>: n = 4 is reserved"),
        ({"note": "x"}, "f.toml: unknown key 'note'; valid keys: inner, n, x, ids"),
        ([], "f.toml: <top level> must be a table, got []"),
    ],
)
def test_each_problem_is_one_line_naming_the_key(data: object, message: str) -> None:
    assert _err(data) == message


def test_section_style_names_the_table_like_toml() -> None:
    with pytest.raises(UserError) as err:
        build(Inner, {"span": [5, 1]}, Where("c.toml", "section"), ("models",))
    assert str(err.value) == "c.toml [models].span = [5, 1]: min is larger than max"
    with pytest.raises(UserError) as err:
        build(Inner, {"spam": 1}, Where("c.toml", "section"), ("models",))
    assert str(err.value) == "c.toml [models]: unknown key 'spam'; valid keys: span, kind"


def test_environment_overrides_win_and_are_checked() -> None:
    env = {"P_N": "5", "P_IDS": "7, 8", "P_INNER_SPAN": "2,3", "P_INNER_KIND": "b"}
    got = build(Outer, {"n": 1, "inner": {"span": [0, 1]}}, Where("f.toml"), env=env, env_prefix="P_")
    assert (got.n, got.ids, got.inner) == (5, (7, 8), Inner((2.0, 3.0), "b"))
    assert _err({}, env={"P_N": "0"}) == "P_N = 0 is out of range [1, 5]"
    assert _err({}, env={"P_X": "many"}) == "P_X = 'many' must be a number"
    assert _err({}, env={"P_INNER_SPAN": "4,1"}) == "P_INNER_SPAN = [4.0, 1.0]: min is larger than max"


def test_leaf_keys_skip_internal_fields() -> None:
    assert leaf_keys(Outer) == ["inner.span", "inner.kind", "n", "x", "ids"]


def test_override_checks_the_field_and_names_the_flag() -> None:
    base = Outer(Inner((1.0, 2.0)))
    assert override(base, "n", 5, "--n") == Outer(Inner((1.0, 2.0)), n=5)
    assert override(base, "inner.span", (0, 4), "--span").inner == Inner((0.0, 4.0))
    assert base.n == 3  # frozen: a new tree
    for key, value, message in [
        ("n", 0, "--n = 0 is out of range [1, 5]"),
        ("n", 2.5, "--n = 2.5 must be an integer"),
        ("n", 4, "--n: n = 4 is reserved"),
        ("x", float("nan"), "--x = nan must be a finite number"),
        ("inner.span", (3, 1), "--span = [3, 1]: min is larger than max"),
        ("inner.kind", "z", "--kind = 'z' is not valid; choose one of 'a', 'b'"),
    ]:
        with pytest.raises(UserError) as err:
            override(base, key, value, message.split(" ")[0].rstrip(":"))
        assert str(err.value) == message
    with pytest.raises(KeyError):
        override(base, "inner.nope", 1, "--nope")


def test_replay_rate_flag_takes_the_config_fields_bounds() -> None:
    from dino_explorer.companion.config import Config
    from dino_explorer.companion.replay import with_rate

    assert with_rate(Config(), 2).analysis.rate_hz == 2.0 and with_rate(Config(), None) == Config()
    for bad, message in [(61, "--rate = 61.0 is out of range [0.5, 60.0]"), (0.4, "out of range [0.5, 60.0]")]:
        with pytest.raises(UserError, match=re.escape(message)):
            with_rate(Config(), bad)
