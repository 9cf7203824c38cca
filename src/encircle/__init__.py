"""encircle: cooperative target-enclosing by nonholonomic vehicles with consensus filters.

The public API is what this module exports (:data:`__all__`, declared once in
``__init__.pyi``); submodules are documented as reference for the mathematics,
and their other names are private.

Every name is loaded on first use, so that ``import encircle`` stays light:
a run imports the compiled kernels, figures and the report matplotlib, the
analysis scipy.linalg and python-control, results on disk xarray.
``dir(encircle)`` lists them all. ``encircle.simulate``, ``encircle.sweep`` and ``encircle.tune``
are the functions, not their modules, whatever has been imported before.
"""

import lazy_loader as _lazy_loader

__getattr__, __dir__, __all__ = _lazy_loader.attach_stub(__name__, __file__)
