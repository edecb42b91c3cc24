"""The realistic look's lips: a crisp vermilion border at the lip landmarks.

Needs the default head cached or downloadable (``head``, skips without).
"""

import numpy as np


def _midline_vertex(head, y, z_min=9.0):
    """The front-facing skin vertex on the midline (x = 0) nearest height ``y``."""
    v = head.vertices
    ok = (np.abs(v[:, 0]) < 0.05) & (v[:, 2] > z_min) & (head.parts == head.part_names.index("skin"))
    i = np.where(ok)[0]
    return int(i[np.argmin(np.abs(v[i, 1] - y))])


def test_the_upper_lips_border_is_a_crisp_edge_at_its_landmark(head):
    from animator.render.materials import head_materials
    from animator.render.renderer import srgb_to_linear
    lin = srgb_to_linear(head_materials(head, occlusion=False).albedo)
    redness = lin[:, 0] / lin[:, 1]
    lm = head.landmark_points()
    top = lm[51, 1]                                   # the upper lip's vermilion border, midline
    skin = redness[_midline_vertex(head, top + 1.0)]  # the philtrum, 1 cm above
    lip = redness[_midline_vertex(head, lm[[51, 62]].mean(0)[1])]
    assert lip > 1.5 * skin
    # one vertex (about 2.5 mm) above the border: still skin; on the border: already lip
    above = _midline_vertex(head, top + 0.25)
    on = _midline_vertex(head, top)
    assert head.vertices[above, 1] > top + 0.15
    assert redness[above] < skin + 0.1 * (lip - skin)
    assert redness[on] > skin + 0.8 * (lip - skin)
