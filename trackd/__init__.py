"""trackd: learning-from-demonstration autonomy for a small tracked robot.

Importing this package is cheap: it never imports torch, scipy or numpy.
"""

from __future__ import annotations

import pluggy

__version__ = "0.1.0"

PROJECT_NAME = "trackd"

#: Decorator for plugin hook implementations: ``@trackd.hookimpl``.
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)

__all__ = ["PROJECT_NAME", "__version__", "hookimpl"]
