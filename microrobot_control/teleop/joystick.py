"""Position-position mapping of the Falcon grip onto the vessel phantom, with clutch and dead-band.

Frames
------
Falcon frame (the driver's, :mod:`microrobot_control.teleop.falcon.kinematics`): x to the user's
right, y up, z along the grip axis toward the user; the usable box is about x, y in [-0.03, 0.03] m
and z in [0.095, 0.155] m, whose centre (0, 0, 0.125) m is the default `falcon_center`. Vessel
frame: the phantom's (``vessel``), z up.

Mapping
-------
``p_vessel = vessel_center + offset + scale * R (p_falcon - falcon_center)``

with ``R`` a proper rotation (orthonormal, det +1). The default ``R`` keeps "up" up:
vessel x = Falcon x, vessel y = -Falcon z (pushing the grip away from the user moves forward),
vessel z = Falcon y. `offset` starts at zero and is changed only by indexing (clutch release,
`WorkspaceMapping.index`). Velocities map like differences (``scale R``); a force is not
scaled: a vessel-frame direction is felt in the Falcon frame as ``R^T f``.

Clutch (indexing)
-----------------
As on master-slave teleoperation consoles: while any button of the `clutch_button` bitmask is
held the output holds still, whatever the grip does, so the operator can re-centre the hand;
on release the offset is re-indexed so that the output continues from where it was held, with
no jump. The Falcon's four-button grip reports bits 0-3 (libnifalcon: plus 0x1, forward 0x2,
centre 0x4, minus 0x8); the default clutch is the centre button.

Dead-band
---------
A backlash ("play") of radius `deadband` [m, Falcon frame]: the mapped grip point is the centre
of a ball that the grip drags along. The output does not move while the grip stays inside the
ball around the last accepted point; once the grip reaches the ball's surface the centre
follows it at distance `deadband`, so the output is continuous (Lipschitz with constant
`scale`) and lags the grip by at most ``scale * deadband``. 0 disables it.

Pure numpy; no ROS.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import isfinite, sqrt
from typing import Any

import numpy as np

from .falcon.kinematics import WORKSPACE, Box

FALCON_CENTER = (0.0, 0.0, 0.125)  # [m] centre of the Falcon's usable box (Falcon frame)
# vessel x = falcon x, vessel y = -falcon z, vessel z = falcon y
DEFAULT_ROTATION = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
DEFAULT_SCALE = 0.2  # 60 mm of grip travel -> 12 mm, about the phantom's size
CENTER_BUTTON = 0x04  # libnifalcon FalconGripFourButton::CENTER_BUTTON
BUTTON_MASK = 0x0F  # the grip reports bits 0-3
ROTATION_TOL = 1e-9  # max |R R^T - I| accepted as orthonormal


def check_rotation(
    rotation: Any, *, name: str = "rotation", tol: float = ROTATION_TOL
) -> np.ndarray:
    """Validate a proper rotation matrix.

    Parameters
    ----------
    rotation : array_like, shape (3, 3)
        Candidate matrix.
    name : str
        Parameter name used in error messages.
    tol : float
        Largest accepted entry of ``|R R^T - I|`` and ``|det R - 1|``.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        A float copy.

    Raises
    ------
    ValueError
        If the matrix is not 3 x 3, not finite, not orthonormal, or a reflection (det -1).
    """
    r = np.array(rotation, dtype=float)
    if r.shape != (3, 3):
        raise ValueError(f"{name} must be a 3 x 3 matrix, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name} must be finite")
    err = float(np.max(np.abs(r @ r.T - np.eye(3))))
    if err > tol:
        raise ValueError(f"{name} is not orthonormal: max |R R^T - I| = {err:.3g} > {tol:g}")
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > tol:
        raise ValueError(
            f"{name} is not a proper rotation: det = {det:.6g} (a reflection would mirror the "
            "operator's hand)"
        )
    return r


def _vector3(value: Any, name: str) -> np.ndarray:
    v = np.array(value, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


def _positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        need = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be finite and {need}, got {value!r}")
    return value


@dataclass
class MappingState:
    """The state `WorkspaceMapping.update` carries from one sample to the next.

    Attributes
    ----------
    offset : numpy.ndarray, shape (3,)
        Indexing offset [m], vessel frame.
    anchor : numpy.ndarray or None
        Last accepted grip point [m], Falcon frame (the dead-band ball's centre); None before
        the first sample.
    clutched : bool
        The clutch is held.
    held : numpy.ndarray or None
        Output held while clutched [m], vessel frame.
    output : numpy.ndarray or None
        Last output [m], vessel frame.
    """

    offset: np.ndarray
    anchor: np.ndarray | None = None
    clutched: bool = False
    held: np.ndarray | None = None
    output: np.ndarray | None = None


class WorkspaceMapping:
    """Falcon grip -> vessel desired point, with clutch and dead-band (see the module docstring).

    Parameters
    ----------
    scale : float
        Motion scale, vessel metres per grip metre (> 0). Default 0.2.
    rotation : array_like, shape (3, 3)
        ``R``, Falcon frame -> vessel frame; a proper rotation. Default `DEFAULT_ROTATION`.
    falcon_center : array_like, shape (3,)
        Grip point [m], Falcon frame, that maps to `vessel_center` (with zero offset).
    vessel_center : array_like, shape (3,)
        Vessel point [m] that `falcon_center` maps to (with zero offset).
    deadband : float
        Radius of the backlash dead-band [m], Falcon frame; 0 disables it.
    clutch_button : int
        Bitmask of the grip buttons (bits 0-3) that engage the clutch; 0 disables it.

    Raises
    ------
    ValueError
        Naming the invalid parameter.
    """

    def __init__(
        self,
        *,
        scale: float = DEFAULT_SCALE,
        rotation: Any = DEFAULT_ROTATION,
        falcon_center: Any = FALCON_CENTER,
        vessel_center: Any = (0.0, 0.0, 0.0),
        deadband: float = 0.0,
        clutch_button: int = CENTER_BUTTON,
    ) -> None:
        self._scale = _positive(scale, "scale")
        self._rotation = check_rotation(rotation)
        self._falcon_center = _vector3(falcon_center, "falcon_center")
        self._vessel_center = _vector3(vessel_center, "vessel_center")
        self._deadband = _positive(deadband, "deadband", allow_zero=True)
        if (
            isinstance(clutch_button, bool)
            or not isinstance(clutch_button, (int, np.integer))
            or not 0 <= int(clutch_button) <= BUTTON_MASK
        ):
            raise ValueError(
                f"clutch_button must be a bitmask of the grip buttons in [0, 0x{BUTTON_MASK:x}], "
                f"got {clutch_button!r}"
            )
        self._clutch_button = int(clutch_button)
        # Plain-float copies for the 1 kHz path (numpy calls on 3-vectors cost more than the
        # arithmetic).
        self._sr = tuple(tuple(self._scale * float(v) for v in row) for row in self._rotation)
        self._fc = tuple(float(v) for v in self._falcon_center)
        self._vc = tuple(float(v) for v in self._vessel_center)
        self.state = MappingState(offset=np.zeros(3))

    def __repr__(self) -> str:
        return (
            f"WorkspaceMapping(scale={self._scale:g}, "
            f"falcon_center={self._falcon_center.tolist()}, "
            f"vessel_center={self._vessel_center.tolist()}, deadband={self._deadband:g}, "
            f"clutch_button=0x{self._clutch_button:x})"
        )

    # -- parameters ----------------------------------------------------------------------------

    @property
    def scale(self) -> float:
        """Motion scale, vessel metres per grip metre."""
        return self._scale

    @property
    def rotation(self) -> np.ndarray:
        """``R``, Falcon frame -> vessel frame (a copy)."""
        return self._rotation.copy()

    @property
    def falcon_center(self) -> np.ndarray:
        """Grip point [m], Falcon frame, mapped to `vessel_center` with zero offset (a copy)."""
        return self._falcon_center.copy()

    @property
    def vessel_center(self) -> np.ndarray:
        """Vessel point [m] that `falcon_center` maps to with zero offset (a copy)."""
        return self._vessel_center.copy()

    @property
    def deadband(self) -> float:
        """Dead-band radius [m], Falcon frame."""
        return self._deadband

    @property
    def clutch_button(self) -> int:
        """Clutch bitmask of the grip buttons."""
        return self._clutch_button

    @property
    def offset(self) -> np.ndarray:
        """Current indexing offset [m], vessel frame (a copy)."""
        return self.state.offset.copy()

    @property
    def clutched(self) -> bool:
        """Whether the clutch was held at the last `update`."""
        return self.state.clutched

    # -- stateless maps ------------------------------------------------------------------------

    def _offset(self, offset: Any) -> np.ndarray:
        return self.state.offset if offset is None else _vector3(offset, "offset")

    def forward(self, p_falcon: Any, *, offset: Any = None) -> np.ndarray:
        """Vessel point(s) [m] of grip point(s) [m], shape (..., 3), without clutch or dead-band.

        Parameters
        ----------
        p_falcon : array_like, shape (..., 3)
            Grip positions [m], Falcon frame.
        offset : array_like, shape (3,), optional
            Indexing offset [m]; default the current one (``np.zeros(3)`` for the un-indexed
            map).
        """
        p = np.asarray(p_falcon, dtype=float)
        return (
            self._vessel_center
            + self._offset(offset)
            + self._scale * (p - self._falcon_center) @ self._rotation.T
        )

    def inverse(self, p_vessel: Any, *, offset: Any = None) -> np.ndarray:
        """Grip point(s) [m], Falcon frame, that `forward` maps to `p_vessel` [m]; (..., 3)."""
        p = np.asarray(p_vessel, dtype=float)
        return (
            self._falcon_center
            + (p - self._vessel_center - self._offset(offset)) @ self._rotation / self._scale
        )

    def vessel_velocity(self, v_falcon: Any) -> np.ndarray:
        """Vessel-frame velocity [m/s] of a grip velocity [m/s], ``scale R v``; shape (..., 3)."""
        return self._scale * np.asarray(v_falcon, dtype=float) @ self._rotation.T

    def falcon_velocity(self, v_vessel: Any) -> np.ndarray:
        """Grip velocity [m/s] of a vessel-frame velocity [m/s], ``R^T v / scale``."""
        return np.asarray(v_vessel, dtype=float) @ self._rotation / self._scale

    def falcon_force(self, f_vessel: Any) -> np.ndarray:
        """A vessel-frame force or direction expressed in the Falcon frame, ``R^T f`` (no scaling).

        Parameters
        ----------
        f_vessel : array_like, shape (..., 3)
            Force [N] (or unit direction) in the vessel frame.
        """
        return np.asarray(f_vessel, dtype=float) @ self._rotation

    def vessel_force(self, f_falcon: Any) -> np.ndarray:
        """A Falcon-frame force or direction expressed in the vessel frame, ``R f``."""
        return np.asarray(f_falcon, dtype=float) @ self._rotation.T

    # -- stateful (clutch, dead-band) ----------------------------------------------------------

    def reset(self) -> None:
        """Forget the indexing offset, the dead-band anchor and the clutch."""
        self.state = MappingState(offset=np.zeros(3))

    def index(self, p_falcon: Any, p_vessel: Any) -> None:
        """Re-index so that the grip at `p_falcon` [m] maps to `p_vessel` [m] from now on.

        For the start of a session: the desired point starts where the robot is, whatever the
        grip's position. Also re-anchors the dead-band on `p_falcon` and releases the clutch
        state (a held clutch re-engages at the next `update`).
        """
        pf = _vector3(p_falcon, "p_falcon")
        pv = _vector3(p_vessel, "p_vessel")
        unindexed = self.forward(pf, offset=np.zeros(3))
        self.state = MappingState(offset=pv - unindexed, anchor=pf, output=pv.copy())

    def _map(self, x: float, y: float, z: float) -> list[float]:
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._sr
        dx, dy, dz = x - self._fc[0], y - self._fc[1], z - self._fc[2]
        o = self.state.offset
        return [
            self._vc[0] + float(o[0]) + r00 * dx + r01 * dy + r02 * dz,
            self._vc[1] + float(o[1]) + r10 * dx + r11 * dy + r12 * dz,
            self._vc[2] + float(o[2]) + r20 * dx + r21 * dy + r22 * dz,
        ]

    def update(self, p_falcon: Sequence[float], buttons: int = 0) -> np.ndarray:
        """One sample of the grip -> the desired vessel point, with clutch and dead-band.

        Parameters
        ----------
        p_falcon : sequence of 3 float
            Grip position [m], Falcon frame.
        buttons : int
            Grip button bits; the clutch is held while ``buttons & clutch_button`` is non-zero.

        Returns
        -------
        numpy.ndarray, shape (3,)
            Desired point [m], vessel frame.

        Raises
        ------
        ValueError
            If `p_falcon` does not have 3 finite components.
        """
        if len(p_falcon) != 3:
            raise ValueError(f"p_falcon must have 3 components, got {len(p_falcon)}")
        x, y, z = float(p_falcon[0]), float(p_falcon[1]), float(p_falcon[2])
        if not (isfinite(x) and isfinite(y) and isfinite(z)):
            raise ValueError(f"p_falcon must be finite, got ({x}, {y}, {z})")
        st = self.state
        if st.anchor is None or self._deadband == 0.0:
            ax, ay, az = x, y, z
        else:
            ax, ay, az = float(st.anchor[0]), float(st.anchor[1]), float(st.anchor[2])
            dx, dy, dz = x - ax, y - ay, z - az
            n = sqrt(dx * dx + dy * dy + dz * dz)
            if n > self._deadband:
                # drag the ball: its centre stays `deadband` behind the grip, so no jump
                k = 1.0 - self._deadband / n
                ax, ay, az = ax + k * dx, ay + k * dy, az + k * dz
        st.anchor = np.array((ax, ay, az))
        clutch = bool(int(buttons) & self._clutch_button)
        if clutch:
            if not st.clutched:
                st.held = (
                    st.output.copy() if st.output is not None else np.array(self._map(ax, ay, az))
                )
                st.clutched = True
            assert st.held is not None  # set whenever clutched becomes True, cleared with it
            out = st.held.copy()
        else:
            if st.clutched:
                # re-index: the grip's point now maps to where the output was held
                st.offset = st.offset + (st.held - np.array(self._map(ax, ay, az)))
                st.clutched = False
                st.held = None
            out = np.array(self._map(ax, ay, az))
        st.output = out
        return out.copy()

    # -- fitting -------------------------------------------------------------------------------

    @classmethod
    def fit_to_phantom(
        cls,
        phantom: Any,
        *,
        falcon_box: Box | tuple[Sequence[float], Sequence[float]] = WORKSPACE,
        margin: float = 0.0,
        cover: bool = True,
        rotation: Any = DEFAULT_ROTATION,
        deadband: float = 0.0,
        clutch_button: int = CENTER_BUTTON,
    ) -> WorkspaceMapping:
        """A mapping whose uniform scale fits the Falcon box to the phantom's bounding box.

        The Falcon box's centre maps to the centre of the phantom's bounding box grown by
        `margin` on every side; the box's extent along each vessel axis (through ``R``) is
        compared with the phantom's, and the limiting axis sets the scale:

        * ``cover=True`` (default): the largest ratio, so the mapped Falcon box contains the
          whole (grown) bounding box and every point of the phantom is reachable without
          clutching; the box touches the bounds on the limiting axis and overhangs on the others.
        * ``cover=False``: the smallest ratio, so the mapped box lies inside the bounds, touching
          them on the limiting axis (finer motion, clutching needed to reach everything).

        Parameters
        ----------
        phantom : Phantom
            Its `bounds()` [m] are used.
        falcon_box : Box or (lower, upper)
            Usable grip box [m], Falcon frame; default the driver's `WORKSPACE`.
        margin : float
            Grows (or, negative, shrinks) the phantom's bounding box on every side [m], vessel
            frame.
        cover : bool
            See above.
        rotation, deadband, clutch_button
            As for `WorkspaceMapping`.

        Raises
        ------
        ValueError
            If the box or the grown bounds are empty.
        """
        if isinstance(falcon_box, Box):
            lo_f, hi_f = np.array(falcon_box.lower, float), np.array(falcon_box.upper, float)
        else:
            lo_f, hi_f = (_vector3(v, "falcon_box") for v in falcon_box)
        size_f = hi_f - lo_f
        if not np.all(size_f > 0.0):
            raise ValueError(f"falcon_box must have positive extents, got {size_f.tolist()} m")
        margin = float(margin)
        if not isfinite(margin):
            raise ValueError(f"margin must be finite, got {margin!r}")
        lower, upper = (np.asarray(v, dtype=float) for v in phantom.bounds())
        lower, upper = lower - margin, upper + margin
        size_v = upper - lower
        if not np.all(size_v > 0.0):
            raise ValueError(
                f"margin {margin:g} m leaves the phantom's bounding box empty "
                f"(extents {size_v.tolist()} m)"
            )
        r = check_rotation(rotation)
        along_vessel = np.abs(r) @ size_f  # the Falcon box's extent along each vessel axis
        ratio = size_v / along_vessel
        scale = float(ratio.max() if cover else ratio.min())
        return cls(
            scale=scale,
            rotation=r,
            falcon_center=(lo_f + hi_f) / 2.0,
            vessel_center=(lower + upper) / 2.0,
            deadband=deadband,
            clutch_button=clutch_button,
        )
