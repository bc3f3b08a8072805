"""v2imap: offline mapping, localization, calibration and cooperative perception for V2I."""

import logging

__version__ = "0.1.0"
__all__ = ["__version__"]

logging.getLogger("v2imap").addHandler(logging.NullHandler())
