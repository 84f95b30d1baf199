"""Packaging: package.xml agrees with the code, and a colcon build installs what ROS needs."""

from __future__ import annotations

import ast
import os
import runpy
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
import setuptools

REPO = Path(__file__).resolve().parents[1]
PKG = "microrobot_control"
# What a colcon build of the package needs from the source tree (bags are large and optional).
SOURCE_ITEMS = ("package.xml", "setup.py", "setup.cfg", "resource", PKG, "config", "udev")
INTERFACE_KINDS = ("msg", "srv", "action")


def _package_xml() -> ET.Element:
    return ET.parse(REPO / "package.xml").getroot()


def _setup_kwargs(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Run setup.py with setuptools.setup replaced, and return what it would have been given."""
    captured: dict[str, Any] = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.chdir(REPO)
    runpy.run_path(str(REPO / "setup.py"), run_name="__main__")
    return captured


def _console_scripts(kwargs: dict[str, Any]) -> list[str]:
    entries = kwargs["entry_points"]["console_scripts"]
    return sorted(entry.split("=", 1)[0].strip() for entry in entries)


def _imported_ros_packages() -> set[str]:
    """ROS packages whose interfaces (or rclpy itself) the Python package imports."""
    found: set[str] = set()
    for path in sorted((REPO / PKG).rglob("*.py")) if (REPO / PKG).is_dir() else []:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            modules: list[str] = []
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                modules = [node.module]
                # `from std_msgs import msg`
                modules += [f"{node.module}.{a.name}" for a in node.names]
            for module in modules:
                parts = module.split(".")
                if len(parts) >= 2 and parts[1] in INTERFACE_KINDS:
                    found.add(parts[0])
                elif parts[0] == "rclpy":
                    found.add("rclpy")
    return found


def test_package_xml_format_and_build_type() -> None:
    root = _package_xml()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PKG
    assert root.findtext("export/build_type") == "ament_python"


def test_package_xml_matches_setup_py(monkeypatch: pytest.MonkeyPatch) -> None:
    root = _package_xml()
    kwargs = _setup_kwargs(monkeypatch)
    assert kwargs["name"] == root.findtext("name")
    assert kwargs["version"] == root.findtext("version")
    assert "microrobot" in _console_scripts(kwargs)


def test_every_imported_ros_package_is_an_exec_depend() -> None:
    root = _package_xml()
    exec_depends = {
        e.text.strip() for e in root.iter() if e.tag in ("exec_depend", "depend") and e.text
    }
    missing = sorted(_imported_ros_packages() - exec_depends)
    assert not missing, f"imported under {PKG}/ but not an exec_depend in package.xml: {missing}"


def _copy_source(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".venv", "out")
    for name in SOURCE_ITEMS:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore, symlinks=False)
        elif src.is_file():
            shutil.copy2(src, dest / name)


def _colcon_env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    # Nothing from an outer workspace or the user's colcon configuration.
    outer = ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_DEFAULTS_FILE")
    for var in outer:
        env.pop(var, None)
    env["COLCON_HOME"] = str(tmp_path / "colcon_home")
    # The build installs from the copied tree only: never from a package index.
    env["PIP_NO_INDEX"] = "1"
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


@pytest.mark.slow
def test_colcon_build_installs_ros_layout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "src" / PKG
    src.mkdir(parents=True)
    _copy_source(src)
    build, install, log = tmp_path / "build", tmp_path / "install", tmp_path / "log"
    # colcon-core's own entry function: `python -m colcon` does not exist.
    colcon = [
        sys.executable,
        "-c",
        "import sys; from colcon_core.command import main; sys.exit(main())",
    ]
    result = subprocess.run(
        [
            *colcon,
            "--log-base",
            str(log),
            "build",
            "--base-paths",
            str(src.parent),
            "--build-base",
            str(build),
            "--install-base",
            str(install),
            "--event-handlers",
            "console_cohesion+",
            "desktop_notification-",
        ],
        cwd=tmp_path,
        env=_colcon_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"

    prefix = install / PKG
    lib = prefix / "lib" / PKG
    for script in _console_scripts(_setup_kwargs(monkeypatch)):
        exe = lib / script
        assert exe.is_file(), f"console script {script!r} not installed in {lib}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"

    share = prefix / "share" / PKG
    assert (share / "package.xml").is_file()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    yamls = sorted(p.name for p in (REPO / "config").glob("*.yaml"))
    missing = [name for name in yamls if not (share / "config" / name).is_file()]
    assert not missing, f"config files not installed in {share / 'config'}: {missing}"
    assert (share / "udev" / "99-novint-falcon.rules").is_file()


def _canonical(name: str) -> str:
    from packaging.utils import canonicalize_name

    return canonicalize_name(name)


def _constraints() -> dict[str, str]:
    pins: dict[str, str] = {}
    for raw in (REPO / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        assert sep and version.strip(), f"constraints.txt: {raw!r} is not NAME==VERSION"
        pins[_canonical(name.strip())] = version.strip()
    return pins


def test_constraints_pin_every_dependency_direct_and_transitive() -> None:
    # Walk the requirements of the installed package (with its test extras) through the
    # installed distributions: every one reached must be pinned, whatever versions are here.
    from importlib import metadata

    from packaging.requirements import Requirement

    pins = _constraints()
    seen: set[str] = set()
    todo = [(PKG, ("test",))]
    while todo:
        name, extras = todo.pop()
        dist = metadata.distribution(name)
        for text in dist.requires or ():
            req = Requirement(text)
            env = [{"extra": e} for e in extras] or [{"extra": ""}]
            if req.marker is not None and not any(req.marker.evaluate(e) for e in env):
                continue
            key = _canonical(req.name)
            assert key in pins, f"constraints.txt does not pin {req.name} (needed by {name})"
            if key not in seen:
                seen.add(key)
                todo.append((req.name, tuple(req.extras)))
    assert len(seen) > 20
    assert _canonical(PKG) not in pins  # the package itself is installed from the checkout
