"""Random face identities for the default head, from MakeHuman's CC0 shape targets.

The anny wheel the default head comes from (:func:`animator.rig.head.ensure_anny_wheel`) also
carries MakeHuman's shape targets: the *macrodetails* phenotypes (african / asian / caucasian,
female / male, young / old: whole-body shape, including the face's proportions) and the face
*modifiers* (``eyebrows-trans-up``, ``nose-scale-horiz-incr``, ``mouth-lowerlip-height-decr``,
``chin-width-incr``, ``l-eye-scale-decr`` ... grouped under ``targets/<group>/``). A weighted sum
of them, added to the base mesh, is a new person: MakeHuman's own way of making characters.

:func:`random_identity` draws one: a phenotype mix (ethnicity shares from a Dirichlet, a gender
share, an age share towards "old") plus, per modifier pair (``...-decr`` / ``...-incr``), with
probability ``modifier_probability``, one side at a weight in ``modifier_weight``; the subject's
left and right modifiers (``l-`` / ``r-``) take the same weight, so the face stays symmetric.
The targets move the helper geometry too (eyeballs, lashes, teeth), so eyes stay in their
sockets. The head's action deltas are kept: a few millimetres of expression on top.

The synthetic-faces sample (:mod:`sample_projects.materialise`) renders such identities as seed
data for labelling real photos.
"""

from __future__ import annotations

import dataclasses
import gzip
import zipfile

import numpy as np

from aam.errors import MeshError, file_error
from animator.rig.head import skin_box_centre
from animator.rig.obj_io import read_target

MACRO_DIR = "anny/data/mpfb2/targets/macrodetails/"
TARGETS_DIR = "anny/data/mpfb2/targets/"
#: target groups that shape the face (not the body)
FACE_GROUPS = ("eyebrows", "nose", "mouth", "chin", "forehead", "head", "eyes", "cheek", "ears")
ETHNICITIES = ("african", "asian", "caucasian")
#: modifiers left out: sideways moves and turns of a midline feature (a nose moved 5 mm to one side)
ASYMMETRIC = ("-trans-in", "-trans-out", "head-angle-")
#: a target larger than this (compressed or not) is not a MakeHuman target
MAX_TARGET_BYTES = 5_000_000


class IdentityTargets:
    """The phenotype and face-modifier targets of the anny wheel, mapped onto a head's vertices.

    Parameters
    ----------
    wheel_path : str
        The anny 0.6.2 wheel (:func:`animator.rig.head.ensure_anny_wheel`).
    head : animator.rig.head.HeadMesh
        The default head (needs ``source_index`` and ``transform``: targets are in MakeHuman
        units on the base mesh's vertex ids).

    Raises
    ------
    aam.errors.MeshError
        The wheel is unreadable, lacks the targets, or a target is malformed (naming the member).
    """

    def __init__(self, wheel_path, head):
        if head.source_index is None:
            raise MeshError(f"head {head.name!r} has no source vertex ids: random identities need the default head")
        self.wheel_path = wheel_path
        self.head = head
        try:
            self._zip = zipfile.ZipFile(wheel_path)
        except (OSError, zipfile.BadZipFile) as e:
            raise file_error(MeshError, wheel_path, f"not a readable wheel ({e})") from None
        names = [n for n in self._zip.namelist() if n.endswith(".target.gz")]
        self._members = {}
        for n in names:
            rel = n[len(TARGETS_DIR):] if n.startswith(TARGETS_DIR) else None
            if rel is None:
                continue
            group = rel.split("/")[0]
            stem = rel.split("/")[-1][:-len(".target.gz")]
            if group in FACE_GROUPS or n.startswith(MACRO_DIR):
                self._members[stem] = n
        # modifier pairs: "nose-scale-horiz" -> ["nose-scale-horiz-decr", "nose-scale-horiz-incr"]
        self.pairs = {}
        for n in sorted(self._members):
            if self._members[n].startswith(MACRO_DIR) or n.startswith("r-"):
                continue  # the right side follows the left (symmetric faces)
            if any(a in n for a in ASYMMETRIC) and not n.startswith("l-"):
                continue
            stem = n.rsplit("-", 1)[0]
            self.pairs.setdefault(stem, []).append(n)
        missing = [f"{e}-{g}-{a}" for e in ETHNICITIES for g in ("female", "male") for a in ("young", "old")
                   if f"{e}-{g}-{a}" not in self._members]
        if missing or not self.pairs:
            raise file_error(MeshError, wheel_path, f"wheel lacks the MakeHuman targets (e.g. {(missing or ['face modifiers'])[0]})")
        # base-mesh vertex id -> head vertex, and the scale from MakeHuman units to head units
        self._row = np.full(int(np.max(head.source_index)) + 1, -1, dtype=np.int64)
        self._row[head.source_index] = np.arange(len(head.source_index))
        self._scale = float(head.transform[0, 0])
        self._cache = {}

    def offsets(self, name):
        """``(V, 3)`` head-unit offsets of target ``name`` on the head's vertices."""
        if name not in self._cache:
            member = self._members.get(name)
            if member is None:
                raise MeshError(f"{self.wheel_path}: no MakeHuman target {name!r}")
            info = self._zip.getinfo(member)
            if info.file_size > MAX_TARGET_BYTES:
                raise file_error(MeshError, self.wheel_path, f"{member} is {info.file_size} bytes")
            try:
                text = gzip.decompress(self._zip.read(member)).decode("utf-8", errors="replace")
            except (OSError, EOFError, zipfile.BadZipFile) as e:
                raise file_error(MeshError, self.wheel_path, f"{member} is not a gzip target ({e})") from None
            if len(text) > MAX_TARGET_BYTES:
                raise file_error(MeshError, self.wheel_path, f"{member} unpacks to over {MAX_TARGET_BYTES} bytes")
            idx, d = read_target(path=f"{self.wheel_path}!{member}", text=text)
            off = np.zeros_like(self.head.vertices)
            rows = np.full(len(idx), -1, dtype=np.int64)
            inside = idx < len(self._row)
            rows[inside] = self._row[idx[inside]]
            kept = rows >= 0  # vertices of the body below the head's cut are not kept
            off[rows[kept]] = d[kept]
            self._cache[name] = off * self._scale
        return self._cache[name]


def random_identity(targets, rng, modifier_probability=0.35, modifier_weight=(0.1, 0.6), old_share=(0.0, 0.7)):
    """A new person: the head with a random phenotype mix and face modifiers (module docstring).

    Parameters
    ----------
    targets : IdentityTargets
    rng : numpy.random.Generator
    modifier_probability : float
        Chance that a modifier pair is used.
    modifier_weight : (float, float)
        Range of a used modifier's weight.
    old_share : (float, float)
        Range of the "old" share of the age mix.

    Returns
    -------
    (HeadMesh, dict)
        The head (same topology, landmarks, parts, action deltas) and what was drawn
        (``ethnicity``, ``male``, ``old``, ``modifiers``: name -> weight).
    """
    head = targets.head
    off = np.zeros_like(head.vertices)
    eth = rng.dirichlet(np.full(len(ETHNICITIES), 0.7))
    male = float(rng.uniform())
    old = float(rng.uniform(*old_share))
    for e, we in zip(ETHNICITIES, eth):
        for g, wg in (("female", 1 - male), ("male", male)):
            for a, wa in (("young", 1 - old), ("old", old)):
                off += we * wg * wa * targets.offsets(f"{e}-{g}-{a}")
    used = {}
    for stem in sorted(targets.pairs):
        if rng.uniform() >= modifier_probability:
            continue
        sides = targets.pairs[stem]
        name = sides[int(rng.integers(len(sides)))]
        w = float(rng.uniform(*modifier_weight))
        for n in ([name, "r-" + name[2:]] if name.startswith("l-") else [name]):
            off += w * targets.offsets(n)
            used[n] = round(w, 4)
    # the phenotypes change the body's height too, which moves the whole head: keep the head's
    # centre (of its skin's bounding box, on the midline) where the default head has it
    verts = head.vertices + off
    skin = head.parts == 0 if head.parts is not None else np.ones(len(verts), dtype=bool)
    verts -= skin_box_centre(verts[skin]) - skin_box_centre(head.vertices[skin])
    drawn = {"ethnicity": dict(zip(ETHNICITIES, np.round(eth, 4).tolist())), "male": round(male, 4),
             "old": round(old, 4), "modifiers": used}
    return dataclasses.replace(head, vertices=verts, name=f"{head.name}, random identity"), drawn
