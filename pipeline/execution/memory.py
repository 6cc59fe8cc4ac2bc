"""What the run may allocate: the memory this machine has available now, and the refusal of an
input whose estimated peak exceeds it (before anything is computed)."""

from __future__ import annotations

import psutil

from pipeline.config.errors import ConfigError
from pipeline.stores.files import size_text


def available_bytes() -> int:
    """The memory available to new allocations on this machine (``psutil``)."""
    return int(psutil.virtual_memory().available)


def refuse_above_available(key: str, what: str, need: int, advice: str) -> None:
    """Raise ConfigError (naming ``key``, the estimate, what is available and ``advice``) if
    ``need`` bytes exceed what this machine has available."""
    have = available_bytes()
    if need > have:
        raise ConfigError(f"{key}: {what} needs about {size_text(need)} of memory "
                          f"(estimated), more than the {size_text(have)} this machine has "
                          f"available; {advice}")

