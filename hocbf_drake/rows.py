"""The rows of the HOCBF-CLF QP at one state: the seam between models and the controller.

At each sample the controller needs, for every HOCBF, the row of eq. (18)
`a . u + c >= 0` and the chain psi_0..psi_{m-1} (eq. 10), and for every CLF
its relaxed row `a . u + c <= delta`. A model's `row_source(hocbfs, clfs)`
returns an object that computes them at `(x, t, parameters, class-K
parameters)` as a `RowValues`; the controller does not care how:

- `SymbolicRows` (a ControlAffineModel): one straight-line Python function
  compiled once from the symbolic chain of every row;
- `hocbf_drake.multibody.numeric.PlantRows` (a MultibodyPlant's numeric
  model): the plant's own mass matrix, forces and kinematics at x.
"""

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.symbolic import Variable

from hocbf_drake.compile import FunctionBuilder, as_expression
from hocbf_drake.robust_symbolic import box_vertices, state_error_weights, symbolic_model_errors

__all__ = ["RowSource", "RowValues", "SymbolicRows"]

class RowLayout:
    """Where each quantity sits in the flat `values` of a RowValues: one slice each.

    In this order: the unit-norm rows G ((nr + nc) x (q + nc), row-major),
    their bounds h, every psi, the enabled values, barrier_a (nr x q,
    row-major), barrier_c, the extra values, and, with a model error
    (hocbf_drake.robust), each row's model-error margin (nr) and the cone
    data (`cone_dims`: per barrier the coefficients of the cone variables
    t_k, nb x K row-major; then per cone k its E_k (d_k x q, row-major) and
    e_k, `t_k >= |E_k u + e_k|`), the terms of a point mass of unknown mass
    (with `mass=True`, flagged `point_mass`: k, 3 values, then G, nr x 3 x q
    row-major, then g0, nr x 3; hocbf_drake.robust.payload_mass_terms), and,
    with a `row_owner`, each HOCBF's nominal row (a: nb x q row-major, then c:
    nb).

    nr, the number of HOCBF rows of the QP, is nb (one row per HOCBF)
    unless `row_owner` gives the HOCBF (index) of each row: several rows
    for one HOCBF (the vertices of a ParameterBox), each HOCBF's rows
    contiguous.
    """

    _BLOCKS = ("rows", "bounds", "psi", "enabled", "barrier_a", "barrier_c", "extra",
               "model_error", "cones", "mass", "nominal")
    # the slice of each block, set in __init__
    rows: slice
    bounds: slice
    psi: slice
    enabled: slice
    barrier_a: slice
    barrier_c: slice
    extra: slice
    model_error: slice
    cones: slice
    mass: slice
    nominal: slice

    def __init__(self, *, num_barriers, num_clfs, num_controls, num_psi, num_enabled,
                 num_extra=0, model_error=False, cone_dims=(), mass=False,
                 row_owner=None):
        nb, nc, q = int(num_barriers), int(num_clfs), int(num_controls)
        owner = None if row_owner is None else np.asarray(row_owner, dtype=int)
        self.row_owner = owner
        nr = nb if owner is None else owner.size
        self.num_barriers, self.num_rows = nb, nr
        self.shape = (nr + nc, q + nc)
        self.a_shape = (nr, q)
        self.cone_dims = tuple(int(d) for d in cone_dims)
        self.point_mass = bool(mass)
        cones = nr * len(self.cone_dims) + sum(d * (q + 1) for d in self.cone_dims)
        sizes = ((nr + nc) * (q + nc), nr + nc, num_psi, num_enabled, nr * q, nr, num_extra,
                 nr if model_error or cone_dims or mass else 0, cones,
                 3 + nr * 3 * (q + 1) if mass else 0,
                 0 if row_owner is None else nb * (q + 1))
        start = 0
        for name, size in zip(self._BLOCKS, sizes, strict=True):
            setattr(self, name, slice(start, start + int(size)))
            start += int(size)
        self.size = start


class RowValues:
    """Every row of the QP at one state, and the chains behind them.

    `values` holds them all, one flat sequence of floats in the blocks of
    `layout` (a RowLayout): the controller's hot path reads those slices as
    they are. The attributes below are arrays made from them at each access.

    Attributes:
        G: the unit-norm QP rows, (nb + nc) x (q + nc) over z = (u, delta):
            HOCBF rows `a u / |a| >= -c / |a|`, then CLF rows
            `(delta - a u) / n >= c / n`, `n = sqrt(|a|^2 + 1)`.
        h: their right-hand sides.
        psi: every HOCBF's psi_0..psi_{m-1}, barrier after barrier.
        enabled: the value of each switchable row's `enabled` expression
            (the row applies where it is > 0.5).
        barrier_a: nr x q, the u coefficients of the HOCBF rows as derived.
        barrier_c: nr, their constant parts (tightened by the model-error
            margin, where there is one: the rows as the QP takes them).
        extra: the source's extra diagnostics values (`extra_names`).
        model_error: nr, each row's model-error margin at this state (the
            part that does not depend on u; empty without a model error).
        nominal: (a, c) of each HOCBF's nominal row, nb x q and nb (the
            model's own row, before any model error; with a row_owner only).
    """

    __slots__ = ("layout", "values")

    def __init__(self, values, layout):
        self.values = values
        self.layout = layout

    @classmethod
    def from_arrays(cls, layout, *, G, h, psi, enabled, barrier_a, barrier_c, extra=(),
                    model_error=(), cones=(), mass=(), nominal=()):
        """The RowValues of these arrays (in the blocks of layout)."""
        values = []
        for block in (G, h, psi, enabled, barrier_a, barrier_c, extra, model_error, cones,
                      mass, nominal):
            values += np.ravel(block).tolist()
        return cls(values, layout)

    def _array(self, block):
        return np.array(self.values[getattr(self.layout, block)], dtype=float)

    @property
    def G(self):
        return self._array("rows").reshape(self.layout.shape)

    @property
    def h(self):
        return self._array("bounds")

    @property
    def psi(self):
        return self._array("psi")

    @property
    def enabled(self):
        return self._array("enabled")

    @property
    def barrier_a(self):
        return self._array("barrier_a").reshape(self.layout.a_shape)

    @property
    def barrier_c(self):
        return self._array("barrier_c")

    @property
    def extra(self):
        return self._array("extra")

    @property
    def model_error(self):
        return self._array("model_error")

    @property
    def nominal(self):
        values = self._array("nominal")
        nb, q = self.layout.num_barriers, self.layout.a_shape[1]
        return values[:nb * q].reshape(nb, q), values[nb * q:]

    def cones(self):
        """(coef (nb x K), [(E_k, e_k)]) of the cone data (see RowLayout)."""
        layout = self.layout
        values = self._array("cones")
        nb, q = layout.a_shape  # one row per barrier where there are cones
        K = len(layout.cone_dims)
        coef = values[:nb * K].reshape(nb, K)
        start, cones = nb * K, []
        for d in layout.cone_dims:
            E = values[start:start + d * q].reshape(d, q)
            e = values[start + d * q:start + d * (q + 1)]
            cones.append((E, e))
            start += d * (q + 1)
        return coef, cones

    def mass(self):
        """(k (3), G (nr x 3 x q), g0 (nr x 3)) of a point mass's terms (see RowLayout)."""
        values = self._array("mass")
        nr, q = self.layout.a_shape
        return values[:3], values[3:3 + nr * 3 * q].reshape(nr, 3, q), values[
            3 + nr * 3 * q:].reshape(nr, 3)


class SymbolicRows:
    """The rows of a symbolic ControlAffineModel, compiled into one function.

    Shared subexpressions are computed once for all rows; the unit-norm
    scaling is written inline in plain float arithmetic. With a model error
    (hocbf_drake.robust_symbolic) the same function writes the robust rows:
    each tightened by its margin, and one row per vertex of a ParameterBox.

    Attributes:
        psi_owner: the HOCBF (index) each entry of `psi` belongs to.
        switchable: the HOCBFs (indices) with an `enabled` expression.
        row_owner: the HOCBF (index) of each QP row, or None (one row per
            HOCBF); also `layout.row_owner`.
        row_labels: per QP row, "" or the vertex it stands for (messages).
        extra_names: none (the names of a source's extra diagnostics values).
        abstract_inputs: none ({port name: model value} of the abstract
            inputs a source reads, which the controller declares).
        vector_inputs: none ({port name: size} of the vector inputs it reads).
    """

    extra_names: Sequence[str] = ()
    abstract_inputs: Mapping[str, AbstractValue] = {}
    vector_inputs: Mapping[str, int] = {}

    def __init__(self, model, hocbfs, clfs, model_error=()):
        # [t] per call if f, g or b use t
        self._time: list[float] | None = [] if model.time is None else None
        (self._function, self.layout, self.psi_owner, self.switchable,
         self.row_labels) = _compile_rows(model, hocbfs, clfs, list(model_error))
        self.row_owner = self.layout.row_owner

    def __call__(self, x, t, theta, k, inputs=None):
        try:
            values = self._function(x.tolist(), [t] if self._time is None else self._time,
                                    theta.tolist(), k.tolist())
        except (OverflowError, ZeroDivisionError):  # a huge input: no finite row
            values = (np.nan,) * self.layout.size
        return RowValues(values, self.layout)


class RowSource(Protocol):
    """What a model's `row_source` returns (SymbolicRows; the plant's PlantRows, PlantArrayRows).

    Called with the state, time, flat parameters and flat class-K parameters
    (and the controller's abstract input values), it returns every row.
    """

    @property
    def layout(self) -> RowLayout: ...
    @property
    def psi_owner(self) -> Any: ...  # a sequence or array of HOCBF indices
    @property
    def switchable(self) -> Any: ...
    @property
    def row_owner(self) -> np.ndarray | None: ...
    @property
    def row_labels(self) -> Sequence[str]: ...
    @property
    def extra_names(self) -> Sequence[str]: ...
    @property
    def abstract_inputs(self) -> Mapping[str, AbstractValue]: ...
    @property
    def vector_inputs(self) -> Mapping[str, int]: ...

    def __call__(self, x: np.ndarray, t: float, theta: np.ndarray, k: np.ndarray,
                 inputs: Mapping[str, Any] | None = None) -> "RowValues":
        """Every row at (x, t) with the parameters theta and class-K parameters k."""
        ...


def _compile_rows(model, hocbfs, clfs, model_error):
    """One compiled function for every row (shared subexpressions), its RowLayout,
    the owner of each psi, the switchable HOCBFs and the label of each row.

    Besides psi, a and c, it writes the rows as the QP takes them, scaled to
    unit norm in u (HOCBF: `(a u + c) / |a| >= 0`; CLF: `(delta - a u - c) / n
    >= 0`, n = sqrt(|a|^2 + 1)), in plain float arithmetic, and returns every
    value in the blocks of the layout. With a model error each HOCBF row is
    `a . u + c - mu >= 0` (mu: the additive margin), written once per vertex
    of the parameters it uses in a ParameterBox.
    """
    additive, box = symbolic_model_errors(model, model_error) if model_error else ([], {})
    nc = len(clfs)
    num_class_k = sum(h.class_k_defaults.size for h in hocbfs)
    k_vars = [Variable(f"k{i}") for i in range(num_class_k)]
    builder = FunctionBuilder("rows", [*model.argument_groups(), k_vars])
    k_names = builder.compute([as_expression(v) for v in k_vars])
    rows, bounds, psi, owner, enabled, switchable, ba, bc = ([] for _ in range(8))
    margins, row_owner, labels, nominal_a, nominal_c = ([] for _ in range(5))
    offset = 0
    for i, h in enumerate(hocbfs):
        size = h.class_k_defaults.size
        out = h.emit_row(builder, k_names[offset:offset + size])  # psi..., c, a...
        offset += size
        m = h.relative_degree
        c, a = out[m], out[m + 1:]
        psi += out[:m]
        owner += [i] * m
        nominal_a += a
        nominal_c.append(c)
        mu = _additive_margin(builder, h, additive) if additive else None
        for label, c_r, a_r in _vertex_rows(builder, h, box, c, a):
            if mu is not None:
                c_r = builder.line(f"{c_r} - {mu}")  # the robust row: a . u + c - mu >= 0
            margins.append(mu or "0.0")
            row_owner.append(i)
            labels.append(label)
            bc.append(c_r)
            ba += a_r
            norm, entries = _unit(builder, a_r, clf=False)
            rows += entries + ["0.0"] * nc
            bounds.append(builder.line(f"-{c_r}" if norm == "1.0" else f"-{c_r} / {norm}"))
        if h.enabled is not None:
            switchable.append(i)
            enabled += builder.compute([h.enabled])
    for j, clf in enumerate(clfs):
        _, c, *a = clf.emit_row(builder)  # V, c, a...
        norm, entries = _unit(builder, a, clf=True)
        slack = ["0.0"] * nc
        slack[j] = builder.line(f"1.0 / {norm}")
        rows += entries + slack
        bounds.append(builder.line(f"{c} / {norm}"))
    owned = any(labels)  # rows at a box's vertices: (maybe) several rows for one HOCBF
    layout = RowLayout(num_barriers=len(hocbfs), num_clfs=nc, num_controls=model.num_controls,
                       num_psi=len(psi), num_enabled=len(enabled),
                       model_error=bool(model_error), row_owner=row_owner if owned else None)
    results = rows + bounds + psi + enabled + ba + bc + (margins if model_error else [])
    function = builder.build(results + (nominal_a + nominal_c if owned else []))
    return (function, layout, np.array(owner, dtype=int), np.array(switchable, dtype=int),
            labels)


def _additive_margin(builder, hocbf, additive):
    """The source name (or literal) of `sum over errors of sum_j |w_j| D_j` (|w|_2 D)."""
    terms, constant = [], 0.0
    for bound, norm in additive:
        w = builder.compute(state_error_weights(hocbf, bound, norm))  # d psi_{m-1} / dx
        literal = _constants(w)
        if norm == "2":
            if literal is not None:
                constant += math.sqrt(sum(v * v for v in literal)) * float(bound[0])
            else:
                terms.append(f"({' + '.join(f'{x} * {x}' for x in w)}) ** 0.5 * "
                             f"{float(bound[0])!r}")  # |w|_2 D
            continue
        for x, d in zip(w, bound.tolist(), strict=True):
            if d == 0.0 or x == "0.0":
                continue
            if _constants([x]) is not None:
                constant += abs(float(x)) * d
            else:
                terms.append(f"abs({x}) * {d!r}")  # sum_j |w_j| D_j
    if not terms:
        return repr(constant)
    return builder.line(" + ".join(terms + ([repr(constant)] if constant else [])))


def _vertex_rows(builder, hocbf, box, c, a):
    """[(label, c, a)] as source names: the row itself, or one per vertex of the box."""
    vertices = box_vertices(hocbf, box) if box else None
    if vertices is None:
        return [("", c, a)]
    out = []
    for vertex, c_v, a_v in vertices:
        names = builder.compute([c_v, *a_v])
        label = "the parameter-box vertex {" + ", ".join(
            f"{p}: {value!r}" for p, value in vertex.items()) + "}"
        out.append((label, names[0], names[1:]))
    return out


def _unit(builder, a, *, clf):
    """The norm of a row's u part a and its entries scaled by it, as source.

    HOCBF rows: `a / |a|` (|a| = 1 where a = 0); CLF rows: `-a / n`, n =
    sqrt(|a|^2 + 1). Literal entries are folded: a row of constants (a
    speed limit, say) is scaled here, a literal zero stays 0.0.
    """
    sign = "-" if clf else ""
    constant = _constants(a)
    if constant is not None:
        norm = math.sqrt(sum(v * v for v in constant) + (1.0 if clf else 0.0)) or 1.0
        return repr(norm), [repr((-v if clf else v) / norm) for v in constant]
    terms = [f"{x} * {x}" for x in a if x != "0.0"] + (["1.0"] if clf else [])
    norm = builder.line(f"({' + '.join(terms)}) ** 0.5" + ("" if clf else " or 1.0"))
    return norm, ["0.0" if x == "0.0" else builder.line(f"{sign}{x} / {norm}") for x in a]


def _constants(names):
    """The floats of source names that are all literals, or None."""
    try:
        return [float(name) for name in names]
    except ValueError:
        return None
