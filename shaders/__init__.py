"""GLSL sources for the animator's renderer, read with :func:`load_shader`."""

from importlib import resources


def load_shader(name):
    """The text of the shader file ``name`` (e.g. ``"skin.frag"``) shipped in this package.

    Parameters
    ----------
    name : str
        File name inside the ``shaders`` package, no folders.

    Returns
    -------
    str

    Raises
    ------
    FileNotFoundError
        When no such shader ships with the package.
    """
    if "/" in name or "\\" in name or name.startswith("."):
        raise FileNotFoundError(f"not a shader name: {name!r}")
    path = resources.files(__name__).joinpath(name)
    if not path.is_file():
        raise FileNotFoundError(f"no shader {name!r} in the shaders package")
    return path.read_text(encoding="utf-8")
