"""Training an AAM from labelled images: shape model, triangulation, appearance model per scale."""

import datetime
import time

import numpy as np

from . import __version__
from .appearance_model import build_appearance_model
from .canvas import extract_canvas, level_matrix
from .errors import ModelError
from .features import feature_function
from .fitting.cascade import (DEFAULT_NOISE, DEFAULT_PART_RIDGE, DEFAULT_PARTS, DEFAULT_PARTS_MIN_FACES,
                              DEFAULT_PERTURBATIONS, DEFAULT_RIDGE, check_fraction, default_stages,
                              face_band, face_canvas, part_points, resolve_exact_stages, train_cascade)
from .imageio import load_image, to_gray
from .model import AAM, AAMLevel
from .procrustes import apply_affine, compose_affine, generalised_procrustes, similarity_matrix
from .shape_model import ShapeModel, build_shape_model
from .warp import PiecewiseAffineWarp, delaunay_triangles


class TrainingCancelled(Exception):
    """Raised by a progress callback to stop training; :func:`train_aam` lets it through."""


def reference_frame(mean_shape, diagonal=150.0, margin=0.2):
    """Scale a mean shape to a bounding-box ``diagonal`` and place it in a canvas.

    Returns
    -------
    reference_shape : (N, 2) ndarray
        In canvas pixels, ``margin * diagonal`` away from the canvas border.
    frame_size : (width, height)
    """
    m = np.asarray(mean_shape, dtype=np.float64)
    m = m - m.min(axis=0)
    m *= diagonal / np.hypot(*m.max(axis=0))
    pad = margin * diagonal
    m += pad
    w, h = np.ceil(m.max(axis=0) + pad).astype(int)
    return m, (int(w), int(h))


def _per_level(value, n_levels, name):
    v = list(value) if isinstance(value, (list, tuple)) else [value] * n_levels
    if len(v) != n_levels:
        raise ModelError(f"{name} needs one value per scale ({n_levels}), got {len(v)}")
    return v


def train_aam(images, shapes, template, *, diagonal=150.0, scales=(0.5, 1.0), n_shape=(5, 15),
              n_appearance=(50, 150), features="igo", augment_mirror=False, cascade_stages=0,
              cascade_perturbations=DEFAULT_PERTURBATIONS, cascade_ridge=DEFAULT_RIDGE,
              cascade_noise=DEFAULT_NOISE, cascade_mirror=None, cascade_exact_stages=None, progress=None,
              appearance_pca="auto", cascade_parts="default", cascade_part_ridge=DEFAULT_PART_RIDGE,
              cascade_other_shapes=None):
    """Train a multi-scale AAM.

    Parameters
    ----------
    images : sequence
        RGB uint8 arrays, grey arrays, or image file paths (read one at a time, so memory stays
        bounded by the appearance vectors, not the images).
    shapes : sequence of (N, 2) arrays
        Landmarks of each image (0-based pixels), ``N = template.n_points``.
    template : aam.templates.Template
    diagonal : float
        Bounding-box diagonal of the reference shape at scale 1, in pixels.
    scales : sequence of float
        Pyramid levels, coarse to fine.
    n_shape, n_appearance : int, float or per-scale sequence
        Components kept: an int is a count, a float in (0, 1) a fraction of variance.
    features : {'igo', 'intensity', 'gradient', 'hog', 'dsift'}
    augment_mirror : bool
        Also train on the mirrored images (uses the template's mirror pairs), the cascade too.
    cascade_stages : int or sequence of (scale, cell, grid)
        Also learn a cascaded regression fitter (:mod:`aam.fitting.cascade`) with this many stages
        (:func:`~aam.fitting.cascade.default_stages`), or with exactly these stages; 0 for none.
        Its training faces are kept as small canvases (about 160 kB each) while the images stream.
    cascade_perturbations : int
        Perturbed starts per training face (and per mirrored face) for the cascade.
    cascade_ridge : float
        Ridge strength of the cascade's regressors, relative to the descriptors' variance.
    cascade_noise : float
        Size of the cascade's training perturbations (0.04: like the shared LFPW start shapes).
    cascade_mirror : bool, optional
        Mirror augmentation for the cascade. Default: on when the template has mirror pairs,
        whatever ``augment_mirror`` says: on LFPW the cascade gains from mirrored faces (0.0356
        mean NME with 8 starts per face and its mirror, 0.0363 with 16 starts per face and no
        mirror) while the AAM's appearance model loses (Wiberg 0.0529 with, 0.0493 without).
    cascade_exact_stages : int, optional
        The first stages learn from canvases aligned to each perturbed start, as fitting sees
        them (default: the coarse ones; see :func:`~aam.fitting.cascade.train_cascade`).
    cascade_parts : "default", None or sequence of (scale, cell, grid, groups)
        Part stages after the cascade's stages (:data:`~aam.fitting.cascade.DEFAULT_PARTS` by
        default, each whose groups the template has, when ``cascade_stages`` is a count above 0
        and there are at least :data:`~aam.fitting.cascade.DEFAULT_PARTS_MIN_FACES` training
        images; an explicit list of stages gets none unless named here): each reads
        and moves only the landmarks of ``groups`` (template group names, or landmark indices), at
        its own ``scale`` (above 1: learnt from bands of the photos at that resolution,
        :func:`~aam.fitting.cascade.face_band`). ``None`` or ``()``: none.
    cascade_part_ridge : float, optional
        Ridge strength of the part stages (:data:`~aam.fitting.cascade.DEFAULT_PART_RIDGE`;
        ``None``: ``cascade_ridge``).
    cascade_other_shapes : float, optional
        Fraction of the cascade's training starts that begin from another training face's shape
        instead of the reference shape (:data:`~aam.fitting.cascade.OTHER_SHAPE_FRACTION`).
    progress : callable, optional
        ``progress(done, total, message)``; may raise :class:`TrainingCancelled`.
    appearance_pca : {"auto", "exact", "dask"}
        ``"exact"``: appearance vectors in memory, exact PCA; ``"dask"``: vectors streamed to a
        temporary file and a compressed SVD over a Dask array with bounded memory
        (:mod:`aam.appearance_pca_dask`); ``"auto"``: ``"dask"`` only when the vectors would pass
        :data:`aam.appearance_pca_dask.MEMORY_BUDGET_BYTES` and Dask is installed.

    Returns
    -------
    AAM

    Examples
    --------
    >>> model = train_aam(images, shapes, IBUG68)   # doctest: +SKIP
    >>> result = model.fit(image, start_shape, fitter="fast")   # doctest: +SKIP
    """
    t_start = time.perf_counter()
    shapes = [template.check_shape(s, source=f"training shape {i}") for i, s in enumerate(shapes)]
    if len(images) != len(shapes):
        raise ModelError(f"got {len(images)} images but {len(shapes)} shapes")
    if len(shapes) < 2:
        raise ModelError(f"training needs at least 2 labelled images, got {len(shapes)}")
    feat_fn, n_ch = feature_function(features)
    scales = tuple(float(s) for s in scales)
    if not scales or any(not 0 < s <= 4 for s in scales):
        raise ModelError(f"scales must be in (0, 4], got {scales}")
    n_levels = len(scales)
    n_shape = _per_level(n_shape, n_levels, "n_shape")
    n_appearance = _per_level(n_appearance, n_levels, "n_appearance")
    report = progress or (lambda *a: None)
    if cascade_other_shapes is not None:
        # checked here, before the images are read, rather than when the cascade's starts are drawn
        check_fraction(cascade_other_shapes, "cascade_other_shapes")
    if isinstance(cascade_stages, (int, np.integer)) and not isinstance(cascade_stages, bool):
        if not 0 <= int(cascade_stages) <= 10:
            raise ModelError(f"cascade_stages must be 0 to 10, got {cascade_stages}")
        stage_specs = default_stages(int(cascade_stages))
    else:
        try:
            stage_specs = [(float(a), int(b), int(c)) for a, b, c in cascade_stages]
        except (TypeError, ValueError):
            raise ModelError(f"cascade_stages must be a count or (scale, cell, grid) triples, got {cascade_stages!r}") from None
        if len(stage_specs) > 10:
            raise ModelError(f"at most 10 cascade stages, got {len(stage_specs)}")
    if isinstance(cascade_parts, str) and cascade_parts == "default" and (
            not isinstance(cascade_stages, (int, np.integer)) or len(shapes) < DEFAULT_PARTS_MIN_FACES):
        cascade_parts = None  # an explicit stage list is the whole cascade unless parts are named
    part_specs = _part_specs(cascade_parts, template) if stage_specs else []
    stage_specs = list(stage_specs) + part_specs
    band_points = _band_points(stage_specs, template)
    n_img = len(shapes) * (2 if augment_mirror else 1)
    total = n_img + 2 * n_levels + 1 + len(stage_specs) * len(shapes)

    report(0, total, "aligning shapes")
    all_shapes = list(shapes)
    if augment_mirror:
        all_shapes += [template.flip_shape(s, 0) for s in shapes]  # mirrored copies (x negated about 0)
    _, gpa_mean = generalised_procrustes(all_shapes)
    ref1, size1 = reference_frame(gpa_mean, diagonal)
    triangles = delaunay_triangles(ref1)

    refs, sizes, warps = [], [], []
    for s in scales:
        ref = apply_affine(level_matrix(s), ref1)
        size = (int(np.ceil(size1[0] * s)), int(np.ceil(size1[1] * s)))
        refs.append(ref)
        sizes.append(size)
        warps.append(PiecewiseAffineWarp(ref, size, triangles))
    from .appearance_pca_dask import pca_rows  # the appearance_pca hook: in-memory or on-disk rows
    X = pca_rows(appearance_pca, n_img, [w.n_pixels * n_ch for w in warps])
    aligned = []
    faces = []  # padded ground-truth canvases for the cascade
    sources = [] if band_points else None  # their high-resolution bands, per stage of scale above 1
    row = 0
    for i, (im, s) in enumerate(zip(images, shapes)):
        img = load_image(im) if isinstance(im, (str, bytes)) or hasattr(im, "__fspath__") else np.asarray(im)
        gray = img if (img.ndim == 2 and img.dtype == np.float32) else to_gray(img, np.float32)
        if s[:, 0].max() > gray.shape[1] * 1.5 or s[:, 1].max() > gray.shape[0] * 1.5 or s.min() < -0.5 * max(gray.shape):
            raise ModelError(f"training shape {i} lies far outside its image ({gray.shape[1]}x{gray.shape[0]})")
        if stage_specs:
            faces.append(face_canvas(gray, s, ref1, size1, diagonal))
        if sources is not None:
            sources.append({k: face_band(gray, s, ref1, size1, diagonal, stage_specs[k][0], pts)
                            for k, pts in band_points.items()})
        variants = [(gray, s)]
        if augment_mirror:
            variants.append((np.ascontiguousarray(gray[:, ::-1]), template.flip_shape(s, gray.shape[1])))
        for g, sh in variants:
            M1 = similarity_matrix(sh, ref1)
            aligned.append(apply_affine(M1, sh))
            for k, s_lv in enumerate(scales):
                M = compose_affine(level_matrix(s_lv), M1)
                canvas = extract_canvas(g, M, sizes[k])
                X[k][row] = warps[k].warp(feat_fn(canvas), apply_affine(M, sh)).reshape(-1)
            row += 1
            report(row, total, f"warping image {row}/{n_img}")

    levels = []
    done = n_img
    for k, s in enumerate(scales):
        sh_lv = [apply_affine(level_matrix(s), a) for a in aligned]
        ns, na = n_shape[k], n_appearance[k]
        sm = build_shape_model(sh_lv, refs[k], **_count_or_fraction(ns, "max_components"))
        done += 1
        report(done, total, f"shape model, scale {s:g}: {sm.n_components} modes")
        if isinstance(X[k], np.ndarray):
            am = build_appearance_model(X[k], **_count_or_fraction(na, "n_components"))
        else:
            from .appearance_pca_dask import build_appearance_model_dask
            am = build_appearance_model_dask(X[k], **_count_or_fraction(na, "n_components"))
            X[k].close()
        X[k] = None  # free the data matrix before the next level
        done += 1
        report(done, total, f"appearance model, scale {s:g}: {am.n_components} modes")
        # The mean must be exactly the reference the appearance vectors were warped to.
        sm = ShapeModel(refs[k], sm.components, sm.eigenvalues)
        levels.append(AAMLevel(s, sizes[k], sm, am, triangles, n_ch))
    cascade = None
    if stage_specs:
        def cascade_progress(d, t, msg):
            report(done + d, total, msg)

        t_c = time.perf_counter()
        c_mirror = bool(template.mirror) if cascade_mirror is None else bool(cascade_mirror)
        cascade = train_cascade(faces, ref1, size1, diagonal, template, stage_specs, cascade_perturbations,
                                cascade_noise, cascade_ridge, c_mirror, seed=0, exact_stages=cascade_exact_stages,
                                progress=cascade_progress, sources=sources, part_ridge=cascade_part_ridge,
                                other_shape_fraction=cascade_other_shapes)
        cascade_seconds = time.perf_counter() - t_c
        faces = sources = None
    provenance = {"n_training_images": len(shapes), "augment_mirror": bool(augment_mirror),
                  "software": f"aam-workbench {__version__}", "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "train_seconds": round(time.perf_counter() - t_start, 3)}
    if cascade is not None:
        provenance["cascade"] = {"stages": len(stage_specs), "part_stages": len(part_specs),
                                 "perturbations": int(cascade_perturbations),
                                 "mirror": c_mirror,
                                 "exact_stages": resolve_exact_stages(stage_specs, cascade_exact_stages),
                                 "ridge": float(cascade_ridge), "noise": float(cascade_noise),
                                 "other_shapes": cascade.training["other_shape_fraction"],
                                 "train_seconds": round(cascade_seconds, 3)}
        if part_specs and cascade_part_ridge is not None:
            provenance["cascade"]["part_ridge"] = float(cascade_part_ridge)
    report(total, total, "done")
    return AAM(template, features, ref1, size1, levels, float(diagonal), provenance, cascade)


def _part_specs(parts, template):
    """``(scale, cell, grid, points)`` of the part stages ``parts`` names (see :func:`train_aam`)."""
    if isinstance(parts, str) and parts == "default":
        # each default stage whose groups the template has (a template without them gets none)
        parts = [spec for spec in DEFAULT_PARTS if all(g in template.groups for g in spec[3])]
    if not parts:
        return []
    out = []
    for spec in parts:
        try:
            scale, cell, grid, groups = spec
        except (TypeError, ValueError):
            raise ModelError(f"a part stage is (scale, cell, grid, groups), got {spec!r}") from None
        groups = list(groups)
        pts = part_points(template, groups) if all(isinstance(g, str) for g in groups) else [int(i) for i in groups]
        out.append((float(scale), int(cell), int(grid), pts))
    if len(out) > 10:
        raise ModelError(f"at most 10 part stages, got {len(out)}")
    return out


def _band_points(stage_specs, template):
    """``{stage index: points}`` of the stages finer than the scale-1 canvas: the training bands to cut.

    Each band covers the stage's points and their mirror partners (the band of a mirrored face is
    the band flipped)."""
    out = {}
    for k, st in enumerate(stage_specs):
        if float(st[0]) <= 1.0:
            continue
        pts = range(template.n_points) if len(st) < 4 or st[3] is None else st[3]
        cur = {int(i) for i in pts}
        if template.mirror:
            cur.update(int(template.mirror_permutation[i]) for i in pts)
        out[k] = sorted(cur)
    return out


def _count_or_fraction(v, count_key):
    """Keyword arguments for a component count (int) or a fraction of variance (float < 1)."""
    if v is None:
        return {}
    if isinstance(v, float) and 0 < v < 1:
        return {"variance": v}
    return {count_key: int(v)}
