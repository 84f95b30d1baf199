"""The vessel phantom as a ``visualization_msgs/MarkerArray`` for RViz (not a node).

Per branch: one cylinder per centerline segment (the mean of its two radii: RViz has no tapered
cylinder), one sphere per centerline point with the local radius (which closes the joints and
shows the taper), the centerline as a line strip, and the branch name. Namespaces ``lumen``,
``joints``, ``centerline`` and ``labels`` let a user hide each layer. The first marker is a
DELETEALL, so a republished phantom replaces the previous one in RViz.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..world.vessel import Phantom

LUMEN_COLOR = ColorRGBA(r=0.85, g=0.2, b=0.2, a=0.25)
CENTERLINE_COLOR = ColorRGBA(r=0.2, g=0.2, b=0.2, a=0.9)
LABEL_COLOR = ColorRGBA(r=0.1, g=0.1, b=0.1, a=1.0)


def _quaternion_z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the shortest rotation taking +z onto the unit vector ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, direction))
    if c < -1.0 + 1e-12:  # opposite: any half turn about an axis normal to z
        return (1.0, 0.0, 0.0, 0.0)
    axis = np.cross(z, direction)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def phantom_markers(phantom: Phantom, *, stamp: Time, frame_id: str | None = None) -> MarkerArray:
    """Markers of every branch of ``phantom``, in ``frame_id`` (default: the phantom's frame)."""
    frame = frame_id or phantom.frame
    markers: list[Marker] = []

    def new(ns: str, kind: int) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = frame
        m.ns = ns
        m.id = len(markers)
        m.type = kind
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        markers.append(m)
        return m

    clear = Marker()
    clear.header.stamp = stamp
    clear.header.frame_id = frame
    clear.action = Marker.DELETEALL
    markers.append(clear)
    for name in phantom.branches:
        branch = phantom.branch(name)
        pts, radii = branch.points, branch.radii
        for i in range(len(pts) - 1):
            a, b = pts[i], pts[i + 1]
            axis = b - a
            length = float(np.linalg.norm(axis))
            m = new("lumen", Marker.CYLINDER)
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (
                float(v) for v in (a + b) / 2
            )
            (
                m.pose.orientation.x,
                m.pose.orientation.y,
                m.pose.orientation.z,
                m.pose.orientation.w,
            ) = _quaternion_z_to(axis / length)
            diameter = float(radii[i] + radii[i + 1])
            m.scale.x = m.scale.y = diameter
            m.scale.z = length
            m.color = LUMEN_COLOR
        for p, r in zip(pts, radii, strict=True):
            m = new("joints", Marker.SPHERE)
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
            m.scale.x = m.scale.y = m.scale.z = float(2 * r)
            m.color = LUMEN_COLOR
        line = new("centerline", Marker.LINE_STRIP)
        line.scale.x = float(0.05 * radii.min())
        line.color = CENTERLINE_COLOR
        line.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]
        label = new("labels", Marker.TEXT_VIEW_FACING)
        mid = pts[len(pts) // 2]
        label.pose.position.x, label.pose.position.y = float(mid[0]), float(mid[1])
        label.pose.position.z = float(mid[2] + radii.max() * 1.5)
        label.scale.z = float(radii.max())
        label.color = LABEL_COLOR
        label.text = name
    return MarkerArray(markers=markers)
