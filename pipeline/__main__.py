"""``python -m pipeline``: the Hydra entry point, a thin shell around :func:`pipeline.run.run`.

Configuration errors, whether Hydra finds them while composing (unknown model, misspelled
key, wrong type) or :func:`pipeline.config.resolve` does (bad values), end the program with
one line on stderr and exit status 2, before anything is computed.
"""

from __future__ import annotations

import os
import sys

import hydra
from hydra.errors import HydraException
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from pipeline.config import ConfigError, register

register()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from pipeline.run import run

    try:
        run(cfg)
    except ConfigError as exc:  # inside the job, so that Hydra adds no report of its own
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


def one_line(exc: BaseException) -> str:
    """Hydra's multi-line composition messages, condensed to one line."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    text = lines[0] if lines else type(exc).__name__
    if "Available options" in str(exc):
        opts = [ln for ln in lines[2:] if not ln.startswith(("Config search", "provider="))]
        text += f" (available: {', '.join(o for o in opts if not o.endswith('_schema'))})"
    cause = exc.__cause__
    if cause is not None and str(cause).strip():
        text = f"{text.rstrip('.')}: {str(cause).strip().splitlines()[0]}"
    return text


def cli() -> None:
    # Let composition errors reach us as exceptions instead of Hydra's multi-line report.
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    try:
        main()
    except (HydraException, OmegaConfBaseException) as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
