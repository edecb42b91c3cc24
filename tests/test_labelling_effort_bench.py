"""benchmarks.labelling_effort on group photos: each annotated face labelled in turn from the
detection that overlaps it, ``faces_labelled`` reported; single-face data unchanged."""

import json
import os
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from aam.imageio import save_image
from aam.landmarks import write_pts
from benchmarks.labelling_effort import main, overlapping_detection, simulate

from .conftest import dataset_path


def test_overlapping_detection_is_the_faces_own():
    dets = [SimpleNamespace(box=(200.0 * k, 0.0, 150.0, 150.0)) for k in range(3)]
    square = np.array([[40.0, 40.0], [110.0, 40.0], [110.0, 110.0], [40.0, 110.0]])
    assert overlapping_detection(dets, square) is dets[0]
    assert overlapping_detection(dets, square + [400, 0]) is dets[2]
    # a face between two detections (its centre in neither box): not detected, never a neighbour's
    assert overlapping_detection(dets, square + [100, 0]) is None
    assert overlapping_detection([], square) is None


def _group_folder(tmp_path, n=3):
    """Three IMM faces side by side at half size in one photo (group_1.pts ... group_3.pts), and
    the same three faces as single-face photos in another folder."""
    from aam.dataset import find_labelled_images

    items = find_labelled_images(dataset_path("imm_frontal"))[:n]
    group, single = tmp_path / "group", tmp_path / "single"
    group.mkdir()
    single.mkdir()
    tiles, shapes = [], []
    for k, it in enumerate(items):
        img, shape = it.load(73)
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
        shape = shape / 2.0
        save_image(str(single / f"face{k}.png"), img)
        write_pts(str(single / f"face{k}.pts"), shape)
        shapes.append(shape + [img.shape[1] * k, 0])
        tiles.append(img)
    save_image(str(group / "group.png"), np.concatenate(tiles, axis=1))
    # the file order of the faces is not the detector's order of preference
    for k, s in zip((2, 1, 3), shapes):
        write_pts(str(group / f"group_{k}.pts"), s)
    return group, single


def test_each_face_of_a_group_photo_from_its_own_detection(tmp_path, capsys):
    from aam.dataset import find_labelled_images
    from aam.templates import IMM73

    group, single = _group_folder(tmp_path)
    items = find_labelled_images(group)
    assert [(it.face, it.n_faces) for it in items] == [(1, 3), (2, 3), (3, 3)]
    log = []
    g = simulate(items, IMM73, min_verified=50, log=log.append)
    s = simulate(find_labelled_images(single), IMM73, min_verified=50)
    assert g["faces_labelled"] == 3 and g["n_images"] == 1 and g["group_photos"] == 1
    assert s["faces_labelled"] == 3 and s["n_images"] == 3 and s["group_photos"] == 0
    assert g["faces_found"] == 1.0
    # each face placed on its own detection drags about what the same face alone does (another
    # person's detection would leave every point to drag: fraction 1.0)
    dragged = [float(line.split("dragged ")[1].split()[0]) for line in log]
    assert len(dragged) == 3 and max(dragged) < 0.8, log
    # (here 0.51 in the group photo vs 0.64 for the faces alone: the detector's boxes differ a little)
    assert g["dragged_fraction"]["1-10"] <= s["dragged_fraction"]["1-10"] + 0.1
    # the command line's JSON line carries the count
    assert main(["--data", str(group), "--quiet", "--min-verified", "50"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["faces_labelled"] == 3 and out["data"] == os.path.abspath(group)


def test_single_face_data_figures_unchanged_by_faces(tmp_path):
    """On single-face data faces_labelled equals n_images and nothing else is new."""
    from aam.dataset import find_labelled_images
    from aam.templates import IMM73

    items = find_labelled_images(dataset_path("imm_frontal"))[:3]
    assert all(it.n_faces == 1 and it.face == 1 for it in items)
    out = simulate(items, IMM73, min_verified=50)
    assert out["faces_labelled"] == out["n_images"] == 3 and out["group_photos"] == 0


def test_a_face_the_service_did_not_choose_is_picked_by_a_click(tmp_path):
    """A photo with one annotated face and a larger unannotated one: the service places on the
    larger ("largest"), the Label tab offers the annotated face as a dashed box, and the simulated
    user clicks it (``face_picks``) instead of dragging every point."""
    from aam.dataset import find_labelled_images
    from aam.templates import IMM73

    items = find_labelled_images(dataset_path("imm_frontal"))[:2]
    (a, _), (b, sb) = items[0].load(73), items[1].load(73)
    f = 0.6
    small = cv2.resize(b, (int(b.shape[1] * f), int(b.shape[0] * f)), interpolation=cv2.INTER_AREA)
    canvas = np.zeros((a.shape[0], a.shape[1] + small.shape[1], 3), np.uint8)
    canvas[:, :a.shape[1]] = a
    y0 = (a.shape[0] - small.shape[0]) // 2
    canvas[y0:y0 + small.shape[0], a.shape[1]:] = small
    save_image(str(tmp_path / "two.png"), canvas)
    write_pts(str(tmp_path / "two.pts"), sb * f + [a.shape[1], y0])
    photo = find_labelled_images(tmp_path)
    assert len(photo) == 1 and photo[0].n_faces == 1
    log = []
    picked = simulate(photo, IMM73, min_verified=50, log=log.append)
    dragging = simulate(photo, IMM73, min_verified=50, picks=False)
    assert picked["face_picks"] == 1 and dragging["face_picks"] == 0
    assert "(face picked)" in log[0]
    # on the other person every point is dragged; on the clicked face the mean shape's usual share
    assert dragging["dragged_fraction"]["1-10"] == 1.0
    assert picked["dragged_fraction"]["1-10"] < 0.8
    assert picked["baseline_dragged_fraction"]["1-10"] == picked["dragged_fraction"]["1-10"]


def test_seed_data_gives_a_model_before_the_first_image(tmp_path, capsys):
    """With seed data (other persons of IMM) the first faces are refined by a model at once, and
    need fewer points dragged than the same faces in a project that learns from itself only (which
    has nothing but the detector and the mean shape for its first three faces)."""
    import shutil

    from aam.dataset import find_labelled_images
    from aam.templates import IMM73
    from labeler.seed_data import load_seed_items

    src = dataset_path("imm_frontal")
    names = sorted(n[:-4] for n in os.listdir(src) if n.endswith(".jpg"))
    seed_dir, data_dir = tmp_path / "seed", tmp_path / "data"
    seed_dir.mkdir()
    data_dir.mkdir()
    for n in names:
        person = int(n.split("_")[0])
        dst = seed_dir if person <= 6 else data_dir if person >= 11 else None
        if dst is not None:
            for ext in (".jpg", ".asf"):
                shutil.copy(os.path.join(src, n + ext), dst / (n + ext))
    items = find_labelled_images(data_dir)[:3]
    seed = load_seed_items([str(seed_dir)], IMM73)
    assert len(seed[0]) >= 40
    seeded = simulate(items, IMM73, min_verified=50, seed=seed)
    alone = simulate(items, IMM73, min_verified=50)
    assert seeded["seed_faces"] == len(seed[0]) and seeded["retrains"] == 1 and alone["retrains"] == 0
    assert seeded["dragged_fraction"]["1-10"] < alone["dragged_fraction"]["1-10"] - 0.05, (seeded, alone)
    # the command line names the seed, and refuses the labelled folder itself as its seed
    assert main(["--data", str(data_dir), "--limit", "2", "--seed", str(seed_dir), "--quiet", "--no-dlib"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["seed"] == [str(seed_dir)] and out["seed_faces"] == len(seed[0])
    with pytest.raises(SystemExit, match="must not be the --data folder"):
        main(["--data", str(data_dir), "--seed", str(data_dir), "--quiet", "--no-dlib"])
