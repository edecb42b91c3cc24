"""Project storage: create/open, records, path safety, changed images, import/export round trips."""

import json
import os

import numpy as np
import pytest

from aam.errors import ProjectError
from aam.landmarks import read_asf, read_pts
from aam.templates import IMM73
from labeler.project import Project, ImageRecord, check_relative_path

from .conftest import synthetic_shape


def _label(p, i, seed=0, status="verified"):
    rec = p.record(i).copy()
    rec.points = synthetic_shape(p.template, seed=seed)
    rec.visibility = np.full(p.template.n_points, 2, np.uint8)
    rec.visibility[5] = 1
    rec.status = status
    rec.action = "smile"
    rec.locked[3] = True
    return p.save_record(rec)


def test_create_open_roundtrip(synth_project):
    p = synth_project
    assert len(p) == 4 and p.images[0] == "img_00.png"
    assert p.counts() == {"unlabelled": 4, "auto": 0, "verified": 0}
    saved = _label(p, 1, seed=3)
    rec = p.record(2).copy()
    rec.points[:10] = synthetic_shape(p.template, seed=4)[:10]
    rec.visibility[:10] = 2
    rec.status = "auto"
    p.save_record(rec)

    q = Project.open(p.folder)
    assert q.template == IMM73
    assert q.statuses() == ["unlabelled", "verified", "auto", "unlabelled"]
    r1 = q.record(1)
    assert r1.same_content(saved)
    np.testing.assert_allclose(r1.points, saved.points, atol=1e-4)
    assert r1.visibility[5] == 1 and r1.action == "smile" and r1.locked[3] and r1.locked.sum() == 1
    assert r1.size == (320, 240)
    r2 = q.record(2)
    assert np.isnan(r2.points[10:]).all() and (r2.visibility[10:] == 0).all()
    items = q.verified_items()
    assert len(items) == 1 and items[0][0].endswith("img_01.png")
    assert q.next_index(0, unverified_only=True) == 2
    assert q.next_index(3, 1) == 0 and q.next_index(0, -1) == 3


def test_open_without_index_reads_records(synth_project):
    p = synth_project
    _label(p, 0)
    os.unlink(os.path.join(p.annotations_dir, "_index.json"))
    q = Project.open(p.folder)
    assert q.status(0) == "verified"


@pytest.mark.parametrize("bad", ["../x.png", "/etc/passwd", "a/../../x.png", "", "a//b.png"])
def test_paths_escaping_rejected(tmp_path, bad):
    with pytest.raises(ProjectError):
        check_relative_path(str(tmp_path), bad)


def test_symlink_escape_rejected(synth_project, tmp_path):
    p = synth_project
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"x")
    os.symlink(outside, os.path.join(p.folder, "link.png"))
    d = json.load(open(p.manifest_path))
    d["images"].append("link.png")
    json.dump(d, open(p.manifest_path, "w"))
    with pytest.raises(ProjectError, match="outside"):
        Project.open(p.folder)


def test_manifest_errors(synth_project):
    p = synth_project
    d = json.load(open(p.manifest_path))
    for mutate, match in [(lambda d: d.update(version=99), "newer"), (lambda d: d.update(images="x"), "list"),
                          (lambda d: d["images"].append("../../etc/passwd"), "escapes")]:
        dd = json.loads(json.dumps(d))
        mutate(dd)
        json.dump(dd, open(p.manifest_path, "w"))
        with pytest.raises(ProjectError, match=match):
            Project.open(p.folder)
    open(p.manifest_path, "w").write("{not json")
    with pytest.raises(ProjectError, match="project.json"):
        Project.open(p.folder)


def test_corrupt_annotation_reported_and_kept(synth_project):
    p = synth_project
    _label(p, 0)
    path = p.record_path(0)
    open(path, "w").write('{"image": "img_00.png", "points": [[1, 2]]')
    q = Project.open(p.folder)
    with pytest.raises(ProjectError, match=os.path.basename(path)):
        q.record(0)
    assert open(path).read().startswith('{"image"')  # untouched: nothing lost


def test_images_outside_folder_rejected(tmp_path):
    from aam.imageio import save_image
    from .conftest import synthetic_face

    (tmp_path / "imgs").mkdir()
    save_image(str(tmp_path / "imgs" / "a.png"), synthetic_face())
    # a list of image paths is relative to the project folder (or image_root): one outside is refused
    with pytest.raises(ProjectError, match="not inside"):
        Project.create(tmp_path / "proj", images=[str(tmp_path / "imgs" / "a.png")], template=IMM73)
    (tmp_path / "other").mkdir()
    with pytest.raises(ProjectError, match="not inside"):
        Project.create(tmp_path / "proj", images=[str(tmp_path / "imgs" / "a.png")], template=IMM73,
                       image_root=tmp_path / "other")
    # a scanned folder elsewhere becomes the project's image root (issue 17: read-only datasets)
    p = Project.create(tmp_path / "proj", images=tmp_path / "imgs", template=IMM73)
    assert p.external_images and p.images == ["a.png"]


def test_missing_and_changed_images(synth_project):
    from aam.imageio import save_image
    from .conftest import synthetic_face

    p = synth_project
    _label(p, 0)
    _label(p, 1)
    os.unlink(p.image_path(1))
    save_image(p.image_path(0), synthetic_face(seed=42))
    st = os.stat(p.image_path(0))
    os.utime(p.image_path(0), (st.st_atime, st.st_mtime + 10))
    rep = Project.open(p.folder).check_images()
    assert rep.missing == ["img_01.png"] and rep.changed == ["img_00.png"]
    assert "missing" in rep.report() and "changed" in rep.report()


def test_pts_asf_export_import_roundtrip(synth_project, tmp_path):
    p = synth_project
    for i in range(3):
        _label(p, i, seed=i)
    pts = p.export_pts(tmp_path / "pts")
    asf = p.export_asf(tmp_path / "asf")
    assert len(pts) == 3 and len(asf) == 3
    np.testing.assert_allclose(read_pts(pts[0]), p.record(0).points, atol=1e-4)
    np.testing.assert_allclose(read_asf(asf[1]).to_pixels(320, 240), p.record(1).points, atol=1e-4)
    # import into a fresh project over the same images
    for i in range(4):
        os.makedirs(tmp_path / "fresh", exist_ok=True)
        os.link(p.image_path(i), tmp_path / "fresh" / p.images[i])
    q = Project.create(tmp_path / "fresh", template=IMM73)
    assert q.import_pts(tmp_path / "pts")["imported"] == 3
    np.testing.assert_allclose(q.record(2).points, p.record(2).points, atol=1e-4)
    q2 = Project.open(q.folder)
    res = q2.import_asf(tmp_path / "asf", overwrite=True)
    assert res["imported"] == 3
    np.testing.assert_allclose(q2.record(1).points, p.record(1).points, atol=1e-3)


def test_coco_export_pycocotools(synth_project, tmp_path):
    pycoco = pytest.importorskip("pycocotools.coco")
    p = synth_project
    _label(p, 0, seed=1)
    rec = p.record(1).copy()
    rec.points[:20] = synthetic_shape(p.template, seed=2)[:20]
    rec.visibility[:20] = 2
    rec.visibility[7] = 1
    rec.status = "auto"
    p.save_record(rec)
    out = tmp_path / "coco.json"
    assert p.export_coco(out) == 2
    coco = pycoco.COCO(str(out))
    cat = coco.loadCats(coco.getCatIds())[0]
    assert cat["keypoints"] == list(IMM73.point_names)
    assert len(cat["skeleton"]) == len(IMM73.edges)
    anns = coco.loadAnns(coco.getAnnIds())
    by_file = {coco.loadImgs(a["image_id"])[0]["file_name"]: a for a in anns}
    for i in (0, 1):
        kp = np.array(by_file[p.images[i]]["keypoints"], float).reshape(-1, 3)
        r = p.record(i)
        np.testing.assert_array_equal(kp[:, 2], r.visibility)
        lab = r.visibility > 0
        np.testing.assert_allclose(kp[lab, :2], r.points[lab], atol=1e-4)
    img = coco.loadImgs(by_file[p.images[0]]["image_id"])[0]
    assert (img["width"], img["height"]) == (320, 240)
    # and back in
    for i in range(4):
        os.makedirs(tmp_path / "fresh", exist_ok=True)
        os.link(p.image_path(i), tmp_path / "fresh" / p.images[i])
    q = Project.create(tmp_path / "fresh", template=IMM73)
    assert q.import_coco(out)["imported"] == 2
    np.testing.assert_allclose(q.record(1).points, p.record(1).points, atol=1e-4)
    np.testing.assert_array_equal(q.record(1).visibility, p.record(1).visibility)


def test_imm_import_matches_dataset(imm_project):
    from aam.dataset import find_labelled_images

    p = imm_project
    items = p.verified_items()
    assert len(items) == 12
    src = {os.path.basename(li.image_path): li for li in find_labelled_images(p.folder)}
    for path, shape in items[:3]:
        np.testing.assert_allclose(shape, src[os.path.basename(path)].load_shape(73), atol=1e-3)


def test_open_many_images_is_lazy(tmp_path):
    """5,000 listed images: opening reads only the manifest and index (no annotation, no image)."""
    folder = tmp_path / "big"
    folder.mkdir()
    names = [f"im_{i:05d}.jpg" for i in range(5000)]
    for n in names:
        (folder / n).write_bytes(b"")
    p = Project.create(folder, template=IMM73)
    q = Project.open(folder)
    assert len(q) == 5000 and q._records == {}
    assert q.counts()["unlabelled"] == 5000


def test_exported_pts_load_in_menpo(synth_project, tmp_path):
    """A real client written elsewhere: menpo (in the benchmarks' cached peer venv) reads our .pts."""
    import subprocess

    from animator.cache import cache_root

    py = os.path.join(cache_root(), "peers", "menpofit", "bin", "python")
    if not os.path.exists(py):
        pytest.skip("menpo peer venv not built (python -m benchmarks.vs_menpofit builds it)")
    p = synth_project
    for i in range(2):
        _label(p, i, seed=10 + i)
    paths = p.export_pts(tmp_path / "pts")
    script = ("import sys, json, menpo.io as mio\n"
              "print(json.dumps([mio.import_landmark_file(f)['PTS'].points.tolist() for f in sys.argv[1:]]))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([py, "-c", script, *paths], capture_output=True, text=True, env=env, timeout=300, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    for i, pts in enumerate(loaded):
        # menpo keeps (y, x), 0-based; ours is (x, y)
        np.testing.assert_allclose(np.array(pts)[:, ::-1], p.record(i).points, atol=1e-4)


# ------------------------------------------------------------------ placement service (no Qt)
def test_retrain_policy():
    from labeler.placement_service import RetrainPolicy

    p = RetrainPolicy(min_verified=5, every=3)
    assert not p.should_train(4, 0)
    assert p.should_train(5, 0)
    assert not p.should_train(7, 5) and p.should_train(8, 5)
    # seed data: a first model at once, from the seed alone; then retrains every 10 % of the seed
    assert p.should_train(0, 0, n_seed=330) and not p.should_train(0, 0, n_seed=330, has_model=True)
    assert p.retrain_step(330) == 33 and p.retrain_step(20) == 3
    assert not p.should_train(32, 0, n_seed=330, has_model=True) and p.should_train(33, 0, n_seed=330, has_model=True)


def test_no_face_falls_back_to_centre():
    from aam.templates import IMM73
    from labeler.placement_service import PlacementService

    from .conftest import synthetic_face

    pytest.importorskip("aam.detection")
    from aam.detection import RotationInvariantDetector

    img = synthetic_face(200, 150)
    svc = PlacementService(IMM73, detector=RotationInvariantDetector(max_roll_deg=15.0))
    res = svc.place(img)
    assert res.method == "centre" and "No face" in res.message
    assert np.all(np.isfinite(res.shape)) and res.shape.shape == (73, 2)
    c = res.shape.mean(0)
    assert abs(c[0] - 100) < 15 and abs(c[1] - 75) < 20


def test_detector_places_mean_shape_on_real_face():
    from aam.dataset import find_labelled_images
    from aam.templates import IMM73
    from labeler.placement_service import PlacementService

    from tests.conftest import dataset_path

    item = find_labelled_images(dataset_path("imm_frontal"))[0]
    img, gt = item.load(73)
    res = PlacementService(IMM73).initial(img)
    assert res.method == "detector"
    nme = np.mean(np.linalg.norm(res.shape - gt, axis=1)) / IMM73.normalising_distance(gt)
    assert nme < 0.25, nme  # the face is found and the mean shape lands on it


def test_restore_locked_moves_the_fit_onto_the_locked_points():
    from labeler.placement_service import restore_locked

    rng = np.random.default_rng(0)
    s = rng.normal(size=(10, 2))
    a = np.deg2rad(20)
    M = 1.7 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = s @ M.T + [5, -3]
    mask = np.zeros(10, bool)
    mask[:4] = True
    # the fit (s) is a similarity copy of where the user's points are (t): all of it follows them
    np.testing.assert_allclose(restore_locked(s, t, mask), t, atol=1e-9)
    two = np.zeros(10, bool)
    two[:2] = True
    out = restore_locked(s, t, two)          # two locked points: only they are put back
    np.testing.assert_array_equal(out[:2], t[:2]) and np.testing.assert_array_equal(out[2:], s[2:])
    np.testing.assert_array_equal(restore_locked(s, t, None), s)
