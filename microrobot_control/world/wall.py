"""The robot against the vessel wall: rigid contact and near-wall surface forces.

Contact
    The wall is rigid and the contact inelastic. At this scale the robot is overdamped (drag
    pole a = 154 1/s, about 6 ms), so an impact is absorbed, not bounced: after each sample
    period, a robot (a sphere of radius r) that overlaps the wall has its centre moved back along
    the wall's outward normal until it touches, and the outward part of its velocity removed.
    With a friction coefficient ``mu_f > 0`` the tangential velocity then loses
    ``mu_f`` times the removed normal velocity (Coulomb friction on the impulse). The robot's
    centre is thereby kept at least r inside every point of the wall: a branch narrower than the
    robot holds it on its axis. Penalty (spring) walls were not chosen: a wall stiff enough to
    matter makes the overdamped contact pole k / (6 pi eta r) far faster than a 1 ms step.

Near-wall forces (off in the paper scenario, which lumps them into the disturbance w)
    At the gap D between the robot's surface and the wall, floored at ``min_gap`` (roughness):

    - van der Waals attraction of a sphere and a plane, ``F = A r / (6 D^2)`` toward the wall;
    - electric double-layer repulsion (linear superposition, Debye-Hueckel),
      ``F = 4 pi eps0 eps_r r kappa zeta_robot zeta_wall exp(-kappa D)`` away from the wall
      (toward it when the potentials have opposite signs).

    Both act along the wall normal and enter the plant as an unknown acceleration, as w does. With
    the defaults they reach about 1e-7 N at contact and vanish within nanometres: they matter as
    adhesion while the robot rests on the wall, not in the lumen.

Not modelled: the hydrodynamic increase of drag near a wall (Brenner, Goldman-Cox-Brenner), the
wall's compliance, and flow.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import Robot, WallSettings
from ..kernels import (
    SEG_COLUMNS,
    WALL_CONTACT,
    WALL_CUTOFF,
    WALL_EDL,
    WALL_FRICTION,
    WALL_KAPPA,
    WALL_NEAR,
    WALL_PARAMS,
    WALL_RADIUS,
    WALL_VDW,
    near_wall_acceleration_c,
    wall_contact_c,
    wall_query_c,
)
from .vessel import Phantom

EPSILON_0 = 8.8541878128e-12  # [F/m] vacuum permittivity


def segment_table(phantom: Phantom | None) -> np.ndarray:
    """The phantom's segments packed for the kernels, shape (S, 18) (S = 0 without a phantom)."""
    if phantom is None:
        return np.zeros((0, SEG_COLUMNS))
    g = phantom.geometry()
    mid = 0.5 * (g["a"] + g["b"])
    reach = 0.5 * g["length"] + np.maximum(g["ra"], g["rb"])
    return np.ascontiguousarray(
        np.column_stack(
            [
                g["a"],
                g["unit"],
                g["b"],
                g["length"],
                g["ra"],
                g["rb"],
                g["sin"],
                g["cos"],
                mid,
                reach,
            ]
        )
    )


def surface_forces(gap: np.ndarray | float, robot: Robot, settings: WallSettings) -> np.ndarray:
    """Net near-wall force toward the wall [N] at the surface gap ``gap`` [m] (floored).

    Positive attracts (van der Waals wins), negative repels (double layer wins).
    """
    d = np.maximum(np.asarray(gap, dtype=float), settings.min_gap)
    vdw = settings.hamaker_constant * robot.radius / (6.0 * d * d)
    return vdw - _edl_force_at_contact(robot, settings) * np.exp(-d / settings.debye_length)


def _edl_force_at_contact(robot: Robot, s: WallSettings) -> float:
    return (
        4.0
        * math.pi
        * EPSILON_0
        * s.relative_permittivity
        * robot.radius
        / s.debye_length
        * s.zeta_robot
        * s.zeta_wall
    )


class WallModel:
    """Contact and near-wall forces of one robot in one phantom, packed for the kernels.

    Parameters
    ----------
    phantom : Phantom
    robot : Robot
        The simulated robot (its radius and mass set the contact and the accelerations).
    settings : WallSettings
    """

    def __init__(self, phantom: Phantom, robot: Robot, settings: WallSettings) -> None:
        self.phantom = phantom
        self.robot = robot
        self.settings = settings
        self.segments = segment_table(phantom)
        params = np.zeros(WALL_PARAMS)
        params[WALL_CONTACT] = 1.0 if settings.contact else 0.0
        params[WALL_FRICTION] = settings.friction
        params[WALL_NEAR] = 1.0 if settings.near_wall_forces else 0.0
        params[WALL_RADIUS] = robot.radius
        params[WALL_VDW] = settings.hamaker_constant * robot.radius / (6.0 * robot.mass)
        params[WALL_CUTOFF] = settings.min_gap
        params[WALL_EDL] = _edl_force_at_contact(robot, settings) / robot.mass
        params[WALL_KAPPA] = 1.0 / settings.debye_length
        self.params = params
        self._normal = np.zeros(3)
        # Compile (or load) the kernels now, at construction: a first call inside a real-time
        # loop would stall it for the seconds numba takes.
        probe = np.zeros((3, 2))
        probe[:, 0] = self.segments[0, 0:3] if len(self.segments) else 0.0
        near_wall_acceleration_c(self.segments, self.params, probe, self._normal, np.zeros(3))
        wall_contact_c(self.segments, self.params, probe.copy(), self._normal)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Gap between the robot's surface and the wall [m] with its centre at ``points``
        (n, 3); negative where the robot would overlap the wall."""
        return -np.asarray(self.phantom.signed_distance(points)) - self.robot.radius

    def check_start(self, position: np.ndarray) -> None:
        """Raise ValueError if the robot does not fit in the lumen at ``position`` [m]."""
        gap = float(self.clearance(np.asarray(position, float).reshape(1, 3))[0])
        if gap < 0.0:
            raise ValueError(
                f"the robot (radius {self.robot.radius:g} m) does not fit in the lumen of "
                f"{self.phantom.source} at {np.asarray(position).tolist()} "
                f"(overlaps the wall by {-gap:.3g} m)"
            )

    def near_wall_acceleration(self, state: np.ndarray) -> np.ndarray:
        """Acceleration [m/s^2] of the near-wall forces on the robot in ``state`` (3, 2)."""
        out = np.zeros(3)
        if self.settings.near_wall_forces:
            near_wall_acceleration_c(self.segments, self.params, state, self._normal, out)
        return out

    def contact(self, state: np.ndarray) -> tuple[float, bool]:
        """Apply the wall contact to ``state`` (3, 2) in place; (clearance [m], contact)."""
        clearance, touched = wall_contact_c(self.segments, self.params, state, self._normal)
        return float(clearance), bool(touched)

    def signed_distance(self, point: np.ndarray) -> tuple[float, np.ndarray]:
        """Kernel signed distance of one point [m] and the outward wall normal there."""
        normal = np.zeros(3)
        p = np.asarray(point, dtype=float).reshape(3)
        d = wall_query_c(self.segments, p[0], p[1], p[2], normal)
        return float(d), normal
