"""Which law a scenario's ``controller`` names: an entry of :data:`REGISTRY`, or
``MODULE:FACTORY``, a factory ``(scenario, station) -> System`` of one's own in a
Python module (a dotted module name importable from ``sys.path`` or from the
scenario file's folder, or a ``.py`` file path, relative to the scenario file).
Adding a built-in law = one module in this package plus one line below."""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path

from rcm_drake.control.laws.admittance import make_adaptive_law
from rcm_drake.control.laws.fixed_rcm import make_fixed_rcm_law
from rcm_drake.control.laws.hybrid.law import make_hybrid_law
from rcm_drake.control.laws.interface import LAW_SETTINGS
from rcm_drake.control.laws.oracle import make_oracle_law
from rcm_drake.core.checks import ScenarioError, bad
from rcm_drake.core.typed import load_typed, one_line

__all__ = ["REGISTRY", "is_reference", "absolute_reference", "resolve_law", "check_law_settings",
           "settings_schema"]

REGISTRY = {
    "adaptive": make_adaptive_law,  # the paper's projected admittance law
    "fixed_rcm": make_fixed_rcm_law,  # the classic fixed-RCM baseline
    "hybrid": make_hybrid_law,  # observer + feed-forward/correction + admittance (issue 10)
    "oracle": make_oracle_law,  # the trocar measured by a tracker (Sadeghian et al. 2019)
}

_ALLOWED = (" | ".join(REGISTRY) + ", or MODULE:FACTORY (a factory (scenario, station) -> System "
            "in a module importable from the Python path or the scenario's folder, or in a .py "
            "file relative to the scenario file)")


def is_reference(name: str) -> bool:
    """``MODULE:FACTORY`` rather than a registry name."""
    return isinstance(name, str) and ":" in name


def _split(name: str, where: str) -> tuple[str, str]:
    module, _, factory = name.rpartition(":")
    if not module or not factory.isidentifier():
        bad(where, name, _ALLOWED)
    return module, factory


def _is_file(module: str) -> bool:
    return module.endswith(".py") or "/" in module or "\\" in module


def absolute_reference(name: str, folder, where: str = "controller") -> str:
    """``name`` with a module relative to ``folder`` (the scenario file's) made an
    absolute file path, so the resolved scenario runs from anywhere: a ``.py`` path, or
    a dotted module name found as a file under ``folder``. Other names unchanged."""
    if not is_reference(name):
        return name
    module, factory = _split(name, where)
    if _is_file(module):
        path = Path(module)
        if not path.is_absolute():
            path = (Path(folder) / path).resolve()
        return f"{path}:{factory}"
    local = Path(folder) / (module.replace(".", "/") + ".py")
    return f"{local.resolve()}:{factory}" if local.is_file() else name


def _import_file(path: Path, where: str, name: str):
    if not path.is_file():
        raise ScenarioError(f"{where} = {name!r}: file {str(path)!r} not found; allowed: {_ALLOWED}")
    key = "rcm_drake_law_" + hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:12]
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - the user's module failed: say where, in one line
        del sys.modules[key]
        raise ScenarioError(f"{where} = {name!r}: importing {str(path)!r} failed: "
                            f"{type(e).__name__}: {one_line(e)}") from None
    return module


def resolve_law(name: str, where: str = "controller"):
    """The factory ``controller`` names (see the module docstring). Raises one
    ScenarioError naming ``where`` and what is allowed."""
    if not is_reference(name):
        if name not in REGISTRY:
            bad(where, name, _ALLOWED)
        return REGISTRY[name]
    module_name, factory_name = _split(name, where)
    if _is_file(module_name):
        module = _import_file(Path(module_name), where, name)
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as e:
            raise ScenarioError(f"{where} = {name!r}: module {module_name!r} cannot be imported "
                                f"({one_line(e)}); allowed: {_ALLOWED}") from None
    factory = getattr(module, factory_name, None)
    if not callable(factory):
        raise ScenarioError(f"{where} = {name!r}: module {module_name!r} has no callable "
                            f"{factory_name!r}; allowed: {_ALLOWED}")
    return factory


def settings_schema(factory):
    """The settings dataclass a factory declares (``declare_settings``), or None."""
    return getattr(factory, "settings_schema", None)


def check_law_settings(factory, scenario, where: str = LAW_SETTINGS):
    """Load and check the scenario's ``law_settings`` against what ``factory``
    declares; returns the settings object (None when it declares nothing: a law of
    one's own that loads them itself)."""
    schema = settings_schema(factory)
    if schema is None:
        return None
    settings = load_typed(schema, getattr(scenario, LAW_SETTINGS, None) or {}, where)
    validate = getattr(factory, "validate_settings", None)
    if validate is not None:
        validate(settings, where, scenario)
    return settings
