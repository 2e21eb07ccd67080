"""Object sorting: push discs of 2 or 3 colours into their colour's goal region.

``n_colors`` (2 or 3) colours with ``n_per_color`` (1 to 4) discs each; object ``i`` has
colour ``i // n_per_color`` (the order is fixed, so a dataset's ``meta["colors"]`` holds it).
Each colour has a circular goal region (radius ``goal_radius``) on a circle around the
workspace centre; objects start clustered in the middle. The observation is the objects'
positions ``(x_0, y_0, x_1, y_1, ...)``; colours are node features: ``env.colors`` (ints),
``env.node_features`` (one-hot, (n_objects, n_colors)) and the same in ``info``.

A goal is shaped like an observation: each object's colour's goal centre
(``sample_goal`` returns it; the goal regions are fixed). ``metrics``: ``"distance"`` is the
sum over objects of the distance to their colour's goal centre; success when every
object's centre is inside its goal region.
"""

from __future__ import annotations

import numpy as np
import pymunk

from nn2mip.envs.base import PushEnv
from nn2mip.envs.push_t import pymunk_obs_space

COLORS_RGB = [(220, 70, 70), (60, 110, 220), (60, 170, 80)]


class SortingEnv(PushEnv):
    """The sorting task; see the module docstring. Extra keyword arguments go to :class:`PushEnv`."""

    name = "sorting"

    def __init__(self, n_colors: int = 2, n_per_color: int = 1, object_radius: float = 20.0,
                 goal_radius: float = 60.0, goal_distance: float = 160.0, cluster: float = 120.0, **kw):
        super().__init__(**kw)
        if n_colors not in (2, 3):
            raise ValueError(f"sorting: n_colors must be 2 or 3, got {n_colors}")
        if not 1 <= n_per_color <= 4:
            raise ValueError(f"sorting: n_per_color must be 1 to 4, got {n_per_color}")
        self.n_colors, self.n_per_color = int(n_colors), int(n_per_color)
        self.n_objects = self.n_colors * self.n_per_color
        self.object_radius = float(object_radius)
        self.goal_radius = float(goal_radius)
        self.goal_distance = float(goal_distance)
        self.cluster = float(cluster)
        self.colors = np.repeat(np.arange(self.n_colors), self.n_per_color)
        self.node_features = np.eye(self.n_colors, dtype=np.float32)[self.colors]
        c = self.workspace / 2
        ang = np.pi + 2 * np.pi * np.arange(self.n_colors) / self.n_colors  # 2 colours: left / right
        self.goal_centers = np.stack([c + self.goal_distance * np.cos(ang), c + self.goal_distance * np.sin(ang)], 1)
        self.obs_dim = 2 * self.n_objects
        self.obs_names = [f"obj{i}_{a}" for i in range(self.n_objects) for a in "xy"]
        self.observation_space = pymunk_obs_space(self.obs_dim, self.workspace)

    def env_kwargs(self) -> dict:
        return {"n_colors": self.n_colors, "n_per_color": self.n_per_color, "object_radius": self.object_radius,
                "goal_radius": self.goal_radius, "workspace": self.workspace, "pusher_radius": self.pusher_radius}

    def _info(self) -> dict:
        return {"colors": self.colors.copy(), "node_features": self.node_features.copy()}

    # -- scene ------------------------------------------------------------------------------
    def _sample_positions(self, rng) -> np.ndarray:
        """Non-overlapping positions in the central square of side ``2 * cluster``."""
        c, half, gap = self.workspace / 2, self.cluster, 2 * self.object_radius + 2.0
        for _ in range(1000):
            pts = []
            for _ in range(self.n_objects):
                for _ in range(200):
                    p = c + rng.uniform(-half, half, size=2)
                    if all(np.hypot(*(p - q)) >= gap for q in pts):
                        pts.append(p)
                        break
            if len(pts) == self.n_objects:
                return np.array(pts)
        raise RuntimeError("sorting: could not place the objects without overlap; increase `cluster`")

    def _build(self, rng) -> None:
        self.bodies = []
        moment = pymunk.moment_for_circle(1.0, 0, self.object_radius)
        for p in self._sample_positions(rng):
            body = pymunk.Body(1.0, moment)
            body.position = tuple(p)
            shape = pymunk.Circle(body, self.object_radius)
            shape.friction = 0.5
            shape.elasticity = 0.0
            self.space.add(body, shape)
            # rolling is not a thing on a table top: friction resists spin like a sliding disc
            self._add_ground_friction(body, radius_of_friction=2 * self.object_radius / 3)
            self.bodies.append(body)

    def _observe(self) -> np.ndarray:
        return np.array([c for b in self.bodies for c in (b.position.x, b.position.y)])

    def set_state(self, obs) -> np.ndarray:
        """Place the objects at the positions in ``obs`` (at rest)."""
        if self.space is None:
            raise RuntimeError("sorting: call reset() before set_state()")
        pts = np.asarray(obs, dtype=np.float64).reshape(self.n_objects, 2)
        for b, p in zip(self.bodies, pts):
            b.position, b.velocity, b.angular_velocity = tuple(p), (0.0, 0.0), 0.0
            self.space.reindex_shapes_for_body(b)
        return self._observe().astype(np.float32)

    # -- task -------------------------------------------------------------------------------
    def sample_goal(self, rng=None) -> np.ndarray:
        """Each object's colour's goal centre (fixed; ``rng`` is unused and kept for the API)."""
        return self.goal_centers[self.colors].reshape(-1).astype(np.float64)

    def sample_action(self, rng) -> np.ndarray:
        """A push through a random object in a random direction (about nine in ten touch it),
        resampled when it would push the object towards the workspace's edge."""
        def pick(rng):
            target = np.array(self.bodies[rng.integers(self.n_objects)].position)
            phi = rng.uniform(-np.pi, np.pi)
            return target, np.array([np.cos(phi), np.sin(phi)]), target

        return self._sample_push(rng, pick, margin=self.object_radius + 10.0)

    def metrics(self, obs, goal) -> dict:
        """Sum of object-to-goal distances, per-object distances, and success (batched: (..., 2N))."""
        obs, goal = np.asarray(obs, np.float64), np.asarray(goal, np.float64)
        shape = np.broadcast_shapes(obs.shape, goal.shape)
        d = np.linalg.norm((obs - goal).reshape(*shape[:-1], -1, 2), axis=-1)
        out = {"distance": d.sum(axis=-1), "object_distances": d,
               "n_inside": (d <= self.goal_radius).sum(axis=-1), "success": np.all(d <= self.goal_radius, axis=-1)}
        return {k: (v.item() if np.ndim(v) == 0 else v) for k, v in out.items()}

    # -- drawing ----------------------------------------------------------------------------
    def _draw_goal(self, canvas) -> None:
        for k, g in enumerate(self.goal_centers):
            canvas.disc(g, self.goal_radius, COLORS_RGB[k], alpha=0.2)
            canvas.ring(g, self.goal_radius, COLORS_RGB[k])

    def _draw(self, canvas) -> None:
        for b, c in zip(self.bodies, self.colors):
            canvas.disc(np.array(b.position), self.object_radius, COLORS_RGB[c])


# -- training data augmentation for object-centric models ---------------------------------
def _segment_distance(p, a, b):
    """Distance of points ``p`` (..., 2) to segments ``a``-``b`` (..., 2)."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def add_far_objects(obs, actions, k: int, rng, workspace: float, object_radius: float, pusher_radius: float,
                    tries: int = 64):
    """Add ``k`` resting objects to a batch of windows, clear of the objects and the pushes.

    With only 2 objects in the data, a constant part of the edge effect cannot be told apart
    from the node's bias (there is always exactly one edge), and it adds up wrongly on 8
    objects. Objects that nothing touches stay where they are and push nothing: adding them
    (physically correct by construction, nothing is simulated) pins the effect of a distant
    object to zero. ``obs`` (B, T, 2N), ``actions`` (B, T-1, 4) as numpy arrays.
    """
    B, T, d = obs.shape
    n = d // 2
    pts = obs.reshape(B, T, n, 2).astype(np.float64)
    # the path of every object through the window (consecutive positions), and every push
    a = pts[:, :-1].reshape(B, 1, -1, 2) if T > 1 else pts.reshape(B, 1, -1, 2)
    b = pts[:, 1:].reshape(B, 1, -1, 2) if T > 1 else a
    starts, ends = actions[:, None, :, :2], actions[:, None, :, 2:]
    lo, hi = object_radius, workspace - object_radius
    gap_obj, gap_push = 2 * object_radius + 10.0, object_radius + pusher_radius + 10.0
    extra = np.zeros((B, 0, 2))
    for _ in range(k):
        # half the candidates anywhere, half near an object (near but untouched is the hard case)
        near = pts[np.arange(B)[:, None], 0, rng.integers(n, size=(B, tries // 2))]
        cand = np.concatenate([rng.uniform(lo, hi, size=(B, tries - tries // 2, 2)),
                               np.clip(near + rng.uniform(-150, 150, size=near.shape), lo, hi)], axis=1)
        clear = _segment_distance(cand[:, :, None], a, b).min(-1) - gap_obj
        if extra.shape[1]:
            clear = np.minimum(clear, np.linalg.norm(cand[:, :, None] - extra[:, None], axis=-1).min(-1) - gap_obj)
        if T > 1:
            clear = np.minimum(clear, _segment_distance(cand[:, :, None], starts, ends).min(-1) - gap_push)
        order = rng.permutation(tries)  # a uniform pick among the clear candidates
        ok = clear[:, order] > 0
        pick = np.where(ok.any(1), order[np.argmax(ok, axis=1)], np.argmax(clear, axis=1))
        extra = np.concatenate([extra, cand[np.arange(B), pick][:, None]], axis=1)
    still = np.repeat(extra.reshape(B, 1, -1), T, axis=1)
    return np.concatenate([obs, still.astype(obs.dtype)], axis=2)


class FarObjectLoader:
    """Batches of a :class:`nn2mip.train.WindowLoader` with 0..``max_extra`` resting objects added
    (the same number within a batch, so the batch has one N); see :func:`add_far_objects`."""

    def __init__(self, loader, max_extra: int, seed: int, workspace: float, object_radius: float,
                 pusher_radius: float):
        self.loader, self.max_extra = loader, int(max_extra)
        self.rng = np.random.default_rng(seed)
        self.geometry = (workspace, object_radius, pusher_radius)

    def __iter__(self):
        for obs, act in self.loader:
            k = int(self.rng.integers(0, self.max_extra + 1))
            if k:
                import torch

                obs = torch.as_tensor(add_far_objects(obs.numpy(), act.numpy(), k, self.rng, *self.geometry))
            yield obs, act

    def __len__(self):
        return len(self.loader)
