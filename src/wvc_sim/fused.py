"""The scalar fast path: one lane's loop over the constant-delay channel, with ``pipeline.make_tick``'s tick and
its structure's two laws inlined into one generated function (an AST rewrite of their own source).

Why: in CPython most of a scalar step goes to calls, closure lookups and tuples, not to the ~60 float
operations of the physics. Inlining the tick and the laws, keeping the state in local variables and folding
the tick's constant switches (hand, contact, slave, port waves) roughly halves the cost of a step, and every
equation still has one source, its law. The rewrite keeps every float operation and its order, so a fused
lane equals stepping the tick bit for bit (``tests/test_fused.py``).

What the rewrite relies on (checked when a kernel is built; anything else raises ``TypeError``):
- the tick's first two statements unpack ``x`` into ``pipeline.STATE`` and ``rx`` into the six received
  packets, and it ends with ``return <STATE names>, <six sent-packet names>, row``, ``row`` a tuple of SIGNALS;
- a law is called once as ``a, b, ... = master(...)`` and is straight-line code ending in ``return <tuple>``;
- the only functions a law or the tick calls are the laws and the ``ops.SCALAR`` ones; ``max``, ``min`` and
  ``where`` become conditional expressions (``max(a, b)`` is ``b if b > a else a``, as the builtin), the
  others (``math`` functions, ``abs``) stay calls;
- free variables are plain numbers (bound into the kernel) or bools (``if flag:`` is folded).
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from collections.abc import Callable, Sequence

from . import ops
from .pipeline import STATE
from .signals import INDEX, NAMES

BLOWUP = 1e12
"""|f_md| past this counts as non-finite: the run has blown up (``simulate.divergence_reason``)."""

_CONDITIONAL = {ops.SCALAR.maximum: ">", ops.SCALAR.minimum: "<", ops.SCALAR.where: "where"}
_CACHE: dict[tuple, Callable] = {}


def _kind(value) -> str | None:
    """'>', '<' or 'where' for the ops.SCALAR max, min and where (rewritten as conditionals), else None."""
    return next((k for f, k in _CONDITIONAL.items() if f is value), None)


def _is_law(value) -> bool:
    """A Python function to inline (a structure law), not one of the conditionals."""
    return inspect.isfunction(value) and _kind(value) is None


def _free(fn: Callable) -> dict:
    return dict(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__ or ())))


def _tree(fn: Callable, prefix: str = "") -> list[tuple[Callable, str]]:
    """fn and the Python functions it calls through its free variables (the laws), with their name prefixes."""
    out = [(fn, prefix)]
    for name, value in _free(fn).items():
        if _is_law(value):
            out += _tree(value, f"{prefix}_{name}_")
    return out


class _Rewrite(ast.NodeTransformer):
    """Rename one function's locals and free variables with ``prefix``, fold its bool switches, turn
    max/min/where into conditional expressions and inline its calls of the laws."""

    def __init__(self, fn: Callable, prefix: str, temps: list[int]):
        self.fn, self.prefix, self.temps = fn, prefix, temps
        self.locals = set(fn.__code__.co_varnames)
        self.free = _free(fn)
        self.alias: dict[str, str] = {}  # a law's parameter or result that is the caller's variable itself

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id not in self.locals and node.id not in self.free:
            raise TypeError(f"{self.fn.__qualname__}: global name {node.id!r} cannot be inlined")
        return ast.Name(self.alias.get(node.id, self.prefix + node.id), node.ctx)

    def _flag(self, test: ast.expr) -> bool | None:
        """The value of an ``if`` test made of a bool free variable (or its ``not``), else None."""
        neg = isinstance(test, ast.UnaryOp) and isinstance(test.op, ast.Not)
        inner = test.operand if neg else test
        if isinstance(inner, ast.Name) and isinstance(self.free.get(inner.id), bool):
            return self.free[inner.id] != neg
        return None

    def visit_If(self, node: ast.If):
        flag = self._flag(node.test)
        if flag is None:
            return self.generic_visit(node)
        out: list[ast.stmt] = []
        for s in node.body if flag else node.orelse:
            r = self.visit(s)
            out.extend(r if isinstance(r, list) else [r])
        return out or [ast.Pass()]

    def _once(self, expr: ast.expr) -> tuple[ast.expr, ast.expr]:
        """(first use, later use) of a value evaluated once: the expression itself if it is a name or a
        constant, else a walrus into a fresh temporary."""
        if isinstance(expr, (ast.Name, ast.Constant)):
            return expr, expr
        self.temps[0] += 1
        t = f"_t{self.temps[0]}"
        return ast.NamedExpr(ast.Name(t, ast.Store()), expr), ast.Name(t, ast.Load())

    def visit_Call(self, node: ast.Call) -> ast.AST:
        func = node.func
        if not isinstance(func, ast.Name) or func.id not in self.free or node.keywords:
            raise TypeError(f"{self.fn.__qualname__}: call {ast.unparse(node)!r} cannot be inlined")
        value = self.free[func.id]
        kind = _kind(value)
        args = [self.visit(a) for a in node.args]
        if kind == "where":  # where(c, a, b) -> a if c else b
            return ast.IfExp(args[0], args[1], args[2])
        if kind is not None:  # max(a, b) -> b if b > a else a;  min(a, b) -> b if b < a else a (the builtins)
            b_first, b_again = self._once(args[1])
            a_first, a_again = self._once(args[0])
            return ast.IfExp(ast.Compare(b_first, [ast.Gt() if kind == ">" else ast.Lt()], [a_first]), b_again, a_again)
        return ast.Call(self.visit(func), args, [])

    def visit_Assign(self, node: ast.Assign):
        call = node.value
        law = self.free.get(call.func.id) if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) else None
        if _is_law(law):
            return self._inline(call.func.id, node)
        return self.generic_visit(node)

    def _inline(self, name: str, node: ast.Assign) -> list[ast.stmt]:
        """``a, b = law(x, y)`` -> the law's body, then ``a = ...; b = ...``. A parameter the law never assigns
        is the caller's variable itself; a law variable returned once into a caller variable that is not one of
        its arguments is that variable itself (no copies either way)."""
        law, target = self.free[name], node.targets[0]
        fdef = parse_function(law)
        *body, ret = fdef.body
        if not (
            isinstance(ret, ast.Return)
            and isinstance(ret.value, ast.Tuple)
            and isinstance(target, ast.Tuple)
            and len(ret.value.elts) == len(target.elts)
        ):
            raise TypeError(f"{law.__qualname__}: must end in 'return <tuple>' matching its call's targets")
        sub = _Rewrite(law, f"{self.prefix}_{name}_", self.temps)
        args = [self.visit(a) for a in node.value.args]
        targets = [self.visit(t) for t in target.elts]
        assigned = {n.id for s in body for n in ast.walk(s) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
        out: list[ast.stmt] = []
        for a, v in zip(fdef.args.args, args):
            if a.arg not in assigned and isinstance(v, ast.Name):
                sub.alias[a.arg] = v.id
            else:
                out.append(ast.Assign([ast.Name(sub.prefix + a.arg, ast.Store())], v))
        arg_names = {v.id for v in args if isinstance(v, ast.Name)}
        returned = [v.id for v in ret.value.elts if isinstance(v, ast.Name)]
        for t, v in zip(targets, ret.value.elts):
            if (
                isinstance(v, ast.Name)
                and isinstance(t, ast.Name)
                and v.id in assigned
                and returned.count(v.id) == 1
                and t.id not in arg_names
            ):
                sub.alias[v.id] = t.id
        for s in body:
            r = sub.visit(s)
            out.extend(r if isinstance(r, list) else [r])
        pairs = [(t, sub.visit(v)) for t, v in zip(targets, ret.value.elts)]
        pairs = [(t, v) for t, v in pairs if not (isinstance(v, ast.Name) and ast.unparse(t) == v.id)]
        written: set[str] = set()
        for t, v in pairs:
            if _reads(v) & written:  # a later value reads an earlier target: assign them all at once
                return out + [
                    ast.Assign(
                        [ast.Tuple([t for t, _ in pairs], ast.Store())], ast.Tuple([v for _, v in pairs], ast.Load())
                    )
                ]
            written |= _writes(t)
        return out + [ast.Assign([t], v) for t, v in pairs]


def _reads(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


def _writes(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}


def _prune(stmts: list[ast.stmt], live: set[str]) -> list[ast.stmt]:
    """Drop ``pass`` and every assignment whose names are all dead (not read later, not in ``live`` at the
    end): backward liveness over straight-line code, whose calls (math functions) have no side effects."""
    out: list[ast.stmt] = []
    live = set(live)
    for s in reversed(stmts):
        if isinstance(s, ast.Pass):
            continue
        if isinstance(s, ast.Assign):
            defs = set().union(*(_writes(t) for t in s.targets))
            if not defs & live:
                continue
            live = (live - defs) | _reads(s.value)
        else:
            live |= _reads(s)
        out.append(s)
    return out[::-1]


def parse_function(fn: Callable) -> ast.FunctionDef:
    """The AST of a (possibly nested) function, its docstring dropped."""
    fdef = ast.parse(textwrap.dedent(inspect.getsource(fn))).body[0]
    body = fdef.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        fdef.body = body[1:]
    return fdef


def _names(node: ast.expr, what: str) -> list[str]:
    if not (isinstance(node, ast.Tuple) and all(isinstance(e, ast.Name) for e in node.elts)):
        raise TypeError(f"tick: {what} must be a tuple of names, got {ast.unparse(node)!r}")
    return [e.id for e in node.elts]


_LOOP = """
def _factory({consts}):
    def _advance(_n, _k, _st, _rings, _k0, _f_ext, _append, _pack, {defaults}):
        {state}, = _st
        _f1, _f2, _b1, _b2, _hm, _hs = _rings
        _nf, _nb, _nr = len(_f1), len(_b1), len(_hm)
        _n_ext = len(_f_ext) if _f_ext is not None else 0
        _j = _k - _k0
        _i_f, _i_b, _i_r = _j % _nf, _j % _nb, _j % _nr
        _done = 0
        _bad = False
        _row = None
        {f_ext} = 0.0
        while _done < _n:
            {t} = _k * _dt
            {f_ext_line}
            {rx_line}
            # --- tick ---
            {tx_line}
            if _append is not None:
                _append(_row if _pack is None else _pack(*_row))
            _k += 1
            _done += 1
            _i_f += 1
            _i_b += 1
            _i_r += 1
            if _i_f == _nf:
                _i_f = 0
            if _i_b == _nb:
                _i_b = 0
            if _i_r == _nr:
                _i_r = 0
            if not (-_limit <= {fs} <= _limit and -_BLOWUP < {fmd} < _BLOWUP):
                _bad = True
                break
        return _done, _k, ({state},), _row, _bad
    return _advance
"""


def _generate(tick: Callable, signals: tuple[str, ...], f_ext: bool, params: list[str]) -> Callable:
    """Compile the fused loop of ``tick``: ``_factory(*params, _dt, _limit, _BLOWUP) -> advance``."""
    fdef = parse_function(tick)
    x_arg, rx_arg, t_arg, f_arg = (a.arg for a in fdef.args.args)
    head = fdef.body[:2]
    if not (
        len(fdef.body) > 3
        and all(isinstance(s, ast.Assign) for s in head)
        and [ast.unparse(s.value) for s in head] == [x_arg, rx_arg]
        and _names(head[0].targets[0], "the state unpacking") == list(STATE)
    ):
        raise TypeError("tick: must begin by unpacking x into pipeline.STATE and rx into the received packets")
    _unpack_x, unpack_rx, *body, ret = fdef.body
    state = list(STATE)
    rx = _names(unpack_rx.targets[0], "the received packets")
    if not (isinstance(ret, ast.Return) and isinstance(ret.value, ast.Tuple) and len(ret.value.elts) == 3):
        raise TypeError("tick: must end in 'return state, sent, row'")
    ret_state, ret_tx, ret_row = ret.value.elts
    if _names(ret_state, "the returned state") != state or not isinstance(ret_row, ast.Name):
        raise TypeError("tick: must return the state in pipeline.STATE order, and its row by name")
    tx = _names(ret_tx, "the sent packets")
    rw = _Rewrite(tick, "", [0])
    stmts: list[ast.stmt] = []
    row_names, pick, after_row = None, [], set()
    for s in body:
        r = rw.visit(s)
        for s2 in r if isinstance(r, list) else [r]:
            if isinstance(s2, ast.Assign) and ast.unparse(s2.targets[0]) == ret_row.id:
                row_names = _names(s2.value, "row")  # built where the tick builds it, of the chosen signals
                pick = [row_names[INDEX[s]] for s in signals if s in INDEX]
                s2 = ast.Assign(
                    [ast.Name("_row", ast.Store())], ast.Tuple([ast.Name(n, ast.Load()) for n in pick], ast.Load())
                )
            elif row_names is not None:
                after_row |= _writes(s2)
            stmts.append(s2)
    if row_names is None or len(row_names) != len(NAMES) or len(pick) != len(signals):
        raise TypeError("tick: must assign its row, one name per SIGNALS entry, before returning it")
    fs, fmd = row_names[INDEX["f_s"]], row_names[INDEX["f_md"]]
    if {fs, fmd} & after_row:
        raise TypeError("tick: f_s and f_md must not change after the row is built (the divergence check reads them)")
    stmts = _prune(stmts, {*state, *tx, "_row", fs, fmd})
    # Channel slots: skip the write of a packet that is the received one unchanged (a history the law keeps) or
    # always 0.0 (a slot the structure does not use: its ring stays all zeros from the channel's restart), and
    # the read of a packet nobody uses.
    assigned = set().union(*(_writes(s) for s in stmts))
    reads = set().union(*(_reads(s) for s in stmts))
    zero = {
        s.targets[0].id
        for s in stmts
        if isinstance(s, ast.Assign)
        and isinstance(s.targets[0], ast.Name)
        and isinstance(s.value, ast.Constant)
        and s.value.value == 0.0
    }
    zero = {n for n in zero if sum(n in _writes(s) for s in stmts) == 1}
    write = [i for i in range(6) if not ((tx[i] == rx[i] and rx[i] not in assigned) or tx[i] in zero)]
    read = [i for i in range(6) if rx[i] in reads or (i in write and tx[i] == rx[i])]
    slot = ("_f1[_i_f]", "_f2[_i_f]", "_b1[_i_b]", "_b2[_i_b]", "_hm[_i_r]", "_hs[_i_r]")
    src = _LOOP.format(
        consts=", ".join([*params, "_dt", "_limit", "_BLOWUP"]),
        defaults=", ".join(f"{n}={n}" for n in [*params, "_dt", "_limit", "_BLOWUP"]),
        state=", ".join(state),
        t=t_arg,
        f_ext=f_arg,
        f_ext_line=f"{f_arg} = _f_ext[_k] if _k < _n_ext else (_f_ext[-1] if _n_ext else 0.0)" if f_ext else "pass",
        rx_line="; ".join(f"{rx[i]} = {slot[i]}" for i in read) or "pass",
        tx_line="; ".join(f"{slot[i]} = {tx[i]}" for i in write) or "pass",
        fs=fs,
        fmd=fmd,
    )
    marker = " " * 12 + "# --- tick ---"
    code = ast.unparse(ast.fix_missing_locations(ast.Module(stmts, [])))
    src = src.replace(marker, textwrap.indent(code, " " * 12))
    ns: dict = {}
    exec(compile(src, f"<fused {tick.__qualname__}>", "exec"), ns)
    factory = ns["_factory"]
    factory.source = src
    return factory


def build(tick: Callable, dt: float, limit: float, signals: Sequence[str] = NAMES, f_ext: bool = False) -> Callable:
    """The fused loop of ``tick`` (``pipeline.make_tick`` over ``ops.SCALAR``), its rows holding ``signals``.

    Returns ``advance(n, k, x, rings, k0, f_ext, append, pack) -> (done, k, x, last_row, diverged)``: up to n
    steps from step k with state x over the six FIFO rings (index origin k0), calling ``append(row)`` per step
    if given (``append(pack(*row))`` if ``pack`` is given too, e.g. a ``struct`` packer), and stopping after a
    step whose |f_s| passes ``limit`` or f_md is not finite (``diverged`` True).
    The operator's tabulated force ``f_ext`` (a list) is read only if ``f_ext`` is set here (else it is 0).
    Compiled once per tick, laws, switch settings and f_ext; the numbers are bound per call of ``build``."""
    tree = _tree(tick)
    flags, bound = [], {}
    for fn, prefix in tree:
        for name, value in _free(fn).items():
            if isinstance(value, bool):
                flags.append(value)
            elif not any(value is f for f, _ in tree):
                bound[prefix + name] = value
    signals = tuple(signals)
    key = (tuple(fn.__code__ for fn, _ in tree), tuple(flags), signals, f_ext)
    factory = _CACHE.get(key)
    if factory is None:
        factory = _CACHE[key] = _generate(tick, signals, f_ext, sorted(bound))
    return factory(**bound, _dt=dt, _limit=limit, _BLOWUP=BLOWUP)
