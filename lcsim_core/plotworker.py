"""PNG figures (and the light-curve files) written by a second process while the simulation goes on.

A night's figures (the plan's elevation chart, one light curve per object) cost ~1.5-2 s of CPU
in matplotlib, all of it independent of the simulation that follows. :class:`PlotWorker` draws
them in one child process (a fresh ``python`` fed pickled jobs through a pipe: nothing inherited
from a process that may hold GL contexts or threads, and, unlike multiprocessing's "spawn", the
caller's ``__main__`` script is not imported again in the child), so on a machine with two or more
cores they are off the critical path: the main process hands over the table (pickled) and goes on
with the next object.

Each file is still written atomically (:func:`lcsim_core.io.save_figure`, :func:`~lcsim_core.io.write_table`,
in the child); the night also hands it each light curve's ECSV (:func:`lightcurve_files`: ~0.2 s of
astropy formatting per 4,000-row file), after validating the table itself. Jobs already in the pipe are
finished by the child even if the caller is killed (it reads to the end of its input). :meth:`PlotWorker.wait` collects every figure
submitted (the caller does so before it reports a set complete, and also when it is interrupted,
so every finished object keeps its figure); a figure that failed raises there. Without a second
core idle (fewer than 2 cores, or a load average at or above ``cores - 0.5``), with
``LCSIM_PLOT_WORKER=0``, or when the child cannot start, the figures are drawn in the calling process at
submission, as before (``LCSIM_PLOT_WORKER=1``: the child whatever the load).
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["PlotWorker", "lightcurve_png", "lightcurve_files", "plan_png"]


def lightcurve_png(table, title: str, path) -> Path:
    """Draw :func:`lcsim_core.lightcurve.plot_lightcurve` of ``table`` into ``path`` (110 dpi, atomic)."""
    from .io import save_figure
    from .lightcurve import plot_lightcurve

    return save_figure(plot_lightcurve(table, title), path, dpi=110)


def lightcurve_files(table, ecsv, title: str, png) -> Path:
    """Write a night's light curve: ``ecsv`` (:func:`lcsim_core.lightcurve.write_lightcurve`, atomic), then
    its figure ``png`` (:func:`lightcurve_png`); on a failure of the figure the ECSV is removed again."""
    from .lightcurve import write_lightcurve

    write_lightcurve(table, ecsv)
    try:
        return lightcurve_png(table, title, png)
    except BaseException:
        Path(ecsv).unlink(missing_ok=True)
        raise


def plan_png(plan, path) -> Path:
    """Draw :func:`lcsim_core.plan.plot_plan` of ``plan`` into ``path`` (110 dpi, atomic)."""
    from .io import save_figure
    from .plan import plot_plan

    return save_figure(plot_plan(plan), path, dpi=110)


def _warm() -> None:
    """Import matplotlib and the plotting modules in the child, and draw one tiny figure with text and a
    date axis (font cache, Agg, PNG writer: ~0.4 s the first figure of a process pays), while the
    parent imports and plans."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.dates as mdates
    import numpy as np
    from matplotlib.figure import Figure
    from . import lightcurve, plan  # noqa: F401

    fig = Figure(figsize=(1, 1))
    ax = fig.subplots()
    ax.plot(np.array(["2026-01-01T00:00", "2026-01-01T01:00"], dtype="datetime64[s]"), [0, 1], ".-")
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M"))
    ax.set_title("warm", fontsize=9)
    ax.legend(["x"], fontsize=7)
    fig.savefig(io.BytesIO(), format="png", dpi=20)


def _in_child() -> bool:
    """Draw in the child only where a core is idle for it: two or more cores and a 1-minute load average
    under ``cores - 0.5`` (the child costs ~2.5 s of CPU of its own: its imports, the pickling; on a busy
    machine that is a loss: the default night at load 5-6 on 2 cores took 15.3 s with the child, 11.7 s
    without). ``LCSIM_PLOT_WORKER=1`` forces it, ``=0`` switches it off."""
    env = os.environ.get("LCSIM_PLOT_WORKER", "").strip().lower()
    if env in ("0", "no", "off", "false"):
        return False
    cores = os.cpu_count() or 1
    if env in ("1", "yes", "on", "true"):
        return cores >= 2
    try:
        load = os.getloadavg()[0]
    except (OSError, AttributeError):      # no load average (Windows): trust the core count
        load = 0.0
    return cores >= 2 and load < cores - 0.5


# ------------------------------------------------------------------ the child: a plain subprocess
# Not multiprocessing: its "spawn" start re-imports the parent's __main__ module in the child, which
# re-runs any script that calls simulate_night at top level without an ``if __name__ == "__main__"``
# guard. The child is ``python -c "...; _serve()"`` reading length-prefixed pickles on stdin.
def _send(fh, obj) -> None:
    import pickle
    import struct

    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    fh.write(struct.pack("<Q", len(data)) + data)
    fh.flush()


def _recv(fh):
    import pickle
    import struct

    head = fh.read(8)
    if len(head) < 8:
        return None
    (n,) = struct.unpack("<Q", head)
    data = fh.read(n)
    if len(data) < n:
        return None
    return pickle.loads(data)


def _serve() -> None:
    """The child's loop: (job id, function, args) in, (job id, None or the exception) out; EOF ends it."""
    import sys

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                     # nothing else may write to the result pipe
    try:
        _warm()
    except Exception:  # noqa: BLE001 - reported with the first job that needs it
        pass
    while True:
        msg = _recv(inp)
        if msg is None:
            return
        jid, fn, args = msg
        try:
            fn(*args)
            err = None
        except BaseException as exc:  # noqa: BLE001 - sent back to the parent
            err = exc
        try:
            _send(out, (jid, err))
        except Exception:  # noqa: BLE001 - an unpicklable error: its text
            _send(out, (jid, RuntimeError(f"{type(err).__name__}: {err}")))


class _Child:
    """One drawing subprocess and the thread that reads its answers into Futures."""

    def __init__(self):
        import subprocess
        import sys
        import threading
        from pathlib import Path

        root = str(Path(__file__).resolve().parent.parent)
        env = dict(os.environ, MPLBACKEND="Agg")
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen([sys.executable, "-c", "from lcsim_core.plotworker import _serve; _serve()"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=root)
        self.lock = threading.Lock()
        self.futures = {}
        self.next_id = 0
        self.dead = False
        import queue
        self.outbox = queue.Queue()             # pickled jobs; a thread writes them, so that the caller never
        self.reader = threading.Thread(target=self._read, name="lcsim-plotworker", daemon=True)   # blocks on a
        self.writer = threading.Thread(target=self._write, name="lcsim-plotworker-send", daemon=True)  # full pipe
        self.reader.start()
        self.writer.start()

    def _write(self) -> None:
        import struct

        while True:
            item = self.outbox.get()
            if item is None:
                break
            jid, data = item
            try:
                self.proc.stdin.write(struct.pack("<Q", len(data)) + data)
                self.proc.stdin.flush()
            except Exception:  # noqa: BLE001 - the child is gone
                with self.lock:
                    self.dead = True
                    fut = self.futures.pop(jid, None)
                if fut is not None:
                    fut.set_exception(_ChildDied("cannot reach the figure process"))
        try:
            self.proc.stdin.close()
        except Exception:  # noqa: BLE001
            pass

    def _read(self) -> None:
        try:
            while True:
                msg = _recv(self.proc.stdout)
                if msg is None:
                    break
                jid, err = msg
                with self.lock:
                    fut = self.futures.pop(jid, None)
                if fut is not None:
                    fut.set_result(None) if err is None else fut.set_exception(err)
        except Exception:  # noqa: BLE001 - a broken pipe: every waiting figure is redrawn by its owner
            pass
        with self.lock:
            self.dead = True
            left, self.futures = self.futures, {}
        for fut in left.values():
            fut.set_exception(_ChildDied("the figure process ended"))

    def submit(self, fn, *args):
        import pickle
        from concurrent.futures import Future

        fut = Future()
        with self.lock:
            if self.dead:
                raise _ChildDied("the figure process ended")
            jid = self.next_id
            self.next_id += 1
            data = pickle.dumps((jid, fn, args), protocol=pickle.HIGHEST_PROTOCOL)   # now: the caller may change
            self.futures[jid] = fut                                                  # its objects afterwards
        self.outbox.put((jid, data))
        return fut

    def close(self) -> None:
        self.outbox.put(None)
        self.writer.join(timeout=30)
        try:
            self.proc.wait(timeout=30)
        except Exception:  # noqa: BLE001
            self.proc.kill()


class _ChildDied(RuntimeError):
    """The drawing subprocess is gone (not the figure's fault): the figure is drawn in-process."""


_POOL = None
_POOL_LOCK = __import__("threading").Lock()


def _shared_pool():
    """The process's one drawing child (started on first use, reused by every later night in the
    process: tests and the desk app run many; closed at exit)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL.dead:
            import atexit

            _POOL = _Child()
            atexit.register(_shutdown)
        return _POOL


def _shutdown() -> None:
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is not None:
        pool.close()


def _drop_pool(pool) -> None:
    """Forget a broken child, so the next figure starts a fresh one."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is pool:
            _POOL = None
    try:
        pool.close()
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
        except Exception:  # noqa: BLE001 - no child (cannot start a process): draw here
            self.background = False
            return None

    def start(self) -> "PlotWorker":
        """Start the child now (it imports matplotlib while the caller goes on)."""
        self._pool()                            # the child warms itself up (imports) as it starts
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
        pending, self._pending = self._pending, []
        error = None
        for fut, fn, args, on_error in pending:
            try:
                try:
                    fut.result()
                except _ChildDied:              # the child died (not the figure's fault): draw it here
                    if _POOL is not None and _POOL.dead:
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
