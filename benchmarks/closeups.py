"""Close-ups of the realistic look for ``docs/look/``: ``python -m benchmarks.closeups [--out docs/look]``.

Renders the default head offscreen (:class:`animator.render.renderer.HeadRenderer`, headless EGL,
the ``high`` preset: 4x MSAA, 1024 px shadow map, skin detail map) and writes:

* ``eye.png`` - the subject's left eye: sclera, iris, pupil, cornea glint, lashes, lids;
* ``blink.png`` - that eye open | closed (the lashes turn with the lid, :mod:`animator.rig.lashes`);
* ``lips.png`` - the mouth, slightly open, in a three-quarter view;
* ``ear_rim.png`` - the ear against a rim light from behind (translucency from ``sss.png``);
* ``brows.png`` - neutral | both brows raised (the painted brows move with the blendshapes);
* ``fig8.png`` - the paper's Fig. 8 pair under one light: pre-integrated skin | Lambert + Phong;
* ``before_after.png`` - the classic look (one skin colour, no shadow) | the realistic look.

Prints one JSON line last (files and sizes).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


def _label(img, text):
    import cv2
    out = np.ascontiguousarray(img)
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (240, 240, 240), 1, cv2.LINE_AA)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                                  "docs", "look"))
    ap.add_argument("--size", type=int, default=360, help="height of each panel in pixels")
    args = ap.parse_args(argv)

    from PIL import Image

    from animator.render.materials import head_materials
    from animator.render.renderer import HeadRenderer, part_colors
    from animator.rig.actions import EXPRESSIVE_ACTIONS
    from animator.rig.head import default_head

    os.makedirs(args.out, exist_ok=True)
    head = default_head()
    mats = head_materials(head)
    S = args.size
    r = HeadRenderer(width=int(S * 4 / 3), height=S, samples=4)
    r.set_quality("high")
    r.background = np.array([0.10, 0.10, 0.12])
    r.set_mesh(head.vertices, head.faces, uvs=head.uvs, materials=mats)
    lm = head.landmark_points()
    centre = r.frame_center

    def zoom_on(point, zoom, **pose):
        """Render with the camera centred on ``point`` (the framing centre moved there)."""
        r._center = np.asarray(point, dtype=float)
        try:
            return r.render(zoom=zoom, **pose)
        finally:
            r._center = centre

    def weights(**kw):
        w = np.zeros(len(EXPRESSIVE_ACTIONS))
        for k, v in kw.items():
            w[EXPRESSIVE_ACTIONS.index(k)] = v
        return w

    files = {}

    def save(name, img):
        path = os.path.join(args.out, name)
        Image.fromarray(img).save(path, optimize=True)
        files[name] = {"path": os.path.relpath(path), "kb": round(os.path.getsize(path) / 1024, 1),
                       "size": [int(img.shape[1]), int(img.shape[0])]}

    r.update_vertices(head.vertices)
    eye_view = dict(yaw=-12, light_dir=(0.5, 0.55, 0.75))
    eye_open = zoom_on(lm[42:48].mean(0), 9.0, **eye_view)
    save("eye.png", eye_open)
    r.update_vertices(head.blend(weights(left_eye_closed=1.0)))
    save("blink.png", np.concatenate([_label(eye_open, "open"), _label(zoom_on(lm[42:48].mean(0), 9.0, **eye_view), "closed")],
                                     axis=1))
    r.update_vertices(head.blend(weights(mouth_opened=0.25, smile=0.3)))
    save("lips.png", zoom_on(lm[48:68].mean(0), 5.0, yaw=-25, light_dir=(0.6, 0.5, 0.7)))
    r.update_vertices(head.vertices)
    # the subject's left ear (x > 0), seen from the side; a rim light from behind the head
    ear = head.vertices[(head.parts == 0) & (head.vertices[:, 0] > 6.0) & (np.abs(head.vertices[:, 1] - lm[0, 1]) < 3)]
    save("ear_rim.png", zoom_on(ear.mean(0), 4.5, yaw=-80, light_dir=(0.35, 0.25, -0.9)))
    neutral = r.render(zoom=1.7, light_dir=(-0.4, 0.5, 0.75))
    r.update_vertices(head.blend(weights(right_eyebrow_raised=1.0, left_eyebrow_raised=1.0)))
    raised = r.render(zoom=1.7, light_dir=(-0.4, 0.5, 0.75))
    save("brows.png", np.concatenate([_label(neutral, "neutral"), _label(raised, "brows raised")], axis=1))
    r.update_vertices(head.vertices)
    save("fig8.png", r.render_side_by_side(zoom=1.5, yaw=-20, light_dir=(-0.7, 0.4, 0.6)))
    real = r.render(zoom=1.5, yaw=-20, light_dir=(-0.7, 0.4, 0.6))
    r.look = "classic"
    r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=part_colors(head.parts, head.part_names))
    classic = r.render(zoom=1.5, yaw=-20, light_dir=(-0.7, 0.4, 0.6))
    save("before_after.png", np.concatenate([_label(classic, "classic look"), _label(real, "realistic look")], axis=1))
    r.release()
    print(json.dumps({"benchmark": "closeups", "files": files}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
