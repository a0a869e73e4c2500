"""Desk-app benchmark: cold start to a usable window, plan + draw after the click, the longest UI-thread
stall while a simulation runs in its worker, and the idle app's memory.

Targets (issue 14): cold start <= 3 s on the 2-core machine, plan + draw <= 3 s, longest stall <= 100 ms,
idle memory <= 500 MB. Each measurement runs in a fresh Python process (``--child``) with the offscreen
Qt platform, so imports are cold for the start-up figure (the OS file cache is warm after the first).
Writes tests/bench/results/app.md.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
NIGHT = "2024-06-17"


def child() -> None:
    t_proc = float(os.environ["BENCH_T0"])
    sys.path.insert(0, str(ROOT))
    import tempfile

    from PySide6.QtCore import QSettings, QTimer
    from PySide6.QtWidgets import QApplication
    app = QApplication(sys.argv[:1])
    from app.qt.window import MainWindow
    from lcsim_core.paths import TLE_DIR
    tmp = Path(tempfile.mkdtemp(prefix="lcsim-bench-"))
    win = MainWindow(settings=QSettings(str(tmp / "s.ini"), QSettings.IniFormat))
    win.errors.dialogs = False
    win.restore(station="pogs", catalog=str(TLE_DIR / "celestrak-weather-2024-06-17.tle"), date=NIGHT)
    win.show()
    app.processEvents()
    t_ready = time.time()
    out = {"cold_start_s": t_ready - t_proc}

    def pump_until(cond, timeout=600):
        t0 = time.time()
        while time.time() - t0 < timeout:
            app.processEvents()
            if cond():
                return
            time.sleep(0.002)

    def rss_mb(pid="self"):
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return float("nan")

    out["idle_rss_after_start_mb"] = rss_mb()
    # plan + draw: from the click to the drawn night view
    t0 = time.perf_counter()
    win.night_view.plan_btn.click()
    pump_until(lambda: win.night_view.result is not None)     # show_result has drawn the night view
    win.night_view.timeline.grab()          # force the paint of the timeline and the polar view
    win.night_view.polar.grab()
    out["plan_and_draw_s"] = time.perf_counter() - t0
    # then the background work the plan starts (the schedule, loading the simulation chain) finishes
    t_follow = time.perf_counter() + 1.0
    pump_until(lambda: time.perf_counter() > t_follow and not win.jobs)
    out["background_after_plan_s"] = time.perf_counter() - t0
    out["plan_only_s"] = win.night_view.result.timings["plan_s"]
    out["n_windows"] = len(win.night_view.result.plan.windows)
    out["step_s"] = win.night_view.result.plan.step_s
    time.sleep(0.5)
    app.processEvents()
    out["idle_rss_after_plan_mb"] = rss_mb()
    from app.qt.procworker import worker
    proc = worker()._proc
    out["sim_process_idle_rss_mb"] = rss_mb(proc.pid) if proc is not None and proc.is_alive() else float("nan")
    # the longest UI stall during a simulation (the default Simulate settings, one window with a frame)
    sv = win.simulate_view
    which = os.environ.get("BENCH_WINDOW", "GOES 16")
    for i in range(sv.window_box.count()):
        if which in sv.window_box.itemText(i):
            sv.window_box.setCurrentIndex(i)
            break
    ticks = []
    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
    timer.start()
    t0 = time.perf_counter()
    ticks.append(t0)
    sv.start(out_dir=tmp / "sim")
    pump_until(lambda: sv.job is None)
    t1 = time.perf_counter()
    timer.stop()
    ticks.append(t1)
    gaps = sorted((b - a for a, b in zip(ticks[:-1], ticks[1:])), reverse=True)
    out.update(sim_window=sv.window_box.currentText(), sim_s=t1 - t0, sim_state=sv.state,
               stall_max_ms=1e3 * gaps[0], stall_p99_ms=1e3 * gaps[max(0, len(gaps) // 100)],
               stall_over_100ms=int(sum(g > 0.1 for g in gaps)), ticks=len(ticks),
               sim_exposures=int(sv.max_exp.value()), sim_frames=int(sv.n_frames.value()),
               errors=list(win.errors.messages))
    out["rss_after_sim_mb"] = rss_mb()
    proc = worker()._proc
    out["sim_process_rss_after_sim_mb"] = rss_mb(proc.pid) if proc is not None and proc.is_alive() else float("nan")
    win.close()
    print("BENCH " + json.dumps(out), flush=True)


def run_child(extra_env=None) -> dict:
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", BENCH_T0=repr(time.time()), PYTHONPATH=str(ROOT))
    env.update(extra_env or {})
    env["BENCH_T0"] = repr(time.time())
    p = subprocess.run([sys.executable, __file__, "--child"], env=env, capture_output=True, text=True, timeout=900)
    for line in p.stdout.splitlines():
        if line.startswith("BENCH "):
            return json.loads(line[6:])
    raise RuntimeError(p.stdout[-2000:] + p.stderr[-3000:])


def main() -> int:
    runs = [run_child() for _ in range(2)]
    load = os.getloadavg()[0]
    rows = []
    for k, r in enumerate(runs):
        rows.append(f"| {k + 1} | {r['cold_start_s']:.2f} | {r['plan_and_draw_s']:.2f} ({r['plan_only_s']:.2f} plan; "
                    f"schedule + sim modules ready at {r['background_after_plan_s']:.1f}) "
                    f"| {r['stall_max_ms']:.0f} | {r['stall_p99_ms']:.0f} | {r['stall_over_100ms']} | {r['sim_s']:.1f} "
                    f"| {r['idle_rss_after_start_mb']:.0f} / {r['idle_rss_after_plan_mb']:.0f} + {r['sim_process_idle_rss_mb']:.0f} "
                    f"| {r['rss_after_sim_mb']:.0f} + {r['sim_process_rss_after_sim_mb']:.0f} |")
    r0 = runs[0]
    text = "\n".join([
        "# Desk app benchmark (app/qt)",
        "",
        f"Offscreen Qt, a fresh process per run; POGS, the bundled catalogue ({r0['n_windows']} windows), night of "
        f"{NIGHT}, step {r0['step_s']:g} s, SNR constraint on. Simulation: {r0['sim_window']}, "
        f"{r0['sim_exposures']} exposures, {r0['sim_frames']} frame(s) of 4096², in the app's simulation process "
        f"while a 10 ms UI-thread QTimer records its gaps. Load average {load:.1f} on 2 shared CPUs. "
        "Targets: start <= 3 s, plan + draw <= 3 s, stall <= 100 ms, idle <= 500 MB.",
        "",
        "| run | cold start s | plan + draw s | longest stall ms | p99 gap ms | gaps > 100 ms | simulation s "
        "| idle RSS MB (start / after plan + simulation process) | RSS after simulation MB (window + simulation process) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        *rows,
        "",
        f"Simulation end state: {r0['sim_state']}; errors shown: {r0['errors'] or 'none'}.",
        ""])
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "app.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    if "--child" in sys.argv:
        child()
    else:
        sys.exit(main())
