"""A pymunk world of E point agents in one walled square, advanced by one ``space.step`` per substep.

Why one Space for all sub-envs: a Python loop over E spaces would cost E ``space.step`` calls per
env step; with one space (agents in one ShapeFilter group, so they never collide with each other)
the cost is one native step plus two batched reads/writes (``pymunk.batch``), independent of E in
Python overhead. Agent bodies only touch the static walls, whose normals are axis-aligned and
frictionless, so every agent's trajectory is the same whether it shares the space or is alone.

Units are pixel-scale (the square is ``size`` units wide), as pymunk 7 expects. The only module of
``envs`` that imports pymunk.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch as pmb

_POS = pmb.BodyFields.POSITION
_VEL = pmb.BodyFields.VELOCITY


class PointWorld:
    """E circular agents in one pymunk Space, walled in so that their centres stay in [0, size]^2.

    A move is "set velocity = delta (per unit time), step 1 time unit in ``substeps`` substeps, then
    one settle substep with zero velocity". A free move is then exact (``substeps`` is a power of
    two, so ``delta / substeps`` sums back to ``delta`` in floating point). Against a wall the
    solver zeroes the normal velocity and, with ``collision_bias = 0``, pushes the full overlap
    out in the next substep; the settle substep applies that correction, leaving the agent at most
    ``collision_slop`` (0.1) inside the wall. The walls are ``2 * wall_radius`` thick: the contact
    normal would only flip once the agent centre were ``agent_radius + wall_radius`` beyond the edge
    of the square, and a substep moves it less than that, so nothing tunnels by construction.
    """

    def __init__(self, num_agents: int, size: float = 400.0, agent_radius: float = 10.0,
                 wall_radius: float = 40.0, substeps: int = 1, max_move: float = 20.0) -> None:
        if substeps < 1 or substeps & (substeps - 1):
            raise ValueError(f"substeps must be a power of two (exact free moves), got {substeps}")
        if max_move / substeps >= agent_radius + wall_radius:
            raise ValueError("a substep move could tunnel through the wall; use more substeps or thicker walls")
        self.num_agents = num_agents
        self.size = float(size)
        self.substeps = substeps
        self.dt = 1.0 / substeps
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.damping = 1.0
        space.collision_bias = 0.0  # correct the whole overlap in one substep
        self.space = space
        lo, hi = -agent_radius - wall_radius, self.size + agent_radius + wall_radius
        for a, b in (((lo, lo), (lo, hi)), ((hi, lo), (hi, hi)), ((lo, lo), (hi, lo)), ((lo, hi), (hi, hi))):
            wall = pymunk.Segment(space.static_body, a, b, wall_radius)
            wall.friction, wall.elasticity = 0.0, 0.0
            space.add(wall)
        agents_only = pymunk.ShapeFilter(group=1)  # same non-zero group: agents never collide with each other
        self.bodies = []
        for _ in range(num_agents):
            body = pymunk.Body(1.0, math.inf)  # no rotation: contacts act through the centre anyway
            body.position = (self.size / 2, self.size / 2)
            shape = pymunk.Circle(body, agent_radius)
            shape.friction, shape.elasticity, shape.filter = 0.0, 0.0, agents_only
            space.add(body, shape)
            self.bodies.append(body)
        # pymunk.batch walks the space's bodies in native order: the agents in insertion order, then
        # the static body. Check that once, so the batched buffers map row i to agent i.
        ids = pmb.Buffer()
        pmb.get_space_bodies(space, pmb.BodyFields.BODY_ID, ids)
        order = list(memoryview(ids.int_buf()).cast("P"))
        expected = [b.id for b in self.bodies]
        if order[:num_agents] != expected or len(order) not in (num_agents, num_agents + 1):
            raise RuntimeError("unexpected pymunk body iteration order; the batched buffers would be misaligned")
        rows = len(order)
        # Records for set_space_bodies: [x, y, vx, vy] per body; the static body's row stays at its
        # true values (origin, at rest) so writing it changes nothing.
        self._rec = np.zeros((rows, 4))
        self._set = pmb.Buffer()
        self._set.set_float_buf(self._rec.reshape(-1))
        self._zero = np.zeros((rows, 2))
        self._set_zero = pmb.Buffer()
        self._set_zero.set_float_buf(self._zero.reshape(-1))
        self._get = pmb.Buffer()
        self._rows = rows

    def move_raw(self, pos: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """Positions (E, 2) after trying to move each agent from ``pos`` by ``delta``, as pymunk leaves them."""
        n = self.num_agents
        rec = self._rec
        rec[:n, :2] = pos
        rec[:n, 2:] = delta  # velocity = delta per unit time; one move lasts one time unit
        space, dt = self.space, self.dt
        pmb.set_space_bodies(space, _POS | _VEL, self._set)
        for _ in range(self.substeps):
            space.step(dt)
        pmb.set_space_bodies(space, _VEL, self._set_zero)
        space.step(dt)  # settle: applies the solver's overlap correction, nobody moves on its own
        get = self._get
        get.clear()
        pmb.get_space_bodies(space, _POS, get)
        return np.frombuffer(get.float_buf(), dtype=np.float64).reshape(self._rows, 2)[:n].copy()

    def move(self, pos: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``move_raw`` clipped to the square: removes the solver's slop (at most 0.1 units) at a wall."""
        out = self.move_raw(pos, delta)
        np.clip(out, 0.0, self.size, out=out)
        return out
