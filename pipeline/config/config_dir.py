"""Where the Hydra configs are: ``pipeline/conf`` inside an installed package (the wheel ships
the repository's ``conf/`` there), the repository's ``conf/`` in a checkout."""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]  # pipeline/


def config_dir() -> Path:
    """The directory holding ``config.yaml`` and the config groups."""
    packaged = _PACKAGE / "conf"
    return packaged if (packaged / "config.yaml").is_file() else _PACKAGE.parent / "conf"
