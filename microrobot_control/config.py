"""Loading and validating the robot, scenario and design YAML files.

Every error names the file and the dotted key. Physical constants are entered once, as measured
(Table 1 of the paper); every derived quantity (volume, density, a, b, gradient limit) is
computed here, never typed into a file.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import ConfigError

AXES = ("x", "y", "z")

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


def config_path(name: str) -> Path:
    """Path of a bundled config file, from the source tree or the installed share/ folder."""
    candidates = [CONFIG_DIR / name]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("microrobot_control")) / "config" / name)
    except Exception:  # noqa: BLE001 - no ament index outside a ROS workspace
        pass
    import sys

    candidates.append(Path(sys.prefix) / "share" / "microrobot_control" / "config" / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return candidates[0]


class _Loader(yaml.SafeLoader):
    """Safe loader that reads ``1e-3`` and ``1.95e6`` as floats (YAML 1.2), not as strings."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    """Parse YAML text with the package's loader (floats as in YAML 1.2)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping, with a one-line error for a missing or malformed file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found", path=str(path)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc.strerror})", path=str(path)) from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"malformed YAML{where}", path=str(path)) from None
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping at the top level", path=str(path))
    return data


def number_list(value: Any, path: str, key: str, length: int | None = None) -> np.ndarray:
    """``value`` as a finite float array: a list of numbers (of ``length`` if given); else a
    ConfigError naming ``path`` and ``key``."""
    if (
        not isinstance(value, (list, tuple))
        or (length is not None and len(value) != length)
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
    ):
        what = f"a list of {length} numbers" if length is not None else "a list of numbers"
        raise ConfigError(f"expected {what}, got {value!r}", path=path, key=key)
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ConfigError("must be finite", path=path, key=key)
    return array


class _Reader:
    """Typed access to a nested mapping that reports the file and the dotted key on error."""

    def __init__(self, data: Mapping[str, Any], path: str, prefix: str = "") -> None:
        self.data = data
        self.path = path
        self.prefix = prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def has(self, key: str) -> bool:
        return key in self.data

    def section(self, key: str) -> _Reader:
        value = self.data.get(key)
        if value is None:
            raise ConfigError("missing section", path=self.path, key=self._key(key))
        if not isinstance(value, dict):
            raise ConfigError("expected a mapping", path=self.path, key=self._key(key))
        return _Reader(value, self.path, f"{self._key(key)}.")

    def raw(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise ConfigError("missing key", path=self.path, key=self._key(key))
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = ...,
        *,
        positive: bool = False,
        nonnegative: bool = False,
    ) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                f"expected a number, got {value!r}", path=self.path, key=self._key(key)
            )
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError("must be finite", path=self.path, key=self._key(key))
        if positive and value <= 0.0:
            raise ConfigError(
                f"must be positive, got {value:g}", path=self.path, key=self._key(key)
            )
        if nonnegative and value < 0.0:
            raise ConfigError(
                f"must be non-negative, got {value:g}", path=self.path, key=self._key(key)
            )
        return value

    def string(self, key: str, default: Any = ...) -> str:
        """A non-empty string."""
        value = self.raw(key, default)
        if not isinstance(value, str) or not value:
            raise ConfigError(
                f"expected a non-empty string, got {value!r}", path=self.path, key=self._key(key)
            )
        return value

    def mappings(self, key: str, what: str, *, at_least: int = 1) -> list[_Reader]:
        """A list of at least ``at_least`` mappings (``what``: its items, for the message),
        one reader each, keyed ``key[i].``."""
        raw = self.raw(key)
        if not isinstance(raw, list) or len(raw) < at_least:
            raise ConfigError(
                f"expected a non-empty list of {what}", path=self.path, key=self._key(key)
            )
        readers = []
        for i, item in enumerate(raw):
            item_key = f"{self._key(key)}[{i}]"
            if not isinstance(item, dict):
                raise ConfigError("expected a mapping", path=self.path, key=item_key)
            readers.append(_Reader(item, self.path, item_key + "."))
        return readers

    def named(
        self, key: str, what: str, read: Callable[[_Reader], Any]
    ) -> tuple[list[Any], dict[str, str]]:
        """``read`` applied to each mapping of the list at ``key``, whose results have unique
        ``name``s; also each name's key (``segments[2]``), for later messages."""
        items: list[Any] = []
        keys: dict[str, str] = {}
        for reader in self.mappings(key, what):
            item = read(reader)
            item_key = reader.prefix[:-1]
            if item.name in keys:
                raise ConfigError(
                    f"duplicate name {item.name!r} (also {keys[item.name]})",
                    path=self.path,
                    key=item_key + ".name",
                )
            keys[item.name] = item_key
            items.append(item)
        return items, keys

    def integer(self, key: str, default: Any = ..., *, nonnegative: bool = True) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                f"expected an integer, got {value!r}", path=self.path, key=self._key(key)
            )
        if nonnegative and value < 0:
            raise ConfigError("must be non-negative", path=self.path, key=self._key(key))
        return value

    def vector(
        self,
        key: str,
        length: int = 3,
        default: Any = ...,
        *,
        positive: bool = False,
        nonnegative: bool = False,
    ) -> np.ndarray:
        array = number_list(self.raw(key, default), self.path, self._key(key), length)
        if positive and np.any(array <= 0.0):
            raise ConfigError("every entry must be positive", path=self.path, key=self._key(key))
        if nonnegative and np.any(array < 0.0):
            raise ConfigError(
                "every entry must be non-negative", path=self.path, key=self._key(key)
            )
        return array

    def per_axis(self, key: str, default: Any = ..., **kwargs: Any) -> np.ndarray:
        """A per-axis quantity: one number for all three axes, or a list of three."""
        value = self.raw(key, default)
        if isinstance(value, (list, tuple)):
            return self.vector(key, 3, default, **kwargs)
        return np.full(3, self.number(key, default, **kwargs))


@dataclass(frozen=True)
class Robot:
    """A spherical magnetic microrobot in a Newtonian fluid (paper Table 1).

    Parameters
    ----------
    viscosity : float
        Fluid dynamic viscosity eta [Pa s].
    radius : float
        Robot radius r [m].
    mass : float
        Robot mass m [kg].
    magnetization : float
        Magnetisation M of the robot material [A/m].
    max_force : float
        Largest magnetic force the coils may exert, F_max [N] (the paper's input bound).
    source : str
        Where the parameters came from (file path), for messages.
    """

    viscosity: float
    radius: float
    mass: float
    magnetization: float
    max_force: float
    source: str = "<memory>"

    @property
    def volume(self) -> float:
        """Robot volume V = 4/3 pi r^3 [m^3]."""
        return 4.0 / 3.0 * math.pi * self.radius**3

    @property
    def density(self) -> float:
        """Robot density rho = m / V [kg/m^3] (Table 1's printed "8" is a typo for 7500)."""
        return self.mass / self.volume

    @property
    def a(self) -> float:
        """Stokes drag coefficient per unit mass, a = 6 pi eta r / m [1/s]."""
        return 6.0 * math.pi * self.viscosity * self.radius / self.mass

    @property
    def b(self) -> float:
        """Acceleration per unit gradient, b = M / rho [(m/s^2) / (T/m)]."""
        return self.magnetization / self.density

    @property
    def u_max(self) -> float:
        """Largest gradient magnitude per axis, F_max / (V M) [T/m]."""
        return self.max_force / (self.volume * self.magnetization)

    @property
    def accel_max(self) -> float:
        """Largest magnetic acceleration per axis, b u_max [m/s^2]."""
        return self.b * self.u_max


def load_robot(path: str | Path) -> Robot:
    """Load a robot file (keys: viscosity, radius, mass, magnetization, max_force; SI)."""
    path = str(path)
    r = _Reader(load_yaml(path), path)
    return Robot(
        viscosity=r.number("viscosity", positive=True),
        radius=r.number("radius", positive=True),
        mass=r.number("mass", positive=True),
        magnetization=r.number("magnetization", positive=True),
        max_force=r.number("max_force", positive=True),
        source=path,
    )


@dataclass(frozen=True)
class WallSettings:
    """How the robot meets the vessel wall, where a vessel phantom is simulated.

    See :mod:`microrobot_control.world.wall` for the models. The defaults are order-of-magnitude
    literature values for a metallic microsphere in plasma against a vessel wall, not
    measurements; near-wall forces are off by default, as in the paper, which lumps them into w.

    Parameters
    ----------
    contact : bool
        Rigid, inelastic wall: the robot never overlaps it.
    friction : float
        Coulomb coefficient on the tangential velocity at an impact (0: frictionless).
    near_wall_forces : bool
        Add van der Waals attraction and electric double-layer repulsion.
    hamaker_constant : float
        Hamaker constant of robot, plasma and wall, A [J].
    min_gap : float
        Smallest gap the surface forces see (roughness-limited contact separation) [m].
    debye_length : float
        Debye screening length of the fluid, 1 / kappa [m] (about 0.8 nm in plasma).
    zeta_robot, zeta_wall : float
        Surface (zeta) potentials [V].
    relative_permittivity : float
        Of the fluid (water at 37 C: 74).
    """

    contact: bool = True
    friction: float = 0.0
    near_wall_forces: bool = False
    hamaker_constant: float = 1.0e-20
    min_gap: float = 1.0e-9
    debye_length: float = 0.78e-9
    zeta_robot: float = -0.02
    zeta_wall: float = -0.01
    relative_permittivity: float = 74.0


def _boolean(r: _Reader, key: str, default: bool) -> bool:
    value = r.raw(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"expected true or false, got {value!r}", path=r.path, key=r._key(key))
    return value


def _wall_settings(r: _Reader) -> WallSettings:
    d = WallSettings()
    return WallSettings(
        contact=_boolean(r, "contact", d.contact),
        friction=r.number("friction", d.friction, nonnegative=True),
        near_wall_forces=_boolean(r, "near_wall_forces", d.near_wall_forces),
        hamaker_constant=r.number("hamaker_constant", d.hamaker_constant, nonnegative=True),
        min_gap=r.number("min_gap", d.min_gap, positive=True),
        debye_length=r.number("debye_length", d.debye_length, positive=True),
        zeta_robot=r.number("zeta_robot", d.zeta_robot),
        zeta_wall=r.number("zeta_wall", d.zeta_wall),
        relative_permittivity=r.number(
            "relative_permittivity", d.relative_permittivity, positive=True
        ),
    )


@dataclass(frozen=True)
class Scenario:
    """Simulation scenario: disturbances, noise, initial conditions and sampling.

    All vectors are per axis (x, y, z). The disturbance acting on axis i is the acceleration
    ``w_i(t) = gravity_i + amplitude_i sin(omega_i t + phase_i) + D_i(t)`` [m/s^2] with
    ``D_i`` drawn uniformly in ``[-uncertainty_bound_i, uncertainty_bound_i]`` and held for
    ``uncertainty_hold`` seconds. ``gravity`` is the only part assumed known to the observer and
    the controller. ``wall`` applies where a vessel phantom is simulated.
    """

    sample_rate: float
    duration: float
    seed: int
    gravity: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    uncertainty_bound: np.ndarray
    uncertainty_hold: float
    noise_std: float
    position0: np.ndarray
    velocity0: np.ndarray
    observer_position0: np.ndarray
    observer_velocity0: np.ndarray
    settle_time: float
    source: str = "<memory>"
    wall: WallSettings = WallSettings()

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate

    @property
    def disturbance_bound(self) -> np.ndarray:
        """Bound on the unknown part of w per axis [m/s^2]."""
        return np.abs(self.amplitude) + self.uncertainty_bound


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario file; see ``config/scenario_paper.yaml`` for the keys and units."""
    path = str(path)
    r = _Reader(load_yaml(path), path)
    dist = r.section("disturbance")
    vision = r.section("vision")
    init = r.section("initial_state")
    obs = r.section("observer_initial_state")
    scenario = Scenario(
        sample_rate=r.number("sample_rate", positive=True),
        duration=r.number("duration", positive=True),
        seed=r.integer("seed"),
        gravity=r.vector("gravity"),
        amplitude=dist.vector("amplitude", nonnegative=True),
        omega=dist.vector("omega", nonnegative=True),
        phase=dist.vector("phase"),
        uncertainty_bound=dist.per_axis("uncertainty_bound", nonnegative=True),
        uncertainty_hold=dist.number("uncertainty_hold", 0.0, nonnegative=True),
        noise_std=vision.number("noise_std", nonnegative=True),
        position0=init.vector("position"),
        velocity0=init.vector("velocity"),
        observer_position0=obs.vector("position"),
        observer_velocity0=obs.vector("velocity"),
        settle_time=r.number("settle_time", 1.0, nonnegative=True),
        source=path,
        wall=_wall_settings(r.section("wall")) if r.has("wall") else WallSettings(),
    )
    if scenario.settle_time >= scenario.duration:
        raise ConfigError("must be shorter than duration", path=path, key="settle_time")
    return scenario
