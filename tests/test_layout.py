"""The package's layout keeps its promises: no import cycles, one contract every model keeps.

The import graph is read from the source (every ``import`` statement, also those inside
functions: a lazy import that imports its importer back is still a cycle, it only fails later
and depending on the order of first use).
"""

from __future__ import annotations

import ast
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import flm_exu
from flm_exu import BangBang, LinkParams, simulate
from flm_exu.models import base, registry

PACKAGE = Path(flm_exu.__file__).parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")
            if "studies" not in p.relative_to(PACKAGE).parts}


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    """The package modules ``name`` imports, anywhere in its source."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = name.split(".")
                if not is_package:
                    base_parts = base_parts[:-1]
                base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                origin = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            submodules = [f"{origin}.{alias.name}" for alias in node.names
                          if f"{origin}.{alias.name}" in modules]
            # `from pkg import submodule` needs only the submodule (the package's __init__
            # runs first anyway); any other name is read from the package's __init__
            names_from_origin = len(submodules) < len(node.names)
            targets = submodules + ([origin] if names_from_origin else [])
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def _cycle(graph: dict) -> list | None:
    """One cycle of ``graph`` (a list of module names), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_no_import_cycles():
    """Counting imports inside functions; the top-level ``flm_exu`` (which only re-exports
    the public names) and the study scripts (data) apart."""
    modules = _modules()
    graph = {name: _imports(name, path, modules) - {"flm_exu"}
             for name, path in modules.items() if name != "flm_exu"}
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("name", sorted(registry.MODELS))
def test_every_model_keeps_the_contract(name):
    """Each registered model is a ``Model`` with every abstract step, its settings a
    dataclass whose defaults are valid, and the run's frame its base class's."""
    model = registry.get_model(name).load()
    assert isinstance(model, base.Model) and model.name == name
    assert not getattr(type(model), "__abstractmethods__", None)
    assert dataclasses.is_dataclass(model.Settings)
    model.Settings()
    assert type(model).simulate is base.Model.simulate, \
        f"{name} overrides the frame every model's run follows"


def test_a_new_model_is_a_class_and_one_registry_line(monkeypatch, tmp_path):
    """The contract's promise: a model is a ``Model`` subclass and one registry entry; the
    rest of the package (simulate, its checks, linearize's refusal) then serves it."""
    source = tmp_path / "toy_model.py"
    source.write_text('''
from dataclasses import dataclass

import numpy as np

from flm_exu.checks.validity import ValidityLimits
from flm_exu.models.base import Model
from flm_exu.results import EnergyRecord, SimulationResult


@dataclass(frozen=True)
class ToySettings:
    output_step: float = 1e-2


@dataclass(frozen=True)
class Plan:
    params: object
    drive: object
    times: np.ndarray


class Toy(Model):
    """A rigid link: J theta'' = u (the rigid-body limit of every model)."""

    name, description, Settings = "toy", "rigid link", ToySettings

    def build(self, params, drive, t_end, settings):
        n = int(round(t_end / settings.output_step))
        return Plan(params, drive, np.linspace(0.0, t_end, n + 1))

    def run(self, plan):
        t, J = plan.times, plan.params.rigid_inertia
        u = np.array([plan.drive.torque(x) for x in t])
        # trapezoidal rule on the rate and the angle
        rate = np.concatenate(([0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) * np.diff(t)))) / J
        angle = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
        zero = np.zeros_like(t)
        kinetic = 0.5 * J * rate**2
        energy = EnergyRecord(kinetic=kinetic, strain=zero, joint=zero, dissipated=zero,
                              input_work=kinetic.copy())
        L = plan.params.length
        tip = np.column_stack((L * np.cos(angle), L * np.sin(angle)))
        return SimulationResult(model="toy", t=t, hub_angle=angle, hub_rate=rate,
                                rotor_angle=angle, tip_deflection=zero, tip_position=tip,
                                hub_torque=u, energy=energy, success=True, message="ok")

    def validity_limits(self, plan, result):
        return ValidityLimits(max_deflection=None, max_energy_residual=1e-2, owner="Toy",
                              range_advice="", residual_advice="", divergence_advice="")

    def natural_frequencies(self, params, n, settings):
        return np.full(n, np.inf)
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(registry.MODELS, "toy",
                        registry.ModelEntry("toy", "toy_model", "Toy", "rigid link"))
    try:
        p = LinkParams.from_preset("paper_table1")
        r = simulate("toy", p, BangBang(), 1.0)
        assert r.success and r.model == "toy" and r.wall_time > 0
        # BangBang: +u for t_end/2, then -u: the rigid link comes back to rest
        assert abs(r.hub_rate[-1]) < 1e-12 * np.max(np.abs(r.hub_rate))
        with pytest.raises(base.HookMissing, match="'toy' model has no linear plant"):
            flm_exu.linearize("toy", p)
        with pytest.raises(ValueError, match="unknown model 'toi'"):
            simulate("toi", p, BangBang(), 1.0)
        # the shipped studies name their models: a new one does not change their reports
        from flm_exu.study import available_studies, load_study

        for name in available_studies():
            assert all(case.model != "toy" for case in load_study(name).cases(coarse=True))
    finally:
        registry._INSTANCES.pop(("toy_model", "Toy"), None)
        sys.modules.pop("toy_model", None)


def test_a_study_without_a_model_list_runs_every_registered_model(tmp_path, monkeypatch):
    from flm_exu.study import StudyError, load_study_file

    (tmp_path / "mine.py").write_text("def report(study, run, out, coarse=False):\n    return []\n")
    definition = tmp_path / "mine.toml"
    definition.write_text('[[groups]]\nname = "one"\nt_end = 0.1\n')
    monkeypatch.setitem(registry.MODELS, "toy", registry.MODELS["amm"])
    assert [c.model for c in load_study_file(definition).cases()] == list(registry.MODELS)
    definition.write_text('models = ["amm", "fem"]\n[[groups]]\nname = "one"\n')
    with pytest.raises(StudyError, match=r"study 'mine': models must be a non-empty list of"):
        load_study_file(definition).cases()


def test_every_package_ships_in_the_wheel():
    """pyproject.toml lists the packages (the studies folder is mapped into the package):
    a subpackage missing from the list would be missing from an installed wheel."""
    import tomllib

    pyproject = PACKAGE.parent / "pyproject.toml"
    if not pyproject.is_file():
        pytest.skip("not a source checkout")
    listed = set(tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["packages"])
    on_disk = {_module_name(init) for init in PACKAGE.rglob("__init__.py")}
    missing = sorted(on_disk - listed)
    assert not missing, (f"add {missing} to [tool.setuptools] packages in pyproject.toml "
                         f"(else a wheel leaves them out)")
