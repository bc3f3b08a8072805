"""v2imap: offline mapping, localization, calibration and cooperative perception for V2I."""

import logging
import warnings

__version__ = "0.1.0"
__all__ = ["__version__"]

logging.getLogger("v2imap").addHandler(logging.NullHandler())
# numba probes TBB first and warns when the installed one is too old; it then falls back to
# OpenMP, which is what we want, so the warning is only noise for users.
warnings.filterwarnings("ignore", message=r".*TBB threading layer.*")
