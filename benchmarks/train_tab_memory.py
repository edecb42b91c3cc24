"""Peak memory of training from the Train tab against the command line's ``train`` on the same images.

    python -m benchmarks.train_tab_memory [--data ../shared/datasets/lfpw/trainset] [--limit N]
                                          [--workdir DIR] [--eager-baseline]

Both runs train the same AAM from the same images with the Train tab's default settings
(iBUG-68, IGO features, scales 0.5 and 1, reference diagonal 150 px; for 805 images 11/15 shape
and 106/150 appearance modes), each in a fresh process whose peak resident set size the parent
reads with ``os.wait4`` (``ru_maxrss`` of that child alone). The tab runs first and reports the
parameters it trained with; the command line is given the same ones:

``cli``
    ``python -m labeler.cli train DATA --out ...``, exactly what ``aam-workbench train`` runs.
``tab``
    A real :class:`labeler.train_tab.TrainTab` under ``QT_QPA_PLATFORM=offscreen`` on a labelling
    project of the same images (``.pts`` imported as verified, nothing held out): the
    benchmark clicks *Train* and runs the Qt event loop until ``model_trained``, so the worker
    thread, progress signals and the tab's own code path are the ones a user gets.
``eager`` (with ``--eager-baseline``)
    The Train tab's former code path: every image decoded into a list first, then
    ``train_aam`` on the arrays (what streaming from paths replaced).

The project must hold its images inside its folder, and symbolic links that resolve outside are
refused (:func:`labeler.project.check_relative_path`), so the images and ``.pts`` files are
hard-linked into a project folder under ``--workdir`` when it is on the same file system as the
data, else copied there (``project_files`` in the output says which); the folder is removed at
the end unless ``--keep``.

Prints one JSON line last: ``peak_rss_mb`` and ``seconds`` of each run, ``tab_minus_cli_mb``,
and ``within_target`` for the target ``tab <= cli + 150 MB``. The two models are loaded back
and their finest-level mean shape and mean appearance compared (``max_abs_diff``) to show that
both runs trained the same model.
"""

import argparse
import errno
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_DATA = os.path.join(REPO, "..", "shared", "datasets", "lfpw", "trainset")
TARGET_MB = 150.0


def labelled_pairs(data, limit=None):
    """``[(image path, .pts path)]`` of ``data``, sorted by name, at most ``limit``.

    Raises
    ------
    aam.errors.WorkbenchError
        ``data`` is not a folder of images with ``.pts`` files.
    """
    from aam.dataset import find_labelled_images
    from aam.errors import WorkbenchError

    items = find_labelled_images(data)
    items = items[:limit] if limit else items
    out = []
    for it in items:
        pts = os.path.splitext(it.image_path)[0] + ".pts"
        if not os.path.isfile(pts):
            raise WorkbenchError(f"{it.image_path}: no .pts file beside it")
        out.append((it.image_path, pts))
    return out


def link_files(pairs, folder):
    """Hard-link the images and ``.pts`` files of ``pairs`` into a new ``folder``; copy them
    instead where the file system cannot link (another device, no permission).

    Returns
    -------
    str
        ``"hard links"``, ``"copies"`` or ``"hard links and copies"``.
    """
    os.makedirs(folder)
    used = set()
    for img, pts in pairs:
        for src in (img, pts):
            dst = os.path.join(folder, os.path.basename(src))
            try:
                os.link(src, dst)
                used.add("hard links")
            except OSError as e:
                if e.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK):
                    raise
                shutil.copyfile(src, dst)
                used.add("copies")
    return " and ".join(sorted(used))


def make_project(pairs, folder):
    """A labelling project in ``folder`` over ``pairs``, ``.pts`` imported as verified; ``(project, how)``."""
    from aam.errors import WorkbenchError
    from aam.templates import IBUG68
    from labeler.project import Project

    how = link_files(pairs, folder)
    proj = Project.create(folder, template=IBUG68)
    res = proj.import_pts()
    if res["errors"] or res["imported"] != len(pairs):
        raise WorkbenchError(f"{folder}: imported {res['imported']} of {len(pairs)} .pts files; "
                             f"errors: {res['errors'][:5]}")
    return proj, how


# ----------------------------------------------------------------------------------- child: the tab


def run_tab(project_folder, out):
    """Train in a real TrainTab (offscreen) and save the model; returns the child's JSON dict."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtCore import QEventLoop
    from PySide6.QtWidgets import QApplication

    from aam.errors import WorkbenchError
    from labeler.app import make_settings
    from labeler.project import Project
    from labeler.train_tab import TrainTab

    app = QApplication.instance() or QApplication([])
    settings = make_settings(os.path.join(os.path.dirname(out), "bench_settings.ini"))
    tab = TrainTab(settings)
    tab.resize(1000, 700)
    tab.show()
    tab.set_project(Project.open(project_folder))
    tab.holdout.setValue(0.0)
    rss_before = _rss_now_mb()
    outcome = {}
    loop = QEventLoop()
    tab.model_trained.connect(lambda m: (outcome.setdefault("model", m), loop.quit()))
    tab.error.connect(lambda title, msg: (outcome.setdefault("error", f"{title}: {msg}"), loop.quit()))
    t0 = time.perf_counter()
    tab.train_btn.click()
    task = tab._task
    if task is None:
        raise WorkbenchError(f"the Train tab did not start training: {tab.last_error}")
    task.cancelled.connect(lambda: (outcome.setdefault("error", "cancelled"), loop.quit()))
    loop.exec()
    seconds = time.perf_counter() - t0
    task.wait()
    if "error" in outcome:
        raise WorkbenchError(f"Train tab training failed: {outcome['error']}")
    params = {k: list(v) if isinstance(v, tuple) else v for k, v in tab.params().items()}
    tab.export_model(out)
    if tab.last_error is not None:
        raise WorkbenchError(f"export failed: {tab.last_error}")
    app.processEvents()
    return {"train_s": round(seconds, 2), "train_aam_s": outcome["model"].provenance["train_seconds"],
            "rss_before_train_mb": round(rss_before, 1),
            "n_images": len(tab.trained_items), "last_progress": tab.progress.value(), "params": params}


def run_eager(project_folder, out, params):
    """The former Train tab path: decode every image first, then train from the arrays."""
    from aam.imageio import load_image
    from aam.model_io import save_aam
    from aam.training import train_aam
    from labeler.project import Project

    proj = Project.open(project_folder)
    items = proj.verified_items()
    t0 = time.perf_counter()
    images = [load_image(p) for p, _ in items]
    model = train_aam(images, [s for _, s in items], proj.template, **params)
    seconds = time.perf_counter() - t0
    save_aam(model, out)
    return {"train_s": round(seconds, 2), "n_images": len(items)}


def _rss_now_mb():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise OSError("no VmRSS in /proc/self/status")


# ----------------------------------------------------------------------------------- parent


def measure(cmd, env):
    """Run ``cmd``; ``(peak RSS MB of that process, wall seconds, stdout, stderr)``.

    Raises
    ------
    RuntimeError
        The command failed (its stderr tail is in the message).
    """
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as so, tempfile.TemporaryFile("w+") as se:
        p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=so, stderr=se, text=True)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        so.seek(0)
        se.seek(0)
        out, err = so.read(), se.read()
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {p.returncode}:\n{err[-3000:]}")
    return usage.ru_maxrss / 1024.0, wall, out, err  # Linux: ru_maxrss in KiB


def _model_means(path):
    import numpy as np

    from aam.model_io import load_aam

    m = load_aam(path)
    lv = m.levels[-1]
    return np.asarray(lv.shape_model.mean, float), np.asarray(lv.appearance.mean, float), m


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=DEFAULT_DATA, help="folder of images with .pts files (default: LFPW trainset)")
    ap.add_argument("--limit", type=int, help="train on the first N images only (a quick check)")
    ap.add_argument("--workdir", default=tempfile.gettempdir(), help="where the project folder is made")
    ap.add_argument("--eager-baseline", action="store_true",
                    help="also measure the former path (all images decoded first)")
    ap.add_argument("--keep", action="store_true", help="keep the project folder and models")
    ap.add_argument("--child", choices=["tab", "eager"], help=argparse.SUPPRESS)
    ap.add_argument("--project", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--params", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child == "tab":
        print(json.dumps(run_tab(a.project, a.out)))
        return 0
    if a.child == "eager":
        print(json.dumps(run_eager(a.project, a.out, json.loads(a.params))))
        return 0

    data = os.path.abspath(a.data)
    pairs = labelled_pairs(data, a.limit)
    work = tempfile.mkdtemp(prefix="train_tab_memory_", dir=a.workdir)
    try:
        project_folder = os.path.join(work, "project")
        _, how = make_project(pairs, project_folder)
        cli_data = data
        if a.limit:
            cli_data = os.path.join(work, "cli_data")
            link_files(pairs, cli_data)  # the same subset as the tab's project
        env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONPATH=REPO)
        cli_model, tab_model = os.path.join(work, "cli.aam"), os.path.join(work, "tab.aam")
        res = {"benchmark": "train_tab_memory", "data": data, "n_images": len(pairs), "project_files": how}

        print(f"tab: training {len(pairs)} images ...", file=sys.stderr)
        tab_cmd = [sys.executable, "-m", "benchmarks.train_tab_memory", "--child", "tab", "--project", project_folder,
                   "--out", tab_model]
        rss, wall, out, _ = measure(tab_cmd, env)
        child = json.loads(out.strip().splitlines()[-1])
        params = child.pop("params")
        res["params"] = params
        res["tab"] = {"peak_rss_mb": round(rss, 1), "seconds": round(wall, 2), **child}
        print(f"tab: peak {rss:.0f} MB, {wall:.1f} s", file=sys.stderr)

        cli_cmd = [sys.executable, "-m", "labeler.cli", "train", cli_data, "--out", cli_model, "--template", "ibug68",
                   "--features", params["features"], "--scales", *map(str, params["scales"]),
                   "--n-shape", *map(str, params["n_shape"]), "--n-appearance", *map(str, params["n_appearance"]),
                   "--diagonal", str(params["diagonal"]), "--fitter-stages", str(params["cascade_stages"])]
        print(f"cli: training {len(pairs)} images ...", file=sys.stderr)
        rss, wall, _, _ = measure(cli_cmd, env)
        from aam.model_io import load_aam
        res["cli"] = {"peak_rss_mb": round(rss, 1), "seconds": round(wall, 2),
                      "train_s": load_aam(cli_model).provenance["train_seconds"]}
        print(f"cli: peak {rss:.0f} MB, {wall:.1f} s", file=sys.stderr)

        if a.eager_baseline:
            print(f"eager: training {len(pairs)} images ...", file=sys.stderr)
            rss, wall, out, _ = measure([sys.executable, "-m", "benchmarks.train_tab_memory", "--child", "eager",
                                         "--project", project_folder, "--out", os.path.join(work, "eager.aam"),
                                         "--params", json.dumps(params)], env)
            res["eager_former_tab_path"] = {"peak_rss_mb": round(rss, 1), "seconds": round(wall, 2),
                                            **json.loads(out.strip().splitlines()[-1])}

        import numpy as np

        s_cli, a_cli, m_cli = _model_means(cli_model)
        s_tab, a_tab, m_tab = _model_means(tab_model)
        res["same_model"] = {
            "n_training_images": [m_cli.provenance["n_training_images"], m_tab.provenance["n_training_images"]],
            "mean_shape_max_abs_diff": float(np.max(np.abs(s_cli - s_tab))),
            "mean_appearance_max_abs_diff": float(np.max(np.abs(a_cli - a_tab)))}
        diff = res["tab"]["peak_rss_mb"] - res["cli"]["peak_rss_mb"]
        res["tab_minus_cli_mb"] = round(diff, 1)
        res["target_mb"] = TARGET_MB
        res["within_target"] = bool(diff <= TARGET_MB)
        res["load_avg"] = round(os.getloadavg()[0], 2)
    finally:
        if not a.keep:
            shutil.rmtree(work)
        else:
            print(f"kept {work}", file=sys.stderr)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
