"""One implementation per idea: a grep-level check (by ``ast``, on function definitions).

Each idea below has one home module. A function defined anywhere else in the shipped packages
under one of the idea's names is a second implementation, which is how the workbench once ended
up with two Procrustes normalisations, two opposite pitch signs, two ways of counting a missed
face and a cache folder that ignored ``$AAM_WORKBENCH_CACHE``. Callers import from the home (a
re-export such as ``from animator.rig.rotation import rotation_matrix`` is an import, not a
definition, and is fine).
"""

import ast
import os

import pytest

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
PACKAGES = ("aam", "animator", "labeler", "sample_projects", "benchmarks")

#: idea -> (names that implement it, the module(s) allowed to define them)
HOMES = {
    "similarity alignment / GPA": (
        {"similarity_align", "similarity_matrix", "generalised_procrustes", "generalized_procrustes",
         "normalise_shape", "normalize_shape", "normalising_matrix", "procrustes", "procrustes_align",
         "umeyama", "similarity_transform", "estimate_similarity"},
        {"aam/procrustes.py"}),
    # the 3-D head rotation, plus the one 2-D in-plane roll matrix of a face box
    "rotation matrices": (
        {"rotation_matrix", "angles_from_rotation", "euler_matrix", "axis_angle_matrix", "rodrigues"},
        {"animator/rig/rotation.py", "aam/detection.py"}),
    "landmark error metrics": (
        {"nme", "bbox_nme", "auc", "failure_rate", "ced_curve", "ced", "errors_of", "summarise", "summary",
         "point_errors"},
        {"aam/metrics.py"}),
    "user cache folder": (
        {"user_cache_dir", "cache_root", "cache_dir", "user_cache_root"},
        {"animator/cache.py"}),
    "frame sources": (
        {"iter_frames", "open_source"},
        {"animator/live/sources.py"}),
}

#: the 2-D roll matrix may live only in aam/detection.py; the 3-D names only in animator/rig/rotation.py
ONLY_IN = {"aam/detection.py": {"rotation_matrix"}}


def definitions():
    """``{name: [(relative path, line), ...]}`` of every function definition in the shipped packages."""
    out = {}
    for pkg in PACKAGES:
        for root, dirs, files in os.walk(os.path.join(REPO, pkg)):
            dirs[:] = [d for d in dirs if d not in ("__pycache__",) and not d.startswith(".")]
            for fn in files:
                if not fn.endswith(".py"):
                    continue
                path = os.path.join(root, fn)
                rel = os.path.relpath(path, REPO).replace(os.sep, "/")
                with open(path, encoding="utf-8") as f:
                    tree = ast.parse(f.read(), filename=rel)
                for node in ast.walk(tree):
                    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        out.setdefault(node.name, []).append((rel, node.lineno))
    return out


DEFS = definitions()


@pytest.mark.parametrize("idea", sorted(HOMES))
def test_one_definition_per_idea(idea):
    names, homes = HOMES[idea]
    strays = []
    for name in sorted(names):
        for rel, line in DEFS.get(name, []):
            allowed = rel in homes and (rel not in ONLY_IN or name in ONLY_IN[rel])
            if not allowed:
                strays.append(f"{rel}:{line} def {name}")
    assert not strays, f"{idea} is implemented outside {sorted(homes)}:\n" + "\n".join(strays)


@pytest.mark.parametrize("name, homes", [
    ("similarity_align", ["aam/procrustes.py"]),
    ("generalised_procrustes", ["aam/procrustes.py"]),
    ("rotation_matrix", ["aam/detection.py", "animator/rig/rotation.py"]),
    ("nme", ["aam/metrics.py"]), ("auc", ["aam/metrics.py"]), ("failure_rate", ["aam/metrics.py"]),
    ("ced_curve", ["aam/metrics.py"]),
    ("user_cache_dir", ["animator/cache.py"]), ("cache_root", ["animator/cache.py"]),
    ("open_source", ["animator/live/sources.py"]),
])
def test_each_home_defines_its_idea_exactly_once(name, homes):
    assert sorted(rel for rel, _ in DEFS.get(name, [])) == homes


def test_callers_use_the_same_objects():
    """The modules that used to carry copies now hold the home's very functions."""
    from aam import metrics, procrustes
    from animator import cache
    from animator.rig import rotation
    from animator.solve import projection, solver

    assert solver.similarity_align is procrustes.similarity_align
    assert projection.rotation_matrix is rotation.rotation_matrix
    assert projection.angles_from_rotation is rotation.angles_from_rotation
    from animator.render import renderer, skin_luts
    assert renderer.rotation_matrix is rotation.rotation_matrix
    assert skin_luts.cache_root is cache.cache_root
    from benchmarks import common, peers
    assert peers.user_cache_dir is cache.user_cache_dir
    # benchmarks.common loads aam/metrics.py by path (the peer venvs cannot import the package)
    for name in ("nme", "auc", "failure_rate", "ced_curve", "errors_of", "summarise"):
        assert getattr(common, name).__code__.co_filename == metrics.__file__
