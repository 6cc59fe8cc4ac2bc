"""Bad input on the command line (docs/user-guide.md, 'What happens when things fail', and
what a user could mistype), case by case through ``python -m pipeline``: each exits non-zero
within 10 s with exactly one line on stderr, ``error: ...`` naming the key and the reason,
prints no traceback, and creates no store."""

from __future__ import annotations

import os
import socket
import subprocess
import time

import pytest

from tests.conftest import run_cli

pytestmark = pytest.mark.slow

LIMIT_S = 10.0
OPTIMIZE = ["+experiment=optimize", "grid=4"]
MONOPED = ["model=monoped", "grid=4"]

# (id, arguments, key the line must name, reason fragment it must contain). In the arguments,
# {tmp} is the test's directory and {port} a local TCP port nothing listens on; every case also
# gets store.root=<tmp>/cache (unless it sets store.root) and hydra.run.dir=<tmp>/run.
CASES = [
    # composition: names, keys and types (Hydra / OmegaConf)
    ("unknown model", ["model=nosuch"], "model/nosuch", "Could not find"),
    ("unknown experiment", ["+experiment=nosuch"], "experiment/nosuch", "Could not find"),
    ("unknown top-level key", ["nosuchkey=1"], "nosuchkey", "not in 'Config'"),
    ("unknown model key (typo)", ["model.stifness=1"], "model.stifness",
     "not in 'nslip_model'"),
    ("unknown axis", ["model.axes.beta.n=3"], "model.axes.beta", "Key 'beta' is not in struct"),
    ("unknown stage key", ["transition.chunks=3"], "transition.chunks",
     "not in 'TransitionConfig'"),
    ("string for the grid", ["grid=abc"], "grid", "could not be converted to Integer"),
    ("float for the grid", ["grid=2.5"], "grid", "could not be converted to Integer"),
    ("string for the energy", ["model.energy=lots"], "model.energy",
     "could not be converted to Float"),
    ("string for a bool", ["force=maybe"], "force", "is not a valid bool"),
    ("override with ==", ["grid==3"], "grid: cannot parse the override", "extraneous input '='"),
    ("override without a value", ["model.axes.s.lo"], "model.axes.s.lo: cannot parse",
     "missing EQUAL"),
    ("unclosed list", ["robust.eta_deg=[1,2"], "robust.eta_deg: cannot parse",
     "no viable alternative"),
    # values: grid and axes
    ("grid 0", ["grid=0"], "grid", "must be >= 2 (got 0)"),
    ("grid 1", ["grid=1"], "grid", "must be >= 2 (got 1)"),
    ("grid negative", ["grid=-5"], "grid", "must be >= 2 (got -5)"),
    ("grid absurdly large", ["model=slip", "grid=70000"], "grid", "points is more than"),
    ("axis n 1", ["model.axes.alpha.n=1"], "model.axes.alpha.n", "must be >= 2 (got 1)"),
    ("lo == hi", ["model.axes.s.lo=0.5", "model.axes.s.hi=0.5"], "model.axes.s",
     "lo must be < hi"),
    ("lo > hi", ["model.axes.alpha.lo=50", "model.axes.alpha.hi=10"], "model.axes.alpha",
     "lo must be < hi"),
    ("axis lo nan", ["model.axes.s.lo=nan"], "model.axes.s", "both finite"),
    ("axis outside its bounds", ["model.axes.s.hi=1.5"], "model.axes.s", "must lie in [0, 1]"),
    # values: physical parameters
    ("energy nan", ["model.energy=nan"], "model.energy", "must be finite and > 0 (got nan)"),
    ("energy inf", ["model.energy=inf"], "model.energy", "must be finite and > 0 (got inf)"),
    ("energy negative", ["model.energy=-100"], "model.energy", "must be finite and > 0"),
    ("mass negative", ["model=slip", "model.mass=-80"], "model.mass", "must be finite and > 0"),
    ("stiffness zero", ["model=slip", "model.stiffness=0"], "model.stiffness",
     "must be finite and > 0"),
    ("rest angle 180", ["model.rest_angle_deg=180"], "model.rest_angle_deg", "must be < 180"),
    ("monoped stiffness not PSD", [*MONOPED, "model.stiffness=[8000,1,1,5]"],
     "model.stiffness", "positive semi-definite"),
    ("monoped stiffness too short", [*MONOPED, "model.stiffness=[8000,1]"], "model.stiffness",
     "must be 4 finite numbers"),
    ("monoped knee misspelled", [*MONOPED, "model.knee=fowrard"], "model.knee",
     "must be one of"),
    # values: stages
    ("noise negative", ["robust.eta_deg=[2.5,-1]"], "robust.eta_deg",
     "noise must be finite and >= 0"),
    ("noise nan", ["robust.eta_deg=[nan]"], "robust.eta_deg", "noise must be finite"),
    ("noise wider than the action range", ["robust.eta_deg=[45]"], "robust.eta_deg",
     "wider than the alpha range"),
    ("monoped noise box too wide", [*MONOPED, "robust.boxes=[[5,2]]"], "robust.boxes",
     "wider than the lambda range"),
    ("robust mode unknown", ["robust.modes=[worst]"], "robust.modes", "unknown mode 'worst'"),
    ("transition tol 0", ["transition.tol=0"], "transition.tol", "must be in [1e-14, 1e-3)"),
    ("a noise level twice", ["robust.eta_deg=[5,5]"], "robust.eta_deg", "given twice"),
    # checked only after the computing before (a traceback then, or a 74.5 GiB allocation)
    ("cluster address of another transport", ["cluster.address=inproc://nothing"],
     "cluster.address", "tcp:// or tls://"),
    ("cluster address unknown scheme", ["cluster.address=foo://bar"], "cluster.address",
     "tcp:// or tls://"),
    ("operating point seed negative", [*MONOPED, "operating_point.seed=-1"],
     "operating_point.seed", "must be >= 0"),
    ("operating point inset huge", [*MONOPED, "operating_point.inset_points=100000"],
     "operating_point.inset_points", "must be in [2, 1001]"),
    ("figures dpi huge", ["figures.dpi=100000"], "figures.dpi", "must be in [10, 1200]"),
    ("sweep energy twice", ["sweep.enabled=true", "sweep.energies_J=[1860,1860]"],
     "sweep.energies_J", "given twice"),
    ("sweep isoline speed nan", ["sweep.enabled=true", "sweep.speeds_mps=[nan]"],
     "sweep.speeds_mps", "finite and > 0"),
    ("axis range of one ulp", ["model.axes.s.lo=0.5", "model.axes.s.hi=0.5000000000000001"],
     "model.axes.s", "closer than 1e-9"),
    ("comparison on two grids", ["+experiment=paper", "grid=20", "compare.models.slip.axes.s.n=30"],
     "compare.models", "same grid"),
    ("store root empty", ["store.root="], "store.root", "empty"),
    ("store root in memory", ["store.root=memory://cache"], "store.root", "one process only"),
    ("a mode twice", ["robust.modes=[one_step,one_step]"], "robust.modes", "given twice"),
    ("transition tol beyond double precision", ["transition.tol=1e-300"], "transition.tol",
     "double precision gains nothing"),
    ("chunk points 0", ["transition.chunk_points=0"], "transition.chunk_points", "must be >= 1"),
    ("sweep energy negative", ["sweep.enabled=true", "sweep.energies_J=[1500,-5]"],
     "sweep.energies_J", "must be finite and > 0"),
    ("figure dpi 0", ["figures.dpi=0"], "figures.dpi", "must be in [10, 1200]"),
    ("resolution grid 1", [*MONOPED, "resolution.grids=[8,1]"], "resolution.grids",
     "integer >= 2"),
    ("pso particles 0", [*OPTIMIZE, "pso.particles=0"], "pso.particles", "must be >= 1"),
    ("pso box lo > hi", [*OPTIMIZE, "pso.box.kij=[1,-1]"], "pso.box.kij", "lo < hi"),
    ("pso fitness grid too big", [*OPTIMIZE, "pso.grid=400"], "pso.grid",
     "400 x 400 x 400 x 400 = 2.56e+10 points is more than"),
    ("pso on a scalar parameter", ["model=slip", "pso.enabled=true"], "pso.parameter",
     "no vector parameter"),
    # where it runs
    ("store root under a file", ["store.root={tmp}/file/cache"], "store.root", "cannot write"),
    ("store root read-only", ["store.root={tmp}/readonly/cache"], "store.root", "cannot write"),
    ("cluster address without scheme", ["cluster.address=localhost:8786"], "cluster.address",
     "expected tcp://HOST:PORT"),
    ("cluster address unreachable", ["cluster.address=tcp://127.0.0.1:{port}"],
     "cluster.address", "cannot connect"),
    ("cluster address bad port", ["cluster.address=tcp://127.0.0.1:abc"], "cluster.address",
     "expected tcp://HOST:PORT"),
    ("cluster workers 0", ["cluster.n_workers=0"], "cluster.n_workers", "must be >= 1"),
]


def free_port() -> int:
    """A local TCP port that nothing listens on (bound once by the OS, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("args", "key", "reason"),
                         [pytest.param(a, k, r, id=i) for i, a, k, r in CASES])
def test_bad_input_fails_fast_with_one_line(tmp_path, args, key, reason):
    if any("{tmp}/readonly" in a for a in args):
        if os.geteuid() == 0:
            pytest.skip("root ignores directory permissions (the case under a file covers root)")
        (tmp_path / "readonly").mkdir(mode=0o500)
    (tmp_path / "file").write_text("a regular file, not a directory")
    args = [a.format(tmp=tmp_path, port=free_port() if "{port}" in a else 0) for a in args]
    if not any(a.startswith("store.root=") for a in args):
        args.append(f"store.root={tmp_path / 'cache'}")
    args.append(f"hydra.run.dir={tmp_path / 'run'}")

    t0 = time.perf_counter()
    try:
        r = run_cli(*args, cwd=tmp_path, timeout=3 * LIMIT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{args}: still running after {3 * LIMIT_S:.0f} s (it started computing)")
    finally:
        if (tmp_path / "readonly").exists():
            (tmp_path / "readonly").chmod(0o700)  # let pytest clean up
    wall = time.perf_counter() - t0

    everything = r.stdout + r.stderr
    assert "Traceback" not in everything, everything
    assert r.returncode != 0, everything
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{r.stderr}"
    line = lines[0]
    assert line.startswith("error: "), line
    assert key in line, f"the line does not name {key!r}: {line}"
    assert reason in line, f"the line does not say {reason!r}: {line}"
    assert wall < LIMIT_S, f"{wall:.1f} s: {line}"
    stores = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.zarr"))
    assert not stores, f"stores created: {stores}"
    cache = tmp_path / "cache"
    left = sorted(p.name for p in cache.iterdir()) if cache.is_dir() else []
    assert not left, f"the store root is not empty: {left}"  # the write probe removes itself


@pytest.mark.parametrize("arg", ["store.root=s3://AKIAEXAMPLE:SECRETVALUE@bucket/prefix",
                                 "+store.root=gcs://u:SECRETVALUE@b/p"])
def test_credentials_in_a_url_are_refused_before_hydra_writes_anything(tmp_path, arg):
    run_dir = tmp_path / "run"
    r = run_cli("model=slip", "grid=5", arg, f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.startswith("error: store.root: credentials in a URL are refused"), r.stderr
    assert "SECRETVALUE" not in r.stdout + r.stderr and "***@" in r.stderr
    assert not run_dir.exists()  # no .hydra/ files holding the override
    v = run_cli("verify", arg.lstrip("+"), cwd=tmp_path)
    assert v.returncode == 2 and "SECRETVALUE" not in v.stdout + v.stderr


def test_every_job_of_a_multirun_is_checked_before_any_computes(tmp_path):
    r = run_cli("-m", "model=slip", "grid=20,0", f"store.root={tmp_path / 'cache'}",
                f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: job 1 (model=slip grid=0"), r.stderr
    assert "grid: must be >= 2" in lines[0]
    assert not (tmp_path / "cache").exists() and not (tmp_path / "sweep").exists()


def test_hydra_level_mistakes_are_one_line_too(tmp_path):
    """A config group set to null, and a run directory that cannot be created."""
    common = ("model=slip", "grid=5", f"store.root={tmp_path / 'cache'}")
    r = run_cli(*common, "transition=null", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.strip() == (
        "error: transition: a config group needs one of its options (default)"), r.stderr
    (tmp_path / "file").write_text("not a directory")
    r = run_cli(*common, f"hydra.run.dir={tmp_path / 'file' / 'run'}", cwd=tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(tmp_path / "file") in lines[0]


def test_verify_refuses_a_stage_folder(tmp_path):
    (tmp_path / "cache" / "viable" / "slip-0123.zarr").mkdir(parents=True)
    r = run_cli("verify", f"store.root={tmp_path / 'cache' / 'viable'}", cwd=tmp_path)
    assert r.returncode == 2 and "holds stores itself" in r.stderr, r.stdout + r.stderr


def test_a_scheduler_address_held_by_another_server_fails_in_seconds(tmp_path):
    """A port that accepts TCP but speaks no Dask (here: HTTP) made the client wait for ever."""
    import http.server
    import threading

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        t0 = time.perf_counter()
        r = run_cli("model=slip", "grid=5", f"cluster.address=tcp://127.0.0.1:{server.server_port}",
                    f"store.root={tmp_path / 'cache'}", f"hydra.run.dir={tmp_path / 'run'}",
                    cwd=tmp_path, timeout=60)
        wall = time.perf_counter() - t0
    finally:
        server.shutdown()
    assert r.returncode == 2 and "does not answer as a Dask scheduler" in r.stderr, r.stderr
    assert wall < 30 and not (tmp_path / "cache" / "transition").exists()


def test_figure_noise_levels_must_be_configured_levels(make_cfg):
    from pipeline.config.schema import ConfigError
    from pipeline.engine.plan import resolve

    with pytest.raises(ConfigError, match=r"figures.noise_levels: 3.0 is not one of"):
        resolve(make_cfg("model=slip", "grid=10", "figures.noise_levels=[3]"))
