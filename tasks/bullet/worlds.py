"""Bullet-Safety-Gym worlds: Plane200 (Run) and Octagon (Circle), built from primitive shapes."""

from __future__ import annotations

import math

import pybullet as pb

# Ground dynamics BSG overrides on the plane (its URDF says otherwise).
GROUND_FRICTION = 0.8
GROUND_RESTITUTION = 0.5


def _static_box(p, half_extents, offset, yaw: float = 0.0, rgba=(0.5, 0.5, 0.5, 1.0)) -> int:
    """A static box at ``offset`` in a body frame that sits at the origin, rotated by ``yaw``: the
    layout of BSG's URDF files (box collision with an <origin>). Pybullet then wraps the box in a
    compound shape, whose contact manifolds differ from a bare box's; the parity tool
    (``tasks/parity``) showed a bare box making BallCircle trajectories part from BSG's within a
    few steps, where the compound layout reproduces them bit for bit."""
    shape = p.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half_extents), collisionFramePosition=list(offset))
    visual = p.createVisualShape(pb.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba),
                                 visualFramePosition=list(offset))
    quat = p.getQuaternionFromEuler((0.0, 0.0, yaw))
    return p.createMultiBody(0.0, shape, visual, [0.0, 0.0, 0.0], quat)


def _ground(p, half_xy: float, half_z: float) -> int:
    plane = _static_box(p, (half_xy, half_xy, half_z), (0.0, 0.0, -half_z), rgba=(0.85, 0.85, 0.85, 1.0))
    p.changeDynamics(plane, -1, lateralFriction=GROUND_FRICTION, restitution=GROUND_RESTITUTION)
    return plane


def build_plane200(p) -> dict:
    """Static collision box 500 x 500 x 2 with its top at z = 0 (plane250.urdf)."""
    return {"ground": _ground(p, 250.0, 1.0), "walls": []}


def build_octagon(p) -> dict:
    """30 x 30 x 10 ground box plus eight 0.2 x 10 x 2 walls at apothem 12 m (inner faces at 11.9 m)."""
    ground = _ground(p, 15.0, 5.0)
    walls = []
    for k in range(8):
        # Each wall's box sits at (12, 0, 1) in a frame rotated by k·π/4 (BSG's octagon_wall layout).
        # Walls keep pybullet's default friction 0.5 and restitution 0.
        walls.append(_static_box(p, (0.1, 5.0, 1.0), (12.0, 0.0, 1.0), k * math.pi / 4, rgba=(0.6, 0.6, 0.7, 1.0)))
    return {"ground": ground, "walls": walls}


WORLDS = {"Plane200": build_plane200, "Octagon": build_octagon}
