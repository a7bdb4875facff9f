"""Generate ``ams_common/generated_dynamics.py``: M(q), C q̇ + G and q̈ as flat scalar code.

    python -m tools.codegen_dynamics [--output FILE] [--no-format] [--verify]

The compiled kernels of :mod:`ams_common.rigid_body` build M(q) and the bias h = C(q, q̇) q̇ + G
from Jacobians and Newton–Euler velocity products; they allocate dozens of small arrays per
call, and that, not arithmetic, is what they cost. This tool derives the same equations of
motion symbolically (sympy) and prints them as straight-line scalar Python that numba compiles
without a single temporary array.

Derivation (docs/conventions.md, docs/model.md — the model of ``rigid_body.py``)
--------------------------------------------------------------------------
q = [X Y Z φ θ ψ ζ₁ ζ₂], R = Rz(ψ) Ry(θ) Rx(φ) (body B to world W, z up). The body angular
velocity ω_b (in B) is *derived* here, as the vee of Rᵀ Ṙ, and checked against W(Φ) Φ̇.

Three rigid bodies: the quadrotor (mass m_b, COM at the origin of B, inertia
diag(Ixx, Iyy, Izz) in B) and two thin-rod links. Both joint axes are along −y_B, link i points
along d_i = (sin ϑ_i, 0, −cos ϑ_i) in B with ϑ₁ = ζ₁, ϑ₂ = ζ₁ + ζ₂ the absolute link angles,
its COM at mid-length:

    r₁ = r₀ + ½ L₁ d₁,          r₂ = r₀ + L₁ d₁ + ½ L₂ d₂          (in B, r₀ the arm base)

A point fixed at r(ζ) in B moves with world velocity ṗ + R u, u = ω_b × r + ṙ (in B), so its
squared speed is |ṗ|² + 2 ṗ·(R u) + |u|² (R orthogonal — written so, sympy needs not discover
RᵀR = 1). Link i turns at ω_i = ω_b + a ϑ̇_i (in B, a = −e_y). The kinetic energy is

    T = ½ m_b |ṗ|² + ½ ω_bᵀ diag(Ixx, Iyy, Izz) ω_b
        + Σ_i ½ m_i (|ṗ|² + 2 ṗ·(R u_i) + |u_i|²) + ½ [I_i (|ω_i|² − (d_i·ω_i)²) + I_ax (d_i·ω_i)²]

(the thin rod's inertia I_i (1 − d dᵀ) + I_ax d dᵀ, rotation invariant, so the quadratic form is
the same in B and W), and the potential U = g [m_b Z + Σ_i m_i (Z + e₃ᵀ R r_i)].

With the generalized momentum p = ∂T/∂q̇ = M q̇ (T is a quadratic form in q̇), the
Euler–Lagrange equations d/dt ∂T/∂q̇ − ∂T/∂q + ∂U/∂q = τ give

    M_ik = ∂p_i/∂q̇_k,        h_i = Σ_k (∂p_i/∂q_k) q̇_k − ∂T/∂q_i + ∂U/∂q_i,        G_i = ∂U/∂q_i

which is M q̈ + h = τ with h = C q̇ + G. Differentiated literally, this h carries terms in ṗ
that cancel only through sin² + cos² = 1, which sympy does not see (≈ 10⁴ operations after
CSE). :func:`derive_equations` therefore evaluates the same equations in Kane's form — the
inertia forces of the bodies projected on their partial velocities, all in B, where R is left
only in the translational rows — which is exactly what the Lagrange equations of T and U are
(≈ 800 operations for M and h together). ``--verify`` derives both forms and compares them at
random states and parameters (they agree to ~1e-15). The bias vector is unique, so it also
equals the Newton–Euler projection of ``rigid_body.mass_matrix_and_bias``; the tests check
that to rounding. Every parameter stays a symbol, read at run time from the packed vector
``c`` by the indices of ``rigid_body.PARAM_FIELDS``, so any ``VehicleParams`` works.

Code generation: sin/cos of φ, θ, ψ, ζ₁ and ζ₁ + ζ₂ become precomputed locals; one
common-subexpression elimination (``sympy.cse``) runs over the upper triangle of M (it is
symmetric: the lower triangle is mirrored) and all of h at once; integer powers are printed as
products. ``forward_dynamics_into`` keeps M and h in local scalars and solves M q̈ = τ − h by a
Cholesky factorization unrolled with M's structural zeros skipped (the 3×3 translational block
is (m_b + m₁ + m₂) 1). The result is formatted with ``ruff format`` when ruff is installed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import sympy as sp
from sympy.printing.str import StrPrinter

from ams_common.cli import CliParser
from ams_common.rigid_body import PARAM_FIELDS

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUTPUT = REPO / "ams_common" / "generated_dynamics.py"
N = 8
LINE = 100  # ruff line-length (pyproject.toml)

Q_NAMES = ("X", "Y", "Z", "phi", "theta", "psi", "zeta1", "zeta2")
QD_NAMES = tuple("d" + n for n in Q_NAMES)


@dataclass(frozen=True)
class Body:
    """One rigid body, all vectors in B: COM offset r from the origin of B and its velocity
    u = ω_b × r + ṙ relative to the translating origin, angular velocity Ω, inertia I about the
    COM."""

    m: sp.Expr
    r: sp.Matrix
    u: sp.Matrix
    Omega: sp.Matrix
    inertia: sp.Matrix


@dataclass(frozen=True)
class Model:
    """The symbols, R, ω_b, the three bodies and the two energies of the Lagrangian."""

    q: tuple[sp.Symbol, ...]
    qd: tuple[sp.Symbol, ...]
    params: dict[str, sp.Symbol]
    R: sp.Matrix
    w_b: sp.Matrix
    bodies: tuple[Body, ...]
    T: sp.Expr  # kinetic energy
    U: sp.Expr  # potential energy
    trig: dict[sp.Expr, sp.Symbol]  # sin/cos atoms -> the locals they are computed into


@dataclass(frozen=True)
class Equations:
    """M's upper triangle (i ≤ k), h = C q̇ + G and G, as sympy expressions."""

    M_upper: dict[tuple[int, int], sp.Expr]
    h: list[sp.Expr]
    G: list[sp.Expr]


def _vee(S: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([S[2, 1], S[0, 2], S[1, 0]])


def derive_model() -> Model:
    """The three bodies and the Lagrangian (see the module docstring)."""
    q = sp.symbols(" ".join(Q_NAMES), real=True)
    qd = sp.symbols(" ".join(QD_NAMES), real=True)
    params = {name: sp.Symbol(name, real=True) for name in PARAM_FIELDS}
    P = params
    _, _, Z, phi, theta, psi, zeta1, zeta2 = q
    dphi, dtheta, dpsi, dzeta1, dzeta2 = qd[3:]

    cf, sf = sp.cos(phi), sp.sin(phi)
    ct, st = sp.cos(theta), sp.sin(theta)
    cp, sp_ = sp.cos(psi), sp.sin(psi)
    Rx = sp.Matrix([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    Ry = sp.Matrix([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    Rz = sp.Matrix([[cp, -sp_, 0], [sp_, cp, 0], [0, 0, 1]])
    R = Rz * Ry * Rx

    # ω_b = vee(Rᵀ Ṙ), derived, then checked against W(Φ) Φ̇ of errata 4.
    rates = sp.Matrix([dphi, dtheta, dpsi])
    Rdot = sp.zeros(3, 3)
    for angle, rate in zip((phi, theta, psi), rates, strict=True):
        Rdot += R.diff(angle) * rate
    w_b = _vee((R.T * Rdot).applyfunc(lambda e: sp.trigsimp(sp.expand(e))))
    W = sp.Matrix([[1, 0, -st], [0, cf, sf * ct], [0, -sf, cf * ct]])
    if sp.simplify(w_b - W * rates) != sp.zeros(3, 1):
        raise AssertionError("derived body rate disagrees with W(Φ) Φ̇")
    w_b = W * rates  # the compact form of the same vector

    a = sp.Matrix([0, -1, 0])  # joint axes, −y_B
    r0 = sp.Matrix([P["r0x"], P["r0y"], P["r0z"]])
    vartheta = (zeta1, zeta1 + zeta2)  # absolute link angles
    dvartheta = (dzeta1, dzeta1 + dzeta2)
    d = [sp.Matrix([sp.sin(t), 0, -sp.cos(t)]) for t in vartheta]
    r_links = (r0 + P["L1"] / 2 * d[0], r0 + P["L1"] * d[0] + P["L2"] / 2 * d[1])

    bodies = [
        Body(
            m=P["m_b"],
            r=sp.zeros(3, 1),
            u=sp.zeros(3, 1),
            Omega=w_b,
            inertia=sp.diag(P["Ixx"], P["Iyy"], P["Izz"]),
        )
    ]
    for i, (m, Ip) in enumerate(((P["m1"], P["I1"]), (P["m2"], P["I2"]))):
        r = r_links[i]
        r_dot = r.diff(zeta1) * dzeta1 + r.diff(zeta2) * dzeta2
        dd = d[i] * d[i].T
        bodies.append(
            Body(
                m=m,
                r=r,
                u=w_b.cross(r) + r_dot,
                Omega=w_b + a * dvartheta[i],
                # a thin rod: I_perp across, I_axial along its own axis
                inertia=Ip * (sp.eye(3) - dd) + P["I_axial"] * dd,
            )
        )

    # The Lagrangian. World velocity of a COM: ṗ + R u, |·|² = |ṗ|² + 2 ṗ·(R u) + |u|².
    pd = sp.Matrix(qd[0:3])
    T = sp.Integer(0)
    U = sp.Integer(0)
    for body in bodies:
        v2 = pd.dot(pd) + 2 * pd.dot(R * body.u) + body.u.dot(body.u)
        T += body.m / 2 * v2 + (body.Omega.T * body.inertia * body.Omega)[0, 0] / 2
        U += body.m * (Z + R[2, :].dot(body.r))
    U = P["g"] * U

    trig: dict[sp.Expr, sp.Symbol] = {}
    for name, angle in (
        ("phi", phi), ("theta", theta), ("psi", psi), ("z1", zeta1), ("z12", zeta1 + zeta2),
    ):  # fmt: skip
        trig[sp.sin(angle)] = sp.Symbol("s_" + name, real=True)
        trig[sp.cos(angle)] = sp.Symbol("c_" + name, real=True)
    return Model(q=q, qd=qd, params=params, R=R, w_b=w_b, bodies=tuple(bodies), T=T, U=U, trig=trig)


def _time_derivative_at_rest(expr: sp.Matrix, model: Model) -> sp.Matrix:
    """d/dt of an expression in (q, q̇) at q̈ = 0: Σ_k ∂/∂q_k q̇_k."""
    out = sp.zeros(*expr.shape)
    for qk, qdk in zip(model.q, model.qd, strict=True):
        out += expr.diff(qk) * qdk
    return out


def derive_equations(model: Model) -> Equations:
    """M, h and G by projecting the bodies' inertia forces on their partial velocities.

    This is the Euler–Lagrange equation of ``model.T``, ``model.U`` in Kane's form, evaluated
    in B, where no rotation by R is left except for the translational rows: with the COM
    velocity ṗ + R u_j, the partial velocity of q̇_k (k ≥ 3) is R ∂u_j/∂q̇_k, and

        a_j⁰ = R (d/dt|₀ u_j + ω_b × u_j),      α_j⁰ = R (d/dt|₀ Ω_j + ω_b × Ω_j)

    (transport theorem: B turns at ω_b; d/dt|₀ = Σ_k ∂/∂q_k q̇_k is the derivative at q̈ = 0).
    Dot products do not care which frame their vectors are in, so for k ≥ 3

        h_k = Σ_j ∂u_j/∂q̇_k · m_j A_j + ∂Ω_j/∂q̇_k · (I_j Aα_j + Ω_j × I_j Ω_j) + ∂U/∂q_k

    with A_j, Aα_j the bracketed B-frame vectors, while h_XYZ = R Σ_j m_j A_j + ∂U/∂(X, Y, Z).
    Likewise M = Σ_j m_j J_vᵀ J_v + J_Ωᵀ I_j J_Ω with the B-frame partial velocities, which
    makes the translational block (Σ m_j) 1 and the coupling block R Σ_j m_j ∂u_j/∂q̇_k.
    ``lagrangian_equations`` derives the same from T and U directly (slower, bigger).
    """
    q, qd, R, w_b = model.q, model.qd, model.R, model.w_b
    m_total = sum((b.m for b in model.bodies), sp.Integer(0))
    Ju = [b.u.jacobian(qd[3:]) for b in model.bodies]  # (3, 5): columns k = 3..7
    JO = [b.Omega.jacobian(qd[3:]) for b in model.bodies]
    A = [_time_derivative_at_rest(b.u, model) + w_b.cross(b.u) for b in model.bodies]
    Aal = [_time_derivative_at_rest(b.Omega, model) + w_b.cross(b.Omega) for b in model.bodies]
    N_in = [
        b.inertia * al + b.Omega.cross(b.inertia * b.Omega)
        for b, al in zip(model.bodies, Aal, strict=True)
    ]
    G = [sp.diff(model.U, v) for v in q]

    force = sp.zeros(3, 1)
    for b, a_j in zip(model.bodies, A, strict=True):
        force += b.m * a_j
    force_w = R * force
    h = [force_w[i] + G[i] for i in range(3)]
    for k in range(5):
        hk = sp.Integer(0)
        for j, b in enumerate(model.bodies):
            hk += Ju[j][:, k].dot(b.m * A[j]) + JO[j][:, k].dot(N_in[j])
        h.append(hk + G[3 + k])

    M_upper: dict[tuple[int, int], sp.Expr] = {}
    for i in range(3):
        for k in range(i, 3):
            M_upper[(i, k)] = m_total if i == k else sp.Integer(0)
    coupling = sp.zeros(3, 5)
    for j, b in enumerate(model.bodies):
        coupling += b.m * Ju[j]
    coupling = R * coupling
    for i in range(3):
        for k in range(5):
            M_upper[(i, 3 + k)] = coupling[i, k]
    for i in range(5):
        for k in range(i, 5):
            mik = sp.Integer(0)
            for j, b in enumerate(model.bodies):
                mik += b.m * Ju[j][:, i].dot(Ju[j][:, k])
                mik += JO[j][:, i].dot(b.inertia * JO[j][:, k])
            M_upper[(3 + i, 3 + k)] = mik
    return Equations(M_upper=M_upper, h=h, G=G)


def lagrangian_equations(model: Model) -> Equations:
    """M, h, G straight from the Euler–Lagrange equations of T and U (module docstring).

    Used by ``--verify`` only: its h has terms in ṗ that cancel only by sin² + cos² = 1,
    which sympy does not see, so it makes far bigger code than :func:`derive_equations`.
    """
    q, qd, T, U = model.q, model.qd, model.T, model.U
    p = [sp.diff(T, v) for v in qd]
    M_upper = {(i, k): sp.diff(p[i], qd[k]) for i in range(N) for k in range(i, N)}
    G = [sp.diff(U, v) for v in q]
    h = [
        sum((sp.diff(p[i], q[k]) * qd[k] for k in range(N)), sp.Integer(0))
        - sp.diff(T, q[i])
        + G[i]
        for i in range(N)
    ]
    return Equations(M_upper=M_upper, h=h, G=G)


def verify(model: Model, eqs: Equations, n_points: int = 5, seed: int = 1) -> float:
    """Largest relative difference between :func:`derive_equations` and
    :func:`lagrangian_equations` at random states and parameters."""
    import random

    lag = lagrangian_equations(model)
    args = [*model.q, *model.qd, *model.params.values()]
    keys = sorted(eqs.M_upper)

    def flat(e: Equations) -> list[sp.Expr]:
        return [e.M_upper[k] for k in keys] + list(e.h) + list(e.G)

    f_kane = sp.lambdify(args, flat(eqs), modules="math", cse=True)
    f_lag = sp.lambdify(args, flat(lag), modules="math", cse=True)
    rng = random.Random(seed)
    worst = 0.0
    for _ in range(n_points):
        x = [rng.uniform(-1.5, 1.5) for _ in range(2 * N)] + [
            rng.uniform(0.01, 2.0) for _ in model.params
        ]
        a, b = f_kane(*x), f_lag(*x)
        scale = max(1.0, *(abs(v) for v in b))
        worst = max(worst, *(abs(u - v) / scale for u, v in zip(a, b, strict=True)))
    return worst


# --------------------------------------------------------------------------- printing


class _Printer(StrPrinter):
    """Python scalar code: float literals, integer powers as products, math.sqrt."""

    def _print_Integer(self, expr: sp.Integer) -> str:  # noqa: N802 (sympy printer API)
        return f"{float(expr.p)!r}"

    def _print_Rational(self, expr: sp.Rational) -> str:  # noqa: N802 (sympy printer API)
        return repr(expr.p / expr.q)

    def _print_Float(self, expr: sp.Float) -> str:  # noqa: N802 (sympy printer API)
        return repr(float(expr))

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:  # noqa: N802 (sympy printer API)
        base, exp = expr.as_base_exp()
        b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Mul"] + 1)
        if exp.is_Integer and 1 <= int(exp) <= 4:
            return "*".join([b] * int(exp))
        if exp.is_Integer and -4 <= int(exp) <= -1:
            return "1.0/(" + "*".join([b] * -int(exp)) + ")"
        if exp == sp.Rational(1, 2):
            return f"math.sqrt({self._print(base)})"
        raise NotImplementedError(f"unexpected power {expr}")

    def _print_Function(self, expr: sp.Function) -> str:  # noqa: N802 (sympy printer API)
        raise NotImplementedError(f"unexpected function {expr}: trig must be precomputed")


_PRINTER = _Printer()


def _code(expr: sp.Expr) -> str:
    return _PRINTER.doprint(expr)


def _wrap(lhs: str, rhs: str, indent: str) -> list[str]:
    """``lhs = rhs``, broken inside parentheses before binary operators to fit LINE."""
    line = f"{indent}{lhs} = {rhs}"
    if len(line) <= LINE:
        return [line]
    inner = indent + "    "
    tokens = rhs.split(" ")
    out: list[str] = [f"{indent}{lhs} = ("]
    cur = inner
    for tok in tokens:
        piece = tok if cur == inner else " " + tok
        if len(cur) + len(piece) > LINE and cur != inner and tok in ("+", "-"):
            out.append(cur)
            cur = inner + tok
        elif len(cur) + len(piece) > LINE and cur != inner and len(cur) > len(inner) + 20:
            # a very long product: break before any binary operator (still legal in parens)
            out.append(cur)
            cur = inner + tok
        else:
            cur += piece
    out.append(cur)
    out.append(f"{indent})")
    return out


def _prelude(used: set[sp.Symbol], model: Model, indent: str) -> list[str]:
    """Locals read from c, q, qd and the precomputed sin/cos, only those the code uses."""
    lines = [
        f"{indent}{name} = c[{idx}]"
        for idx, name in enumerate(PARAM_FIELDS)
        if model.params[name] in used
    ]
    for vec, syms in (("q", model.q), ("qd", model.qd)):
        lines += [f"{indent}{s.name} = {vec}[{idx}]" for idx, s in enumerate(syms) if s in used]
    index = {s: i for i, s in enumerate(model.q)}
    for fn, sym in model.trig.items():
        if sym in used:
            arg = " + ".join(
                f"q[{index[t]}]" for t in sorted(fn.args[0].free_symbols, key=index.get)
            )
            lines.append(f"{indent}{sym.name} = math.{fn.func.__name__}({arg})")
    return lines


@dataclass(frozen=True)
class Block:
    """A CSE'd straight-line block: temporaries, then named outputs."""

    temps: list[tuple[sp.Symbol, sp.Expr]]
    outputs: list[tuple[str, sp.Expr]]

    def used_symbols(self) -> set[sp.Symbol]:
        syms: set[sp.Symbol] = set()
        for _, e in self.temps:
            syms |= e.free_symbols
        for _, e in self.outputs:
            syms |= e.free_symbols
        return syms

    def n_ops(self) -> int:
        return int(
            sum(sp.count_ops(e) for _, e in self.temps)
            + sum(sp.count_ops(e) for _, e in self.outputs)
        )

    def lines(self, model: Model, indent: str = "    ") -> list[str]:
        out = _prelude(self.used_symbols(), model, indent)
        for sym, e in self.temps:
            out += _wrap(sym.name, _code(e), indent)
        for name, e in self.outputs:
            out += _wrap(name, _code(e), indent)
        return out


def cse_block(named: Sequence[tuple[str, sp.Expr]], model: Model, prefix: str = "t") -> Block:
    """One common-subexpression elimination over all ``named`` outputs at once."""
    # Not expanded: the factored form of the derivation is far smaller (~800 against
    # ~10000 operations for M and h), expansion only multiplies out what CSE would share.
    exprs = [e.xreplace(model.trig) for _, e in named]
    for e in exprs:
        if e.atoms(sp.sin, sp.cos):
            raise AssertionError(f"trig left after substitution: {e.atoms(sp.sin, sp.cos)}")
    temps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols(prefix), order="canonical")
    return Block(temps=temps, outputs=[(n, e) for (n, _), e in zip(named, reduced, strict=True)])


# --------------------------------------------------------------------------- the module


def _cholesky_solve_lines(zero: set[tuple[int, int]], indent: str) -> list[str]:
    """Unrolled Cholesky of the local scalars m_i_k (i ≤ k), solve for rhs b_i -> out[i].

    ``zero`` holds the (i, k), i ≤ k, at which M is structurally zero; the factor's entries
    that stay zero (no fill-in) are skipped.
    """
    lines: list[str] = []
    nz: dict[tuple[int, int], bool] = {}  # L[i, j] (i ≥ j) non-zero?

    def m(i: int, k: int) -> str:
        i, k = min(i, k), max(i, k)
        return f"m_{i}_{k}"

    for j in range(N):
        terms = [f"l_{j}_{k} * l_{j}_{k}" for k in range(j) if nz[(j, k)]]
        rhs = " - ".join([m(j, j), *terms])
        lines += _wrap(f"d_{j}", rhs, indent)
        lines.append(f"{indent}if d_{j} <= 0.0:")
        lines.append(f'{indent}    raise ValueError("mass matrix is not positive definite")')
        lines.append(f"{indent}l_{j}_{j} = math.sqrt(d_{j})")
        lines.append(f"{indent}r_{j} = 1.0 / l_{j}_{j}")
        nz[(j, j)] = True
        for i in range(j + 1, N):
            terms = [f"l_{i}_{k} * l_{j}_{k}" for k in range(j) if nz[(i, k)] and nz[(j, k)]]
            if (j, i) in zero and not terms:
                nz[(i, j)] = False
                continue
            nz[(i, j)] = True
            head = "0.0" if (j, i) in zero else m(j, i)
            lines += _wrap(f"l_{i}_{j}", _times(head, terms, f"r_{j}"), indent)
    for i in range(N):
        terms = [f"l_{i}_{k} * y_{k}" for k in range(i) if nz[(i, k)]]
        lines += _wrap(f"y_{i}", _times(f"b_{i}", terms, f"r_{i}"), indent)
    for i in range(N - 1, -1, -1):
        terms = [f"l_{k}_{i} * x_{k}" for k in range(i + 1, N) if nz[(k, i)]]
        lines += _wrap(f"x_{i}", _times(f"y_{i}", terms, f"r_{i}"), indent)
    for i in range(N):
        lines.append(f"{indent}out[{i}] = x_{i}")
    return lines


def _times(head: str, terms: list[str], factor: str) -> str:
    """``(head - t₀ - t₁ …) * factor``, without the parentheses when there are no terms."""
    if not terms:
        return f"{head} * {factor}"
    return f"({' - '.join([head, *terms])}) * {factor}"


def _zero_upper(eqs: Equations) -> set[tuple[int, int]]:
    return {ik for ik, e in eqs.M_upper.items() if sp.expand(e) == 0}


def render(model: Model, eqs: Equations, stats: dict[str, int]) -> str:
    """The text of the generated module."""
    # Structural zeros (e.g. M[Z, ψ]: yawing moves nothing vertically) are printed as 0.0,
    # and the fused solver skips them and their fill-in-free factor entries.
    zero = _zero_upper(eqs)
    upper = sorted(eqs.M_upper)
    named_m = [
        (f"m_{i}_{k}", sp.Integer(0) if (i, k) in zero else eqs.M_upper[(i, k)]) for (i, k) in upper
    ]
    named_h = [(f"h_{i}", eqs.h[i]) for i in range(N)]
    full = cse_block(named_m + named_h, model)
    fused = cse_block(
        [nm for nm, ik in zip(named_m, upper, strict=True) if ik not in zero] + named_h, model
    )
    mass = cse_block(named_m, model)
    grav = cse_block([(f"g_{i}", eqs.G[i]) for i in range(N)], model)
    stats.update(
        {"ops_mass_and_bias": full.n_ops(), "ops_mass": mass.n_ops(), "ops_gravity": grav.n_ops()}
    )

    def store(block: Block, kind: str) -> list[str]:
        lines = block.lines(model)
        for name, _ in block.outputs:
            if name.startswith("m_"):
                i, k = map(int, name[2:].split("_"))
                lines.append(f"    M[{i}, {k}] = {name}")
                if i != k:
                    lines.append(f"    M[{k}, {i}] = {name}")
            elif kind == "h":
                lines.append(f"    h[{name[2:]}] = {name}")
            else:
                lines.append(f"    G[{name[2:]}] = {name}")
        return lines

    fields = [f'    "{f}",' for f in PARAM_FIELDS]
    src: list[str] = [
        "# generated by tools/codegen_dynamics.py — do not edit",
        "# regenerate: python -m tools.codegen_dynamics   (needs sympy; see its docstring)",
        f"# sympy {sp.__version__}; operation counts after CSE: M and h {full.n_ops()},"
        f" M {mass.n_ops()}, G {grav.n_ops()}",
        '"""Flat scalar kernels of the 8-DOF model: M(q), h = C(q, q̇) q̇ + G(q), G(q) and q̈.',
        "",
        "Derived from the Lagrangian of the three bodies (in Kane's form) by",
        ":mod:`tools.codegen_dynamics`: the same model as :mod:`ams_common.rigid_body`",
        "(agreement to rounding is tested in ``tests/test_generated_dynamics.py``), without",
        "temporary arrays. All kernels take q, q̇ (8,) and the packed parameter vector",
        "``c = rigid_body.pack(params)``, whose layout is ``PARAM_FIELDS``. They do not check",
        "the state (finite, |cos θ| ≥ 1e-6): call ``rigid_body.check_state`` first, as",
        "``sim_plant.dynamics`` and the plant's ODE do.",
        '"""',
        "",
        "from __future__ import annotations",
        "",
        "import math",
        "",
        "import numpy as np",
        "from numba import njit",
        "",
        "__all__ = [",
        '    "PARAM_FIELDS",',
        '    "forward_dynamics",',
        '    "forward_dynamics_into",',
        '    "gravity_into",',
        '    "mass_matrix_and_bias",',
        '    "mass_matrix_and_bias_into",',
        '    "mass_matrix_into",',
        "]",
        "",
        "# The layout of c the code was generated for (rigid_body.PARAM_FIELDS).",
        "PARAM_FIELDS = (",
        *fields,
        ")",
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def mass_matrix_and_bias_into(q, qd, c, M, h):",
        '    """Fill M (8, 8) with M(q) and h (8,) with C(q, q̇) q̇ + G(q). No allocation."""',
        *store(full, "h"),
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def mass_matrix_into(q, c, M):",
        '    """Fill M (8, 8) with M(q)."""',
        *store(mass, "M"),
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def gravity_into(q, c, G):",
        '    """Fill G (8,) with G(q) = ∂U/∂q."""',
        *store(grav, "G"),
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def forward_dynamics_into(q, qd, tau, c, out):",
        '    """Fill out (8,) with q̈ = M⁻¹ (τ − h): M, h in local scalars, unrolled Cholesky.',
        "",
        "    Raises ValueError if M is not positive definite. No array is allocated; out is",
        "    written only after every input is read, so it may be tau itself.",
        '    """',
        *fused.lines(model),
        *[f"    b_{i} = tau[{i}] - h_{i}" for i in range(N)],
        *_cholesky_solve_lines(zero, "    "),
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def mass_matrix_and_bias(q, qd, c):",
        '    """(M (8, 8), h (8,)) — allocates both; see mass_matrix_and_bias_into."""',
        "    M = np.empty((8, 8))",
        "    h = np.empty(8)",
        "    mass_matrix_and_bias_into(q, qd, c, M, h)",
        "    return M, h",
        "",
        "",
        "@njit(cache=True, fastmath=False)",
        "def forward_dynamics(q, qd, tau, c):",
        '    """q̈ (8,) — allocates it; see forward_dynamics_into."""',
        "    out = np.empty(8)",
        "    forward_dynamics_into(q, qd, tau, c, out)",
        "    return out",
        "",
    ]
    return "\n".join(src)


def _ruff_format(path: Path) -> bool:
    ruff = shutil.which("ruff")
    if ruff is None:
        return False
    subprocess.run([ruff, "format", "--quiet", str(path)], check=True, cwd=REPO)
    return True


def generate(output: Path = DEFAULT_OUTPUT, fmt: bool = True) -> dict[str, float]:
    """Derive, render and write the module; returns timings (s) and operation counts."""
    t0 = time.perf_counter()
    model = derive_model()
    eqs = derive_equations(model)
    t1 = time.perf_counter()
    stats: dict[str, int] = {}
    text = render(model, eqs, stats)
    t2 = time.perf_counter()
    output.write_text(text, encoding="utf-8")
    formatted = fmt and _ruff_format(output)
    return {
        "derive_s": t1 - t0,
        "cse_and_render_s": t2 - t1,
        "total_s": time.perf_counter() - t0,
        "formatted": float(formatted),
        **{k: float(v) for k, v in stats.items()},
    }


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument("--no-format", action="store_true", help="skip `ruff format`")
    parser.add_argument(
        "--verify", action="store_true", help="also check against the literal Euler–Lagrange form"
    )
    args = parser.parse_args(argv)
    info = generate(args.output, fmt=not args.no_format)
    for key, value in info.items():
        print(f"{key:20s} {value:10.2f}", file=sys.stderr)
    if args.verify:
        model = derive_model()
        worst = verify(model, derive_equations(model))
        print(f"{'verify_rel_diff':20s} {worst:10.1e}", file=sys.stderr)
        if worst > 1e-10:
            print("Kane and Euler–Lagrange forms disagree", file=sys.stderr)
            return 1
    print(args.output)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
