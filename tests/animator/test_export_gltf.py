"""glTF export: the Khronos validator (node + npm gltf-validator) reports 0 errors and 0 warnings,
and the file holds what we meant (read back with pygltflib)."""

import json
import os
import shutil
import subprocess

import numpy as np
import pygltflib
import pytest

from animator.export import ExportError, Take, write_export
from animator.export.gltf import build_gltf, glb_bytes, write_glb
from animator.rig.actions import EXPRESSIVE_ACTIONS

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
VALIDATE_JS = os.path.join(ROOT, "benchmarks", "gltf_validate.js")
VALIDATOR_DIR = os.environ.get("GLTF_VALIDATOR_DIR") or os.path.join(ROOT, ".cache", "node", "node_modules",
                                                                      "gltf-validator")


def small_obj_head(folder):
    """A head read with :func:`animator.rig.head.load_obj_head`: a UV sphere and six displaced target OBJs."""
    from animator.rig.head import load_obj_head
    from animator.rig.obj_io import write_obj
    from tests.animator.conftest import uv_sphere

    v, f, n = uv_sphere(1.0, n_lat=24, n_lon=48)
    uv = np.c_[np.arctan2(v[:, 2], v[:, 0]) / (2 * np.pi) + 0.5, v[:, 1] * 0.5 + 0.5]
    neutral = os.path.join(folder, "neutral.obj")
    write_obj(neutral, v, f, uvs=uv)
    targets = {}
    for i, a in enumerate(EXPRESSIVE_ACTIONS):
        # each action bulges a different cap of the sphere outwards
        centre = np.array([np.cos(i), np.sin(i) * 0.5, np.sin(i)])
        centre /= np.linalg.norm(centre)
        bump = np.exp(-np.sum((v - centre) ** 2, axis=1) / 0.1)[:, None] * n * 0.2
        p = os.path.join(folder, f"{a}.obj")
        write_obj(p, v + bump, f, uvs=uv)
        targets[a] = p
    return load_obj_head(neutral, targets, scale=10.0, name="sphere head")


def random_take(n=90, fps=30.0, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, 1.0, (n, 6))
    a[min(5, n - 1)] = np.nan  # a frame without a face
    return Take(fps=fps, actions=a, name="test take")


def validate(path):
    """The validator's JSON report line for ``path`` (node + npm gltf-validator)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (bash .ci/setup.sh installs nodejs + npm); the glTF validator needs it")
    assert os.path.isfile(os.path.join(VALIDATOR_DIR, "package.json")), \
        f"gltf-validator missing in {VALIDATOR_DIR}: run bash .ci/setup.sh"
    p = subprocess.run([node, VALIDATE_JS, str(path)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "GLTF_VALIDATOR_DIR": VALIDATOR_DIR})
    assert p.returncode in (0, 1), p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def obj_head(tmp_path_factory):
    return small_obj_head(str(tmp_path_factory.mktemp("objhead")))


def test_default_head_glb_passes_the_khronos_validator(head, tmp_path):
    path = tmp_path / "default.glb"
    write_glb(path, head, random_take())
    report = validate(path)
    bad = [m for m in report["messages"] if m["severity"] <= 1]
    assert report["errors"] == 0 and report["warnings"] == 0, bad


def test_obj_head_glb_passes_the_khronos_validator(obj_head, tmp_path):
    path = tmp_path / "obj.glb"
    write_export(path, random_take(40, fps=24), head=obj_head)
    report = validate(path)
    bad = [m for m in report["messages"] if m["severity"] <= 1]
    assert report["errors"] == 0 and report["warnings"] == 0, bad


def test_head_without_animation_passes_the_validator(obj_head, tmp_path):
    path = tmp_path / "still.glb"
    write_glb(path, obj_head)
    report = validate(path)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]


def _accessor(g, blob, i):
    acc = g.accessors[i]
    bv = g.bufferViews[acc.bufferView]
    dtype = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_SHORT: np.uint16, pygltflib.UNSIGNED_INT: np.uint32}[
        acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[acc.type]
    a = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=bv.byteOffset + (acc.byteOffset or 0))
    return a.reshape(acc.count, width) if width > 1 else a


def test_glb_content_round_trips(obj_head, tmp_path):
    take = random_take(50, fps=25)
    path = tmp_path / "rt.glb"
    write_glb(path, obj_head, take)
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()
    mesh = g.meshes[0]
    assert mesh.extras["targetNames"] == list(EXPRESSIVE_ACTIONS)
    prim = mesh.primitives[0]
    assert len(prim.targets) == 6
    pos = _accessor(g, blob, prim.attributes.POSITION)
    np.testing.assert_allclose(pos, obj_head.vertices * 0.01, atol=1e-6)  # centimetres -> metres
    for i, t in enumerate(prim.targets):  # pygltflib reads targets back as plain dicts
        np.testing.assert_allclose(_accessor(g, blob, t["POSITION"]), obj_head.deltas[i] * 0.01, atol=1e-6)
        dn = _accessor(g, blob, t["NORMAL"])
        assert np.all(np.isfinite(dn))
    nrm = _accessor(g, blob, prim.attributes.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    uv = _accessor(g, blob, prim.attributes.TEXCOORD_0)
    np.testing.assert_allclose(uv[:, 1], 1.0 - obj_head.uvs[:, 1], atol=1e-6)  # glTF v runs down
    idx = _accessor(g, blob, prim.indices).reshape(-1, 3)
    np.testing.assert_array_equal(idx, obj_head.faces)
    (anim,) = g.animations
    assert anim.channels[0].target.path == "weights" and anim.channels[0].target.node == 0
    s = anim.samplers[0]
    assert s.interpolation == "LINEAR"
    times = _accessor(g, blob, s.input)
    np.testing.assert_allclose(times, np.arange(50) / 25, atol=1e-6)
    w = _accessor(g, blob, s.output).reshape(50, 6)
    np.testing.assert_allclose(w, take.filled_actions(), atol=1e-6)
    assert np.all(w[5] == 0)  # no face: the neutral face


def test_default_head_has_one_primitive_per_part_with_pbr_materials(head):
    g = build_gltf(head)
    names = [m.name for m in g.materials]
    assert names[0] == "skin" and set(names) <= {"skin", "eye", "eyelash", "teeth", "tongue"}
    for m in g.materials:
        pbr = m.pbrMetallicRoughness
        assert len(pbr.baseColorFactor) == 4 and pbr.metallicFactor == 0.0 and 0 < pbr.roughnessFactor <= 1
    assert len(g.meshes[0].primitives) == len(names)
    n_faces = sum(g.accessors[p.indices].count for p in g.meshes[0].primitives) // 3
    assert n_faces == len(head.faces)


def test_glb_errors_are_export_errors(obj_head, tmp_path):
    with pytest.raises(ExportError, match="target names"):
        glb_bytes(obj_head, target_names=["a", "b"])
    with pytest.raises(ExportError, match="does not exist"):
        write_export(tmp_path / "no" / "x.glb", random_take(3), head=obj_head)
    with pytest.raises(ExportError, match=r"use \.glb"):
        write_export(tmp_path / "x.gltf", random_take(3), head=obj_head)
