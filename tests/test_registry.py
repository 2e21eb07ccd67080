"""Registries (frontends, passes, models, tasks, planners) and entry-point plugins, with the
tiny in-repo plugin packages of tests/plugins/.

Each plugin directory holds a module and a ``*.dist-info`` (METADATA, entry_points.txt):
putting the directory on ``sys.path`` makes ``importlib.metadata`` see an installed
distribution, so discovery is tested for real without pip.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

import nn2mip
import nn2mip.registry as registries
from nn2mip.errors import RegistryError
from nn2mip.frontends import registry
from nn2mip.registry import DISABLE_ENV, Registry

PLUGINS = Path(__file__).parent / "plugins"
ALL = (registries.frontends, registries.passes, registries.models, registries.tasks, registries.planners)


@pytest.fixture
def plugins(monkeypatch):
    """``plugins("toy", ...)`` puts those plugin dirs on sys.path and makes the registries reload."""
    monkeypatch.delenv(DISABLE_ENV, raising=False)

    def add(*names):
        for n in names:
            monkeypatch.syspath_prepend(str(PLUGINS / n))
        for reg in ALL:
            reg.reset_plugins()

    yield add
    for reg in ALL:  # sys.path is restored by monkeypatch right after
        reg.reset_plugins()
    for mod in ("nn2mip_toy_plugin", "nn2mip_toy_dup", "nn2mip_toy_broken"):
        sys.modules.pop(mod, None)


def test_builtins_are_registered():
    names = registry.names()
    for n in ("nn2mip_module", "torch_sequential", "torch_export"):
        assert n in names
    assert registry.origin("torch_export") == "nn2mip"


def test_plugin_frontend_is_discovered_and_lowers_its_model(plugins):
    assert "toy" not in registry
    plugins("toy")
    assert "toy" in registry
    assert "nn2mip-toy-plugin 0.1" in registry.origin("toy")
    toy = sys.modules["nn2mip_toy_plugin"]
    rng = np.random.default_rng(0)
    model = toy.ToyAffine(rng.normal(size=(3, 2)), rng.normal(size=3))
    assert nn2mip.lowering.find_frontend(model).name == "toy"
    g = nn2mip.lower(model, input_bounds=(-1, 1), passes=None)
    X = rng.uniform(-1, 1, size=(50, 2))
    np.testing.assert_allclose(g.evaluate(X), model(X), rtol=1e-12, atol=1e-12)
    # built-ins keep priority: they are tried first
    assert registry.names().index("toy") > registry.names().index("torch_export")


def test_plugin_is_gone_after_reset(plugins):
    plugins("toy")
    assert "toy" in registry
    registry.reset_plugins()
    sys.path.remove(str(PLUGINS / "toy"))
    assert "toy" not in registry


def test_duplicate_plugin_names_name_both_providers(plugins):
    plugins("toy", "dup")
    with pytest.raises(RegistryError) as info:
        registry.names()
    msg = str(info.value)
    assert "duplicate frontend name 'toy'" in msg
    assert "nn2mip_toy_plugin" in msg and "nn2mip_toy_dup" in msg
    assert "nn2mip-toy-plugin" in msg and "nn2mip-toy-dup" in msg
    with pytest.raises(RegistryError):  # keeps failing, never half-loaded
        registry.get("torch_export")


def test_plugin_clashing_with_a_builtin_is_refused(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS / "toy"))
    reg = Registry("frontend", "nn2mip.frontends")
    reg.register("toy", object(), origin="nn2mip")
    with pytest.raises(RegistryError, match=r"provided by nn2mip and by entry point toy = nn2mip_toy_plugin"):
        reg.load_plugins()
    sys.modules.pop("nn2mip_toy_plugin", None)


def test_broken_plugin_gives_a_clear_error_and_can_be_skipped(plugins, monkeypatch):
    plugins("toy", "broken")
    with pytest.raises(RegistryError) as info:
        registry.names()
    msg = str(info.value)
    assert "nn2mip_toy_broken" in msg and "nn2mip-toy-broken" in msg
    assert "frobnicate" in msg  # the cause
    assert DISABLE_ENV in msg  # the way out
    monkeypatch.setenv(DISABLE_ENV, "broken")
    registry.reset_plugins()
    assert "toy" in registry and "broken" not in registry


def test_unknown_name_lists_known_ones():
    with pytest.raises(RegistryError, match="unknown frontend 'nope'; known: .*torch_sequential"):
        registry.get("nope")
    with pytest.raises(RegistryError, match="unknown frontend"):
        nn2mip.lower(object(), frontend="nope")


def test_fresh_registry_register_and_duplicates():
    reg = Registry("widget", "nn2mip.test-no-such-group")
    a, b = object(), object()
    reg.register("a", a, origin="pkg_one")
    reg.register("a", a, origin="pkg_one")  # the same object again is fine
    with pytest.raises(RegistryError, match="provided by pkg_one and by pkg_two"):
        reg.register("a", b, origin="pkg_two")
    assert reg.get("a") is a and reg.names() == ["a"]


def test_registry_reads_like_a_mapping_with_aliases():
    reg = Registry("widget", "nn2mip.test-no-such-group")
    a, b = object(), object()
    reg.register("a", a, aliases=("alpha",))
    reg.register("b", b)
    assert reg["alpha"] is a and reg.get("a") is a and reg.resolve("alpha") == "a"
    assert "alpha" in reg and list(reg) == ["a", "b"] and len(reg) == 2 and reg.items() == [("a", a), ("b", b)]
    with pytest.raises(RegistryError, match="duplicate widget name 'alpha'"):
        reg.register("alpha", b, origin="pkg_two")
    with pytest.raises(RegistryError, match="'b' .* is taken"):
        reg.register("c", b, aliases=("b",))
    with pytest.raises(KeyError, match="unknown widget 'z'; known: a, b"):  # a RegistryError is a KeyError
        reg["z"]


def test_every_registry_refuses_duplicates_and_lists_known_names():
    from nn2mip.control.sampling import MPPI
    from nn2mip.envs.registry import TaskSpec
    from nn2mip.passes import StableRelu

    class Other:
        pass

    clashes = {registries.frontends: ("torch_export", nn2mip.frontends.torch_sequential),
               registries.passes: ("stable_relu", type("OtherRelu", (StableRelu,), {})),
               registries.models: ("DynamicsMLP", Other),
               registries.tasks: ("push_t", TaskSpec("push_t", "x:Y", 1, 1, 1)),
               registries.planners: ("mip", MPPI)}
    for reg, (name, obj) in clashes.items():
        assert name in reg.names(), reg
        with pytest.raises(RegistryError, match=f"duplicate {reg.kind} name {name!r}"):
            reg.register(name, obj, origin="someone_else")
        with pytest.raises(RegistryError, match=f"unknown {reg.kind} 'nope'; known: .*{name}"):
            reg.get("nope")
    assert registries.passes.get("stable_relu") is StableRelu  # the clash left the registry as it was


def test_registries_check_what_they_hold():
    with pytest.raises(RegistryError, match="lacks accepts, lower"):
        registries.frontends.register("half", type("Half", (), {"name": "half"}), origin="pkg")
    with pytest.raises(RegistryError, match="subclass of nn2mip.pipeline.Pass"):
        registries.passes.register("not_a_pass", object, origin="pkg")
    with pytest.raises(RegistryError, match="name attribute is 'stable_relu'"):
        registries.passes.register("relu_again", nn2mip.passes.StableRelu, origin="pkg")
    with pytest.raises(RegistryError, match="TaskSpec"):
        registries.tasks.register("push_u", "nn2mip.envs.push_t:PushTEnv", origin="pkg")
    for reg, name in ((registries.frontends, "half"), (registries.passes, "not_a_pass"),
                      (registries.tasks, "push_u")):
        assert name not in reg


def test_tasks_and_planners_use_the_registry():
    from nn2mip.control import PLANNERS
    from nn2mip.envs import TASKS, spec, task_names

    assert TASKS is registries.tasks and PLANNERS is registries.planners
    assert spec("pushing") is TASKS["push_t"] and "pushing" not in task_names()
    assert {"mip", "mppi", "cem", "gd", "random"} <= set(PLANNERS)
    with pytest.raises(RegistryError, match="unknown task 'pwa'; known: .*not an environment"):
        spec("pwa")


def test_plugin_pass_planner_and_task_are_usable_by_name(plugins):
    from nn2mip.control.factory import make_planner, planner_setup
    from nn2mip.envs import spec
    from nn2mip.pipeline import build_pipeline

    assert "toy_mark" not in registries.passes
    plugins("toy")
    toy = importlib.import_module("nn2mip_toy_plugin")
    assert "nn2mip-toy-plugin 0.1" in registries.passes.origin("toy_mark")
    assert build_pipeline("toy_mark(tag='seen'),interval_bounds") == [toy.ToyMark(tag="seen"),
                                                                     nn2mip.passes.IntervalBounds()]
    model = toy.ToyAffine(np.eye(2), np.zeros(2))
    g = nn2mip.lower(model, input_bounds=(-1, 1), passes="toy_mark,interval_bounds")
    assert g.meta["toy_mark"] == 2  # a round that set bounds, then a round without change: the fixpoint
    assert g.summary().unbounded_relu == 0  # interval_bounds ran too

    p = make_planner("toy_zero", None, planner_setup({"obs_dim": 2, "action_dim": 3}), horizon=4,
                     time_limit=0.5)
    assert isinstance(p, toy.ToyZeroPlanner) and p.plan(None, None).shape == (4, 3) and p.time_budget == 0.5
    assert spec("toy_push").transitions == 123 and "toy_push" in nn2mip.envs.task_names()


def test_duplicate_plugin_pass_is_refused_naming_both(plugins):
    plugins("toy", "dup")
    with pytest.raises(RegistryError, match="duplicate pass name 'toy_mark'.*nn2mip-toy-(plugin|dup).*"
                                            "nn2mip-toy-(plugin|dup)"):
        nn2mip.pipeline.build_pipeline("stable_relu")
