"""Quality presets of the head renderer: what each costs on a software rasteriser.

A preset is a :class:`Quality`; :data:`QUALITY_PRESETS` names them and :func:`quality_preset`
looks one up (or passes a :class:`Quality` through).  ``draft`` is the default of the live
views: the head view renders at half its size and scales the image up; ``high`` renders at
full size with 4x MSAA.  The look features (materials, shadow map, detail maps) that the
renderer supports are switched by the same preset, so the Animate tab, ``animate --render``
and the benchmarks mean the same thing by a name.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Quality:
    """One quality setting.

    Attributes
    ----------
    name : str
    view_scale : float in (0, 1]
        Internal resolution of an interactive view relative to its size (offscreen renders
        keep the size asked for).
    samples : int
        MSAA samples of an interactive view's internal image.
    shadows : bool
        Shadow map for the key light (PCF filtered).
    shadow_size : int
        Shadow map resolution (square).
    shadow_taps : int
        PCF taps per shaded pixel (1, 4 or 9), each a bilinear 2x2 depth comparison.
    detail : bool
        Tiling pore/wrinkle normal and roughness map on the skin.
    shadow_reuse_texels : float
        The shadow map is drawn again only when some vertex has moved more than this many
        shadow-map texels (in world space, where the light looks from) since it was last drawn,
        or the light, the map size or the mesh changed; 0 draws it for every frame.  The shadow
        a frame shows is then at most this far from its exact one, also on a still frame (unlike
        refreshing every n-th frame, which left a stale shadow on the last frame of a take).
    """

    name: str
    view_scale: float = 1.0
    samples: int = 0
    shadows: bool = True
    shadow_size: int = 1024
    shadow_taps: int = 9
    detail: bool = True
    shadow_reuse_texels: float = 0.0

    def with_(self, **changes) -> "Quality":
        """A copy with some fields changed."""
        return replace(self, **changes)


QUALITY_PRESETS = {
    "draft": Quality("draft", view_scale=0.5, samples=0, shadows=True, shadow_size=256, shadow_taps=1, detail=False,
                     shadow_reuse_texels=1.0),
    "high": Quality("high", view_scale=1.0, samples=4, shadows=True, shadow_size=1024, shadow_taps=9, detail=True),
}
#: the preset interactive views and the live pipeline use unless told otherwise
DEFAULT_QUALITY = "draft"


def quality_preset(quality=None) -> Quality:
    """The :class:`Quality` named ``quality`` (default :data:`DEFAULT_QUALITY`); a Quality passes through.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones).
    """
    if quality is None:
        quality = DEFAULT_QUALITY
    if isinstance(quality, Quality):
        return quality
    try:
        return QUALITY_PRESETS[str(quality)]
    except KeyError:
        raise ValueError(f"unknown quality {quality!r} (one of {', '.join(QUALITY_PRESETS)})") from None


def internal_size(width: int, height: int, scale: float) -> tuple:
    """The internal render size for a ``width`` x ``height`` view at ``scale`` (at least 1x1).

    Raises
    ------
    ValueError
        When ``scale`` is not in (0, 1].
    """
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"render scale must be in (0, 1], got {scale!r}")
    return max(int(round(width * scale)), 1), max(int(round(height * scale)), 1)
