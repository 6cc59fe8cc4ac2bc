"""Progress bars of the driver: on a terminal by default, off under CI or when asked."""

from __future__ import annotations

import os
import sys


def show_progress(setting: bool | None) -> bool:
    """A bar when asked, or by default when stderr is a terminal and not under CI."""
    if setting is not None:
        return setting
    return sys.stderr.isatty() and not os.environ.get("CI")
