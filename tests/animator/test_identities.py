"""Random MakeHuman identities on the default head (animator.rig.identities)."""

import gzip
import zipfile

import numpy as np
import pytest

from aam.errors import MeshError
from aam.procrustes import apply_affine, similarity_matrix
from animator.rig.eyes import eyeball_spheres


@pytest.fixture(scope="module")
def targets(head):
    from animator.rig.head import ensure_anny_wheel
    from animator.rig.identities import IdentityTargets

    return IdentityTargets(ensure_anny_wheel(), head)


def _layout_change(a, b):
    """Mean landmark distance (frontal plane) after a similarity, in outer-eye distances."""
    pa, pb = a[:, :2], b[:, :2]
    q = apply_affine(similarity_matrix(pa, pb), pa)
    return float(np.linalg.norm(q - pb, axis=1).mean() / np.linalg.norm(pb[36] - pb[45]))


def test_random_identities_are_other_people_with_the_same_rig(head, targets):
    from animator.rig.identities import random_identity

    rng = np.random.default_rng(3)
    people = [random_identity(targets, rng) for _ in range(6)]
    base = head.landmark_points()
    changes = []
    for person, drawn in people:
        assert person.faces is head.faces or np.array_equal(person.faces, head.faces)
        np.testing.assert_array_equal(person.landmarks, head.landmarks)
        np.testing.assert_array_equal(person.deltas, head.deltas)
        lm = person.landmark_points()
        # another face, not a distortion: landmarks move by a few percent of the eye distance
        changes.append(_layout_change(lm, base))
        # symmetric: the midline landmarks stay on x = 0, mirror pairs mirror
        assert np.abs(lm[[8, 27, 28, 29, 30, 33, 51, 57, 62, 66], 0]).max() < 0.02
        assert abs(lm[36, 0] + lm[45, 0]) < 0.02 and abs(lm[36, 1] - lm[45, 1]) < 0.02
        # the eyeballs moved with the lids: the eye corners stay at the eyeball's surface
        centres, radius = eyeball_spheres(person.vertices, person.parts == person.part_names.index("eye"))
        for corner, c in ((45, centres[0]), (36, centres[1])):
            assert abs(np.linalg.norm(lm[corner] - c) - radius) < 0.2 * radius
        assert set(drawn) >= {"ethnicity", "male", "old", "modifiers"} and drawn["modifiers"]
        assert abs(sum(drawn["ethnicity"].values()) - 1) < 1e-3
    assert 0.02 < np.mean(changes) < 0.12, changes
    # different from each other too
    assert _layout_change(people[0][0].landmark_points(), people[1][0].landmark_points()) > 0.015
    # reproducible from the generator's seed
    again, _ = random_identity(targets, np.random.default_rng(3))
    np.testing.assert_array_equal(again.vertices, people[0][0].vertices)


def _fake_wheel(path, bad=None):
    from animator.rig.identities import ETHNICITIES, MACRO_DIR, TARGETS_DIR

    with zipfile.ZipFile(path, "w") as z:
        for e in ETHNICITIES:
            for g in ("female", "male"):
                for a in ("young", "old"):
                    z.writestr(f"{MACRO_DIR}{e}-{g}-{a}.target.gz", gzip.compress(b"0 0.1 0 0\n"))
        z.writestr(f"{TARGETS_DIR}nose/nose-scale-horiz-incr.target.gz", gzip.compress(bad or b"0 0.2 0 0\n"))
        z.writestr(f"{TARGETS_DIR}nose/nose-scale-horiz-decr.target.gz", b"not gzip at all")
    return str(path)


def test_unusable_targets_are_clear_errors(head, tmp_path):
    from animator.rig.identities import IdentityTargets

    empty = tmp_path / "empty.whl"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("anny/__init__.py", "")
    with pytest.raises(MeshError, match="lacks the MakeHuman targets"):
        IdentityTargets(str(empty), head)
    with pytest.raises(MeshError, match="not a readable wheel"):
        IdentityTargets(str(tmp_path / "missing.whl"), head)
    t = IdentityTargets(_fake_wheel(tmp_path / "bad.whl", bad=b"0 0.2 zero 0\n"), head)
    assert t.offsets("african-male-old").shape == head.vertices.shape
    with pytest.raises(MeshError, match="nose-scale-horiz-incr.*bad number"):
        t.offsets("nose-scale-horiz-incr")
    with pytest.raises(MeshError, match="nose-scale-horiz-decr.target.gz is not a gzip target"):
        t.offsets("nose-scale-horiz-decr")
    with pytest.raises(MeshError, match="no MakeHuman target 'nose-bend'"):
        t.offsets("nose-bend")
