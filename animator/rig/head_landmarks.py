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
* **jaw** 0-16: rays from the nose tip toward the template's jaw points (placed by eye and mouth
  corners); each took the farthest vertex on the frontal silhouette (normal nearly perpendicular
  to the view, in front of the ears, below the eyes).

Finally the subject's left side was replaced by the mirror image of the right side through the
mesh's own symmetry table (``mesh_metadata/hm08.mirror``), so mirror pairs are exactly symmetric
(x -> -x) and the midline points (8, 27-30, 33, 51, 57, 62, 66) lie on x = 0.

Like the ICT-FaceKit's landmark vertices, these are fixed vertices: under strong yaw the jaw
points stay on the surface rather than sliding along the visible contour.
"""

ANNY_LANDMARK_SOURCE_VERTICES = (
    718, 868, 270, 912, 5240, 742, 995, 918, 991, 7620, 7689, 7462, 11849, 7614, 7039, 7573, 7441,  # jaw
    255, 224, 222, 223, 208,  # right brow
    6983, 6997, 6996, 6998, 7024,  # left brow
    133, 5063, 291, 297,  # nose bridge, 30 = tip
    286, 359, 5072, 7120, 7055,  # lower nose
    1063, 1081, 54, 1077, 47, 6776,  # right eye (36 outer corner)
    7769, 6838, 7773, 7755, 13372, 6831,  # left eye (45 outer corner)
    425, 410, 456, 455, 7215, 7170, 7185, 7166, 7241, 492, 486, 406,  # outer lips
    3733, 470, 474, 7226, 10401, 7280, 540, 535,  # inner lips
)
"""68 vertex ids into anny's ``base.obj`` (0-based), iBUG-68 order."""

assert len(ANNY_LANDMARK_SOURCE_VERTICES) == 68
