"""``python -m pipeline``: the Hydra entry point, a thin shell around :func:`pipeline.run.run`."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from pipeline.config import ConfigError, register

register()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from pipeline.run import run

    try:
        run(cfg)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
