"""Plots of MPC episode logs (matplotlib, written atomically as PNG)."""

from __future__ import annotations

import numpy as np

from nn2mip.fileio import atomic_path


def plot_episode(episode: dict, path, force: bool = False, title: str | None = None):
    """Distance to goal and re-plan seconds per step of one episode log (fallbacks marked)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = episode["steps"]
    t = [r["t"] + 1 for r in steps]
    d = [np.nan if r.get("distance") is None else r["distance"] for r in steps]
    d0 = (episode.get("initial_metrics") or {}).get("distance")
    secs = [r.get("seconds") if r.get("replanned") else np.nan for r in steps]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    if d0 is not None:
        a1.plot([0, *t], [d0, *d], "o-")
    else:
        a1.plot(t, d, "o-")
    fb = [i for i, r in enumerate(steps) if r.get("fallback")]
    if fb:
        a1.plot([t[i] for i in fb], [d[i] for i in fb], "rx", ms=10, label="fallback")
        a1.legend()
    a1.set_xlabel("step")
    a1.set_ylabel("distance to goal")
    a2.bar(t, [np.nan if s is None else s for s in secs])
    a2.set_xlabel("step")
    a2.set_ylabel("plan seconds")
    fig.suptitle(title or f"{episode.get('planner', '')} episode, seed {episode.get('seed')}")
    fig.tight_layout()
    with atomic_path(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def save_gif(frames, path, fps: int = 4, force: bool = False):
    """Write ``frames`` (RGB uint8 arrays, e.g. from ``run_episode(..., frames=[])``) as a GIF."""
    from PIL import Image

    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames if f is not None]
    if not imgs:
        raise ValueError("no frames to write: the env's render() returned nothing")
    with atomic_path(path, force=force, suffix=".gif") as tmp:
        imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
