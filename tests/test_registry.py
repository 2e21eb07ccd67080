"""Registries and entry-point plugins, with the tiny in-repo plugin packages of tests/plugins/.

Each plugin directory holds a module and a ``*.dist-info`` (METADATA, entry_points.txt):
putting the directory on ``sys.path`` makes ``importlib.metadata`` see an installed
distribution, so discovery is tested for real without pip.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import nn2mip
from nn2mip.errors import RegistryError
from nn2mip.frontends import registry
from nn2mip.registry import DISABLE_ENV, Registry

PLUGINS = Path(__file__).parent / "plugins"


@pytest.fixture
def plugins(monkeypatch):
    """``plugins("toy", ...)`` puts those plugin dirs on sys.path and makes the registry reload."""
    monkeypatch.delenv(DISABLE_ENV, raising=False)

    def add(*names):
        for n in names:
            monkeypatch.syspath_prepend(str(PLUGINS / n))
        registry.reset_plugins()

    yield add
    registry.reset_plugins()  # sys.path is restored by monkeypatch right after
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
