"""A learned cascaded fitter: supervised descent on SIFT-like landmark descriptors.

Each stage of the cascade (Xiong & De la Torre, "Supervised Descent Method", CVPR 2013) looks at
the image around the current landmarks and moves them by a linear function of what it sees::

    x_k = [d(I, s_k)]                 SIFT-like descriptors of a grid of cells at each landmark
    s_{k+1} = s_k + W_k^T x_k + b_k    a ridge regressor learned from perturbed training starts

Everything happens in a *canvas*: the image resampled by the similarity that puts the current
shape on the model's reference shape (:mod:`aam.canvas`), at the stage's scale, so the regressors
see faces of one size and roll and predict displacements in reference-frame pixels. Each stage
computes the pooled orientation maps of its canvas once (:func:`aam.features.pooled_groups`: soft
binned gradient orientations, box-filtered into cells) and samples them at the cell centres
around every landmark (:func:`aam.features.landmark_descriptors`), so a stage costs one canvas
resampling, a few whole-image filters and one ``(D,) @ (D, 2N)`` product.

Training (:func:`train_cascade`) follows the paper: every training face (and, optionally, its
mirror) is cut out once as a padded canvas aligned to its ground truth; several perturbed starts
are drawn per face the way the shared LFPW start shapes were made (the reference shape aligned to
the ground truth, then scaled, rotated and shifted by about 4 %), a quarter of them from another
training face's shape instead of the reference shape (:data:`OTHER_SHAPE_FRACTION`, as Kazemi &
Sullivan draw their training starts); stage ``k`` is learned from the descriptors at the shapes
stage ``k - 1`` left. The regression's normal equations ``X^T X`` and
``X^T Y`` are accumulated in blocks, so memory is bounded by the descriptor dimension, not by the
number of samples (a stage's descriptors are kept for the next stage only while they fit
:data:`KEEP_DESCRIPTOR_BYTES`; beyond that they are computed again).

Where the training descriptors come from matters. Fitting computes them in the canvas aligned to
the current estimate; training can do exactly that ("exact" stages: one canvas per sample) or take
them from one canvas per face aligned to its ground truth (cheap, but the face then always looks
upright and of the reference size to the regressor, where in fitting it is rotated and scaled by
the remaining error). On LFPW (4 stages, ridge 3) training the two coarse stages exactly takes the
cascade from 0.0379 to 0.0356 mean NME; training all four exactly gives no more (0.0359) for three
times the training time: the later stages, whose remaining error is small, lose little by the
approximation.

*Part stages* (:data:`DEFAULT_PARTS`) follow: each reads and moves only some landmarks (by
default the eyes and brows, then the mouth, then the jaw). The eyes' and the mouth's read a canvas
twice as fine (scale 2: most LFPW faces are larger than the scale-1 frame, median box diagonal 214
px against 150), the jaw's the scale-1 canvas; each is cut to the region around its points only,
so one costs about a tenth of the cascade. Those at scale 2 learn from bands of the training
photos at that scale (:func:`face_band`). With an AAM refinement they run after it
(:attr:`CascadedRegression.n_main`). On LFPW test from the shared starts (``cascade+accurate``,
LFPW train only) the eye-and-brow stage takes mean NME 0.0338 -> 0.0331 (eyes 0.0206 -> 0.0182,
dlib's 0.0186; brows 0.0365 -> 0.0346, dlib's 0.0308; mouth and jaw unchanged) and the
basic-action weights solved from the landmarks from MAE 0.0746 to 0.0702 (from our detector,
``benchmarks.weights_photos``: 0.0753 -> 0.0717; dlib's 0.0508). What remains of that gap is
mostly the jaw (ours 0.0553, dlib's 0.0412): putting the annotation's jaw into our cascade's
shapes takes their weights MAE from 0.072 to 0.049, its eyes and brows only to 0.058, dlib's eyes
and brows to 0.071.
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..canvas import area_reduced, extract_canvas, level_matrix
from ..errors import ModelError
from ..features import landmark_descriptors, pooled_groups, pooling_anchor_shift
from ..procrustes import apply_affine, compose_affine, invert_affine, similarity_matrix
from ..start_shapes import perturb_aligned

#: Descriptor settings every stage shares (the SIFT recipe): signed orientations, bilinear cells.
N_BINS = 8
SIGNED = True
POOLING = "triangle"

#: Stage schedule, coarse to fine: (canvas scale, cell size in canvas pixels, grid of cells per
#: landmark). :func:`default_stages` picks from it.
STAGE_SCHEDULE = ((0.5, 7, 2), (0.5, 5, 2), (1.0, 8, 2), (1.0, 6, 2), (1.0, 5, 2), (1.0, 4, 2))
DEFAULT_STAGES = STAGE_SCHEDULE[:4]
#: Part stages after the cascade's stages (``train_aam(cascade_parts=...)``): (canvas scale, cell,
#: grid, template groups whose landmarks the stage reads and moves). Measured on LFPW test after the
#: Wiberg step (shared starts; mean NME / eyes / weights MAE with equal point weights): none
#: 0.0338 / 0.0206 / 0.0746; eyes and brows at scale 2, cell 4, grid 3: 0.0331 / 0.0182 / 0.0702
#: (scale 1.5: 0.0332 / 0.0187 / 0.0713; cell 3, grid 4: 0.0331 / 0.0183 / 0.0708). The mouth
#: stage after it (scale 2, cell 4, grid 3) gives 0.0324 (mouth 0.0270 -> 0.0248); with the jaw
#: weighted in the solver (its default) the weights MAE goes 0.0531 -> 0.0509, the smile's 0.063
#: -> 0.057. It was left out while the best fitter was at its 15 ms budget; since the angles
#: come from OpenCV's phase it runs at 10.3 ms with both stages (9.6 ms without the mouth's). A
#: jaw stage at scale 1 (cell 6 or 8, grid 3) moved the jaw's error by 1 % only, then; with the
#: starts from other faces' shapes and two passes of the part stages (:data:`OTHER_SHAPE_FRACTION`,
#: :data:`PART_PASSES`) the jaw stage (cell 8) leaves the NME at 0.0321 and takes the weights MAE
#: from 0.0511 to 0.0496 (from our detector 0.0530 -> 0.0518; the brows' 0.061 / 0.060 -> 0.057 /
#: 0.058) for about 1 ms (cell 10: 0.0497; scale 2, cell 6: 0.0508 at 17 ms; first of the part
#: stages: 0.0496). One stage for all points at scale 2 (cell 4, grid 2) gave 0.0337 for the
#: cascade alone at three times a part stage's cost.
DEFAULT_PARTS = ((2.0, 4, 3, ("right_eye", "left_eye", "right_brow", "left_brow")),
                 (2.0, 4, 3, ("mouth",)),
                 (1.0, 8, 3, ("jaw",)))
#: Training faces below which a cascade gets no default part stages (``cascade_parts="default"``):
#: they were measured with LFPW's 805; smaller sets (a labelling project's model) keep the plain
#: cascade until part stages are measured there.
DEFAULT_PARTS_MIN_FACES = 300
#: Ridge strength of the part stages (``train_aam(cascade_part_ridge=...)``): eyes and brows with
#: 1 against 3 (the other stages'): weights MAE 0.0702 against 0.0708, eyes 0.0182 against 0.0183.
DEFAULT_PART_RIDGE = 1.0
DEFAULT_PERTURBATIONS = 8
#: Ridge strength relative to the descriptors' variance. Strong regularisation pays: on LFPW
#: (4 stages, no exact stage) 0.01 / 0.05 / 0.2 / 0.5 / 1.5 / 4 gave mean NME 0.0465 / 0.0437 /
#: 0.0412 / 0.0396 / 0.0382 / 0.0379.
DEFAULT_RIDGE = 3.0
DEFAULT_NOISE = 0.04
#: Starts placed from a face detector's box are wrong in scale more than the shared benchmark's
#: (whose scale has a 4 % standard deviation, menpofit's ``randn`` recipe): the placement calibration (``aam/data/placement.json``,
#: fitted on LFPW train) measured a median absolute deviation of the box-to-face scale of 0.0219
#: on 0.498, i.e. a standard deviation of about 1.4826 * 4.4 % = 6.5 %. A fraction
#: :data:`DETECTOR_FRACTION` of the training starts get this log-normal scale spread on top of the
#: benchmark recipe (:func:`perturb_like_detector`), so the cascade learns to correct it.
DETECTOR_SCALE_SD = 0.065
#: Fraction of each face's training starts drawn with :data:`DETECTOR_SCALE_SD` (0: benchmark starts only).
DETECTOR_FRACTION = 0.5
#: Fraction of the training starts that begin from another training face's shape instead of the
#: reference shape (Kazemi & Sullivan's initialisation of their training samples), placed on the
#: face by the benchmark recipe. Fitting still starts from the reference shape; the regressors,
#: having seen starts whose expression is wrong, correct more of an unseen face's expression. On
#: LFPW test (LFPW train, ``cascade+accurate``, from the shared starts) 0 / 0.15 / 0.25 / 0.35 /
#: 0.5 gave mean NME 0.0325 / 0.0320 / 0.0321 / 0.0322 / 0.0322 and basic-action weights MAE
#: 0.0553 / 0.0537 / 0.0532 / 0.0534 / 0.0535 (from our detector, ``benchmarks.weights_photos``:
#: 0.0567 -> 0.0548 at 0.25).
OTHER_SHAPE_FRACTION = 0.25


def default_stages(n):
    """``n`` stages (0 to 10) from :data:`STAGE_SCHEDULE`, coarse ones first.

    Up to 6 stages, half (rounded down, at least one when ``n >= 2``) come from the coarse
    (scale 0.5) part of the schedule and the rest from the fine part; more than 6 repeat the
    finest stage.
    """
    n = int(n)
    if n <= 0:
        return []
    coarse = [s for s in STAGE_SCHEDULE if s[0] < 1.0]
    fine = [s for s in STAGE_SCHEDULE if s[0] >= 1.0]
    if n == 1:
        return [coarse[0]]
    n_coarse = min(max(n // 2, 1), len(coarse))
    n_fine = n - n_coarse
    picked_fine = fine[:n_fine] + [fine[-1]] * max(0, n_fine - len(fine))
    return list(coarse[:n_coarse]) + picked_fine

#: Training keeps a stage's descriptors for the next stage (instead of computing them again) when
#: they take at most this many bytes (805 LFPW faces, mirrored, 8 starts, 2x2 grids: 112 MB).
KEEP_DESCRIPTOR_BYTES = 512 << 20

#: Canvas padding around the model's scale-1 frame, as a fraction of the reference diagonal, so
#: descriptors of the jaw and brows do not run off the canvas.
PAD_FRACTION = 0.12


@dataclass
class CascadeStage:
    """One regression stage.

    Attributes
    ----------
    scale : float
        Canvas scale relative to the model's scale-1 reference frame.
    cell : int
        Cell side, canvas pixels at this scale.
    grid : int
        Each landmark's patch is ``grid x grid`` cells.
    weights : (D, 2P) float32
        ``D = P * grid**2 * N_BINS``; maps descriptors to displacements in scale-1 reference pixels.
    bias : (2P,) float64
    points : (P,) int array or None
        A *part stage* (:func:`part_stage_specs`): the landmarks it looks at and moves (sorted,
        distinct); the others stay where they are. ``None``: all ``N`` landmarks (``P = N``).
    """

    scale: float
    cell: int
    grid: int
    weights: np.ndarray
    bias: np.ndarray
    points: object = None

    @property
    def n_features(self):
        """Descriptor length per landmark."""
        return self.grid * self.grid * N_BINS

    def n_used(self, n_points):
        """How many landmarks the stage reads and moves (``P``) in an ``n_points`` shape."""
        return int(n_points) if self.points is None else len(self.points)


def stage_dimension(n_points, grid):
    """Length of a stage's descriptor vector for ``n_points`` landmarks."""
    return int(n_points) * int(grid) ** 2 * N_BINS


def padded_frame(frame_size, diagonal, scale):
    """``(pad_px, (width, height))`` of the padded canvas at ``scale``; pad in scale-1 pixels."""
    pad = float(round(PAD_FRACTION * diagonal))
    w = int(np.ceil((frame_size[0] + 2 * pad) * scale))
    h = int(np.ceil((frame_size[1] + 2 * pad) * scale))
    return pad, (w, h)


def _translate(dx, dy):
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])


class RoiMaps:
    """A stage's pooled orientation maps of the part of its canvas around some points.

    Made by :func:`roi_maps`; :meth:`descriptors` samples them at any points they cover
    (:meth:`covers`), so a part stage's second pass (:data:`PART_PASSES`) reads the maps of its
    first one instead of resampling and filtering the canvas again.
    """

    def __init__(self, groups, box, canvas_size, reach, cell, grid):
        self.groups = groups
        self.x0, self.y0, self.x1, self.y1 = box
        self.canvas_size = canvas_size
        self.reach = reach
        self.cell, self.grid = cell, grid

    def covers(self, points):
        """Whether every descriptor window of ``points`` (canvas pixels) lies inside the maps, or
        runs off them only where they end at the canvas's own edge (the same border either way)."""
        w, h = self.canvas_size
        lo = points.min(axis=0) - self.reach
        hi = points.max(axis=0) + self.reach
        return bool((lo[0] >= self.x0 or self.x0 == 0) and (lo[1] >= self.y0 or self.y0 == 0)
                    and (hi[0] <= self.x1 - 1 or self.x1 == w) and (hi[1] <= self.y1 - 1 or self.y1 == h))

    def descriptors(self, points):
        """Descriptors ``(D,)`` of ``points`` (canvas pixels)."""
        d = landmark_descriptors(self.groups, points - [self.x0, self.y0], self.grid, self.cell,
                                 anchor_shift=pooling_anchor_shift(self.cell, POOLING))
        return d.reshape(-1)


#: Extra room (stage pixels) around a repeated part stage's maps, for its points to move into
#: before the next pass reads the same maps (:meth:`CascadedRegression.run`).
REPEAT_ROOM = 4


def roi_maps(src, matrix, points, cell, grid, size, room=0):
    """:class:`RoiMaps` of ``points`` in the canvas ``extract_canvas(src, matrix, size)``.

    Only the part of the canvas the descriptors read is resampled and filtered: with the margin
    used here every pooling window of every cell lies inside it, so the values are those of the
    whole canvas (up to the area-averaging step of :func:`~aam.canvas.extract_canvas`, which
    depends on where the cut starts; fitting avoids it by reducing the image once per scale).

    Parameters
    ----------
    src : (H, W) float32
    matrix : (2, 3)
        ``src`` pixels to canvas pixels.
    points : (N, 2)
        In canvas pixels.
    cell, grid : int
    size : (width, height)
        The whole canvas.
    room : float
        Extra margin (canvas pixels), so that points moved by up to that much are still covered.
    """
    w, h = size
    reach = (grid - 1) / 2.0 * cell + pooling_anchor_shift(cell, POOLING) + cell + 3
    r = reach + room
    x0, y0 = np.maximum(np.floor(points.min(axis=0) - r).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(points.max(axis=0) + r).astype(int) + 1, [w, h])
    if x1 - x0 < 2 or y1 - y0 < 2:  # the shape left the canvas: take all of it
        x0, y0, x1, y1 = 0, 0, w, h
    M = compose_affine(_translate(-x0, -y0), matrix)
    canvas = extract_canvas(src, M, (int(x1 - x0), int(y1 - y0)))
    groups = pooled_groups(canvas, N_BINS, cell, SIGNED, POOLING)
    return RoiMaps(groups, (int(x0), int(y0), int(x1), int(y1)), (w, h), reach, cell, grid)


def roi_descriptors(src, matrix, points, cell, grid, size):
    """Descriptors ``(D,)`` of ``points`` in the canvas ``extract_canvas(src, matrix, size)``
    (:func:`roi_maps`, sampled at ``points``)."""
    return roi_maps(src, matrix, points, cell, grid, size).descriptors(points)


def stage_descriptors(canvas, points, stage_or_params):
    """Descriptors ``(..., D)`` of ``points`` (canvas pixels at the stage scale, ``(..., N, 2)``)."""
    if isinstance(stage_or_params, CascadeStage):
        cell, grid = stage_or_params.cell, stage_or_params.grid
    else:
        cell, grid = stage_or_params
    groups = pooled_groups(canvas, N_BINS, cell, SIGNED, POOLING)
    d = landmark_descriptors(groups, points, grid, cell, anchor_shift=pooling_anchor_shift(cell, POOLING))
    pts = np.asarray(points)
    return d.reshape(pts.shape[:-2] + (-1,))


#: How many times a fit runs the trailing part stages (each pass: every part stage in order). A
#: part stage learnt from the training faces' small remaining errors moves an unseen face's points
#: only part of the way; a second pass, reading the descriptors at the moved points, takes them
#: further. On LFPW test (LFPW-train model, ``cascade+accurate``, shared starts) one / two / three
#: passes gave mean NME 0.0321 / 0.0319 / 0.0322 and weights MAE 0.0532 / 0.0511 / 0.0511 (the
#: eye weights 0.053 / 0.048 and 0.055 / 0.049, dlib's 0.050); a second eye-and-brow stage
#: learnt after the mouth stage instead gave 0.0521. A later pass reads the first pass's frame and
#: maps (:class:`RoiMaps`, cut :data:`REPEAT_ROOM` pixels wider) instead of resampling and
#: filtering the canvas again: the same NME, weights MAE 0.0498 against 0.0496, for about 10 % less
#: time of the cascade.
PART_PASSES = 2


class CascadedRegression:
    """The cascade of a model: stages plus the frame they work in.

    Parameters
    ----------
    stages : list of CascadeStage
    reference_shape : (N, 2) array
        The model's scale-1 reference shape (canvas pixels).
    frame_size : (width, height)
        The model's scale-1 frame.
    diagonal : float
        Reference-shape bounding-box diagonal (sets the canvas padding).
    """

    name = "cascaded regression"

    def __init__(self, stages, reference_shape, frame_size, diagonal):
        self.stages = list(stages)
        self.reference_shape = np.asarray(reference_shape, dtype=np.float64)
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.diagonal = float(diagonal)
        self.pad = padded_frame(self.frame_size, self.diagonal, 1.0)[0]
        #: how the stages were trained (set by :func:`train_cascade`; empty for a loaded cascade)
        self.training = {}
        #: passes over the part stages in a fit that runs to the end (:data:`PART_PASSES`)
        self.part_passes = PART_PASSES
        n = len(self.reference_shape)
        for k, st in enumerate(self.stages):
            if st.points is not None:
                st.points = check_part_points(st.points, n, f"cascade stage {k}")
            p = st.n_used(n)
            D = stage_dimension(p, st.grid)
            if st.weights.shape != (D, 2 * p) or st.bias.shape != (2 * p,):
                raise ModelError(f"cascade stage {k}: weights {st.weights.shape} / bias {st.bias.shape} "
                                 f"do not fit {p} points with a {st.grid}x{st.grid} grid (expected {(D, 2 * p)})")

    def __len__(self):
        return len(self.stages)

    @property
    def n_main(self):
        """How many leading stages are not part stages: the trailing stages that move only some
        landmarks (:attr:`CascadeStage.points`) come after them. A fit that refines the cascade's
        result with an AAM fitter (``'cascade+accurate'``) runs these first, then the AAM, then the
        part stages: the Wiberg step after an eye-and-brow stage (ridge 3) undid part of its gain on
        LFPW test (mean NME 0.0333, eyes 0.0191, weights MAE 0.0735, against 0.0724 for the
        cascade alone); after the Wiberg step the same kind of stage gives 0.0331, 0.0183, 0.0708."""
        k = len(self.stages)
        while k > 0 and self.stages[k - 1].points is not None:
            k -= 1
        return k

    def stage_matrix(self, shape, scale):
        """Image -> padded stage canvas matrix for the current ``shape`` (image pixels)."""
        M1 = similarity_matrix(shape, self.reference_shape)
        return compose_affine(level_matrix(scale), compose_affine(_translate(self.pad, self.pad), M1))

    def schedule(self, n_stages=None, first=0):
        """The stages :meth:`run` applies, in order: ``stages[first:n_stages]``, and when those run
        to the last stage, the part stages among them :attr:`part_passes` times in all."""
        stages = self.stages[first:n_stages]
        if stages and (n_stages is None or n_stages >= len(self.stages)):
            if int(self.part_passes) < 1:
                raise ModelError(f"part_passes must be at least 1, got {self.part_passes}")
            stages += self.stages[max(first, self.n_main):] * (int(self.part_passes) - 1)
        return stages

    def run(self, gray, shape, n_stages=None, record=None, first=0):
        """Apply the stages to ``shape`` (image pixels) on the float32 grey ``gray``.

        Parameters
        ----------
        gray : (H, W) float32
        shape : (N, 2) array
        n_stages : int, optional
            Run only the first stages.
        first : int
            Skip the stages before this one (``stages[first:n_stages]`` run). When they run to the
            last stage, the part stages among them run :attr:`part_passes` times, the later passes
            in the first pass's frame, from its maps (:class:`RoiMaps`).
        record : callable, optional
            ``record(shape_in_image)`` after each stage.

        Returns
        -------
        (N, 2) ndarray, image pixels.
        """
        s = np.asarray(shape, dtype=np.float64)
        stages = self.schedule(n_stages, first)
        if not stages:
            return s
        repeated = len(stages) > len(self.stages[first:n_stages])
        reduced = {}
        first_pass = {}  # a repeated part stage's frame and maps from its first pass
        for st in stages:
            idx = st.points
            kept = first_pass.get(id(st))
            pts = None if kept is None else apply_affine(kept[2], s[idx])
            if kept is not None and kept[1].covers(pts):
                # a later pass: the first pass's frame and maps (the points moved a pixel or two
                # since, and the maps were cut with room for that)
                M1, maps, _ = kept
                x = maps.descriptors(pts)
            else:
                M1 = compose_affine(_translate(self.pad, self.pad), similarity_matrix(s, self.reference_shape))
                if st.scale not in reduced:
                    src, R = self._reduced(gray, M1, st.scale)
                    reduced[st.scale] = (src, invert_affine(R))
                src, Rinv = reduced[st.scale]
                M = compose_affine(level_matrix(st.scale), M1)
                _, size = padded_frame(self.frame_size, self.diagonal, st.scale)
                pts = apply_affine(M, s if idx is None else s[idx])
                again = repeated and idx is not None and kept is None
                maps = roi_maps(src, compose_affine(M, Rinv), pts, st.cell, st.grid, size,
                                REPEAT_ROOM if again else 0)
                x = maps.descriptors(pts)
                if again:
                    first_pass[id(st)] = (M1, maps, M)
            delta = ((x @ st.weights).astype(np.float64) + st.bias).reshape(-1, 2)  # scale-1 reference pixels
            s1 = apply_affine(M1, s)
            if idx is None:
                s1 = s1 + delta
            else:  # a part stage moves its own points only
                s1[idx] += delta
            s = apply_affine(invert_affine(M1), s1)
            if record is not None:
                record(s)
        return s

    def _reduced(self, gray, M1, scale):
        """The image area-averaged once to about a stage scale's resolution, and its matrix.

        A large face would otherwise be anti-aliased again by every stage's canvas; and the canvas
        of each stage then is a plain bilinear resampling, the same whatever part of it is cut
        out (an area-averaging step would depend on where the cut starts). The part kept
        covers the start's canvas with room for the shape to move (a quarter of the canvas on each
        side; the padded canvas already has a margin around the face, and stages move it little).
        ``M1`` maps the image to the padded scale-1 canvas of the start. Returns ``(image, R)``
        with ``R`` mapping original to reduced pixels (identity when the face is already small).
        """
        M = compose_affine(level_matrix(scale), M1)
        zoom = float(np.sqrt(abs(np.linalg.det(M[:, :2]))))
        ident = np.hstack([np.eye(2), np.zeros((2, 1))])
        if zoom >= 0.75:
            return gray, ident
        _, (w, h) = padded_frame(self.frame_size, self.diagonal, scale)
        corners = apply_affine(invert_affine(M), np.array([[-w / 4, -h / 4], [1.25 * w, -h / 4],
                                                            [-w / 4, 1.25 * h], [1.25 * w, 1.25 * h]]))
        H, W = gray.shape[:2]
        x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int), [W, H])
        if x1 - x0 < 2 or y1 - y0 < 2:
            return gray, ident
        return area_reduced(gray, x0, y0, x1, y1, zoom)


# ----------------------------------------------------------------------------------------------
# training
# ----------------------------------------------------------------------------------------------

def perturb_like_benchmark(reference_shape, gt_shape, rng, noise=0.04):
    """A start shape drawn the way ``../shared/benchmarks`` made the LFPW start shapes.

    The reference shape is aligned to the ground truth by a similarity, then scaled by
    ``1 + noise/2 * (2 n - 1)`` with ``n`` standard normal (menpofit's recipe, which draws the
    scale with ``randn``: 4 % spread, 2 % smaller on average), rotated by ``U(-180 noise, 180 noise)``
    degrees and shifted by ``U(-noise, noise)`` of the shape's extent per axis, about the centre of
    its bounding box.
    """
    scale = 1.0 + noise * 0.5 * (2.0 * rng.standard_normal() - 1.0)
    theta = np.deg2rad(180.0 * noise * rng.uniform(-1.0, 1.0))
    return perturb_aligned(np.asarray(reference_shape, dtype=np.float64), gt_shape, scale, theta,
                           noise * rng.uniform(-1.0, 1.0, size=2))


def perturb_like_detector(reference_shape, gt_shape, rng, noise=0.04, scale_sd=DETECTOR_SCALE_SD):
    """A start shape like one placed from a face detector's box.

    :func:`perturb_like_benchmark`'s rotation and shift, but a scale drawn log-normally with
    standard deviation ``scale_sd`` (:data:`DETECTOR_SCALE_SD`: the spread of the detector boxes'
    scale relative to the face, measured by the placement calibration).
    """
    scale = float(np.exp(scale_sd * rng.standard_normal()))
    theta = np.deg2rad(180.0 * noise * rng.uniform(-1.0, 1.0))
    return perturb_aligned(np.asarray(reference_shape, dtype=np.float64), gt_shape, scale, theta,
                           noise * rng.uniform(-1.0, 1.0, size=2))


def check_fraction(value, name):
    """``value`` as a float, or :class:`~aam.errors.ModelError` naming ``name`` when it is outside [0, 1]."""
    f = float(value)
    if not 0.0 <= f <= 1.0:
        raise ModelError(f"{name} must be in [0, 1], got {value}")
    return f


def training_starts(reference_shape, gt_shape, rng, n, noise=0.04, detector_fraction=None,
                    scale_sd=DETECTOR_SCALE_SD, others=None, own=None, other_fraction=0.0):
    """``n`` perturbed starts of one face, ``(n, N, 2)``.

    The last ``round(n * detector_fraction)`` are like a detector's (:func:`perturb_like_detector`),
    the others like the benchmark's (:func:`perturb_like_benchmark`); ``detector_fraction``
    defaults to :data:`DETECTOR_FRACTION`. Then each start, with probability ``other_fraction``,
    is drawn again by the benchmark recipe from a shape of ``others`` (``(F, N, 2)``, the training
    faces' shapes) other than ``others[own]``, instead of from the reference shape
    (:data:`OTHER_SHAPE_FRACTION`).
    """
    f = check_fraction(DETECTOR_FRACTION if detector_fraction is None else detector_fraction, "detector_fraction")
    other_fraction = check_fraction(other_fraction, "other_fraction")
    n_det = int(round(n * f))
    starts = np.stack([perturb_like_benchmark(reference_shape, gt_shape, rng, noise) for _ in range(n - n_det)]
                      + [perturb_like_detector(reference_shape, gt_shape, rng, noise, scale_sd) for _ in range(n_det)])
    if other_fraction > 0:
        n_others = 0 if others is None else len(others) - (own is not None)
        if n_others < 1:
            raise ModelError("starts from other faces' shapes need at least one other face")
        for p in range(n):
            if rng.random() < other_fraction:
                k = int(rng.integers(n_others))
                k += own is not None and k >= own  # skip the face's own shape
                starts[p] = perturb_like_benchmark(others[k], gt_shape, rng, noise)
    return starts


class NormalEquations:
    """Running sums for ridge regression ``Y ~ X W + b`` without keeping the samples.

    Rows are buffered and added to ``X^T X`` (float64) ``block`` rows at a time with one float32
    matrix product, which is as fast as forming the whole product at once.
    """

    def __init__(self, n_in, n_out, block=1024):
        self.XtX = np.zeros((n_in, n_in))
        self.XtY = np.zeros((n_in, n_out))
        self.sx = np.zeros(n_in)
        self.sy = np.zeros(n_out)
        self.n = 0
        self._bx = np.empty((block, n_in), dtype=np.float32)
        self._by = np.empty((block, n_out), dtype=np.float64)
        self._k = 0

    def add(self, X, Y):
        """Add rows ``X (m, n_in)`` with targets ``Y (m, n_out)``."""
        X = np.asarray(X, dtype=np.float32)
        Y = np.asarray(Y, dtype=np.float64)
        i = 0
        while i < len(X):
            take = min(len(X) - i, len(self._bx) - self._k)
            self._bx[self._k:self._k + take] = X[i:i + take]
            self._by[self._k:self._k + take] = Y[i:i + take]
            self._k += take
            i += take
            if self._k == len(self._bx):
                self._flush()

    def _flush(self):
        k = self._k
        if not k:
            return
        X, Y = self._bx[:k], self._by[:k]
        self.XtX += X.T @ X
        self.XtY += X.T.astype(np.float64) @ Y
        self.sx += X.sum(axis=0, dtype=np.float64)
        self.sy += Y.sum(axis=0)
        self.n += k
        self._k = 0

    def solve(self, ridge):
        """``(W, b)`` minimising ``|Y - X W - b|^2 + lam |W|^2``, ``lam = ridge * n * mean var(x)``."""
        self._flush()
        if self.n < 2:
            raise ModelError(f"cascade training needs at least 2 samples, got {self.n}")
        n = self.n
        mx, my = self.sx / n, self.sy / n
        C = self.XtX - n * np.outer(mx, mx)
        Cxy = self.XtY - n * np.outer(mx, my)
        lam = float(ridge) * max(np.trace(C) / len(C), 1e-12)
        C[np.diag_indices_from(C)] += lam
        try:
            W = scipy.linalg.solve(C, Cxy, assume_a="pos", overwrite_a=True, overwrite_b=True, check_finite=False)
        except np.linalg.LinAlgError:  # not positive definite in floating point: a general solve
            W = np.linalg.solve(self.XtX - n * np.outer(mx, mx) + lam * np.eye(len(mx)), self.XtY - n * np.outer(mx, my))
        return W.astype(np.float32), my - mx @ W


def train_cascade(faces, reference_shape, frame_size, diagonal, template=None, stages=DEFAULT_STAGES,
                  n_perturbations=DEFAULT_PERTURBATIONS, noise=DEFAULT_NOISE, ridge=DEFAULT_RIDGE,
                  augment_mirror=False, seed=0, exact_stages=None, progress=None, detector_fraction=None,
                  detector_scale_sd=None, sources=None, part_ridge=None, other_shape_fraction=None):
    """Learn the stages of a :class:`CascadedRegression`.

    Parameters
    ----------
    faces : sequence of (canvas, shape)
        Each training face as a padded scale-1 canvas aligned to its ground truth (float32 grey,
        see :func:`face_canvas`) and the ground truth in that canvas.
    reference_shape : (N, 2) array
        The model's scale-1 reference shape.
    frame_size : (width, height)
    diagonal : float
    template : aam.templates.Template, optional
        Needed for ``augment_mirror`` (mirror pairs).
    stages : sequence of (scale, cell, grid) or (scale, cell, grid, points)
        A 4-tuple is a *part stage*: it reads and moves only ``points`` (landmark indices).
    n_perturbations : int
        Perturbed starts per face (and per mirrored face).
    noise : float
        Size of the start perturbation (see :func:`perturb_like_benchmark`).
    ridge : float
        Ridge strength relative to the descriptors' mean variance.
    augment_mirror : bool
        Also learn from every face mirrored.
    seed : int
    exact_stages : int, optional
        The first ``exact_stages`` stages learn from descriptors of canvases aligned to each
        perturbed estimate, exactly what fitting computes (one set of maps per sample instead of
        one per face: slower); later stages use the ground-truth-aligned canvas of each face.
        Default: the leading coarse stages (scale below 1), where the error is largest and the
        canvases small (on LFPW: 0.0356 mean NME, against 0.0379 with none exact and 0.0359 with
        all four, which trains three times longer).
    progress : callable, optional
        ``progress(done, total, message)`` once per face and stage; may raise to cancel.
    detector_fraction : float, optional
        Fraction of the starts drawn with a face detector's scale spread
        (:func:`training_starts`; default :data:`DETECTOR_FRACTION`).
    detector_scale_sd : float, optional
        That spread (default :data:`DETECTOR_SCALE_SD`).
    sources : list of dict, optional
        Per face, ``{stage index: (band, matrix)}`` (:func:`face_band` at that stage's scale): those
        stages take their (not exact) descriptors from the band instead of the resampled scale-1
        canvas (which has no detail finer than scale 1).
    part_ridge : float, optional
        Ridge strength of the part stages (default ``ridge``).
    other_shape_fraction : float, optional
        Fraction of the starts drawn from another training face's shape instead of the reference
        shape (:func:`training_starts`; default :data:`OTHER_SHAPE_FRACTION`).

    Returns
    -------
    CascadedRegression
        Its ``training`` attribute records the start recipe (``detector_fraction``,
        ``detector_scale_sd``, ``other_shape_fraction``).
    """
    ref = np.asarray(reference_shape, dtype=np.float64)
    n = len(ref)
    specs = [_stage_spec(st, n) for st in stages]
    if n_perturbations < 1:
        raise ModelError(f"n_perturbations must be at least 1, got {n_perturbations}")
    if augment_mirror and template is None:
        raise ModelError("augment_mirror needs the template's mirror pairs")
    if sources is not None and len(sources) != len(faces):
        raise ModelError(f"got {len(sources)} high-resolution sources for {len(faces)} faces")
    exact_stages = resolve_exact_stages(specs, exact_stages)
    det_fraction = DETECTOR_FRACTION if detector_fraction is None else float(detector_fraction)
    det_sd = DETECTOR_SCALE_SD if detector_scale_sd is None else float(detector_scale_sd)
    other_f = OTHER_SHAPE_FRACTION if other_shape_fraction is None else float(other_shape_fraction)
    if other_shape_fraction is None and len(faces) < 2:
        other_f = 0.0  # by default a single face starts from the reference shape only: it has no other
    others = np.stack([np.asarray(g, dtype=np.float64) for _, g in faces]) if other_f > 0 else None
    pad = padded_frame(frame_size, diagonal, 1.0)[0]
    ref_pad = ref + pad
    report = progress or (lambda *a: None)
    variants = 2 if augment_mirror else 1
    rng = np.random.default_rng(seed)
    # current estimates, per face and variant: (n_perturbations, N, 2) in padded scale-1 canvas pixels
    current = []
    for i, (canvas, gt) in enumerate(faces):
        for v in range(variants):
            g = _variant_shape(gt, canvas, v, template)
            current.append(training_starts(ref_pad, g, rng, n_perturbations, noise, det_fraction, det_sd,
                                           others, i, other_f))
    done_stages = []
    total = len(specs) * len(faces)
    n_samples = len(current) * n_perturbations
    kept = [None] * len(current)  # the previous stage's descriptors, while they fit the budget
    for k, spec in enumerate(specs):
        scale, cell, grid, idx = spec
        D = stage_dimension(n if idx is None else len(idx), grid)
        ne = NormalEquations(D, 2 * (n if idx is None else len(idx)))
        prev = done_stages[-1] if done_stages else None
        keep = k + 1 < len(specs) and n_samples * D * 4 <= KEEP_DESCRIPTOR_BYTES
        j = 0
        for i, (canvas, gt) in enumerate(faces):
            for v in range(variants):
                img = canvas if v == 0 else np.ascontiguousarray(canvas[:, ::-1])
                g = _variant_shape(gt, canvas, v, template)
                cur = current[j]
                if prev is not None:
                    Xp = kept[j]
                    if Xp is None:  # not kept: compute them again
                        Xp = _descriptors_at(img, cur, specs[k - 1], k - 1 < exact_stages, ref_pad,
                                             _source(sources, i, v, k - 1, canvas.shape[1]))
                    cur = cur + _apply_stage(Xp, cur, prev, ref_pad)
                    current[j] = cur
                X = _descriptors_at(img, cur, spec, k < exact_stages, ref_pad,
                                    _source(sources, i, v, k, canvas.shape[1]))
                M = _gt_frames(cur, g, ref_pad)  # targets in the frame of each current estimate
                if idx is not None:
                    M = M.reshape(len(cur), n, 2)[:, idx].reshape(len(cur), -1)
                ne.add(X, M)
                kept[j] = X if keep else None
                j += 1
            report(k * len(faces) + i + 1, total, f"cascade stage {k + 1}/{len(specs)}: face {i + 1}/{len(faces)}")
        W, b = ne.solve(ridge if idx is None or part_ridge is None else part_ridge)
        done_stages.append(CascadeStage(scale, cell, grid, W, b, idx))
    cascade = CascadedRegression(done_stages, ref, frame_size, diagonal)
    cascade.training = {"detector_fraction": det_fraction, "detector_scale_sd": det_sd,
                        "other_shape_fraction": other_f}
    return cascade


def _stage_spec(st, n):
    """``(scale, cell, grid, points or None)`` of a stage given as a triple or a 4-tuple, checked."""
    st = tuple(st)
    if len(st) not in (3, 4):
        raise ModelError(f"a cascade stage is (scale, cell, grid) or (scale, cell, grid, points), got {st!r}")
    s, c, g = float(st[0]), int(st[1]), int(st[2])
    if not (0 < s <= 2 and 1 <= c <= 32 and 1 <= g <= 6):
        raise ModelError(f"bad cascade stage (scale {s}, cell {c}, grid {g}): need 0 < scale <= 2, "
                         f"1 <= cell <= 32, 1 <= grid <= 6")
    pts = st[3] if len(st) == 4 else None
    return s, c, g, (None if pts is None else check_part_points(pts, n, "cascade part stage"))


def check_part_points(points, n, what="part stage"):
    """A part stage's landmark indices as a sorted int64 array, or a ModelError."""
    a = np.asarray(points)
    if a.ndim != 1 or len(a) < 1 or a.dtype.kind not in "iu":
        raise ModelError(f"{what}: points must be a non-empty list of landmark indices, got {points!r}")
    a = a.astype(np.int64)
    if a.min() < 0 or a.max() >= n or np.any(np.diff(a) <= 0):
        raise ModelError(f"{what}: points must be distinct, increasing and in 0 to {n - 1}")
    return a


def part_points(template, groups):
    """Sorted landmark indices of the template's ``groups`` (names), or a ModelError naming them."""
    missing = [g for g in groups if g not in template.groups]
    if missing:
        raise ModelError(f"template {template.name!r} has no landmark group {missing[0]!r} "
                         f"(it has {', '.join(sorted(template.groups))})")
    return sorted({int(i) for g in groups for i in template.groups[g]})


def _source(sources, i, v, k, canvas_width):
    """The high-resolution band of face ``i`` for stage ``k`` and variant ``v`` (mirrored when 1), or None."""
    if sources is None or k not in sources[i]:
        return None
    band, A = sources[i][k]
    if v == 0:
        return band, A
    wb = band.shape[1]
    flip_c = np.array([[-1.0, 0.0, canvas_width - 1.0], [0.0, 1.0, 0.0]])
    flip_b = np.array([[-1.0, 0.0, wb - 1.0], [0.0, 1.0, 0.0]])
    return np.ascontiguousarray(band[:, ::-1]), compose_affine(flip_b, compose_affine(A, flip_c))


#: Margin of a face's high-resolution band (:func:`face_band`) above and below its part points,
#: as a fraction of the reference diagonal (room for the remaining error and the descriptor cells).
BAND_MARGIN = 0.12


def face_band(gray, shape, reference_shape, frame_size, diagonal, scale, points):
    """A training face's padded canvas at ``scale``, cut to the full-width band around ``points``.

    Part stages finer than the scale-1 canvas (scale above 1) learn from these: the band is
    resampled from the photo itself, so it holds the detail a scale-1 canvas would lose.

    Returns
    -------
    band : (h, w) float32
    matrix : (2, 3)
        Padded scale-1 canvas pixels (:func:`face_canvas`'s frame) to band pixels.
    """
    pad, (wc, _) = padded_frame(frame_size, diagonal, 1.0)
    M = compose_affine(_translate(pad, pad), similarity_matrix(shape, reference_shape))
    idx = np.asarray(points, dtype=np.int64)
    ys = np.concatenate([apply_affine(M, np.asarray(shape, dtype=np.float64)[idx])[:, 1],
                         np.asarray(reference_shape, dtype=np.float64)[idx, 1] + pad])
    m = BAND_MARGIN * diagonal
    y0, y1 = ys.min() - m, ys.max() + m
    top = np.floor(scale * (y0 + 0.5) - 0.5)
    A = compose_affine(_translate(0.0, -top), level_matrix(scale))
    size = (int(np.ceil(wc * scale)), int(np.ceil(scale * (y1 - y0))) + 2)
    return extract_canvas(gray, compose_affine(A, M), size), A


def resolve_exact_stages(stages, exact_stages=None):
    """How many leading stages train exactly: ``exact_stages``, or by default the coarse ones (scale < 1)."""
    if exact_stages is not None:
        return int(exact_stages)
    return next((k for k, st in enumerate(stages) if float(st[0]) >= 1.0), len(stages))


def _variant_shape(gt, canvas, v, template):
    g = np.asarray(gt, dtype=np.float64)
    return g if v == 0 else template.flip_shape(g, canvas.shape[1])


def _stage_canvas(img, scale):
    """The padded scale-1 canvas resampled to ``scale`` (matrix from scale-1 to stage pixels)."""
    M = level_matrix(scale)
    h, w = img.shape[:2]
    size = (int(np.ceil(w * scale)), int(np.ceil(h * scale)))
    return (img if scale == 1.0 else extract_canvas(img, M, size)), M


def _descriptors_at(img, shapes, spec, exact=False, ref_pad=None, source=None):
    """Descriptors of ``shapes`` ``(P, N, 2)`` on a training face's padded canvas ``img``.

    ``spec`` is ``(scale, cell, grid, points)`` (points None: all). ``exact=False``: from one set
    of maps of the ground-truth-aligned canvas, or of ``source = (band, matrix)`` (a
    :func:`face_band` at the stage's scale) when given. ``exact=True``: each shape from its own
    canvas, aligned to it, exactly as fitting sees it (one set of maps per shape).
    """
    scale, cell, grid, idx = spec
    sel = shapes if idx is None else shapes[:, idx]
    if not exact:
        if source is not None:
            canvas, M = source
        else:
            canvas, M = _stage_canvas(img, scale)
        pts = apply_affine(M, sel.reshape(-1, 2)).reshape(sel.shape)
        return stage_descriptors(canvas, pts, (cell, grid))
    h, w = img.shape[:2]
    size = (int(np.ceil(w * scale)), int(np.ceil(h * scale)))
    out = []
    for s, N in zip(sel, _normalising(shapes, ref_pad)):
        M = compose_affine(level_matrix(scale), N)
        out.append(roi_descriptors(img, M, apply_affine(M, s), cell, grid, size))
    return np.stack(out)


def _normalising(shape, ref_pad):
    """Similarity that puts ``shape`` on the padded reference (what fitting's canvas does).

    ``shape`` may be ``(N, 2)`` or a batch ``(P, N, 2)`` (then ``(P, 2, 3)`` matrices).
    """
    return similarity_matrix(shape, np.broadcast_to(ref_pad, np.shape(shape)))


def _gt_frames(cur, gt, ref_pad):
    """Regression targets: ground truth minus estimate, in each estimate's normalised frame."""
    lin = _normalising(cur, ref_pad)[:, :, :2]  # (P, 2, 2); translation cancels in the difference
    return np.einsum("pij,pnj->pni", lin, gt[None] - cur).reshape(len(cur), -1)


def _apply_stage(X, cur, stage, ref_pad):
    """Displacements (canvas pixels) a trained stage gives the estimates ``cur`` from their descriptors ``X``."""
    delta = (X @ stage.weights).astype(np.float64) + stage.bias  # in each estimate's normalised frame
    inv = np.linalg.inv(_normalising(cur, ref_pad)[:, :, :2])  # back by the inverse linear part
    d = np.einsum("pij,pnj->pni", inv, delta.reshape(len(cur), -1, 2))
    if stage.points is None:
        return d
    out = np.zeros_like(cur)
    out[:, stage.points] = d
    return out


def face_canvas(gray, shape, reference_shape, frame_size, diagonal):
    """The padded scale-1 canvas of one training face, aligned to its ground truth.

    Returns
    -------
    canvas : (h, w) float32
    shape : (N, 2) ndarray
        The ground truth in the canvas.
    """
    pad, size = padded_frame(frame_size, diagonal, 1.0)
    M = compose_affine(_translate(pad, pad), similarity_matrix(shape, reference_shape))
    return extract_canvas(gray, M, size), apply_affine(M, shape)
