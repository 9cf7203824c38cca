"""The package version, in a module of its own so that every layer can read it.

``encircle.__version__`` re-exports it; modules inside the package import it
from here, since importing the package's root would import every layer.
"""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.1.0"
