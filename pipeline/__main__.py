"""``python -m pipeline``: the Hydra entry point, a thin shell around :func:`pipeline.run.run`.

Configuration errors, whether Hydra finds them while composing (unknown model, misspelled
key, wrong type) or :func:`pipeline.engine.plan.resolve` does (bad values), end the program with
one line on stderr and exit status 2, before anything is computed.

``python -m pipeline verify [store.root=URL]`` reads every chunk of every store under the root
and checks its checksum (see :mod:`pipeline.stores.cache`); it prints one line per store and exits
1 if any store is corrupt (the next run recomputes what is damaged), 0 otherwise.
"""

from __future__ import annotations

import errno
import logging
import os
import signal
import sys

import hydra
import matplotlib
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from models.base import KernelOutputError
from pipeline.config.config_dir import config_dir
from pipeline.config.schema import BATCH_KINDS, ConfigError, StoreConfig, register
from pipeline.engine.checks import refuse_credentials, store_root
from pipeline.execution.cluster import check_scheduler
from pipeline.execution.fan_out import StuckTask
from pipeline.stores.files import DiskFull, probe_writable

register()
matplotlib.use("Agg")  # the command line writes figures to files, never to a screen


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="config")
def main(cfg: DictConfig) -> None:
    from pipeline.run import run

    try:  # the probes, before the run creates any store
        if cfg.cluster.dry_run:  # the worker job's script, checked; nothing submitted
            print(dry_run(cfg))
            return
        check_scheduler(cfg.cluster.address)
        root = store_root(cfg.store.root)
        why = probe_writable(root)
        if why is not None:
            raise ConfigError(f"store.root: cannot write to '{root}' ({why})")
        # the jobs of a multirun run one after another in this process: one cluster for all
        run(cfg, shared_cluster=HydraConfig.get().mode == RunMode.MULTIRUN)
    except ConfigError as exc:  # inside the job, so that Hydra adds no report of its own
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:  # the file system refused (a full disk): the same, exit 1
        print(f"error: {os_error_line(exc)}", file=sys.stderr)
        sys.exit(1)
    except (KernelOutputError, StuckTask) as exc:  # a model's step broke the kernel
        # contract on a worker, or never returned
        print(f"error: {exc}", file=sys.stderr)
        if getattr(exc, "left_running", False):  # a thread that never returns: exit now,
            # not after the interpreter's exit handlers wait for it
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(1)
        sys.exit(1)


def dry_run(cfg: DictConfig) -> str:
    """The job script of a worker job of ``cfg.cluster`` (a batch kind), after its checks."""
    from pipeline.engine.checks import checked_cluster
    from pipeline.execution.batch import job_script

    cluster = checked_cluster(cfg)
    if cluster.kind not in BATCH_KINDS:
        raise ConfigError("cluster.dry_run: only for batch jobs (cluster=slurm, pbs or sge)")
    return job_script(cluster)


def os_error_line(exc: OSError) -> str:
    """What the file system refused, in one line (a full disk during a run: where, the free
    space of store.root and what the run's stores take, :class:`pipeline.stores.files.DiskFull`)."""
    if isinstance(exc, DiskFull):
        return exc.strerror
    where = f" ({exc.filename})" if exc.filename else ""
    what = "no space left on the device" if exc.errno == errno.ENOSPC else (
        exc.strerror or str(exc).splitlines()[0])
    return f"{what}{where}; complete chunks and stores are kept, rerun to resume"


def one_line(exc: BaseException) -> str:
    """Hydra's multi-line composition messages, condensed to one line."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if isinstance(exc, OverrideParseException):  # 'KEY=VALUE' that is not valid syntax
        key = exc.override.split("=", 1)[0].strip().lstrip("+~") or exc.override
        why = [ln for ln in lines if not ln.startswith(("Error parsing", "See https"))]
        reason = why[0].split(" expecting ")[0] if why else "invalid syntax"
        return f"{key}: cannot parse the override '{exc.override}' ({reason}; expected KEY=VALUE)"
    text = lines[0] if lines else type(exc).__name__
    if "Available options" in str(exc):
        opts = [ln for ln in lines[2:] if not ln.startswith(("Config search", "provider="))]
        text += f" (available: {', '.join(o for o in opts if not o.endswith('_schema'))})"
    cause = exc.__cause__
    if cause is not None and str(cause).strip():
        text = f"{text.rstrip('.')}: {str(cause).strip().splitlines()[0]}"
    return text


def verify(args: list[str]) -> int:
    """Check every store under ``store.root`` (default: the user cache,
    ``~/.cache/viability-sweeps``); 1 if any is corrupt, 2 if the root cannot be read."""
    try:
        return _verify(args)
    except Exception as exc:  # e.g. an object store without credentials: one line, not 60
        print(f"error: store.root: cannot read it ({type(exc).__name__}: "
              f"{str(exc).splitlines()[0] if str(exc) else ''})", file=sys.stderr)
        return 2


def _verify(args: list[str]) -> int:
    import fsspec

    from pipeline.stages.transition.store import ALL, PROGRESS, TransitionStage, corrupt_chunks
    from pipeline.stores import cache
    from pipeline.stores.chunked import resume_damage

    root = StoreConfig().root
    for arg in args:
        if not arg.startswith("store.root="):
            print(f"error: verify: unknown argument '{arg}' (usage: python -m pipeline verify "
                  "[store.root=URL])", file=sys.stderr)
            return 2
        root = arg.split("=", 1)[1]
    fs, path = fsspec.core.url_to_fs(root if "://" in root else os.path.abspath(root))
    if not fs.exists(path):
        print(f"error: store.root: '{root}' does not exist", file=sys.stderr)
        return 2
    if fs.glob(f"{path.rstrip('/')}/*.zarr"):
        print(f"error: store.root: '{root}' holds stores itself (a stage's folder); give the "
              "store root above it", file=sys.stderr)
        return 2
    counts = {"ok": 0, "corrupt": 0, "incomplete": 0}
    for store in sorted(fs.glob(f"{path.rstrip('/')}/*/*.zarr")):
        url = fs.unstrip_protocol(store) if "://" in root else store
        damage = cache.metadata_damage(url) if cache.exists(url) else (
            "no root zarr.json: deleted, or left by a run killed while creating or removing "
            "the store")
        if damage is not None:
            counts["corrupt"] += 1
            print(f"CORRUPT     {url}: unreadable metadata ({damage}); the next run replaces it")
            continue
        if not cache.is_complete(url):
            why, damaged = (None, set())
            if url.rstrip("/").split("/")[-2] == "transition" and \
                    cache.read_attrs(url).get("template_complete"):
                why, damaged = resume_damage(TransitionStage, url)
            if why is None and not damaged:
                counts["incomplete"] += 1
                print(f"incomplete  {url} (killed or still running: the next run resumes it)")
                continue
            counts["corrupt"] += 1
            what = why or (f"{len(damaged)} written chunks damaged "
                           f"({', '.join(str(list(c)) for c in sorted(damaged)[:3])}); the "
                           "next run computes them again")
            print(f"CORRUPT     {url}: incomplete, and {what}")
            continue
        if url.rstrip("/").split("/")[-2] == "transition":
            damaged = corrupt_chunks(url)
            bad = [f"chunk {list(i)}" for i in sorted(damaged)] if damaged is not ALL else [
                f"the template: {name}: {why}" for name, i, why in cache.verify_group(url)
                if i == () or name == PROGRESS] or ["the template (coordinates or flags)"]
        else:
            bad = [f"{name} chunk {list(i)}: {why}" for name, i, why in cache.verify_group(url)]
        if bad:
            counts["corrupt"] += 1
            print(f"CORRUPT     {url}: {len(bad)} damaged ({'; '.join(bad[:3])}"
                  f"{'; ...' if len(bad) > 3 else ''}); the next run recomputes it")
        else:
            counts["ok"] += 1
            print(f"ok          {url}")
    print(f"{sum(counts.values())} stores: {counts['ok']} ok, {counts['corrupt']} corrupt, "
          f"{counts['incomplete']} incomplete")
    checked = _verify_files(fs, path, root)
    print(f"{checked['ok'] + checked['corrupt']} files (figures, checkpoints): "
          f"{checked['ok']} ok, {checked['corrupt']} corrupt")
    return 1 if counts["corrupt"] or checked["corrupt"] else 0


def _verify_files(fs: object, path: str, root: str) -> dict[str, int]:
    """Check the cached figures (against their digests) and the PSO checkpoints."""
    from pipeline.experiments.optimize import checkpoint_damage
    from pipeline.stores import files

    counts = {"ok": 0, "corrupt": 0}
    base = path.rstrip("/")
    found = [(f, files.file_damage) for f in sorted(fs.glob(f"{base}/figures/*"))
             if not f.endswith((".sha256", ".partial"))]
    found += [(f.removesuffix(".sha256"), files.file_damage)  # a digest without its figure
              for f in sorted(fs.glob(f"{base}/figures/*.sha256"))
              if not fs.exists(f.removesuffix(".sha256"))]
    found += [(f, checkpoint_damage) for f in sorted(fs.glob(f"{base}/pso/*.json"))]
    for file, damage in found:
        url = fs.unstrip_protocol(file) if "://" in root else file
        why = damage(url)
        counts["corrupt" if why else "ok"] += 1
        if why:
            print(f"CORRUPT     {url}: {why}; the next run recomputes it")
    return counts


def check_multirun(args: list[str]) -> str | None:
    """The one-line error of the first job of a multirun whose config cannot work, or None.

    Every job is composed and checked before any computes (Hydra's launcher would start each
    only after the previous one finished)."""
    import itertools

    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from pipeline.engine.plan import resolve_plan

    given = [a for a in args if not a.startswith("-")]
    try:
        parsed = OverridesParser.create().parse_overrides(given)
        choices = [[f"{o.get_key_element()}={v}" for v in o.sweep_string_iterator()]
                   if o.is_sweep_override() else [o.input_line] for o in parsed]
    except Exception:  # a sweep this cannot expand (glob, a sweeper's own syntax): Hydra's
        return None
    for number, job in enumerate(itertools.product(*choices)):
        try:
            with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
                resolve_plan(compose(config_name="config", overrides=list(job)))
        except ConfigError as exc:
            return f"job {number} ({' '.join(job)}): {exc}"
        except (HydraException, OmegaConfBaseException) as exc:
            return f"job {number} ({' '.join(job)}): {one_line(exc)}"
    return None


def refuse_null_groups(args: list[str]) -> str | None:
    """The error for ``GROUP=null`` (Hydra raised a bare ValueError for it, as a traceback)."""
    conf = str(config_dir())
    for arg in args:
        key, _, value = arg.lstrip("+~").partition("=")
        if value == "null" and os.path.isdir(os.path.join(conf, key)):
            options = sorted(f[:-5] for f in os.listdir(os.path.join(conf, key))
                             if f.endswith(".yaml"))
            return f"{key}: a config group needs one of its options ({', '.join(options)})"
    return None


STAGE_CHAIN = (
    "transition map P(s, a) (Dask fan-out into a chunked Zarr store)\n"
    "  -> viable sets Q_V, S_V\n"
    "  -> robust sets Q_R, S_R per mode (invariant, one_step) and noise level, the margin K(s)"
    " and the noise threshold\n"
    "  -> expected steps before a fall under random noise (stochastic.enabled=true) and"
    " stages of your own (stages.<label>)\n"
    "  -> bifurcation diagram (one state axis) / operating point (the monoped)\n"
    "  -> figures -> report.json, report.md\n"
    "Experiments add: compare (+experiment=paper, monoped_paper, stochastic), sweep"
    " (energies), resolution, switches, optimize (PSO).")


def help_text() -> str:
    """``--help``: the stage chain, every config group and its options, every key with its
    default (from the schemas), and the verify subcommand."""
    import dataclasses

    from pipeline.config import model_registry
    from pipeline.config.schema import Config, model_schema

    conf = config_dir()
    groups = sorted(d.name for d in conf.iterdir() if d.is_dir())
    lines = ["viability-sweeps (python -m pipeline): viable and robust sets of running models",
             "(Heim & Sproewitz, T-RO 2019) as a cached Dask + Zarr pipeline.", "",
             "usage: python -m pipeline [GROUP=OPTION ...] [KEY=VALUE ...] [-m] [--cfg job]",
             "       python -m pipeline verify [store.root=URL]",
             "       python -m pipeline precompile [model=NAME[,NAME...]]", "", "Stages:",
             STAGE_CHAIN,
             "", "Config groups (GROUP=OPTION; +experiment=NAME adds one):"]
    for g in groups:
        options = sorted(f.stem for f in (conf / g).glob("*.yaml"))
        lines.append(f"  {g}: {', '.join(options)}")

    def keys(node: type, prefix: str) -> list[str]:
        out = []
        for f in dataclasses.fields(node):
            default = (f.default_factory() if f.default_factory is not dataclasses.MISSING
                       else f.default)
            if dataclasses.is_dataclass(default):
                out += keys(type(default), f"{prefix}{f.name}.")
            elif f.name != "model":
                out.append(f"  {prefix}{f.name} = {default!r}")
        return out

    lines += ["", "Keys (KEY=VALUE, default shown):", *keys(Config, "")]
    for name, model in model_registry.discover().items():
        fields = [f.name for f in dataclasses.fields(model_schema(model))
                  if f.name not in ("name", "module", "axes")]
        axes = ", ".join(a.name for a in model.axes)
        lines.append(f"  model={name}: model.{{{', '.join(fields)}}}, "
                     f"model.axes.<{axes}>.{{lo,hi,n}}")
    lines += ["", "verify: read every chunk of every store under store.root and every cached",
              "figure and checkpoint; names each damaged one, exit 1 if any.",
              "precompile: compile the models' kernels (all, or those named) into numba's",
              "cache once, so that first runs do not (after an install).", "",
              "Print the composed config without running: --cfg job.  Documentation: README.md,"
              " docs/."]
    return "\n".join(lines)


def cli() -> None:
    from pipeline.config.model_registry import add_model_dirs, search_path_dirs

    add_model_dirs(search_path_dirs(sys.argv[1:]))  # a model's module beside its YAML
    refused = refuse_credentials(sys.argv[1:]) or refuse_null_groups(sys.argv[1:])
    if refused is None and {"-m", "--multirun"} & set(sys.argv[1:]):
        refused = check_multirun(sys.argv[1:])
    if refused is not None:
        print(f"error: {refused}", file=sys.stderr)
        sys.exit(2)
    if sys.argv[1:2] == ["verify"]:
        sys.exit(verify(sys.argv[2:]))
    if sys.argv[1:2] == ["precompile"]:
        from pipeline.execution.precompile import precompile

        sys.exit(precompile(sys.argv[2:]))
    if {"--help", "-h"} & set(sys.argv[1:]):
        print(help_text())
        sys.exit(0)
    # Let composition errors reach us as exceptions instead of Hydra's multi-line report.
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    signal.signal(signal.SIGTERM, _terminated)  # as Ctrl-C: unwind, close the cluster
    try:
        main()
    except (HydraException, OmegaConfBaseException) as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:  # the file system refused (an unwritable run directory, a full disk)
        print(f"error: {os_error_line(exc)}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM via _terminated
        from pipeline.execution.batch import ABORTED

        if ABORTED:  # the batch cluster ended the run: its workers are gone for good
            print(f"error: {ABORTED[0]}; complete chunks and stores are kept, rerun to "
                  "resume", file=sys.stderr)
            sys.exit(1)
        code = 143 if isinstance(exc, Terminated) else 130
        print("interrupted; rerun the same command to resume (complete chunks and stores are "
              "kept)", file=sys.stderr)
        sys.exit(code)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the driver is, so it unwinds like Ctrl-C."""


def _terminated(signum: int, frame: object) -> None:
    raise Terminated


if __name__ == "__main__":
    cli()
