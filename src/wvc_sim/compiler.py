"""How the loops of ``kernel`` are compiled: one set per structure, each bound to its structure's laws (``loops``),
or the same functions as plain Python (``plain_loops``); the disk cache's key (``SOURCE``: a hash of every module
the loops are built from); the LLVM options the batch is compiled with (its vector width, forced) and the filter of
LLVM's remarks on stderr; which loops the disk cache holds (``on_disk``) and whether a short run should rather
step as plain Python (``compile_pays``). Loading or compiling them ahead of a run is ``wvc_sim.warmup``.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import tempfile
import threading
import types
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import llvmlite.binding as llvm
import numba
from numba import njit
from numba.core.codegen import get_host_cpu_features
from numba.core.compiler import CompilerBase, DefaultPassBuilder

from . import kernel, pipeline, vecmath
from .kernel import _OPTS, _block_run, _fifo_step, _net_step, advance, run_lanes
from .structures import REGISTRY


def sources(module: Path = Path(__file__)) -> list[Path]:
    """``module`` and every wvc_sim module it imports at module level, transitively: what the compiled loops are
    built from (``pipeline``, the structures, ``vecmath``, ``channel``, ``stability``, ``metrics``' ``Sums``
    layout, ``params``, ...), read from the code's own import statements (``ast``), not a hand-kept list."""
    package = Path(kernel.__file__).parent
    seen: dict[Path, None] = {}
    todo = [module.resolve()]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen[f] = None
        todo.extend(_imports(f, package.resolve()))
    return sorted(seen, key=lambda f: f.relative_to(package.resolve()).as_posix())


def _imports(f: Path, package: Path) -> list[Path]:
    """The package's module files that ``f`` imports at module level (relative or ``wvc_sim.`` imports; those in
    functions are left out: a compiled loop sees only its module's globals)."""
    import ast

    here = f.parent.relative_to(package).parts  # f's package, within wvc_sim
    found = []
    for node in _module_level(ast.parse(f.read_bytes(), str(f)).body):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
            elif node.module and node.module.split(".")[0] == "wvc_sim":
                base = ()
            else:
                continue
            mod = (*base, *(node.module.split(".") if node.module else ()))
            if node.module and not node.level:
                mod = mod[1:]  # wvc_sim.x.y -> x, y
            found.append(mod)
            found.extend((*mod, alias.name) for alias in node.names)  # ``from . import channel``: a module
        elif isinstance(node, ast.Import):
            found.extend(tuple(a.name.split(".")[1:]) for a in node.names if a.name.split(".")[0] == "wvc_sim")
    out = []
    for parts in found:
        for candidate in (package.joinpath(*parts).with_suffix(".py"), package.joinpath(*parts, "__init__.py")):
            if parts and candidate.is_file():
                out.append(candidate)
    return out


def _module_level(body: list) -> list:
    """The statements run when a module is imported: its body, into ``if``/``try`` blocks, not into functions or
    classes."""
    import ast

    out = []
    for node in body:
        out.append(node)
        if isinstance(node, (ast.If, ast.Try)):
            out.extend(_module_level(node.body + node.orelse + getattr(node, "finalbody", [])))
            for h in getattr(node, "handlers", []):
                out.extend(_module_level(h.body))
    return out


_PACKAGE = Path(kernel.__file__).parent.resolve()


@functools.cache
def source() -> str:
    """A hash of every module the loops are built from (``sources``): in the compiled functions' names, so that the
    disk cache (which watches only ``kernel.py``, where the loops' code is) never serves a loop compiled from other
    code: a changed equation, layout or field order gives other names, and the old entries are never looked up.
    Worked out at the first ``loops`` (75 ms of reading and parsing), not at import: a process that only imports
    the package (the demo's UI) never pays it. Also ``compiler.SOURCE``."""
    text = b"".join(f.relative_to(_PACKAGE).as_posix().encode() + b"\0" + f.read_bytes() for f in sources())
    return hashlib.sha1(text).hexdigest()[:10]


def __getattr__(name: str):
    """``SOURCE``: ``source()``, when first asked for (PEP 562)."""
    if name == "SOURCE":
        return source()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _vector_width(features: str) -> int:
    """Lanes per vector instruction in the batch's loop for a CPU with LLVM's ``features`` ("+avx2,+avx512f,..."):
    eight float64 in AVX-512's 512 bits, else four in AVX2's 256."""
    return 8 if "+avx512f" in features.split(",") else 4


VECTOR_WIDTH = _vector_width(numba.config.CPU_FEATURES or get_host_cpu_features())
"""Lanes per vector instruction in the batch's loop, for the CPU numba compiles for (``NUMBA_CPU_FEATURES`` or
the host's). LLVM vectorises ``_block_run``'s lane loop by itself only for AVX-512 CPUs: for AVX2 ones (haswell,
znver3) its cost model leaves it scalar. Forced, the loop is vectorised on both, with the same doubles, at the
width the CPU's registers hold, which is where the batch runs fastest (the figures of each width:
docs/performance.md)."""
_FORCING = threading.Lock()


def compile_vectorised(dispatcher, args) -> None:
    """Load ``dispatcher``'s specialisation for ``args`` from the disk cache, or compile it with LLVM's vector
    width forced to ``VECTOR_WIDTH`` (an LLVM option, so process-wide: set for this compilation only, under a
    lock, and reset to LLVM's own choice after it)."""
    sig = tuple(numba.typeof(a) for a in args)
    if sig in dispatcher.overloads:
        return
    with _FORCING, _without_llvm_remarks():
        llvm.set_option("wvc-sim", f"--force-vector-width={VECTOR_WIDTH}")
        try:
            dispatcher.compile(sig)
        finally:
            llvm.set_option("wvc-sim", "--force-vector-width=0")


@contextmanager
def _without_llvm_remarks():
    """Hold back what is written to stderr (the file descriptor: LLVM writes there directly) and then pass on
    every line but LLVM's remarks. With the vector width forced, LLVM prints a "remark: ... loop not vectorized"
    for each loop it leaves scalar: noise for the user, who can do nothing about it."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no stderr to hold back
        yield
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().decode(errors="replace").splitlines(keepends=True)
            sys.stderr.write("".join(line for line in lines if not line.startswith("remark: ")))


def set_threads(workers: int) -> None:
    """Use up to ``workers`` threads (at most the cores numba found) for ``run_lanes``."""
    numba.set_num_threads(max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS)))


class _NoAlias(CompilerBase):
    """numba's pipeline, compiling a function whose array arguments never overlap (``_block_run``'s, which
    ``run_lanes`` passes): without that promise the compiler would have to check the lanes' arrays against each
    other before vectorising, and with ~60 arrays' columns in the loop it gives up instead."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]


LOOPS = (  # (function, njit options), each bound to the ones before it
    (_fifo_step, _OPTS),
    (_net_step, _OPTS),
    (advance, {"error_model": "numpy", "cache": True}),  # one loop compiled for each channel (``net`` None or not)
    (_block_run, {"error_model": "numpy", "pipeline_class": _NoAlias}),  # called, not inlined: see _NoAlias
    (run_lanes, {"error_model": "numpy", "cache": True, "parallel": True, "nogil": True}),  # see maps.load_plotting
)
_ONE_LANE = (_fifo_step, _net_step)
"""The steps of one lane (``advance``'s over either channel): their tick calls ``vecmath.CALLED``'s exp
and sin instead of inlining them: a loop over one lane gains nothing from inlining, which copies their IR into
every call site and makes each loop longer to compile (docs/performance.md); the doubles and the speed are the
same. The batch's ``_block_run`` inlines them, so that its loop over a block's lanes vectorises."""
_BUILT: dict[str, SimpleNamespace] = {}


def loops(structure: str) -> SimpleNamespace:
    """The compiled loops of one structure: ``tick`` with its laws bound, ``advance`` and ``run_lanes``
    (each compiled on its first call, or loaded from the disk cache)."""
    ns = _BUILT.get(structure)
    if ns is None:
        _known(structure)
        tag = f"{structure}_{source()}"
        g = pipeline.bind(structure, tag, vecmath, njit(**_OPTS))
        lane_tick = pipeline.bind(structure, f"{tag}_lane", vecmath.CALLED, njit(**_OPTS))["tick"]
        for fn, opts in LOOPS:
            scope = {**g, "tick": lane_tick} if fn in _ONE_LANE else g
            g[fn.__name__] = njit(**opts)(pipeline.with_globals(fn, tag, **scope))
        ns = _BUILT[structure] = SimpleNamespace(**g)
    return ns


_PLAIN: dict[str, SimpleNamespace] = {}


def _known(structure: str) -> None:
    """``structure`` is one of ``REGISTRY`` (whose laws the loops are built from: imported here, at module level,
    so that ``sources`` and the cache key include every structure's module)."""
    if structure not in REGISTRY:
        raise KeyError(f"structure {structure!r}: allowed {', '.join(REGISTRY)}")


def plain_loops(structure: str) -> SimpleNamespace:
    """The one-lane loops of ``loops``, not compiled: the same functions bound the same way, run as plain Python
    (``prange`` is ``range`` there). They give the compiled loops' doubles bit for bit (no fast-math; ``vecmath``'s
    exp and sin are the same arithmetic) at ~40-50 k steps/s, 40x the live lane's 1 kHz: what the live lane runs
    until its compiled loops are on disk and loaded (``realtime.compiling``). Called with the coefficients as
    ``pipeline.Coefficients`` (floats; a numpy record's fields are slow to read from Python)."""
    ns = _PLAIN.get(structure)
    if ns is None:
        _known(structure)
        tag = f"{structure}_plain"
        g = pipeline.bind(structure, tag, vecmath)
        for fn, _ in LOOPS:
            if fn is not run_lanes and fn is not _block_run:
                g[fn.__name__] = pipeline.with_globals(fn, tag, **g)
        memo: dict[int, object] = {}
        ns = _PLAIN[structure] = SimpleNamespace(**{k: _plain(v, memo) for k, v in g.items()})
    return ns


def _plain(obj, memo: dict[int, object]):
    """``obj`` with no compiled code reachable from it: a numba dispatcher becomes its Python function; a function
    or module of this package whose globals reach a dispatcher becomes a copy whose globals are plain the same
    way (recursively; ``memo`` by id). Else ``obj`` itself. What ``plain_loops`` runs: pure Python, nothing to
    compile."""
    if id(obj) in memo:
        return memo[id(obj)]
    memo[id(obj)] = obj  # a cycle (a function that reaches itself) stops here
    if _hashable(obj) and obj in vecmath.PLAIN_INTRINSICS:
        out = vecmath.PLAIN_INTRINSICS[obj]
    elif isinstance(obj, numba.core.registry.CPUDispatcher):
        out = _plain(obj.py_func, memo)
    elif isinstance(obj, types.FunctionType) and (obj.__module__ or "wvc_sim").startswith("wvc_sim"):
        names = {n: _plain(obj.__globals__[n], memo) for n in _global_names(obj.__code__) if n in obj.__globals__}
        changed = {n: v for n, v in names.items() if v is not obj.__globals__[n]}
        out = obj
        if changed:
            out = types.FunctionType(obj.__code__, {**obj.__globals__, **changed}, obj.__name__, obj.__defaults__)
            out.__qualname__, out.__module__ = obj.__qualname__, obj.__module__
    elif isinstance(obj, types.ModuleType) and obj.__name__.startswith("wvc_sim"):
        attrs = {k: _plain(v, memo) for k, v in vars(obj).items() if not k.startswith("__")}
        changed = {k: v for k, v in attrs.items() if v is not getattr(obj, k)}
        out = SimpleNamespace(**{**vars(obj), **changed}) if changed else obj
    else:
        out = obj
    memo[id(obj)] = out
    return out


def _hashable(obj) -> bool:
    try:
        hash(obj)
    except TypeError:
        return False
    return True


def _global_names(code: types.CodeType) -> set[str]:
    """The global names a function's code (and the code nested in it) may read."""
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _global_names(const)
    return names


def on_disk(structure: str, batch: bool) -> bool:
    """Whether the disk cache has an index for the structure's one-lane loop (``advance``) or, with ``batch``, its
    batch loop (``run_lanes``): a guess of a cold cache (a stale entry is still recompiled when loaded)."""
    loop = getattr(loops(structure), "run_lanes" if batch else "advance")
    return os.path.exists(loop._cache._cache_file._index_path)


PLAIN_MAX_STEPS = 400_000
"""The longest one-lane run that steps as plain Python when its loops are not compiled yet (~10 s at ~40 k
steps/s; compiling a structure's one-lane loops takes 20-60 s here)."""


def compile_pays(structure: str, steps: int) -> bool:
    """Whether a one-lane run of ``steps`` steps should use the compiled loops: they are on disk (loaded in a
    fraction of a second), or the run is longer than ``PLAIN_MAX_STEPS``; else ``plain_loops`` finish it sooner."""
    return steps > PLAIN_MAX_STEPS or on_disk(structure, batch=False)


def say_if_cold(structures, say=None) -> None:
    """Tell ``say`` (if given) that the batch loops of ``structures`` compile first (those not on disk yet): a
    line before a batch job's first run on this machine, not a silent minute."""
    cold = [s for s in structures if not on_disk(s, batch=True)]
    if cold and say is not None:
        say(
            f"compiling the batch loops of {', '.join(cold)} for this machine first (once: seconds to a minute "
            "each, by machine; cached on disk for later runs) ..."
        )


def signatures() -> int:
    """How many compiled specialisations the loops of this process hold (grows by one per compilation or
    cache load): a test that nothing compiles on the real-time path compares it before and after."""
    return sum(
        len(getattr(ns, fn.__name__).signatures) for ns in _BUILT.values() for fn, opts in LOOPS if opts.get("cache")
    )
