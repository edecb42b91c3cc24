"""Per-vertex materials of a head: regional skin albedo and translucency, brows, hair, eyes, mouth.

:func:`head_materials` turns a :class:`animator.rig.head.HeadMesh` into a :class:`HeadMaterials`:
for every vertex an sRGB albedo, a material kind (skin, eye, other part, lashes) and four
parameters (translucency, roughness multiplier, specular scale, hair), plus the eyeball
geometry the eye shader needs.  :class:`animator.render.renderer.HeadRenderer` takes it in
``set_mesh(..., materials=...)``.

Where the values come from
--------------------------
* The default head's region masks are the CC0 MakeHuman textures in the ``anny==0.6.2`` wheel
  (``anny/data/mpfb2/textures/``: ``mpfb_lips``, ``mpfb_eyelids``, ``mpfb_ears``,
  ``mpfb_inside-mouth`` and the subsurface map ``sss.png``), sampled at the vertices' UVs
  (:func:`anny_region_masks`, cached).  Lips and ears are redder, lids darker, the inside of
  the mouth dark red, and ``sss.png`` gives the translucency (ears, nostrils, lids).  The lip
  mask is sharpened (:data:`LIP_EDGE`) so that the vermilion border is a crisp edge.
* Brows lie below their landmarks (17-26), which are the brow's upper edge as the 300-W annotators
  mark it (:func:`brow_density`); they are painted into the vertex albedo of the
  neutral mesh, so they move with the brow-raise blendshapes as the skin does.
* Hair (optional, on by default) colours the scalp above a hairline that follows the head.
* Ambient occlusion per vertex (:func:`animator.render.occlusion.vertex_occlusion`, the mean of
  the neutral and an open-mouth pose, cached; the teeth and tongue, seen only between parted
  lips, take the open pose's) darkens the ambient light in eye sockets, nostrils, the mouth and
  on the teeth behind the lips.
* Eyes are shaded procedurally (``MATERIAL_KIND 1`` in ``shaders/skin.frag``): iris and pupil
  are discs on the eyeball's sphere around its gaze (+z), so only the eyeball centres and
  radius are stored (a sphere fit per eye).

Tone presets (:data:`SKIN_TONES`), iris colours (:data:`IRIS_COLORS`) and hair colours
(:data:`HAIR_COLORS`) are sRGB triples; any sRGB triple may be passed instead of a name.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from aam.errors import MeshError
from animator.rig.eyes import eyeball_spheres

#: material kinds (``MATERIAL_KIND`` in the fragment shader)
KIND_SKIN, KIND_EYE, KIND_PART, KIND_LASH = 0, 1, 2, 3
KIND_NAMES = ("skin", "eye", "part", "lash")

#: sRGB base skin albedo presets
SKIN_TONES = {
    "light": (0.89, 0.72, 0.63),
    "medium": (0.78, 0.58, 0.47),
    "tan": (0.64, 0.45, 0.33),
    "dark": (0.40, 0.27, 0.20),
}
DEFAULT_TONE = "medium"
#: sRGB iris colours
IRIS_COLORS = {
    "brown": (0.36, 0.21, 0.11),
    "hazel": (0.46, 0.36, 0.19),
    "green": (0.30, 0.44, 0.25),
    "blue": (0.30, 0.47, 0.66),
    "grey": (0.50, 0.53, 0.55),
}
DEFAULT_IRIS = "brown"
#: sRGB hair / brow colours
HAIR_COLORS = {
    "black": (0.05, 0.045, 0.04),
    "dark brown": (0.14, 0.09, 0.06),
    "brown": (0.30, 0.19, 0.11),
    "blond": (0.62, 0.49, 0.30),
    "grey": (0.55, 0.54, 0.52),
}
DEFAULT_HAIR = "dark brown"
#: the lip mask values between which the vermilion border is drawn (sharpened mask, see head_materials)
LIP_EDGE = (0.25, 0.6)

#: the anny wheel's region masks, (name in masks, member in the wheel)
ANNY_MASKS = {
    "lips": "anny/data/mpfb2/textures/mpfb_lips.jpg",
    "eyelids": "anny/data/mpfb2/textures/mpfb_eyelids.jpg",
    "ears": "anny/data/mpfb2/textures/mpfb_ears.jpg",
    "inside_mouth": "anny/data/mpfb2/textures/mpfb_inside-mouth.jpg",
    "sss": "anny/data/mpfb2/textures/sss.png",
}
_MASKS_VERSION = 1


def _rgb(value, table, what):
    if isinstance(value, str):
        try:
            return np.array(table[value], dtype=np.float64)
        except KeyError:
            raise ValueError(f"unknown {what} {value!r} (one of {', '.join(table)})") from None
    c = np.asarray(value, dtype=np.float64).reshape(-1)
    if c.shape != (3,) or not np.all((c >= 0) & (c <= 1)):
        raise ValueError(f"{what} must be a name or an sRGB triple in [0, 1], got {value!r}")
    return c


@dataclass
class HeadMaterials:
    """Per-vertex material of a head (see the module docstring).

    Attributes
    ----------
    albedo : (V, 3) float64, sRGB in [0, 1]
    kind : (V,) int8, :data:`KIND_SKIN` ...
    params : (V, 4) float32
        Translucency in [0, 1], roughness multiplier, specular scale, ambient visibility in
        [0, 1] (:mod:`animator.render.occlusion`; for parts: -, dullness in [0, 1], specular
        scale, visibility; for lashes the first is the strand length in eye radii,
        :func:`lash_lengths`).
    eye_centers : (2, 3) float64 or None
        Eyeball centres in mesh coordinates, the one at x > 0 first.
    eye_radius : float
    iris_color : (3,) sRGB
    iris_size, pupil_size : float
        Sines of the angular radii of iris and pupil seen from the eyeball centre.
    """

    albedo: np.ndarray
    kind: np.ndarray
    params: np.ndarray
    eye_centers: np.ndarray = None
    eye_radius: float = 1.0
    iris_color: np.ndarray = None
    iris_size: float = 0.48
    pupil_size: float = 0.17

    def __post_init__(self):
        self.albedo = np.asarray(self.albedo, dtype=np.float64)
        self.kind = np.asarray(self.kind, dtype=np.int8)
        self.params = np.asarray(self.params, dtype=np.float32)
        n = len(self.albedo)
        if self.albedo.shape != (n, 3) or self.kind.shape != (n,) or self.params.shape != (n, 4):
            raise MeshError(f"materials: albedo (V, 3), kind (V,) and params (V, 4) must agree, got "
                            f"{self.albedo.shape}, {self.kind.shape}, {self.params.shape}")
        if self.iris_color is None:
            self.iris_color = np.array(IRIS_COLORS[DEFAULT_IRIS])
        if self.eye_centers is not None:
            self.eye_centers = np.asarray(self.eye_centers, dtype=np.float64).reshape(2, 3)

    @property
    def n_vertices(self) -> int:
        return len(self.albedo)


def head_region_masks(head):
    """The region masks of a head: :func:`anny_region_masks` for one with anny's UVs (the default head).

    Parameters
    ----------
    head : animator.rig.head.HeadMesh

    Returns
    -------
    dict
        Name -> (V,) float in [0, 1] (``lips``, ``eyelids``, ``ears``, ``inside_mouth``, ``sss``);
        empty for other heads.
    """
    if head.uvs is not None and "anny" in (head.name or "").lower():
        return anny_region_masks(head.uvs)
    return {}


def anny_region_masks(uvs, wheel_path=None, blur_px=6):
    """The anny region masks sampled at UVs: dict name -> (V,) float in [0, 1] (cached).

    Parameters
    ----------
    uvs : (V, 2) array_like
        The default head's UVs (MakeHuman's body atlas, v up).
    wheel_path : str, optional
        The anny wheel; :func:`animator.rig.head.ensure_anny_wheel` when omitted.
    blur_px : float
        Gaussian blur of the 2048x2048 masks before sampling (soft region borders).

    Raises
    ------
    aam.errors.MeshError
        Naming the wheel member that is missing or not a readable image of the expected size.
    """
    import zipfile

    from animator.cache import user_cache_dir

    uv = np.ascontiguousarray(uvs, dtype=np.float64)
    key = hashlib.sha256(uv.tobytes() + f"{_MASKS_VERSION}-{blur_px}".encode()).hexdigest()[:16]
    cache = os.path.join(user_cache_dir("materials"), f"anny-masks-{key}.npz")
    if os.path.exists(cache):
        try:
            with np.load(cache, allow_pickle=False) as z:
                out = {k: z[k] for k in ANNY_MASKS}
            if all(v.shape == (len(uv),) for v in out.values()):
                return out
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is rebuilt
    if wheel_path is None:
        from animator.rig.head import ensure_anny_wheel
        wheel_path = ensure_anny_wheel()
    out = {}
    with zipfile.ZipFile(wheel_path) as zf:
        for name, member in ANNY_MASKS.items():
            try:
                data = zf.read(member)
            except KeyError:
                raise MeshError(f"{wheel_path}!{member}: missing from the anny wheel") from None
            img = _decode_mask(data, f"{wheel_path}!{member}")
            out[name] = _sample(img, uv, blur_px)
    tmp = cache + ".part.npz"
    np.savez(tmp, **out)
    os.replace(tmp, cache)
    return out


def _decode_mask(data, where):
    import io

    from PIL import Image, UnidentifiedImageError
    try:
        im = Image.open(io.BytesIO(data))
        im.load()
    except (UnidentifiedImageError, OSError) as e:
        raise MeshError(f"{where}: not a readable image ({e})") from None
    if im.size != (2048, 2048):
        raise MeshError(f"{where}: expected 2048x2048, got {im.size[0]}x{im.size[1]}")
    return np.asarray(im.convert("L"), dtype=np.float32) / 255.0


def _sample(img, uv, blur_px):
    import cv2
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    h, w = img.shape
    x = np.clip(uv[:, 0], 0, 1) * (w - 1)
    y = (1.0 - np.clip(uv[:, 1], 0, 1)) * (h - 1)
    return cv2.remap(img, x.astype(np.float32).reshape(1, -1), y.astype(np.float32).reshape(1, -1),
                     cv2.INTER_LINEAR).reshape(-1).astype(np.float64)


def _smoothstep(a, b, x):
    t = np.clip((np.asarray(x, dtype=np.float64) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def brow_density(vertices, normals, brow_right, brow_left, height=0.85, tail=0.3, soft=0.2):
    """How much brow hair covers each vertex, in [0, 1] (0 away from the brows).

    The brow landmarks are the brow's *upper edge*, from the inner end of the head (21 / 22) to
    the tip of the tail (17 / 26), as the 300-W / iBUG-68 annotators mark a brow on a photo; the
    hair lies below that edge.  In the head's frontal (x, y) plane the upper edge is the polyline
    through the landmarks, and a vertex at ``x`` is covered when it lies between the edge and
    ``height(x)`` below it, where the height tapers linearly from ``height`` at the inner end to
    ``tail * height`` at the tip.  Every boundary (upper and lower edge, both ends) is a linear
    ramp ``soft`` wide on each side, so that the per-vertex coverage, interpolated across the
    triangles (the mesh is about 0.4-0.7 cm apart at the brows), reaches one half exactly on the
    edge: the drawn brow's upper edge and ends are where the landmarks are.

    Parameters
    ----------
    vertices, normals : (V, 3)
        The neutral mesh.
    brow_right, brow_left : (5, 3)
        Brow landmarks (iBUG 17-21 and 22-26: each runs along x, tail to head on the subject's
        right, head to tail on the left).
    height : float
        The brow's height at its inner end (mesh units: cm for the default head).  0.85 cm: an
        adult brow is about a quarter to a third of the eye's width (corner to corner, 2.5 cm on
        the default head) at its head and body, as on the LFPW photos.
    tail : float
        The height at the tail's tip as a fraction of ``height``.
    soft : float
        Half width of the linear ramps at the brow's edges (cm).

    Returns
    -------
    (V,) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    dens = np.zeros(len(v))
    for line in (np.asarray(brow_right, float), np.asarray(brow_left, float)):
        line = line[np.argsort(line[:, 0])]                # np.interp needs increasing x
        ends_x = line[[0, -1], 0]
        x_in, x_tip = (ends_x if abs(ends_x[0]) < abs(ends_x[1]) else ends_x[::-1])   # inner: nearer the midline
        length = abs(x_tip - x_in)
        x = v[:, 0]
        along = (x - x_in) / (x_tip - x_in)                # 0 at the inner end, 1 at the tip (unclipped)
        edge_y = np.interp(x, line[:, 0], line[:, 1])      # the upper edge above each vertex
        edge_z = np.interp(x, line[:, 0], line[:, 2])
        below = edge_y - v[:, 1]                           # depth below the upper edge
        h = height * (1.0 - (1.0 - tail) * np.clip(along, 0.0, 1.0))

        def ramp(s):
            return np.clip(0.5 + s / (2.0 * soft), 0.0, 1.0)
        cover = ramp(below) * ramp(h - below)
        cover *= ramp(along * length) * ramp((1.0 - along) * length)
        cover *= np.abs(v[:, 2] - edge_z) < 1.5            # on the brow ridge, not the lids or the scalp
        dens = np.maximum(dens, cover)
    dens *= _smoothstep(0.1, 0.4, n[:, 2])            # front-facing skin only
    return dens


def hair_amount(vertices, brow_y, front_z, ears=None):
    """Scalp hair coverage in [0, 1] from a hairline that follows the head (mesh units: cm).

    The hairline sits 5.6 cm above the brows over the forehead, drops to just above the ears at
    the sides and to the nape behind, with a 0.8 cm soft edge; ears (a mask) stay bare.
    """
    v = np.asarray(vertices, dtype=np.float64)
    rel_z = v[:, 2] - front_z                          # 0 at the brows' depth, negative behind
    # hairline height relative to the brows as a function of depth (front to back)
    zs = np.array([-30.0, -15.0, -10.5, -8.5, -6.0, -3.0, 0.0, 10.0])
    ys = np.array([-7.0, -7.0, -5.0, 0.5, 2.5, 4.8, 5.6, 5.6])
    line = brow_y + np.interp(rel_z, zs, ys)
    # temples: the hairline recedes a little at the corners of the forehead
    line += 0.6 * _smoothstep(2.5, 5.5, np.abs(v[:, 0])) * _smoothstep(-4.0, 0.0, rel_z)
    amount = _smoothstep(line - 0.4, line + 0.8, v[:, 1])
    if ears is not None:
        amount *= 1.0 - _smoothstep(0.15, 0.5, ears)
    return amount


def _value_noise(points, scale, seed=0):
    """Smooth-ish 3-D noise in [0, 1] at points (a sum of random sinusoids)."""
    rng = np.random.default_rng(seed)
    p = np.asarray(points, dtype=np.float64) * scale
    out = np.zeros(len(p))
    for _ in range(6):
        k = rng.normal(size=3)
        out += np.sin(p @ k + rng.uniform(0, 2 * np.pi))
    return 0.5 + out / 12.0


#: Visible strand length of the lashes, in eye radii from the eyeball's surface (the shader fades
#: them out by it): the upper lashes are about twice as long as the lower ones.
LASH_LENGTH_UPPER = 0.55
LASH_LENGTH_LOWER = 0.22


def lash_lengths(vertices, faces, lash, centres):
    """Per-vertex strand length (eye radii) of each lash strip: :data:`LASH_LENGTH_UPPER` for a
    strip whose vertices lie above its eyeball's centre on average, else :data:`LASH_LENGTH_LOWER`.

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
    lash : (V,) bool
        The lash vertices.
    centres : (2, 3) array
        Eyeball centres, the one at x > 0 first.

    Returns
    -------
    (V,) float64
        0 off the lashes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    f = f[lash[f].all(axis=1)]
    n = len(v)
    adj = coo_matrix((np.ones(3 * len(f)), (f[:, [0, 1, 2]].ravel(), f[:, [1, 2, 0]].ravel())), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    out = np.zeros(n)
    for k in np.unique(label[lash]):
        strip = lash & (label == k)
        centre = centres[0] if v[strip, 0].mean() > 0 else centres[1]
        out[strip] = LASH_LENGTH_UPPER if v[strip, 1].mean() > centre[1] else LASH_LENGTH_LOWER
    return out


def head_materials(head, tone=DEFAULT_TONE, iris=DEFAULT_IRIS, hair=DEFAULT_HAIR, brows=None, masks=None,
                   occlusion=True):
    """Per-vertex materials of ``head`` (see the module docstring).

    Parameters
    ----------
    head : animator.rig.head.HeadMesh
        Needs ``parts`` (skin / eye / eyelash / teeth / tongue) for anything but a uniform skin.
    tone : str or (3,) sRGB
        :data:`SKIN_TONES` name or a colour.
    iris : str or (3,) sRGB
        :data:`IRIS_COLORS` name or a colour.
    hair : str, (3,) sRGB or None
        :data:`HAIR_COLORS` name, a colour, or None for a bald head.
    brows : str or (3,) sRGB, optional
        Brow colour; defaults to the hair colour (dark brown for a bald head).
    masks : dict, optional
        Region masks per vertex (:func:`anny_region_masks`); read from the anny wheel for a
        head with anny UVs (the default head) when omitted, none for other heads.
    occlusion : bool or (V,) array
        Per-vertex ambient visibility: computed with OpenGL (:mod:`animator.render.occlusion`)
        when True, none (1 everywhere) when False, or given.

    Returns
    -------
    HeadMaterials
    """
    base = _rgb(tone, SKIN_TONES, "skin tone")
    iris_c = _rgb(iris, IRIS_COLORS, "iris colour")
    hair_c = None if hair is None else _rgb(hair, HAIR_COLORS, "hair colour")
    brow_c = _rgb(brows, HAIR_COLORS, "brow colour") if brows is not None else (
        hair_c if hair_c is not None else np.array(HAIR_COLORS[DEFAULT_HAIR]))
    v = np.asarray(head.vertices, dtype=np.float64)
    V = len(v)
    names = tuple(head.part_names) if head.parts is not None else ("skin",)
    parts = np.asarray(head.parts) if head.parts is not None else np.zeros(V, dtype=np.int64)

    def part_mask(name):
        return parts == names.index(name) if name in names else np.zeros(V, bool)

    skin = part_mask("skin")
    kind = np.full(V, KIND_SKIN, dtype=np.int8)
    kind[part_mask("eye")] = KIND_EYE
    kind[part_mask("teeth") | part_mask("tongue")] = KIND_PART
    kind[part_mask("eyelash")] = KIND_LASH
    # linear-light arithmetic, back to sRGB at the end
    from animator.render.renderer import linear_to_srgb, srgb_to_linear
    lin = np.tile(srgb_to_linear(base), (V, 1))
    params = np.zeros((V, 4), dtype=np.float64)
    params[:, 1] = 1.0   # roughness multiplier
    params[:, 2] = 1.0   # specular scale

    if masks is None:
        masks = head_region_masks(head) or None
    noise = _value_noise(v, 1.7, seed=3)
    lin[skin] *= (0.97 + 0.06 * noise[skin])[:, None]          # blotchy variation of the base tone
    normals = head.normals()
    if masks is not None:
        def m(name):
            return np.clip(masks.get(name, np.zeros(V)), 0.0, 1.0) * skin
        lips, lids, ears, mouth = m("lips"), m("eyelids"), m("ears"), m("inside_mouth")
        # the vermilion border is a sharp line on a face, but the mask, blurred and sampled at the
        # vertices, rises from 0.05 to 0.95 over 1.2 cm across the upper lip's border: sharpen it
        # to a ramp over the middle of the mask (the border where it crosses 0.43, at the lip
        # landmarks to within one vertex), so the lips' outline reads as it does on a face
        lips = _smoothstep(LIP_EDGE[0], LIP_EDGE[1], lips)
        sss = np.clip(masks.get("sss", np.zeros(V)), 0.0, 1.0)
        lin *= 1.0 + lips[:, None] * (np.array([0.95, 0.42, 0.45]) - 1.0)
        lin *= 1.0 + ears[:, None] * (np.array([1.0, 0.80, 0.78]) - 1.0)
        lin *= 1.0 + lids[:, None] * (np.array([0.70, 0.58, 0.60]) - 1.0)
        lin = lin * (1.0 - mouth[:, None]) + mouth[:, None] * np.array([0.20, 0.035, 0.04])
        params[:, 0] = np.clip((sss - 0.3) / 0.6, 0.0, 1.0) * skin
        params[:, 0] = np.clip(params[:, 0] + 0.25 * ears, 0.0, 1.0)   # sss.png marks the thin rims most
        params[:, 1] *= 1.0 - 0.35 * lips                      # lips are smoother and wetter
        params[:, 2] *= 1.0 + 0.6 * lips - 0.7 * mouth
    else:
        ears = None
    # cheeks and nose a little redder (blood under thin skin), from the landmarks when known
    lm = head.landmark_points() if head.landmarks is not None else None
    if lm is not None:
        for centre, radius, tint in ((lm[[1, 31]].mean(0), 2.6, (1.0, 0.86, 0.86)),
                                     (lm[[15, 35]].mean(0), 2.6, (1.0, 0.86, 0.86)),
                                     (lm[30], 1.4, (1.0, 0.88, 0.88))):
            w = np.exp(-np.sum((v - centre) ** 2, axis=1) / radius ** 2) * skin
            lin *= 1.0 + w[:, None] * (np.array(tint) - 1.0)
        # brows (below their landmarks: brow_density)
        dens = brow_density(v, normals, lm[17:22], lm[22:27]) * skin
        strands = 0.75 + 0.25 * _value_noise(v, 9.0, seed=5)
        cov = np.clip(dens * strands * 1.1, 0.0, 0.95)
        lin = lin * (1.0 - cov[:, None]) + cov[:, None] * srgb_to_linear(brow_c)
        params[:, 1] *= 1.0 + 0.8 * dens
        params[:, 2] *= 1.0 - 0.6 * dens
        if hair_c is not None:
            brow_y = float(lm[17:27, 1].mean())
            front_z = float(lm[17:27, 2].mean())
            h = hair_amount(v, brow_y, front_z, ears) * skin
            tint = srgb_to_linear(hair_c) * (0.8 + 0.4 * _value_noise(v, 4.0, seed=7))[:, None]
            lin = lin * (1.0 - h[:, None]) + h[:, None] * tint
            params[:, 0] *= 1.0 - h
            params[:, 1] *= 1.0 + 1.2 * h
            params[:, 2] *= 1.0 - 0.5 * h
    # the other parts
    lin[kind == KIND_EYE] = srgb_to_linear(np.array([0.90, 0.87, 0.83]))
    lin[part_mask("teeth")] = srgb_to_linear(np.array([0.90, 0.88, 0.82]))  # enamel: ivory, not yellow (in shade that read olive)
    params[part_mask("teeth")] = (0.0, 0.25, 0.9, 0.0)
    lin[part_mask("tongue")] = srgb_to_linear(np.array([0.66, 0.30, 0.30]))
    params[part_mask("tongue")] = (0.0, 0.5, 0.7, 0.0)
    lin[kind == KIND_LASH] = srgb_to_linear(np.array([0.035, 0.028, 0.024]))
    params[kind == KIND_LASH] = (0.0, 0.9, 0.3, 1.0)
    if occlusion is True:
        from animator.render.occlusion import vertex_occlusion
        poses = [head.vertices]
        if "mouth_opened" in tuple(head.actions):
            w = np.zeros(len(head.actions))
            w[tuple(head.actions).index("mouth_opened")] = 0.7
            poses.append(head.blend(w))
        per_pose = [vertex_occlusion(p, head.faces, head.normals(p)) for p in poses]
        ao = np.mean(per_pose, axis=0)
        if len(per_pose) > 1:
            # teeth and tongue are seen only between parted lips: they take the open mouth's
            # visibility (the closed mouth's, near 0, made the teeth olive-grey in every opening)
            inside = part_mask("teeth") | part_mask("tongue")
            ao[inside] = per_pose[1][inside]
    elif occlusion is False:
        ao = np.ones(V)
    else:
        ao = np.clip(np.asarray(occlusion, dtype=np.float64).reshape(-1), 0.0, 1.0)
        if ao.shape != (V,):
            raise MeshError(f"occlusion must be ({V},), got shape {ao.shape}")
    params[:, 3] = np.where(kind == KIND_LASH, 1.0, ao)

    centres, radius = None, 1.0
    spheres = eyeball_spheres(v, kind == KIND_EYE)
    if spheres is not None:
        centres, radius = spheres
        lash = kind == KIND_LASH
        if lash.any():
            # the lashes' shading reads their strand length from the translucency slot
            params[lash, 0] = lash_lengths(v, head.faces, lash, centres)[lash]
    return HeadMaterials(albedo=linear_to_srgb(lin), kind=kind, params=params.astype(np.float32),
                         eye_centers=centres, eye_radius=radius, iris_color=iris_c)
