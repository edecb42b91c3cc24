"""The iBUG-68 landmark vertices of the default head (MakeHuman hm08 base mesh from anny 0.6.2).

The ids index ``base.obj`` of the wheel (0-based), so they do not depend on how much of the body
:mod:`animator.rig.head` keeps; the head maps them through its ``source_index``. Order is iBUG/Multi-PIE
68: 0-16 jaw, 17-21 subject's right brow, 22-26 left brow, 27-30 nose bridge, 31-35 lower nose,
36-41 right eye, 42-47 left eye, 48-59 outer lips, 60-67 inner lips. The subject's right lies at
x < 0 and appears on the image's left.

How they were derived (once, by a script kept out of the package, then checked by eye on overlays
of the frontal neutral and mouth-opened renders, and on the landmark sanity test):

* the head was rendered frontally (orthographic, 40 px/cm) into a face-id buffer with the lashes
  hidden;
* **eyes** 36-47: the outline of the visible eyeball pixels is the lid margin; the corners are its
  extreme x points, the lid points sit at 1/3 and 2/3 between them on the upper and lower arcs;
  each 2-D point was mapped to the nearest corner of the skin triangle just outside the outline;
* **inner lips** 60-67: the same on the outline of the mouth cavity (teeth, tongue, deep skin)
  rendered with ``mouth_opened`` = 1; 62 and 66 on the midline, 61/63/65/67 halfway to the corners;
* **nose**: 30 is the most forward midline vertex; 27 the midline vertex just above the inner eye
  corners, 28 and 29 at 1/3 and 2/3 of the way down to the tip;
* **brows, lower nose and outer lips**: the ``IBUG68.mean_shape`` template was placed by a
  similarity on the eye corners (brows, per side), on the nose tip and inner eye corners (lower
  nose) and on the inner mouth corners (lips); each template point took the nearest visible,
  front-facing skin vertex (33, 51, 57 restricted to the midline); the hm08 head has no brow hair,
  so the brows sit on the brow ridge where ``browOuterUp``/``browInnerUp`` move the skin;
* **outer lips** 48-59 were then moved onto the visible vermilion border, where an annotator
  marks them on a render: the 0.5 contour of the lip mask (``mpfb_lips``, which colours the lips,
  :func:`animator.render.materials.anny_region_masks`).  49-51 and 57-59 took, in their own
  column (51 and 57 on the midline), the front-facing skin vertex nearest the contour's crossing
  going out from the mouth slit; the mouth corner 48 the vertex where the contour crosses the
  slit's line beyond the inner corner 60.  The template placement had left the lower lip points
  0.3 cm below the lip, in the lip-chin crease (lip mask 0.05), and 48 0.45 cm out on the cheek
  (lip mask 0.04);
* **lower nose** 32-34 (2026-12-25): 33 is the subnasale, the midline vertex where the columella
  meets the upper lip (going down from the tip, the first whose normal turns forward again: its
  downward component falls from 0.79 to 0.37); 32 and 34 the points (between two vertices,
  :data:`ANNY_LANDMARK_MIX`) 0.03 eye distances above it and 0.165 apart, where the annotated
  photos put them (the means over the 358 near-frontal faces of LFPW train and HELEN test,
  ``benchmarks.landmark_convention``: 0.028 and 0.165; 31 and 35, kept, lie 0.056 above 33 there
  and 0.057 above the new 33 here). The template placement had put 33 0.18 cm down on the upper
  lip and 32/34 0.13 cm below the nostrils, where dlib's predictor put them 0.03-0.05 eye distances
  higher on every render;
* **mouth spacing** (2026-12-25): each mouth point then moved along its contour to where
  annotators space it, between two or three vertices (:data:`ANNY_LANDMARK_MIX`);
* **jaw** 0-16: rays from the nose tip toward the template's jaw points (placed by eye and mouth
  corners); each took the farthest vertex on the frontal silhouette (normal nearly perpendicular
  to the view, in front of the ears, below the eyes).

Finally the subject's left side was replaced by the mirror image of the right side through the
mesh's own symmetry table (``mesh_metadata/hm08.mirror``), so mirror pairs are exactly symmetric
(x -> -x) and the midline points (8, 27-30, 33, 51, 57, 62, 66) lie on x = 0.

Like the ICT-FaceKit's landmark vertices, these are fixed points of the mesh (a vertex, or for
:data:`ANNY_LANDMARK_MIX` a fixed blend of two or three): under strong yaw the jaw points stay on
the surface rather than sliding along the visible contour
(:mod:`animator.rig.contour_landmarks` moves them there per view).
"""

ANNY_LANDMARK_SOURCE_VERTICES = (
    718, 868, 270, 912, 5240, 742, 995, 918, 991, 7620, 7689, 7462, 11849, 7614, 7039, 7573, 7441,  # jaw
    255, 224, 222, 223, 208,  # right brow
    6983, 6997, 6996, 6998, 7024,  # left brow
    133, 5063, 291, 297,  # nose bridge, 30 = tip
    286, 285, 343, 7054, 7055,  # lower nose
    1063, 1081, 54, 1077, 47, 6776,  # right eye (36 outer corner)
    7769, 6838, 7773, 7755, 13372, 6831,  # left eye (45 outer corner)
    425, 410, 456, 455, 7215, 7170, 7185, 7166, 7241, 492, 486, 406,  # outer lips
    3733, 470, 474, 7226, 10401, 7280, 540, 535,  # inner lips
)
"""68 vertex ids into anny's ``base.obj`` (0-based), iBUG-68 order; for the points of
:data:`ANNY_LANDMARK_MIX`, the vertex of the largest weight."""

assert len(ANNY_LANDMARK_SOURCE_VERTICES) == 68

#: Where 300-W annotators space the mouth points along the lips of a closed mouth: the mean
#: position of each point between the mouth corners 48 (0) and 54 (1), over the 178 near-frontal
#: closed-mouth faces of LFPW train and HELEN test (nose tip within 0.1 eye distances of the jaw
#: ends' midpoint, lips apart by less than 0.02 eye distances), each pair averaged with its mirror
#: image (``python -m benchmarks.landmark_convention`` measures them again). The vertices the
#: template placement gave these points sat 0.02-0.07 of the mouth's width
#: nearer the corners (the inner corners 60/64 at 0.026 instead of 0.078).
MOUTH_SPACING = {49: 0.187, 50: 0.3675, 59: 0.181, 58: 0.358, 60: 0.078, 61: 0.364, 67: 0.364}

ANNY_LANDMARK_MIX = {
    32: ((285, 0.6089), (313, 0.3911)),
    34: ((7054, 0.6089), (7076, 0.3911)),
    49: ((410, 0.7930), (456, 0.2070)),
    50: ((456, 0.8384), (455, 0.1616)),
    52: ((7215, 0.8384), (455, 0.1616)),
    53: ((7170, 0.7930), (7215, 0.2070)),
    55: ((7166, 0.8051), (7241, 0.1949)),
    56: ((7241, 0.8864), (7166, 0.1136)),
    58: ((486, 0.8864), (406, 0.1136)),
    59: ((406, 0.8051), (486, 0.1949)),
    60: ((3733, 0.8120), (470, 0.0958), (535, 0.0922)),
    61: ((470, 0.6781), (474, 0.3219)),
    63: ((7226, 0.6781), (474, 0.3219)),
    64: ((10401, 0.8120), (7226, 0.0958), (7280, 0.0922)),
    65: ((7280, 0.7163), (540, 0.2837)),
    67: ((535, 0.7163), (540, 0.2837)),
}
"""Landmarks that lie between vertices: ``landmark -> ((base.obj vertex id, weight), ...)``.

32 and 34 lie between the front-facing vertices nearest their place (module docstring). Each mouth point keeps its contour (the vermilion border for 49-59, the lips' inner outline for
61-67) and moves along it, between the landmark vertices next to it on the neutral head, to the
column :data:`MOUTH_SPACING` gives (the subject's left side mirrored through the mesh's symmetry);
the inner corner 60 (64) is the mean of the points at that column on the upper and lower inner
outlines, so an opened mouth puts it between the lips, as annotators do. Vertex ids alone would
land up to 0.03 of the mouth's width off (the lip border's vertices lie about 0.07 apart); like
the landmark embeddings of FLAME, the weights follow the mesh as it deforms.
"""
