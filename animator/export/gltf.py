"""glTF 2.0 binary (``.glb``): the head, its blendshapes as morph targets, and the take as an animation.

What the file holds (built with ``pygltflib``):

* one node with one mesh, in **metres** (glTF's unit; the head's ``units`` say how to convert),
  +y up, +z out of the face (glTF's front), so the subject's left is +x as in our head;
* the mesh's vertex attributes ``POSITION``, ``NORMAL`` (unit, area-weighted) and
  ``TEXCOORD_0`` (when the head has UVs; glTF's v runs downwards, so ``v' = 1 - v``), shared by
  one primitive per head part (skin, eyes, lashes, teeth, tongue) so each gets its material;
* PBR metallic-roughness materials with the base colours our renderer uses
  (:data:`animator.render.renderer.DEFAULT_ALBEDO_SRGB` and ``PART_ALBEDO_SRGB``, converted to
  linear as glTF wants), metallic 0 and a roughness per part. The default head has no texture
  or normal map, so none is written;
* the six action blendshapes as morph targets (``POSITION`` deltas and ``NORMAL`` deltas: the
  normals of the fully morphed mesh minus the neutral normals), named in ``mesh.extras.targetNames``
  (what Blender and three.js read) with our action ids, default weights 0;
* with a take, one animation ``"<take name>"`` whose sampler (``LINEAR``) keys every target at
  every frame: input = the take's frame times in seconds, output = the six weights of each frame
  (frames without a face key 0, the neutral face).

Every accessor has the ``min``/``max`` the Khronos validator asks for where the spec requires
it (positions, morph-target positions, animation inputs).
"""

from __future__ import annotations

import numpy as np
import pygltflib as G

from aam.atomic import atomic_write_bytes
from animator.export.errors import ExportError
from animator.rig.curvature import vertex_normals

#: metres per head unit
UNIT_SCALE = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001}
#: roughness of each part (glTF metallic-roughness); metallic is 0 everywhere
PART_ROUGHNESS = {"skin": 0.5, "eye": 0.1, "eyelash": 0.8, "teeth": 0.3, "tongue": 0.35}
GENERATOR = "aam-workbench (pygltflib)"


def _unit_normals(vertices, faces):
    n = vertex_normals(vertices, faces)
    n = np.asarray(n, dtype=np.float64)
    length = np.linalg.norm(n, axis=1)
    bad = ~(np.abs(length - 1.0) < 1e-3)  # vertices in no face have no normal: give them +y
    n[bad] = (0.0, 1.0, 0.0)
    n[~bad] /= length[~bad, None]
    return n


class _Builder:
    """Appends arrays to one binary buffer (4-byte aligned, one buffer view per accessor)."""

    def __init__(self):
        self.gltf = G.GLTF2(asset=G.Asset(version="2.0", generator=GENERATOR))
        self.blob = bytearray()

    def add(self, array, component, kind, target=None, minmax=False, normalized=False):
        a = np.ascontiguousarray(array)
        while len(self.blob) % 4:
            self.blob.append(0)
        offset = len(self.blob)
        data = a.tobytes()
        self.blob += data
        self.gltf.bufferViews.append(G.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target))
        count = a.shape[0]
        acc = G.Accessor(bufferView=len(self.gltf.bufferViews) - 1, byteOffset=0, componentType=component,
                         count=count, type=kind)
        if normalized:
            acc.normalized = True
        if minmax:
            flat = a.reshape(count, -1)
            acc.min = [float(x) for x in flat.min(axis=0)]
            acc.max = [float(x) for x in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def finish(self):
        while len(self.blob) % 4:
            self.blob.append(0)
        self.gltf.buffers.append(G.Buffer(byteLength=len(self.blob)))
        self.gltf.set_binary_blob(bytes(self.blob))
        return self.gltf


def _part_of_faces(head):
    if head.parts is None:
        return np.zeros(len(head.faces), dtype=np.int64), ("skin",)
    return np.asarray(head.parts, dtype=np.int64)[head.faces[:, 0]], tuple(head.part_names)


def build_gltf(head, take=None, target_names=None, name=None):
    """A :class:`pygltflib.GLTF2` of the head, its morph targets and (optionally) the take.

    Parameters
    ----------
    head : animator.rig.head.HeadMesh
    take : animator.export.take.Take, optional
        Adds the morph-weight animation.
    target_names : sequence of str, optional
        One name per blendshape (default: ``head.actions``, our action ids).
    name : str, optional
        Mesh and node name (default ``head.name``).

    Raises
    ------
    ExportError
        Unknown head units, wrong number of target names, or a take with no frame times.
    """
    from animator.render.renderer import DEFAULT_ALBEDO_SRGB, PART_ALBEDO_SRGB, srgb_to_linear

    if head.units not in UNIT_SCALE:
        raise ExportError(f"head {head.name!r}: unknown units {head.units!r}; expected one of {', '.join(UNIT_SCALE)}")
    s = UNIT_SCALE[head.units]
    names = list(head.actions if target_names is None else target_names)
    if len(names) != len(head.actions):
        raise ExportError(f"{len(names)} target names for {len(head.actions)} blendshapes")

    V = head.vertices
    n0 = _unit_normals(V, head.faces)
    b = _Builder()
    pos = (V * s).astype(np.float32)
    attrs = G.Attributes(POSITION=b.add(pos, G.FLOAT, G.VEC3, G.ARRAY_BUFFER, minmax=True),
                         NORMAL=b.add(n0.astype(np.float32), G.FLOAT, G.VEC3, G.ARRAY_BUFFER))
    if head.uvs is not None:
        uv = np.asarray(head.uvs, dtype=np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        attrs.TEXCOORD_0 = b.add(uv.astype(np.float32), G.FLOAT, G.VEC2, G.ARRAY_BUFFER)
    targets = []
    for i in range(len(head.actions)):
        d = head.deltas[i]
        dn = _unit_normals(V + d, head.faces) - n0
        dn[np.abs(dn) < 1e-7] = 0.0  # float noise where nothing moves
        targets.append(G.Attributes(POSITION=b.add((d * s).astype(np.float32), G.FLOAT, G.VEC3, G.ARRAY_BUFFER,
                                                   minmax=True),
                                    NORMAL=b.add(dn.astype(np.float32), G.FLOAT, G.VEC3, G.ARRAY_BUFFER)))

    face_part, part_names = _part_of_faces(head)
    index_type, index_dtype = (G.UNSIGNED_SHORT, np.uint16) if len(V) < 65535 else (G.UNSIGNED_INT, np.uint32)
    mesh = G.Mesh(name=name or head.name, weights=[0.0] * len(names), extras={"targetNames": names})
    for p, pname in enumerate(part_names):
        faces = head.faces[face_part == p]
        if not len(faces):
            continue
        srgb = DEFAULT_ALBEDO_SRGB if pname == "skin" else PART_ALBEDO_SRGB.get(pname, DEFAULT_ALBEDO_SRGB)
        lin = [float(x) for x in srgb_to_linear(np.asarray(srgb, dtype=np.float64))] + [1.0]
        b.gltf.materials.append(G.Material(
            name=pname, doubleSided=pname == "eyelash",
            pbrMetallicRoughness=G.PbrMetallicRoughness(baseColorFactor=lin, metallicFactor=0.0,
                                                        roughnessFactor=PART_ROUGHNESS.get(pname, 0.5))))
        idx = b.add(faces.astype(index_dtype).ravel(), index_type, G.SCALAR, G.ELEMENT_ARRAY_BUFFER)
        mesh.primitives.append(G.Primitive(attributes=attrs, indices=idx, material=len(b.gltf.materials) - 1,
                                           targets=targets, mode=G.TRIANGLES))
    b.gltf.meshes.append(mesh)
    b.gltf.nodes.append(G.Node(name=name or head.name, mesh=0))
    b.gltf.scenes.append(G.Scene(name="Scene", nodes=[0]))
    b.gltf.scene = 0

    if take is not None and take.n_frames:
        t = np.asarray(take.times, dtype=np.float32)
        if np.any(np.diff(t) <= 0):
            raise ExportError(f"take {take.name!r}: frame times collapse in 32-bit floats; the take is too long "
                              "or its frames too close together for a glTF animation")
        w = take.filled_actions().astype(np.float32)
        if w.shape[1] != len(names):
            raise ExportError(f"take {take.name!r} has {w.shape[1]} weights per frame, the head {len(names)} targets")
        inp = b.add(t, G.FLOAT, G.SCALAR, minmax=True)
        out = b.add(w.ravel(), G.FLOAT, G.SCALAR)
        b.gltf.animations.append(G.Animation(
            name=str(take.name),
            samplers=[G.AnimationSampler(input=inp, output=out, interpolation=G.ANIM_LINEAR)],
            channels=[G.AnimationChannel(sampler=0, target=G.AnimationChannelTarget(node=0, path=G.WEIGHTS))]))
    return b.finish()


def glb_bytes(head, take=None, target_names=None, name=None):
    """The ``.glb`` file content of :func:`build_gltf` as bytes."""
    return b"".join(build_gltf(head, take, target_names, name).save_to_bytes())


def write_glb(path, head, take=None, target_names=None, name=None):
    """Write the head (and take) as a ``.glb`` file atomically.

    Raises
    ------
    ExportError
        As :func:`build_gltf`, or the file cannot be written (the message names it).
    """
    data = glb_bytes(head, take, target_names, name)
    try:
        atomic_write_bytes(path, data)
    except OSError as e:
        raise ExportError(f"{path}: cannot write the glTF file ({e.strerror or e})") from None
    return len(data)
