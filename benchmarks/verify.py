"""What checking a complete store before reusing it costs: the manifest (every chunk's bytes
against the digest of its place, nothing decoded) side by side with the check it replaced
(every chunk decoded, its crc32c verified, then the map's invariant read again: outcome and
next_state), on one transition store, and what binding the store costs once when it is
completed; each timed ``--repeat`` times (median). Run:
``python benchmarks/verify.py [--model nslip] [--grid 4000] [--refine 64]``; the store is
computed first (not timed) under ``--work`` (default: a temporary directory).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hydra import compose, initialize_config_dir  # noqa: E402

from pipeline.config.config_dir import config_dir  # noqa: E402
from pipeline.config.schema import register  # noqa: E402
from pipeline.engine.plan import resolve  # noqa: E402
from pipeline.execution import fan_out  # noqa: E402
from pipeline.execution.cluster import lazy_client  # noqa: E402
from pipeline.stages.transition.store import TransitionStage, plan_transition_stores  # noqa: E402
from pipeline.stores import cache, manifest  # noqa: E402


def _median_seconds(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="nslip")
    parser.add_argument("--grid", type=int, default=4000)
    parser.add_argument("--refine", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--work", default=None)
    args = parser.parse_args()
    register()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.work or tmp) / "cache"
        with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
            cfg = compose(config_name="config", overrides=[
                f"model={args.model}", f"grid={args.grid}", f"transition.refine={args.refine}",
                f"store.root={root}", "progress=false"])
        spec = resolve(cfg)
        (planned,) = plan_transition_stores([spec]).values()
        t0 = time.perf_counter()
        with lazy_client(spec.context.cluster) as client:
            fan_out.compute([planned], client, False, None)
        print(f"{args.model} {args.grid}^2 (refine={args.refine}): store computed in "
              f"{time.perf_counter() - t0:.1f} s (not timed below)")
        url = planned.ref.url
        group = cache.open_group(url)
        arrays = cache.all_arrays(group)
        chunks = sum(a.nchunks for _, a in arrays)

        def bound() -> None:
            assert manifest.damage(url, group, arrays) == []

        def decoded() -> None:
            assert cache.decode_damage(url, arrays) == []
            assert TransitionStage.invalid_chunks(url, set()) == set()

        t_bind = _median_seconds(lambda: manifest.bind(url), args.repeat)  # at completion
        t_bound = _median_seconds(bound, args.repeat)
        t_decoded = _median_seconds(decoded, args.repeat)
        print(f"{chunks} chunks: manifest {t_bound:.2f} s, decode + invariant {t_decoded:.2f} s"
              f" (median of {args.repeat}); ratio decode/manifest {t_decoded / t_bound:.2f}; "
              f"binding it when completed {t_bind:.2f} s")


if __name__ == "__main__":
    main()
