"""PNG figures drawn in a second process while the simulation goes on.

A night's figures (the plan's elevation chart, one light curve per object) cost ~1.5-2 s of CPU
in matplotlib, all of it independent of the simulation that follows. :class:`PlotWorker` draws
them in one child process (``spawn``: a fresh interpreter, nothing inherited from a process that
may hold GL contexts or threads), so on a machine with two or more cores they are off the
critical path: the main process hands over the table (pickled) and goes on with the next object.

Each figure is still written atomically (:func:`lcsim_core.io.save_figure`, in the child); the
data files (ECSV) stay in the main process. :meth:`PlotWorker.wait` collects every figure
submitted (the caller does so before it reports a set complete, and also when it is interrupted,
so every finished object keeps its figure); a figure that failed raises there. Without a second
core (``os.cpu_count() < 2``), with ``LCSIM_PLOT_WORKER=0``, or when the child cannot start, the
figures are drawn in the calling process at submission, as before.
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["PlotWorker", "lightcurve_png", "plan_png"]


def lightcurve_png(table, title: str, path) -> Path:
    """Draw :func:`lcsim_core.lightcurve.plot_lightcurve` of ``table`` into ``path`` (110 dpi, atomic)."""
    from .io import save_figure
    from .lightcurve import plot_lightcurve

    return save_figure(plot_lightcurve(table, title), path, dpi=110)


def plan_png(plan, path) -> Path:
    """Draw :func:`lcsim_core.plan.plot_plan` of ``plan`` into ``path`` (110 dpi, atomic)."""
    from .io import save_figure
    from .plan import plot_plan

    return save_figure(plot_plan(plan), path, dpi=110)


def _warm() -> None:
    """Import matplotlib and the plotting modules in the child while the parent works."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure  # noqa: F401
    from . import lightcurve, plan  # noqa: F401


def _in_child() -> bool:
    env = os.environ.get("LCSIM_PLOT_WORKER", "").strip()
    if env in ("0", "no", "off", "false"):
        return False
    return (os.cpu_count() or 1) >= 2


_POOL = None
_POOL_LOCK = __import__("threading").Lock()


def _shared_pool():
    """The process's one drawing child (started on first use, reused by every later night in the
    process: tests and the desk app run many; shut down at exit); None when it cannot start."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            import atexit
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), initializer=_warm)
            atexit.register(_shutdown)
        return _POOL


def _shutdown() -> None:
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


def _drop_pool(pool) -> None:
    """Forget a broken pool (its child died), so the next session starts a fresh one."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is pool:
            _POOL = None
    try:
        pool.shutdown(wait=False, cancel_futures=True)
    except Exception:  # noqa: BLE001
        pass


class PlotWorker:
    """One batch of figures: ``submit(fn, *args, on_error=None)`` a module-level drawing function
    (:func:`lightcurve_png`, :func:`plan_png`), ``wait()`` for all of them; leaving the context waits.
    ``on_error()``: called (in this process) when that figure failed, before the error is raised (the
    night removes the object's other files). ``background=None`` decides from the machine (module
    docstring)."""

    def __init__(self, background: bool | None = None):
        self.background = _in_child() if background is None else bool(background)
        self._pending = []                      # (future, fn, args, on_error)

    def _pool(self):
        if not self.background:
            return None
        try:
            return _shared_pool()
        except Exception:  # noqa: BLE001 - no child (sandbox, no semaphores): draw here
            self.background = False
            return None

    def start(self) -> "PlotWorker":
        """Start the child now (it imports matplotlib while the caller goes on)."""
        pool = self._pool()
        if pool is not None:
            try:
                pool.submit(_warm)
            except Exception:  # noqa: BLE001
                _drop_pool(pool)
                self.background = False
        return self

    def submit(self, fn, *args, on_error=None) -> None:
        pool = self._pool()
        if pool is not None:
            try:
                self._pending.append((pool.submit(fn, *args), fn, args, on_error))
                return
            except Exception:  # noqa: BLE001 - the child died: draw here from now on
                _drop_pool(pool)
                self.background = False
        try:
            fn(*args)                           # drawn now; an error raises here, as a direct call would
        except BaseException:
            if on_error is not None:
                on_error()
            raise

    def wait(self) -> None:
        """Wait for every submitted figure; each failed one's ``on_error`` runs, then the first failure
        is raised (after all have finished)."""
        from concurrent.futures.process import BrokenProcessPool

        pending, self._pending = self._pending, []
        error = None
        for fut, fn, args, on_error in pending:
            try:
                try:
                    fut.result()
                except BrokenProcessPool:       # the child died (not the figure's fault): draw it here
                    if _POOL is not None:
                        _drop_pool(_POOL)
                    self.background = False
                    fn(*args)
            except BaseException as exc:  # noqa: BLE001 - re-raised below
                if on_error is not None:
                    on_error()
                error = error or exc
        if error is not None:
            raise error

    def __enter__(self) -> "PlotWorker":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.wait()
            return
        try:                                    # finished items keep their figures; the original error wins
            self.wait()
        except BaseException:  # noqa: BLE001
            pass
