"""The CDR readers and writer now live in :mod:`cmlf_ros.cdr`; this name stays only for
``nodes/common.py``'s ``from . import cdr`` until that module's split imports the package."""
from ..cdr import *  # noqa: F403 - the package's public names, unchanged
from ..cdr import __all__  # noqa: F401
