"""The error tree of :mod:`morph_gpu`.

::

    MorphError                 anything morph_gpu raises on purpose
    ├── GltfError (ValueError) a glTF file is malformed, truncated, too large or has no targets
    ├── WeightError (ValueError) a weight vector has the wrong length or a non-finite value
    ├── RenderUnavailable      no OpenGL 3.3 context can be made (no EGL, no driver)
    └── RenderError            the context exists but a GL call failed

``GltfError`` and ``WeightError`` mean the input is at fault: report it and drop that input.
``RenderUnavailable`` means the machine lacks a component; its message says which.
"""

from __future__ import annotations


class MorphError(Exception):
    """Base of every error morph_gpu raises on purpose."""


class GltfError(MorphError, ValueError):
    """A glTF asset cannot be used: malformed, truncated, over a size limit, or without targets."""


class WeightError(MorphError, ValueError):
    """A weight vector has the wrong length or contains NaN or infinity."""


class RenderUnavailable(MorphError):  # noqa: N818 - the name the design uses
    """No OpenGL context can be created on this machine (see the message for what is missing)."""


class RenderError(MorphError):
    """A GL operation failed on an existing context."""
