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


def frame_indices(n_frames: int, panels: int) -> list[int]:
    """``panels`` frame indices spread evenly from the first frame to the last (start,
    intermediate ones, final), without repeats when the episode is shorter than ``panels``."""
    if n_frames < 1:
        raise ValueError("no frames to show: the episode rendered nothing")
    if panels < 2:
        raise ValueError(f"panels must be >= 2 (start and final); got {panels}")
    return sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, panels)})


def plot_frames(frames, path, distances=None, panels: int = 4, title: str | None = None,
                note: str | None = None, force: bool = False):
    """A qualitative episode figure (the paper's Fig. 5): rendered frames at the start, in
    between and at the end, each titled with its step and distance to the goal, beside the
    distance-to-goal curve of every step.

    Args:
        frames: RGB uint8 images, ``frames[0]`` before the first action (``run_episode(frames=[])``);
            the env's renderer draws the goal into them.
        path: the PNG to write (atomically; an existing file needs ``force``).
        distances: distance to the goal after each frame (``len(frames)`` values), or None.
        panels: how many frames to show (start and final included).
        title, note: the figure's title, and a small line under the frames (e.g. what the goal looks like).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = [f for f in frames if f is not None]
    idx = frame_indices(len(frames), panels)
    if distances is not None and len(distances) != len(frames):
        raise ValueError(f"{len(distances)} distances for {len(frames)} frames: give one per frame "
                         "(the initial distance first)")
    extra = 1 if distances is not None else 0
    fig, axes = plt.subplots(1, len(idx) + extra, figsize=(2.6 * (len(idx) + extra), 3.0),
                             gridspec_kw={"width_ratios": [1] * len(idx) + [1.2] * extra})
    axes = np.atleast_1d(axes)
    for ax, i in zip(axes, idx):
        ax.imshow(np.asarray(frames[i], dtype=np.uint8))
        ax.set_xticks([])
        ax.set_yticks([])
        label = "start" if i == 0 else ("final" if i == len(frames) - 1 else "")
        d = "" if distances is None or distances[i] is None else f", d={distances[i]:.3g}"
        ax.set_title(f"step {i}{' (' + label + ')' if label else ''}{d}", fontsize=8)
    if extra:
        ax = axes[-1]
        ax.plot(range(len(distances)), [np.nan if d is None else d for d in distances], "o-", ms=3)
        ax.plot(idx, [np.nan if distances[i] is None else distances[i] for i in idx], "o", color="tab:red",
                ms=6, mfc="none", label="shown")
        ax.set_xlabel("step")
        ax.set_ylabel("distance to goal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    if note:
        fig.text(0.01, 0.01, note, fontsize=7, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.05 if note else 0, 1, 1))
    with atomic_path(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return idx


def plot_planner_episodes(logs: dict, path, force: bool = False, title: str | None = None):
    """Episodes of several planners from the same starts: distance to the goal per step (thin:
    each episode, thick: the mean) and each episode's final distance side by side.

    ``logs`` maps a planner name to its episode logs (``run_episode``), episode k of every
    planner starting alike. Returns the PNG's path.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6), gridspec_kw={"width_ratios": [1.4, 1]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    width = 0.8 / max(len(logs), 1)
    for i, (name, eps) in enumerate(logs.items()):
        c = colors[i % len(colors)]
        curves = [[e["initial_metrics"]["distance"], *[np.nan if r.get("distance") is None else r["distance"]
                                                       for r in e["steps"]]] for e in eps]
        for d in curves:
            a1.plot(range(len(d)), d, color=c, alpha=0.3, lw=1)
        # an episode that ended early (goal reached) keeps its last distance in the mean
        n = max(len(d) for d in curves)
        padded = [d + [d[-1]] * (n - len(d)) for d in curves]
        a1.plot(range(n), np.nanmean(padded, axis=0), color=c, lw=2.5, label=f"{name.upper()} mean")
        fin = [e["metrics"]["distance"] for e in eps]
        a2.bar(np.arange(len(fin)) + i * width, fin, width, color=c, label=name.upper())
    a1.xaxis.set_major_locator(MaxNLocator(integer=True))
    a1.set_xlabel("push")
    a1.set_ylabel("distance to the goal")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    k = max(len(v) for v in logs.values())
    a2.set_xticks(np.arange(k) + width * (len(logs) - 1) / 2, [str(j) for j in range(k)])
    a2.set_xlabel("episode (same start and goal for every planner)")
    a2.set_ylabel("final distance")
    a2.grid(alpha=0.3, axis="y")
    a2.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def save_episode_gif(frames, distances, path, fps: int = 2, force: bool = False, label: str = ""):
    """One episode as a GIF (matplotlib's PillowWriter): each rendered frame titled with its
    step and distance to the goal. ``distances``: one per step (after it), so ``frames`` has one
    more (the start). Returns the GIF's path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    frames = [np.asarray(f, dtype=np.uint8) for f in frames if f is not None]
    if not frames:
        raise ValueError("no frames to write: the env's render() returned nothing")
    dist = [None, *distances][:len(frames)]
    fig, ax = plt.subplots(figsize=(3.2, 3.4))
    ax.set_axis_off()
    im = ax.imshow(frames[0])
    head = ax.set_title("", fontsize=9)

    def show(i):
        im.set_data(frames[i])
        d = "" if dist[i] is None else f", distance {dist[i]:.0f}"
        head.set_text(f"{label} {'start' if i == 0 else f'push {i}'}{d}".strip())
        return im, head

    anim = FuncAnimation(fig, show, frames=len(frames), blit=False)
    with atomic_path(path, force=force, suffix=".gif") as tmp:
        anim.save(str(tmp), writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return path
