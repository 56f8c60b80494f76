"""Where frames come from: synthetic ambiguous scenes, public dataset formats, ROS 2 MCAP bags.

The names below load on first use, so that ``import sequences.geometry`` (the SE(3) helpers ``filter/`` uses)
does not import every reader and its libraries.
"""

import importlib

_EXPORTS = {
    "Frame": "base", "Intrinsics": "base", "Sequence": "base", "InitialPose": "base",
    "SequenceError": "errors", "FormatError": "errors", "MissingDataError": "errors",
    "UnknownFormatError": "errors",
    "open_sequence": "factory", "detect_format": "factory", "summarize": "factory",
    "write_sequence": "writers",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sequences' has no attribute {name!r}")
    return getattr(importlib.import_module(f"sequences.{_EXPORTS[name]}"), name)
