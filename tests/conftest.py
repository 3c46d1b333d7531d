"""Test configuration for a fast cold-cache suite on 2 cores: XLA flags that compile quickly, a
JAX compilation cache folder per xdist worker, figures drawn without a layout engine, an opt-in
compile profile per test, and the split of the suite into cost-balanced parts and worker units
that ``make test`` runs.

A run killed while JAX writes a cache entry can leave a truncated entry that a later run crashes
on; if a run dies inside ``jax/_src/compilation_cache.py``, delete the cache folder below.
"""

import functools
import os

# Compile fast, run slower: on a cold cache about four fifths of the suite's time is XLA compiling
# small programs that then run for a second or less. Most of that compile time is LLVM's
# optimisation passes and XLA's newer CPU fusion emitters: with both off, test_paired.py compiled
# in 16.5 s instead of 68.6 s and ran in 34 s instead of 92 s (2 cores, 2026-12-23; LLVM's passes
# off alone: 38 to 42 s of compile). The flags change how fast the code runs, not what it
# computes: XLA's algebraic simplification, fusion decisions and layout still run. Set before
# JAX starts its CPU backend; flags the user already passes in XLA_FLAGS win (the last
# occurrence of a flag counts), and OPENENDED_TEST_FAST_COMPILE=0 leaves XLA's defaults. JAX's
# cache key includes the flags, so cache entries from other flag settings are never reused.
# One LLVM module per program instead of XLA's split into pieces compiled on a thread pool: both
# cores already run a worker each, and the split's own cost went (test_train.py and
# test_paired.py, cold, one process: 78.1 and 76.9 CPU s against 81.6 and 79.8 without it,
# 2026-12-24; a PLR step alone 1.84-1.97 s against 2.18-2.31 s).
_FAST_COMPILE = (
    "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    " --xla_cpu_use_fusion_emitters=false --xla_cpu_parallel_codegen_split_count=1"
)
if os.environ.get("OPENENDED_TEST_FAST_COMPILE", "1") != "0":
    os.environ["XLA_FLAGS"] = f"{_FAST_COMPILE} {os.environ.get('XLA_FLAGS', '')}".strip()

_CACHE = os.environ.get(
    "OPENENDED_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "openended-jax")
)
# Each xdist worker gets its own folder: JAX writes an entry in place and unlocked (unless a cache
# size limit is set, whose eviction then scans every entry on each write: the same tests took 1.5
# times as long with one), so two workers must never write one entry at once.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1" under xdist, else unset
if _WORKER:
    _CACHE = os.path.join(_CACHE, _WORKER)


def _runs_tests(config) -> bool:
    """False in xdist's controller, which only hands tests out (and need not import JAX)."""
    return hasattr(config, "workerinput") or not config.getoption("numprocesses", None)


def pytest_configure(config):
    if not _runs_tests(config):
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # Figures without matplotlib's constrained layout: the engine lays every text out several
    # times per draw, a third of a figure's time, and the suite draws a few hundred figures (the
    # train, demo, cascade and tune commands' tests took 75 s instead of 94 s, warm cache,
    # 2026-12-23). No test outside test_plots_report.py looks at where a label sits; that file
    # draws with the package's own layout. OPENENDED_TEST_PLOT_LAYOUT=constrained draws
    # everything as users get it.
    from openended.evaluate import plots

    plots.LAYOUT = os.environ.get("OPENENDED_TEST_PLOT_LAYOUT", "none")
    if _PROFILE:
        jax.monitoring.register_event_duration_secs_listener(_on_duration)


# -- where the time goes: OPENENDED_COMPILE_PROFILE=FILE appends one line per test phase with its
# wall time and the seconds JAX spent tracing, lowering and compiling in it (each xdist worker
# appends its own lines). Summarise with `python tests/compile_profile.py FILE`.
_PROFILE = os.environ.get("OPENENDED_COMPILE_PROFILE")
if _PROFILE:
    import json
    import time

    import pytest

    _SPENT = {"trace": 0.0, "lower": 0.0, "compile": 0.0, "compiles": 0}
    _EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
        "/jax/core/compile/backend_compile_duration": "compile",
    }

    # Seconds per jitted function's name (tracing, lowering and compiling it), so that a test's
    # row says which programs it built: the same name built again in one worker is a program
    # that a shared fixture or config might build once.
    _BY_NAME: dict[str, list] = {}

    def _on_duration(event: str, duration: float, fun_name: str = "?", **_: object) -> None:
        kind = _EVENTS.get(event)
        if kind:
            _SPENT[kind] += duration
            _SPENT["compiles"] += kind == "compile"
            entry = _BY_NAME.setdefault(str(fun_name), [0, 0.0])
            entry[0] += kind == "compile"
            entry[1] += duration

    def _cpu_seconds() -> float:
        """User plus system CPU seconds of this worker and its descendants: those that have
        ended and been waited for (the CLI subprocesses) and those alive now (Ray's raylet and
        workers, which outlive a test), each with its own ended children. A test's CPU time is
        the growth of this sum; on a machine shared with other jobs it is what a change to a
        test saves, where the wall time also counts the waiting."""
        import resource

        own = resource.getrusage(resource.RUSAGE_SELF)
        ended = resource.getrusage(resource.RUSAGE_CHILDREN)
        total = own.ru_utime + own.ru_stime + ended.ru_utime + ended.ru_stime
        try:
            import psutil
        except ImportError:
            return total
        for proc in psutil.Process().children(recursive=True):
            try:
                t = proc.cpu_times()
            except psutil.Error:
                continue
            total += t.user + t.system + t.children_user + t.children_system
        return total

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _BY_NAME.clear()
        before, t0, c0 = dict(_SPENT), time.perf_counter(), _cpu_seconds()
        yield
        row = {k: round(_SPENT[k] - before[k], 3) for k in _SPENT}
        # the programs that took a tenth of a second or more: name -> [compiles, seconds]
        named = {k: [n, round(t, 2)] for k, (n, t) in _BY_NAME.items() if t >= 0.1}
        row.update(
            test=item.nodeid,
            wall=round(time.perf_counter() - t0, 3),
            cpu=round(_cpu_seconds() - c0, 3),
            worker=_WORKER,
            programs=dict(sorted(named.items(), key=lambda kv: -kv[1][1])),
        )
        with open(_PROFILE, "a") as f:
            f.write(json.dumps(row) + "\n")


# -- scheduling: parts of the suite, and units across the two xdist workers ---------------------
# `make test` runs the suite in one pytest process on two workers with --dist loadgroup
# (OPENENDED_TEST_PART=k/n runs part k of n, a process per part: see the Makefile). A unit of
# work is a file, as with --dist loadfile (a file's tests share compiled functions and module
# fixtures), except the files in SPLIT_BY_PARAM, whose tests are grouped by their
# parametrisation id: test_all_commands.py holds one test pair per command, and as one unit it
# was the critical path of its process (570 s of 604 s on a cold cache, 2026-12-23). Units are
# costed by tests/durations.json (seconds per unit, written by
# `python tests/compile_profile.py PROFILE --write-durations`; a unit not in it counts
# DEFAULT_UNIT_S), dealt to the parts heaviest first, each to the part with the least so far, and
# handed to the workers heaviest first (longest processing time first), so that no part or worker
# waits on one long unit at the end.
SPLIT_BY_PARAM = ("tests/test_all_commands.py",)
DEFAULT_UNIT_S = 5.0
# Units that build the same programs are one unit, run by one worker one after the other: the
# later ones find the programs in that worker's JAX cache (each worker has its own) and in the
# in-memory caches of functions jitted once per process. The three maze commands share the
# evaluation and rollout programs of one network and maze size (run together: 67.5 CPU s
# instead of 78-81 apart); the all-commands recipe run shares its population program with
# test_recipe.py's (29 instead of 36-46), the CarRacing run its track and env programs with
# test_carracing_train.py's (32 instead of 41-44). Measured on the loaded 2-core EPYC, cold
# cache, 2026-12-24; pairs that shared nothing measurable are apart (the walker and CASCADE
# runs with their files, mopo with augwm, test_train.py with test_paired.py).
JOINED = {
    "tests/test_all_commands.py[train --seeds 0 1]": "tests/test_all_commands.py[train]",
    "tests/test_all_commands.py[demo]": "tests/test_all_commands.py[train]",
    "tests/test_all_commands.py[recipe]": "tests/test_recipe.py",
    "tests/test_all_commands.py[train --env carracing]": "tests/test_carracing_train.py",
}


def _unit(nodeid: str) -> str:
    path, _, rest = nodeid.partition("::")
    if path in SPLIT_BY_PARAM and rest.endswith("]"):
        unit = f"{path}[{rest[rest.index('[') + 1 : -1]}]"
        return JOINED.get(unit, unit)
    return path


@functools.cache
def _costs() -> dict[str, float]:
    """Seconds per unit from durations.json, the units of JOINED counted in the unit they join
    (a durations.json written before they joined names them apart)."""
    import json as _json
    from pathlib import Path

    f = Path(__file__).with_name("durations.json")
    cost: dict[str, float] = {}
    for unit, secs in (_json.loads(f.read_text()) if f.exists() else {}).items():
        cost[JOINED.get(unit, unit)] = cost.get(JOINED.get(unit, unit), 0.0) + secs
    return cost


def _part(spec: str) -> tuple[int, int]:
    k, _, n = spec.partition("/")
    if not (k.isdigit() and n.isdigit() and 1 <= int(k) <= int(n)):
        raise ValueError(f"OPENENDED_TEST_PART={spec!r}: expected k/n with 1 <= k <= n, e.g. 1/3")
    return int(k), int(n)


def _planned_units(cost: dict[str, float]) -> list[str]:
    """Every unit known before collection: the test files, and for the files split by
    parametrisation the ids in durations.json (an id not there is placed by `_place`)."""
    from pathlib import Path

    files = sorted(f"tests/{f.name}" for f in Path(__file__).parent.glob("test_*.py"))
    units = [f for f in files if f not in SPLIT_BY_PARAM]
    for path in SPLIT_BY_PARAM:
        units += [u for u in cost if u.startswith(f"{path}[")]
    return units


@functools.cache
def _deal(n: int) -> dict[str, int]:
    """Each planned unit's part (0-based): heaviest first, to the part with the least so far.
    Computed once per process: every collected file asks (`pytest_ignore_collect`)."""
    cost = _costs()
    units = _planned_units(cost)
    order = {u: i for i, u in enumerate(units)}
    load = [0.0] * n
    part = {}
    for unit in sorted(units, key=lambda u: (-cost.get(u, DEFAULT_UNIT_S), order[u])):
        part[unit] = min(range(n), key=lambda i: load[i])
        load[part[unit]] += cost.get(unit, DEFAULT_UNIT_S)
    return part


def _place(unit: str, deal: dict[str, int], n: int) -> int:
    import zlib

    return deal[unit] if unit in deal else zlib.crc32(unit.encode()) % n


def pytest_ignore_collect(collection_path, config):
    """A part's workers do not import the test files dealt to other parts (each collection of
    the whole suite imported every test module, a few seconds per worker)."""
    spec = os.environ.get("OPENENDED_TEST_PART")
    if not spec or collection_path.suffix != ".py":
        return None
    try:
        rel = collection_path.relative_to(config.rootpath).as_posix()
    except ValueError:
        return None
    if rel in SPLIT_BY_PARAM or not collection_path.name.startswith("test_"):
        return None
    k, n = _part(spec)
    return True if _place(rel, _deal(n), n) != k - 1 else None


def pytest_collection_modifyitems(config, items):
    import pytest as _pytest

    cost = _costs()
    order: dict[str, int] = {}
    for it in items:
        order.setdefault(_unit(it.nodeid), len(order))

    def weight(unit: str) -> float:
        return cost.get(unit, DEFAULT_UNIT_S)

    spec = os.environ.get("OPENENDED_TEST_PART")
    if spec:
        k, n = _part(spec)
        deal = _deal(n)
        mine = {u for u in order if _place(u, deal, n) == k - 1}
        drop = [it for it in items if _unit(it.nodeid) not in mine]
        items[:] = [it for it in items if _unit(it.nodeid) in mine]
        config.hook.pytest_deselected(items=drop)
    # xdist's workers, which collect and send the group names, see dist="no" and loadgroup=True.
    if config.getoption("dist", "no") == "loadgroup" or getattr(config.option, "loadgroup", False):
        for it in items:
            # xdist reads "name@group" and takes a group ending in "]" for part of the name.
            group = _unit(it.nodeid).replace("[", "::").replace("]", "").replace("@", "_")
            it.add_marker(_pytest.mark.xdist_group(group))
        # Stable: units keep their collection order among equals, tests their order in a unit.
        items.sort(key=lambda it: (-weight(_unit(it.nodeid)), order[_unit(it.nodeid)]))
