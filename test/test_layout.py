"""The package's layout holds: each layer imports only from the layers below it, and the heavy
or hardware libraries stay in the one module that owns them (docs/design.md, Layout)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "microrobot_control"

# What each top-level unit (subpackage or module) may import from the package. Lowest first;
# an edge added here is a design change, made on purpose.
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "config": {"errors"},
    "model": set(),
    "kernels": set(),
    "interface": set(),
    "world": {"errors", "config", "model", "kernels"},
    "control": {"errors", "config", "model", "kernels", "world"},
    "actuation": {"errors", "config"},
    "live": {"errors"},
    "hosts": {"errors"},  # the link model and its switch: the network, no ROS
    "teleop": {"errors", "kernels", "world"},
    "bags": {"errors", "interface", "world"},
    "experiments": {
        "errors", "config", "model", "kernels", "world", "control", "actuation", "bags",
    },
    "ros": {"errors", "config", "interface", "world", "control", "bags"},  # control: gains schema
    "cli": {"errors", "config", "world", "control", "actuation", "bags", "experiments"},
    "nodes": {
        "errors", "config", "interface", "world", "control", "actuation", "live", "teleop",
        "bags", "experiments", "ros",
    },
}  # fmt: skip

ROS_PACKAGES = {
    "rclpy", "builtin_interfaces", "rcl_interfaces", "rosgraph_msgs", "std_msgs", "std_srvs",
    "geometry_msgs", "nav_msgs", "sensor_msgs", "trajectory_msgs", "diagnostic_msgs",
    "visualization_msgs", "lifecycle_msgs",
}  # fmt: skip
# library -> the only files that may import it
CONFINED = {
    "cvxpy": {"control/synthesis.py"},
    "magpylib": {"actuation/coils.py"},
    "pyftdi": {"teleop/falcon/transport.py"},
    "numba": {"kernels.py"},
}


def _unit(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    return parts[0] if len(parts) > 1 else parts[0].removesuffix(".py")


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """The package units and the outside top-level packages ``path`` imports (lazily too)."""
    package = ".".join(("microrobot_control", *path.relative_to(PACKAGE).parts[:-1]))
    own, outside = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module == "microrobot_control":
                names = [f"microrobot_control.{alias.name}" for alias in node.names]
            else:
                names = [module]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "microrobot_control":
                if len(parts) > 1 and parts[1] != "__version__":
                    own.add(parts[1])
            else:
                outside.add(parts[0])
    return own, outside


FILES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_unit_has_a_place_in_the_layers() -> None:
    units = {_unit(p) for p in FILES}
    assert units == set(ALLOWED), f"units without a layer: {units ^ set(ALLOWED)}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_module_imports_only_from_the_layers_below(path: Path) -> None:
    unit = _unit(path)
    own, outside = _imports(path)
    assert own - {unit} <= ALLOWED[unit], f"{unit} may not import {own - {unit} - ALLOWED[unit]}"
    if unit not in ("ros", "nodes"):
        assert not outside & ROS_PACKAGES, f"rclpy-free layer imports {outside & ROS_PACKAGES}"
    where = str(path.relative_to(PACKAGE))
    for library, owners in CONFINED.items():
        if library in outside:
            assert where in owners, f"{library} is imported in {where}, only in {owners}"


def test_the_layers_have_no_cycle() -> None:
    seen: dict[str, int] = {}

    def visit(unit: str, stack: tuple[str, ...]) -> None:
        assert unit not in stack, f"cycle: {' -> '.join((*stack, unit))}"
        if seen.get(unit):
            return
        for below in ALLOWED[unit]:
            visit(below, (*stack, unit))
        seen[unit] = 1

    for unit in ALLOWED:
        visit(unit, ())
