"""What the user sees: head/frame updates per second in the real main window, ``python -m benchmarks.live_gui``.

The same generated video as :mod:`benchmarks.live` (the default head rendered with random-ish
actions and a moving pose over a textured background, 640x480), but written at 60 fps, and an
AAM trained on other renders of it. Then the real :class:`labeler.main_window.MainWindow`
(1500x950, Animate tab in front, live-preview dock visible) plays the video through the dock
(:class:`animator.ui.live_dock.LivePanel`, its worker process, real-time pacing with frame
dropping, as a user's Start does) for ``--seconds`` seconds.

Counted, all in the GUI thread:

* ``head_frames_painted``: :meth:`animator.ui.head_view.HeadView.paintGL` calls that drew a live
  result not drawn before (the view's ``live_frames_painted``);
* ``frame_label_new``: paint events of the dock's frame view that drew a new frame;
* ``results_shown``: results the dock handed to its widgets.

``frames_shown_per_s`` is the smaller of the first two per second of the run (a result counts
as shown when both the head and the frame reached the screen). ``pipeline_fps`` is the worker's
rate (frames fitted per second, dropped ones excluded) from the same run, beside it. The dock
fits on demand (:attr:`animator.ui.live_dock.LivePanel.fit_on_demand`): the worker fits the
newest frame when the GUI takes the last result, so ``pipeline_fps`` follows the shown rate and
``pipeline_results_discarded`` (results fitted but replaced unseen) stays 0;
``--no-fit-on-demand`` measures the worker fitting every frame it keeps up with.
``capture_to_frame_paint_ms_median`` is the latency the user sees: from a frame's capture in the
worker to the paint event that draws it in the dock. The measured seconds run Qt's event loop
(``QEventLoop.exec``), as the application does.
``gui_ms`` breaks down the GUI thread's time per result (head draw, result display, ...), and
``gui_process_threads_cpu_per_s`` the process's CPU by thread (the GUI thread, llvmpipe's
rasteriser threads, the dock's pipeline thread, Qt's pool). The head view is pipelined (it shows
each streamed frame one paint late and draws the next meanwhile, :class:`animator.ui.head_view.HeadView`);
``--no-pipeline`` measures the draw-and-wait view in the same conditions.
On a machine shared with other work the GUI process may not get a core: ``gui_process_cpu_per_s``
is the CPU it got, and ``frames_shown_per_gui_cpu_s`` the frames it shows per CPU-second (what one
free core would allow at most), which depends far less on the load than the rates do.

Needs an X display with OpenGL 3.3 (Mesa llvmpipe under Xvfb here); without ``DISPLAY`` it
re-runs itself under ``xvfb-run`` when that exists. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def thread_cpu_seconds():
    """CPU seconds (user + system) per thread name of this process, from ``/proc/self/task`` ({} elsewhere)."""
    out = {}
    base = "/proc/self/task"
    try:
        tids = os.listdir(base)
    except OSError:
        return out
    tick = os.sysconf("SC_CLK_TCK")
    for tid in tids:
        try:
            with open(f"{base}/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"{base}/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue   # the thread ended meanwhile
        # fields after the name: state is [0], utime [11], stime [12]
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def _reexec_under_xvfb(argv):
    """Run this module again under ``xvfb-run`` (returns its exit code), or None without one."""
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        return None
    cmd = [xvfb, "-a", "-s", "-screen 0 1920x1080x24", sys.executable, "-m", "benchmarks.live_gui", *argv]
    return subprocess.call(cmd)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="how long the preview plays")
    ap.add_argument("--frames", type=int, default=600, help="frames in the generated 60 fps video (it loops)")
    ap.add_argument("--train", type=int, default=60, help="renders the AAM is trained on")
    ap.add_argument("--model", metavar="AAM", help="play with this .aam (e.g. one trained on photos with a cascade, "
                    "which the dock fits with its cascade) instead of an AAM trained on --train renders")
    ap.add_argument("--size", default="1500x950", help="main window size")
    ap.add_argument("--quality", default=None, help="head view quality preset (default: the view's default)")
    ap.add_argument("--look", choices=("realistic", "classic"), default=None,
                    help="head view look (default: the view's, realistic); classic for a same-conditions baseline")
    ap.add_argument("--front", choices=("animate", "label"), default="animate", help="tab in front")
    ap.add_argument("--no-pipeline", action="store_true",
                    help="head view draws and waits in every paint (HeadView.pipelined = False), for a baseline")
    ap.add_argument("--no-fit-on-demand", action="store_true",
                    help="the worker fits every frame it keeps up with (LivePanel.fit_on_demand = False), for a baseline")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--default-samples", type=int, default=None,
                    help="MSAA samples of Qt's default surface format (default: set_default_gl_format's)")
    ap.add_argument("--profile", metavar="FILE", help="write a cProfile of the GUI thread's run to FILE")
    ap.add_argument("--screenshot", metavar="PNG", help="save the main window (QWidget.grab) at the end of the run, "
                    "and the head view alone beside it (NAME-head.png)")
    args = ap.parse_args(argv)

    if not os.environ.get("DISPLAY"):
        rc = _reexec_under_xvfb(argv)
        if rc is None:
            print("benchmarks.live_gui needs an X display (or xvfb-run)", file=sys.stderr)
            return 2
        return rc
    os.environ["QT_QPA_PLATFORM"] = "xcb"

    import numpy as np

    from aam.model_io import save_aam
    from benchmarks.live import HeadFrames, train_render_model, write_video

    load0 = os.getloadavg()
    tmp = tempfile.mkdtemp(prefix="aam-live-gui-")
    video = os.path.join(tmp, "live60.avi")
    t0 = time.perf_counter()
    frames = HeadFrames(seed=args.seed)
    n_written = write_video(video, (img for img, _, _ in frames.sequence(args.frames, fps=60.0)), fps=60.0)
    if args.model:
        model_path = os.path.abspath(args.model)
    else:
        model = train_render_model(frames, n_train=args.train, seed=args.seed + 1)
        model_path = os.path.join(tmp, "model.aam")
        save_aam(model, model_path)
    frames.release()
    print(f"video ({n_written} frames at 60 fps) and model ready in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)

    from animator.ui.head_view import set_default_gl_format
    if args.default_samples is None:
        set_default_gl_format()
    else:
        set_default_gl_format(samples=args.default_samples)
    from PySide6.QtCore import QSettings
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(["live_gui"])
    settings = QSettings(os.path.join(tmp, "settings.ini"), QSettings.Format.IniFormat)
    from labeler.main_window import MainWindow

    win = MainWindow(settings)
    win.show_error_dialogs = False
    w, h = (int(v) for v in args.size.lower().split("x"))
    win.resize(w, h)
    tab = win.animator_tab
    dock = win.live_dock
    panel = dock.widget()
    panel.show_error_dialogs = False
    tab.show_error_dialogs = False
    dock.setVisible(True)
    # the tabs may be wrapped (scroll areas): pick them by their titles
    want = "Animate" if args.front == "animate" else "Label"
    titles = [win.tabs.tabText(i) for i in range(win.tabs.count())]
    if want not in titles:
        print(f"no {want} tab in the main window (tabs: {titles})", file=sys.stderr)
        return 1
    win.tabs.setCurrentIndex(titles.index(want))
    win.show()
    view = tab.view
    if args.quality is not None:
        view.set_quality(args.quality)
    if args.look is not None:
        view.set_renderer_option("look", args.look)
    view.pipelined = not args.no_pipeline

    def pump(seconds, until=None):
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            app.processEvents()
            if until is not None and until():
                return True
            time.sleep(0.002)
        return until() if until is not None else True

    if not pump(120.0, lambda: tab.head is not None and view.renderer is not None and view.luts_ready):
        print("the head view did not come up (no head or no OpenGL)", file=sys.stderr)
        return 1
    pump(0.5)

    fv = panel.frame_view

    panel.fit_on_demand = not args.no_fit_on_demand
    panel.set_source("video", video, loop=True)
    if not panel.load_model(model_path):
        print(f"cannot load the model: {panel.errors}", file=sys.stderr)
        return 1
    if not panel.start():
        print(f"the preview did not start: {panel.errors}", file=sys.stderr)
        return 1
    # wait for the worker process (imports, model, head) and the first frame shown
    if not pump(180.0, lambda: panel.frames_shown > 0):
        print(f"no frame arrived: {panel.errors}", file=sys.stderr)
        panel.stop()
        return 1
    pump(1.0)  # warm-up

    from collections import defaultdict
    show_ms = defaultdict(list)
    orig_show = panel.show_result

    def timed_show(res):
        t = time.perf_counter()
        orig_show(res)
        show_ms["show_result"].append((time.perf_counter() - t) * 1e3)
        for k, v in getattr(panel, "last_show_breakdown", {}).items():
            show_ms[k].append(v)

    # latency the user sees: from the frame's capture (the worker's perf_counter: one monotonic
    # clock for every process here) to the paint event that draws it in the dock's frame view
    captured = {}
    latency_ms = []

    def timed_show_capture(res, _show=timed_show):
        _show(res)
        if getattr(res, "t_capture", None) is not None:
            captured[fv.frames_set] = res.t_capture

    from PySide6.QtCore import QEvent, QObject

    class PaintLatency(QObject):
        def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
            if ev.type() == QEvent.Type.Paint:
                t = captured.pop(fv.frames_set, None)
                if t is not None:
                    latency_ms.append((time.perf_counter() - t) * 1e3)
                captured.clear()
            return False

    latency_filter = PaintLatency()
    fv.installEventFilter(latency_filter)
    panel.show_result = timed_show_capture
    paint_ms = []
    view.frameTimed.connect(lambda ms: paint_ms.append(ms))
    head0, label0, shown0 = view.live_frames_painted, fv.frames_painted, panel.frames_shown
    paints0 = view.frames_painted
    shadows0 = view.renderer.shadow_maps_drawn
    stats = panel.thread.stats
    out0, drop0 = stats.frames_out, stats.frames_dropped
    discarded0 = panel.thread.results_discarded
    c0 = time.process_time()
    threads0 = thread_cpu_seconds()
    prof = None
    if args.profile:
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    t_start = time.perf_counter()
    # the measured seconds run Qt's own event loop, as the application does (app.exec()): it
    # sleeps until the next event instead of polling, so a result is handled when it arrives
    from PySide6.QtCore import QEventLoop, Qt, QTimer
    loop = QEventLoop()
    end = QTimer()
    end.setSingleShot(True)
    end.setTimerType(Qt.TimerType.PreciseTimer)
    end.timeout.connect(loop.quit)
    end.start(int(round(args.seconds * 1e3)))
    loop.exec()
    elapsed = time.perf_counter() - t_start
    render_px = list(view.render_size())   # while the stream runs (a still picture is drawn larger)
    if prof is not None:
        prof.disable()
        prof.dump_stats(args.profile)
    cpu_gui_process = time.process_time() - c0
    threads1 = thread_cpu_seconds()
    if args.screenshot:
        # what the window shows while the preview runs (the widgets paint themselves into the grab)
        win.grab().save(args.screenshot)
        root, ext = os.path.splitext(args.screenshot)
        view.grab().save(f"{root}-head{ext or '.png'}")
    head_new = view.live_frames_painted - head0
    label_new = fv.frames_painted - label0
    results_shown = panel.frames_shown - shown0
    fitted = stats.frames_out - out0
    dropped = stats.frames_dropped - drop0
    discarded = panel.thread.results_discarded - discarded0
    fit_on_demand = panel.thread.demand is not None
    fv.removeEventFilter(latency_filter)
    panel.show_result = orig_show
    panel.stop()
    pump(0.5)
    gl = view.renderer.gl_info() if view.renderer is not None else {}
    out = {
        "benchmark": "live_gui", "window": [w, h], "front_tab": args.front, "seconds": round(elapsed, 2),
        "model": model_path if args.model else f"trained on {args.train} renders",
        # the dock runs FacePipeline's default fitter, the model's quickest
        "dock_fitter": panel.model.resolve_fitter("quickest"),
        "video_fps": 60, "video_size": [640, 480], "quality": view.quality,
        "look": view.renderer.look if view.renderer is not None else None, "pipelined": view.pipelined,
        "head_view_px": [view.width(), view.height()], "head_render_px": render_px,
        # after the stop the picture is still: the head view draws it at its still quality
        "head_still_px": list(view.render_size()) if view.settled else None,
        "frame_label_px": [panel.frame_view.width(), panel.frame_view.height()],
        "frames_shown_per_s": round(min(head_new, label_new) / elapsed, 2),
        "head_frames_per_s": round(head_new / elapsed, 2),
        "frame_label_new_per_s": round(label_new / elapsed, 2),
        "results_shown_per_s": round(results_shown / elapsed, 2),
        "head_paints_per_s": round((view.frames_painted - paints0) / elapsed, 2),
        # the draft preset redraws the shadow map only when a vertex moved more than a texel
        "head_shadow_maps_per_s": round((view.renderer.shadow_maps_drawn - shadows0) / elapsed, 2),
        "pipeline_fps": round(fitted / elapsed, 2),
        "pipeline_frames_dropped": int(dropped),
        # frames fitted whose result the GUI replaced by a newer one before showing it (fitted for nothing)
        "pipeline_results_discarded": int(discarded), "fit_on_demand": fit_on_demand,
        "capture_to_frame_paint_ms_median": round(float(np.median(latency_ms)), 1) if latency_ms else None,
        "gui_ms": {k: round(float(np.median(v)), 3) for k, v in sorted(show_ms.items()) if v},
        "head_paint_ms_median": round(float(np.median(paint_ms)), 3) if paint_ms else None,
        "gui_process_cpu_per_s": round(cpu_gui_process / elapsed, 3),
        # where that CPU went, by thread name (the GUI thread is the process's own name; llvmpipe-N
        # rasterise the head; the rest are Qt's and the dock's)
        "gui_process_threads_cpu_per_s": {k: round((threads1.get(k, 0.0) - v) / elapsed, 3)
                                          for k, v in sorted(threads0.items()) if threads1.get(k, 0.0) - v > 0.005 * elapsed},
        # load-independent: frames shown per CPU-second of this process (its threads and llvmpipe's)
        "frames_shown_per_gui_cpu_s": round(min(head_new, label_new) / max(cpu_gui_process, 1e-9), 2),
        "gl_renderer": gl.get("GL_RENDERER"), "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load0],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "errors": [f"{t}: {m}" for t, m in panel.errors + tab.errors],
        "goal_frames_shown_per_s": 30,
    }
    out["goal_met"] = bool(out["frames_shown_per_s"] >= 30)
    win.close()
    pump(0.3)
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
