"""The driver registry: built-in names and entry points, lazy imports, and errors that name the cause."""

from __future__ import annotations

import ast
import sys
from importlib.metadata import EntryPoint
from pathlib import Path
from types import SimpleNamespace

import pytest

import drivers
from ftgrasp import registry
from ftgrasp.errors import DriverLoadError, DriverNotFound, ProfileError
from ftgrasp.hal import ROLES, DriverContext, Lifecycle
from tests.fixtures import fake_drivers
from tests.fixtures.fake_drivers import FakeArm, FakeFT, FakeFTOptions, FakeGripper

FAKE = "tests.fixtures.fake_drivers"


def _entry_points(*points: EntryPoint) -> object:
    def entry_points(*, group: str) -> list[EntryPoint]:
        return [p for p in points if p.group == group]
    return entry_points


def test_entry_point_drivers_are_found(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(drivers, "BUILTIN", {})
    monkeypatch.setattr(drivers, "entry_points", _entry_points(
        EntryPoint("acme-ft", f"{FAKE}:FakeFT", drivers.ENTRY_POINT_GROUP),
        EntryPoint("other-tool", f"{FAKE}:FakeArm", "some.other.group"),
    ))
    assert drivers.registered() == {"acme-ft": (f"{FAKE}:FakeFT", "entry point")}
    assert drivers.load("acme-ft", "ft") is FakeFT
    assert registry.driver_class("acme-ft", "ft") is FakeFT


def test_entry_point_origin_is_the_distribution(monkeypatch: pytest.MonkeyPatch) -> None:
    dist = SimpleNamespace(name="acme-drivers")
    point = SimpleNamespace(name="acme-arm", value=f"{FAKE}:FakeArm", dist=dist)
    monkeypatch.setattr(drivers, "BUILTIN", {})
    monkeypatch.setattr(drivers, "entry_points",
                        lambda *, group: [point] if group == "ftgrasp.drivers" else [])
    (info,) = drivers.describe()
    assert (info.name, info.role, info.origin, info.loadable, info.problem) == (
        "acme-arm", "arm", "acme-drivers", True, None)


def test_builtin_names_win_over_entry_points(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(drivers, "BUILTIN", {"fake-ft": f"{FAKE}:FakeFT"})
    monkeypatch.setattr(drivers, "_entry_point_targets", lambda: {
        "fake-ft": (f"{FAKE}:FakeArm", "impostor"), "extra": (f"{FAKE}:FakeGripper", "acme")})
    assert drivers.registered() == {"extra": (f"{FAKE}:FakeGripper", "acme"),
                                    "fake-ft": (f"{FAKE}:FakeFT", "built-in")}
    assert drivers.load("fake-ft") is FakeFT
    assert drivers.load("extra", "gripper") is FakeGripper


@pytest.mark.usefixtures("fake_registry")
def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(DriverNotFound) as info:
        drivers.load("robotiq-ft300", "ft")
    assert str(info.value) == ("unknown driver 'robotiq-ft300' for role 'ft'; "
                               "known: fake-arm, fake-ft, fake-gripper (see `ftgrasp drivers`)")
    assert info.value.exit_code == 2


def test_unknown_name_with_an_empty_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(drivers, "BUILTIN", {})
    monkeypatch.setattr(drivers, "_entry_point_targets", lambda: {})
    with pytest.raises(DriverNotFound, match=r"^unknown driver 'twin-ft'; known: none registered"):
        drivers.load("twin-ft")


@pytest.mark.usefixtures("fake_registry")
def test_role_mismatch_is_an_error() -> None:
    assert drivers.load("fake-arm", "arm") is FakeArm
    with pytest.raises(DriverLoadError) as info:
        drivers.load("fake-arm", "ft")
    assert str(info.value).startswith("driver 'fake-arm' is a 'arm' driver, not a 'ft' driver")
    assert "`ftgrasp drivers`" in str(info.value)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        (f"{fake_drivers.BROKEN_MODULE}:AcmeFT",
         f"driver 'acme': cannot import {fake_drivers.BROKEN_MODULE} "
         f"(ModuleNotFoundError: No module named '{fake_drivers.MISSING_VENDOR_MODULE}')"),
        ("tests.fixtures.no_such_module:AcmeFT",
         "driver 'acme': cannot import tests.fixtures.no_such_module "
         "(ModuleNotFoundError: No module named 'tests.fixtures.no_such_module')"),
        (f"{FAKE}:NotADriver", f"driver 'acme': {FAKE}:NotADriver is not an ftgrasp driver class"),
        (f"{FAKE}:TABLE", f"driver 'acme': {FAKE}:TABLE is not an ftgrasp driver class"),
    ],
)
def test_load_failure_names_module_and_cause(target: str, message: str,
                                             fake_registry: dict[str, str]) -> None:
    fake_registry["acme"] = target
    with pytest.raises(DriverLoadError) as info:
        drivers.load("acme", "ft")
    assert str(info.value) == message
    assert info.value.exit_code == 2


def test_import_failure_keeps_the_vendor_exception(fake_registry: dict[str, str]) -> None:
    fake_registry["acme"] = f"{fake_drivers.BROKEN_MODULE}:AcmeFT"
    with pytest.raises(DriverLoadError) as info:
        drivers.load("acme")
    assert isinstance(info.value.__cause__, ModuleNotFoundError)
    assert info.value.__cause__.name == fake_drivers.MISSING_VENDOR_MODULE


def test_describe_reports_each_driver(fake_registry: dict[str, str]) -> None:
    fake_registry["acme"] = f"{fake_drivers.BROKEN_MODULE}:AcmeFT"
    infos = {i.name: i for i in registry.describe()}
    assert sorted(infos) == ["acme", "fake-arm", "fake-ft", "fake-gripper"]
    ok = infos["fake-ft"]
    assert (ok.role, ok.loadable, ok.origin, ok.target) == ("ft", True, "built-in", f"{FAKE}:FakeFT")
    broken = infos["acme"]
    assert (broken.role, broken.loadable) == (None, False)
    assert broken.problem == (f"cannot import {fake_drivers.BROKEN_MODULE} (ModuleNotFoundError: "
                              f"No module named '{fake_drivers.MISSING_VENDOR_MODULE}')")


def test_modules_are_imported_only_when_asked_for(monkeypatch: pytest.MonkeyPatch,
                                                  fake_registry: dict[str, str]) -> None:
    module = "tests.fixtures.lazy_driver"
    monkeypatch.delitem(sys.modules, module, raising=False)
    fake_registry["lazy"] = f"{module}:LazyGripper"
    assert "lazy" in drivers.registered()
    drivers.load("fake-ft")
    assert module not in sys.modules
    assert drivers.load("lazy", "gripper").__name__ == "LazyGripper"
    assert module in sys.modules


@pytest.mark.usefixtures("fake_registry")
def test_build_validates_options_and_opens_nothing() -> None:
    context = DriverContext()
    ft = registry.build("ft", "fake-ft", {"rate": "250"}, context, "cell.yaml: drivers.ft.options")
    assert isinstance(ft, FakeFT) and isinstance(ft.options, FakeFTOptions)
    assert (ft.name, ft.options.rate, ft.options.port) == ("fake-ft", 250.0, "loop://")
    assert ft.context is context
    assert (ft.state, ft.calls) == (Lifecycle.UNCONFIGURED, [])


@pytest.mark.usefixtures("fake_registry")
def test_build_with_bad_options_is_a_profile_error() -> None:
    with pytest.raises(ProfileError) as info:
        registry.build("ft", "fake-ft", {"rate": 0, "prot": "x"}, DriverContext(),
                       "cell.yaml: drivers.ft.options")
    assert str(info.value).splitlines() == [  # an unknown key first: a misspelling is the likelier news
        "cell.yaml: drivers.ft.options: prot: unknown key; did you mean 'port'?",
        "cell.yaml: drivers.ft.options: rate: Input should be greater than 0 (got 0)",
    ]
    assert info.value.exit_code == 2


def test_ftgrasp_never_imports_drivers_by_name() -> None:
    # Design rule: the controller asks the registry; `drivers` imports ftgrasp, never the reverse.
    package = Path(registry.__file__).parent
    offenders = []
    for path in package.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            offenders += [f"{path.name}: {n}" for n in names if n == "drivers" or n.startswith("drivers.")]
    assert offenders == []


@pytest.mark.parametrize("name", sorted(drivers.BUILTIN))
def test_every_builtin_driver_loads_for_its_role(name: str) -> None:
    # The shipped table must not point at a module or class that is not there; a missing *vendor* package
    # is allowed (it is reported by `ftgrasp drivers`), so only DriverLoadErrors caused by ImportError pass.
    try:
        cls = drivers.load(name)
    except DriverLoadError as exc:
        assert isinstance(exc.__cause__, ImportError), exc
        assert not str(getattr(exc.__cause__, "name", "")).startswith(("drivers", "ftgrasp")), exc
        return
    assert cls.role in ROLES
    assert drivers.load(name, cls.role) is cls
