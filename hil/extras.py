"""The optional parts of escooter-sil and the extra that installs each.

A command that needs one asks ``require`` before anything runs or any folder is made; when the
package is missing the user gets one line naming the extra (``ExtraMissing``, exit status 2).
"""

from __future__ import annotations

import importlib.util
import sys

from hil.errors import EscooterError

# extra -> (the module it provides, what it is for)
EXTRAS = {
    "campaign": ("distributed", "fault campaigns on Dask"),
    "plot": ("matplotlib", "plots"),
    "mf4": ("asammdf", "ASAM MDF4 (.mf4) logs"),
    "watch": ("bokeh", "the live dashboard"),
}


class ExtraMissing(EscooterError, ImportError):
    """A command needs an optional part that is not installed."""


def available(module: str) -> bool:
    """Whether ``module`` can be imported, without importing it (None in sys.modules, the
    way tests hide a package, counts as missing)."""
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def require(extra: str, what: str) -> None:
    """Raise ``ExtraMissing`` naming the extra when its package is not installed."""
    module, _ = EXTRAS[extra]
    if not available(module):
        raise ExtraMissing(f"{what} needs {module}, which is not installed: "
                           f"pip install 'escooter-sil[{extra}]' (in a checkout: "
                           f"pip install -e '.[{extra}]')")
