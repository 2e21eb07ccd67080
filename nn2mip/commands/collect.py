"""``nn2mip collect TASK``: random-interaction transitions of a task into an ``.npz`` dataset."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading


def add_parser(subparsers):
    from nn2mip.envs.registry import TASKS

    sizes = ", ".join(f"{n} {s.transitions:,}" for n, s in sorted(TASKS.items()))
    p = subparsers.add_parser(
        "collect", help="collect random-interaction transitions from a task into an .npz dataset",
        description=f"Collect random pushes / actions from a task. Default sizes (the paper's): {sizes}.\n\n"
                    "Ctrl-C (SIGINT) or SIGTERM stops every worker at once and exits with status 130 or 143, "
                    "leaving the output file as it was: it is written, atomically, only when the collection is "
                    "complete.")
    p.add_argument("task", help=f"task name: {', '.join(sorted(TASKS))} (pushing = push_t), or pwa "
                               "(the PWA recovery samples; --env function=pwa1|pwa2, default 1,600)")
    from nn2mip.commands.arguments import positive_count

    p.add_argument("--transitions", "-n", type=positive_count, default=None, help="number of transitions (default: the paper's)")
    p.add_argument("--quick", action="store_true", help="a small dataset (a few thousand transitions) for trying things")
    p.add_argument("-o", "--output", default=None, help="output .npz (default: data/TASK.npz)")
    p.add_argument("--episode-length", type=positive_count, default=None, help="actions per episode (default: the task's)")
    p.add_argument("--workers", "-j", type=positive_count, default=None, help="processes (default: the CPU count, at most 8)")
    p.add_argument("--seed", type=int, default=0,
                   help="collection seed: the data depend on it alone, not on --workers")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="task constructor argument, e.g. --env n_colors=3 --env n_per_color=2 (repeatable)")
    p.add_argument("--n-colors", type=int, default=None, help="sorting: colours (2 or 3)")
    p.add_argument("--n-per-color", type=int, default=None, help="sorting: objects per colour (1 to 4)")
    p.add_argument("--n-keypoints", type=int, default=None, help="rope: keypoints (4, or 8)")
    p.add_argument("--force", action="store_true", help="overwrite the output file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM while collecting, so the workers are stopped and
    the output left as it was (a BaseException: no ``except Exception`` swallows it)."""

    signum = signal.SIGTERM


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM raises :class:`Terminated` (as SIGINT raises KeyboardInterrupt) inside the block."""
    if threading.current_thread() is not threading.main_thread():  # handlers live in the main thread
        yield
        return

    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _file_id(path):
    """What tells whether ``path`` was replaced: (inode, mtime, size), or None if absent."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def _parse_env(items) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--env {item!r}: expected KEY=VALUE, e.g. --env n_colors=3")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def run(args) -> int:
    import time

    from nn2mip.envs.collect import collect_to_file
    from nn2mip.envs.registry import spec

    if args.task == "pwa":
        return _run_pwa(args)
    try:
        s = spec(args.task)
        env_kw = _parse_env(args.env)
    except ValueError as exc:
        print(f"nn2mip collect: error: {exc}", file=sys.stderr)
        return 2
    for key in ("n_colors", "n_per_color", "n_keypoints"):
        if getattr(args, key) is not None:
            env_kw[key] = getattr(args, key)
    transitions = args.transitions
    if transitions is None:
        transitions = s.quick_transitions if args.quick else s.transitions
    workers = args.workers or max(1, min(8, os.cpu_count() or 1))
    out = args.output or f"data/{s.name}.npz"
    t0 = time.perf_counter()
    before = _file_id(out)
    try:
        with _sigterm_raises():
            ds = collect_to_file(out, s.name, force=args.force, transitions=transitions,
                                 episode_length=args.episode_length, seed=args.seed, workers=workers,
                                 progress=not args.no_progress, **env_kw)
    except ValueError as exc:  # bad task parameters (e.g. n_colors=5): name them, no traceback
        print(f"nn2mip collect: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        if _file_id(out) == before:
            kept = f"{out} is unchanged" if before is not None else f"nothing was written to {out}"
        else:
            kept = f"{out} was written just before the signal"
        print(f"nn2mip collect: interrupted by {signal.Signals(signum).name}: stopped the workers; {kept}",
              file=sys.stderr)
        return 128 + signum
    dt = time.perf_counter() - t0
    print(f"wrote {out}: {ds.episodes} episodes x {ds.actions.shape[1]} actions = {ds.transitions:,} transitions "
          f"of {s.name} (obs_dim {ds.obs_dim}, action_dim {ds.action_dim}) in {dt:.1f} s with {workers} worker(s)")
    return 0


def _run_pwa(args) -> int:
    """PWA functions are a supervised dataset (no dynamics): delegate to ``nn2mip.envs.pwa``."""
    try:
        from nn2mip.envs import pwa
    except ModuleNotFoundError:
        print("nn2mip collect: error: the PWA dataset generator (nn2mip.envs.pwa) is not in this version",
              file=sys.stderr)
        return 2
    try:
        opts = _parse_env(args.env)
        fn = opts.pop("function", "pwa1")
        if opts:
            raise ValueError(f"pwa takes only --env function=NAME, not {', '.join(opts)}")
        n = args.transitions or (200 if args.quick else 1600)
        out = args.output or "data/pwa.npz"
        pwa.save_npz(out, fn, n=n, seed=args.seed, force=args.force)
    except (KeyError, ValueError) as exc:
        print(f"nn2mip collect: error: {str(exc).strip(chr(39))}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {n} samples of PWA function {fn!r}")
    return 0
