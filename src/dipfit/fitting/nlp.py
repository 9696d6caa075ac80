"""The multiple-shooting NLP (paper section IV-A, eq. 4), with a node on every sample.

For records (one per step, or one over the whole trial) with measured joint angles ``y_i``,
find the parameters ``p`` (kp, kd, stiffness, damping at ankle and hip, per step or shared by
all steps) and the node states ``X_i`` that minimise

    J = 1/2 sum_i |(X_i[angles] - y_i) / sigma_ref|^2        (eq. 4, scaled)

subject to ``X_{i+1} = Phi(X_i, r_i, s_k(i))``: one RK4 step of the closed loop between
samples, with the target (and the take-over share, estimated from the data) at the RK4 stages
as inputs ``r_i``, and ``s = p / p_ref`` the parameters scaled by the body's default gains.

- The residuals are linear in the unknowns, so the Gauss-Newton Hessian of the cost is a
  constant diagonal: dipfit gives Ipopt that Hessian (the constraints' curvature left out), the
  exact gradient, and the exact constraint Jacobian assembled from compiled per-interval blocks
  ``[dPhi/dx | dPhi/ds]`` (docs/fit.md has the measurements behind these choices).
- The loop's take-over memory is an input (``ClosedLoop(memory="input")``), so every node holds
  the body's four states only: the hidden state of the controller is not a free unknown per
  sample or per step but the share schedule of the whole trial
  ([`dipfit.fitting.problem`][dipfit.fitting.problem]).
- The nodes are seeded from the data: angles as measured, velocities by a Savitzky-Golay
  derivative over a tenth of a period.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dipfit._compile import compiled_all, evaluate, mapped
from dipfit.controller import ClosedLoop
from dipfit.integrate import rk4
from dipfit.records import Record

__all__ = [
    "CYCLE_ITERATIONS",
    "CYCLE_TOLERANCE",
    "SIGMA_REF",
    "EventSpec",
    "Layout",
    "block_width",
    "blocks",
    "chain",
    "cycling",
    "interval_blocks",
    "layout",
    "seed_nodes",
    "sensitivity",
    "solver",
]

#: Scale of the residuals inside the NLP [rad]: residuals of order one for 0.06 deg errors.
SIGMA_REF = 1e-3
#: Savitzky-Golay window for the velocity seeds, in periods of the step (at least 21 samples):
#: 0.1 periods took the fewest Ipopt iterations at 0.1 Hz (9, against 13 for 0.02 periods).
SEED_WINDOW_PERIODS = 0.1
NX = 4
#: Threads for the mapped per-interval functions inside the NLP (the machines here have 2 cores).
THREADS = max(1, min(2, os.cpu_count() or 1))


@lru_cache(maxsize=16)
def blocks(loop: ClosedLoop, dt: float, p_ref: tuple[float, ...]) -> tuple[ca.Function, ca.Function]:
    """Compiled per-interval functions: phi(x, r, s) -> x_next and jphi -> (x_next, [A | B | C]).

    ``r`` holds the loop's inputs at the three RK4 stages (3 n_inputs values), ``s`` the loop's
    parameters (``ClosedLoop.parameter_names``: the eight gains, then a nonlinear passive model's
    fitted fields) scaled by ``p_ref``; C (n_x x 3) is d x_next / d (share at the three stages), for
    a loop whose take-over share is an input (5 inputs), and absent otherwise.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop whose ODE is integrated.
    dt : float
        Sampling interval [s]: one RK4 step.
    p_ref : tuple of float (n_params,)
        Reference parameters [SI] (the loop's ``parameter_names`` order) that scale ``s``.

    Returns
    -------
    phi : casadi.Function
        The one-step map, compiled.
    jphi : casadi.Function
        The one-step map with its Jacobian block (n_x x
        [`block_width`][dipfit.fitting.nlp.block_width]), compiled. Both are cached per
        arguments.
    """
    ni, nx = loop.n_inputs, loop.n_states
    x = ca.SX.sym("x", nx)
    r = ca.SX.sym("r", 3 * ni)
    s = ca.SX.sym("s", len(p_ref))
    xn = rk4(loop.ode_fn, x, r[0:ni], r[ni:2 * ni], r[2 * ni:3 * ni], s * ca.DM(p_ref), dt)
    phi = ca.Function("fit_phi", [x, r, s], [xn])
    # [A | B | C]: d x_next / d (x, s, the share at the three stages); C is zero without a share.
    shares = [r[k * ni + ni - 1] for k in range(3)] if ni > 4 else []
    wrt = ca.vertcat(x, s, *shares)
    jphi = ca.Function("fit_jphi", [x, r, s], [xn, ca.densify(ca.jacobian(xn, wrt))])
    # nlpsol differentiates the externals once, for the final multipliers: ship phi's Jacobian.
    return tuple(compiled_all([phi, jphi, phi.jacobian()], f"fit_blocks_{nx}_{ni}_{len(p_ref)}", flags=("-O1",))[:2])


def block_width(loop: ClosedLoop) -> int:
    """Columns of jphi's block: n_x + n_params (+ 3 for the share at the stages).

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop.

    Returns
    -------
    int
        The block's width.
    """
    return loop.n_states + loop.n_params + (3 if loop.n_inputs > 4 else 0)


@dataclass(frozen=True)
class EventSpec:
    """A mode change whose time the NLP estimates: in record ``record``, the share at the stages of
    intervals ``first`` .. ``end - 1`` is ``z(t; t_e)``, t_e = ``start + u length`` [s from the
    record's first sample] with ``u`` in [0, 1] a decision variable."""

    record: int
    first: int
    end: int
    kind: str
    before: float
    """The share just before the event."""
    tau: float
    """Rise (or decay) time of the share [s]."""
    width: float
    """Onset width of the softplus [s]."""
    start: float
    length: float

    def share(self, t, t_e, exp=np.exp, log1p=np.log1p, fabs=np.abs, fmax=np.maximum) -> tuple:
        """(share, d share / d u) at record-relative times t for the event at t_e.

        Parameters
        ----------
        t : array or casadi expression
            Times [s from the record's first sample].
        t_e : float or casadi expression
            The event's time [s from the record's first sample].
        exp : callable
            The exponential: NumPy's by default, CasADi's inside the NLP (as for the three
            below).
        log1p : callable
            log(1 + x).
        fabs : callable
            The absolute value.
        fmax : callable
            The element-wise maximum.

        Returns
        -------
        z : array or casadi expression
            The share at ``t`` (same shape).
        dz_du : array or casadi expression
            Its derivative with respect to ``u`` (d z / d t_e times ``length``).
        """
        x = (t - t_e) / self.width
        lag = self.width * (fmax(x, 0) + log1p(exp(-fabs(x))))
        with np.errstate(over="ignore"):  # long before the event exp(-x) is inf and the gate 0, as it should be
            gate = 1 / (1 + exp(-x))  # d lag / d t
        if self.kind == "rise":
            z = 1 - (1 - self.before) * exp(-lag / self.tau)
            dz_dte = -(1 - self.before) * exp(-lag / self.tau) / self.tau * gate
        else:
            z = self.before * exp(-lag / self.tau)
            dz_dte = self.before * exp(-lag / self.tau) / self.tau * gate
        return z, dz_dte * self.length


class Layout:
    """Where things sit in the decision vector w.

    w = [shared parameters, the own parameters of each step, the events' u, then the node states
    of each record (4 x n, by node)]. ``params[k]`` holds the index in w of each of step k's
    ``n_params`` scaled parameters (the loop's ``parameter_names`` order); ``events[e]`` the index
    of event e's u; ``nodes[b]`` the index of record b's first node state.

    Parameters
    ----------
    sizes : tuple of int
        Samples (nodes) of each record.
    n_steps : int
        Steps over all records.
    shared : tuple of int
        Indices in the parameter names of the parameters common to all steps.
    n_events : int
        Mode changes whose time is a decision variable, default 0.
    n_params : int
        Parameters of a step (the loop's ``n_params``), default 8.
    """

    def __init__(self, sizes: tuple[int, ...], n_steps: int, shared: tuple[int, ...], n_events: int = 0,
                 n_params: int = 8) -> None:
        own = [j for j in range(n_params) if j not in shared]
        self.shared, self.own, self.n_steps = tuple(shared), own, n_steps
        self.params = np.empty((n_steps, n_params), dtype=int)
        self.params[:, list(shared)] = np.arange(len(shared))
        offset = len(shared)
        for k in range(n_steps):
            self.params[k, own] = offset + np.arange(len(own))
            offset += len(own)
        self.n_params = offset
        self.events = list(range(offset, offset + n_events))
        offset += n_events
        self.n_unknown_params = offset
        self.nodes = []
        for n in sizes:
            self.nodes.append(offset)
            offset += NX * n
        self.sizes = tuple(sizes)
        self.size = offset

    def node_slice(self, b: int) -> slice:
        """Where record b's node states sit in w.

        Parameters
        ----------
        b : int
            Index of the record.

        Returns
        -------
        slice
            The 4 n entries of its nodes, node by node.
        """
        return slice(self.nodes[b], self.nodes[b] + NX * self.sizes[b])


def _runs(values: np.ndarray) -> tuple[tuple[int, int], ...]:
    """Run lengths (value, count) of an integer array, hashable."""
    if values.size == 0:
        return ()
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate([[0], edges])
    counts = np.diff(np.concatenate([starts, [values.size]]))
    return tuple((int(values[s]), int(c)) for s, c in zip(starts, counts, strict=True))


def layout(records: list[Record], step_offsets: list[int], n_steps: int, shared: tuple[int, ...],
           n_events: int = 0, n_params: int = 8) -> tuple[Layout, tuple]:
    """(Layout, per-record runs of global step indices) for records whose steps start at the
    global step indices ``step_offsets``.

    Parameters
    ----------
    records : list of Record
        The NLP's records.
    step_offsets : list of int
        Global index of each record's first step.
    n_steps : int
        Steps over all records.
    shared : tuple of int
        Indices in the parameter names of the parameters common to all steps.
    n_events : int
        Timed mode changes, default 0.
    n_params : int
        Parameters of a step, default 8.

    Returns
    -------
    layout : Layout
        The decision vector's layout.
    runs : tuple
        Per record, the (global step, count) run lengths of its intervals' steps.
    """
    runs = tuple(_runs(rec.interval_step + off) for rec, off in zip(records, step_offsets, strict=True))
    return Layout(tuple(r.n for r in records), n_steps, tuple(shared), n_events, n_params), runs


#: Called with the iteration count after every Ipopt iteration of any fit (None: nothing). The
#: fit sets it around each solve to report progress (dipfit.fitting.api).
iteration_report = [None]


#: A solve cycles when its cost has come back, every second iteration, to within this relative
#: difference ...
CYCLE_TOLERANCE = 1e-6
#: ... over this many iterations, while the two costs it alternates between differ by more than
#: ten times that (a 200 Hz twin's whole trial alternated between two iterates 0.79 apart, costs
#: 3e-5 apart, from its 20th iteration to the 40th at the damping of 1).
CYCLE_ITERATIONS = 6


def cycling(costs: list[float]) -> bool:
    """Whether the last costs of a solve alternate between two values (CYCLE_TOLERANCE,
    CYCLE_ITERATIONS): Gauss-Newton steps bouncing between two iterates, which more damping
    ends.

    Parameters
    ----------
    costs : list of float
        The cost at each iteration so far.

    Returns
    -------
    bool
        True for a two-cycle over the last CYCLE_ITERATIONS + 2 costs.
    """
    if len(costs) < CYCLE_ITERATIONS + 2:
        return False
    f = np.asarray(costs[-(CYCLE_ITERATIONS + 2):], float)
    scale = np.max(np.abs(f))
    if not (np.all(np.isfinite(f)) and scale > 0):
        return False
    back = np.abs(f[2:] - f[:-2]) <= CYCLE_TOLERANCE * scale
    apart = np.abs(np.diff(f)) > 10 * CYCLE_TOLERANCE * scale
    return bool(np.all(back) and np.all(apart))


class _Iterations(ca.Callback):
    """Ipopt's intermediate callback: counts iterations and hands the count to iteration_report;
    with ``stop_cycles`` set (``begin``), it stops a solve whose costs cycle (``cycling``):
    Ipopt then returns User_Requested_Stop, and the fit goes on with more damping."""

    def __init__(self, nx: int, ng: int, n_data: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng, self.n_data = nx, ng, n_data
        self.count = 0
        self.costs: list[float] = []
        self.stop_cycles = False
        self.stopped_cycling = False
        self.construct("fit_iterations", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def begin(self, *, stop_cycles: bool) -> None:
        """Before a solve: forget the last solve's costs; stop this one if it cycles."""
        self.costs, self.stop_cycles, self.stopped_cycling = [], stop_cycles, False

    def eval(self, arg):
        self.count += 1
        if iteration_report[0] is not None:
            iteration_report[0](self.count)
        if self.stop_cycles:
            self.costs.append(float(arg[1]))
            if cycling(self.costs):
                self.stopped_cycling = True
                return [1]
        return [0]


@lru_cache(maxsize=8)
def solver(loop: ClosedLoop, dt: float, p_ref: tuple[float, ...], sizes: tuple[int, ...],
           runs: tuple, n_steps: int, shared: tuple[int, ...], ipopt: tuple, events: tuple = (),
           damping: float = 0.0) -> ca.Function:
    """An Ipopt solver for records of ``sizes`` samples whose intervals use the steps of ``runs``
    (per record, (global step, count) pairs), with the parameters ``shared`` (indices in the
    loop's ``parameter_names``) common to all steps and the mode changes ``events``
    ([`EventSpec`][dipfit.fitting.nlp.EventSpec]) timed by the NLP. Its parameter vector is each
    record's data, concatenated: vec of the 2 x n measured angles, then vec of the
    3 n_inputs x (n - 1) stage inputs.

    The linear solver is MUMPS; its options come with ``ipopt`` (FitOptions.ipopt_options).

    Parameters
    ----------
    loop : ClosedLoop
        A loop with the body's four states (``memory="input"``).
    dt : float
        Sampling interval [s].
    p_ref : tuple of float (n_params,)
        Reference parameters [SI] that scale the decision variables.
    sizes : tuple of int
        Samples of each record.
    runs : tuple
        Per record, (global step, count) pairs of its intervals.
    n_steps : int
        Steps over all records.
    shared : tuple of int
        Indices in the parameter names of the parameters common to all steps.
    ipopt : tuple
        Ipopt options as sorted (name, value) pairs.
    events : tuple of EventSpec
        The timed mode changes, default none.
    damping : float
        Levenberg-Marquardt damping added to the Gauss-Newton Hessian on the entries other
        than the angles (units of the scaled cost), default 0.

    Returns
    -------
    casadi.Function
        The ``nlpsol`` solver (inputs x0, lbx, ubx, lbg, ubg, p), cached per arguments.

    Raises
    ------
    ValueError
        If the loop does not have exactly the body's four states.
    """
    if loop.n_states != NX:
        raise ValueError("the fit needs a loop with the body's four states (ClosedLoop(memory='input'))")
    phi, jphi = blocks(loop, dt, p_ref)
    npar = len(p_ref)
    lay = Layout(sizes, n_steps, shared, len(events), npar)
    ni = loop.n_inputs
    ni3 = 3 * ni
    nz = block_width(loop)
    w = ca.MX.sym("w", lay.size)
    data = ca.MX.sym("data", sum(2 * n + ni3 * (n - 1) for n in sizes))
    f, grad = 0, ca.MX.zeros(lay.size)
    g, g_lin, jac_rows, jac_cols, diagonal = [], [], [], [], []
    # The Jacobian's nonzeros are gathered once from these sources (the blocks of each record, the
    # -1 of the continuity constraints, the events' columns): ``gathers`` index their concatenation.
    sources, gathers, source_size = [ca.MX(ca.DM([-1.0]))], [], 1
    row0, data0 = 0, 0
    for b, (n, record_runs) in enumerate(zip(sizes, runs, strict=True)):
        m = n - 1
        y = ca.reshape(data[data0 : data0 + 2 * n], 2, n)
        r = ca.reshape(data[data0 + 2 * n : data0 + 2 * n + ni3 * m], ni3, m)
        data0 += 2 * n + ni3 * m
        mine = [(e, spec) for e, spec in enumerate(events) if spec.record == b]
        pieces, last, slopes = [], 0, []
        for e, spec in sorted(mine, key=lambda item: item[1].first):  # the share from the events' times
            t_e = spec.start + w[lay.events[e]] * spec.length
            stages = []
            derivatives = []
            for k in range(3):
                t = ca.DM((np.arange(spec.first, spec.end) * dt + k * dt / 2)[None, :])
                z, dz = spec.share(t, t_e, ca.exp, ca.log1p, ca.fabs, ca.fmax)
                stages.append(z)
                derivatives.append(dz)
            window = r[:, spec.first : spec.end]
            rows = [window[i, :] for i in range(ni3)]
            for k in range(3):
                rows[k * ni + ni - 1] = stages[k]
            pieces += [r[:, last : spec.first], ca.vertcat(*rows)]
            last = spec.end
            slopes.append((e, spec, ca.vertcat(*derivatives)))  # 3 x W
        if mine:
            pieces.append(r[:, last:])
            r = ca.horzcat(*pieces)
        x = ca.reshape(w[lay.node_slice(b)], NX, n)
        xa, xb = x[:, :-1], x[:, 1:]
        smat = ca.horzcat(*[ca.repmat(w[lay.params[k].tolist()], 1, count) for k, count in record_runs])
        interval_step = np.concatenate([np.full(count, k) for k, count in record_runs])
        residual = (x[0:2, :] - y) / SIGMA_REF
        f = f + 0.5 * ca.sumsqr(residual)
        g.append(ca.vec(mapped(phi, m, "thread", THREADS)(xa, r, smat) - xb))
        grad[lay.node_slice(b)] = ca.vec(ca.vertcat(residual / SIGMA_REF, ca.MX.zeros(NX - 2, n)))

        xe, jac_blocks = mapped(jphi, m, "thread", THREADS)(xa, r, smat)  # NX x (nz m): [A_j | B_j | C_j]
        g_lin.append(ca.vec(xe - xb))
        jj, ii, cc = np.meshgrid(np.arange(m), np.arange(NX), np.arange(NX + npar), indexing="ij")
        index = ((jj * nz + cc) * NX + ii).ravel()  # position of (i, c) of block j in vec(blocks)
        param_cols = lay.params[interval_step]  # (m, n_params)
        x0 = lay.nodes[b]
        cols = np.where(cc < NX, x0 + jj * NX + cc, param_cols[jj, np.clip(cc - NX, 0, npar - 1)])
        jac_rows += [row0 + (jj * NX + ii).ravel(), row0 + np.arange(NX * m)]
        jac_cols += [cols.ravel(), x0 + NX + np.arange(NX * m)]
        sources.append(ca.vec(jac_blocks))
        gathers += [source_size + index, np.zeros(NX * m, int)]
        source_size += NX * nz * m
        for e, spec, slope in slopes:  # d g / d u = C_j (d share / d u at the stages)
            count = spec.end - spec.first
            picks = [(j * nz + NX + npar + k) * NX + i for j in range(spec.first, spec.end) for i in range(NX)
                     for k in range(3)]
            c_values = ca.reshape(ca.vec(jac_blocks)[picks], 3, NX * count)  # column (j, i): C_j[i, :]
            spread = ca.DM(ca.Sparsity.triplet(count, NX * count, np.repeat(np.arange(count), NX).tolist(),
                                               np.arange(NX * count).tolist()), 1.0)
            value = ca.sum1(c_values * ca.mtimes(slope, spread))  # 1 x (NX count)
            jac_rows.append(row0 + spec.first * NX + np.arange(NX * count))
            jac_cols.append(np.full(NX * count, lay.events[e]))
            sources.append(value.T)
            gathers.append(source_size + np.arange(NX * count))
            source_size += NX * count
        row0 += NX * m
        diagonal.append(x0 + (np.arange(n)[:, None] * NX + np.arange(2)[None, :]).ravel())
    ng = row0
    nlp = ca.Function("nlp", [w, data], [f, ca.vertcat(*g)], ["x", "p"], ["f", "g"])
    grad_f = ca.Function("nlp_grad_f", [w, data], [f, grad], ["x", "p"], ["f", "grad_f_x"])
    rows, cols = np.concatenate(jac_rows), np.concatenate(jac_cols)
    order = np.lexsort((rows, cols))
    colind = np.searchsorted(cols[order], np.arange(lay.size + 1))
    sparsity = ca.Sparsity(ng, lay.size, colind.tolist(), rows[order].tolist())
    jac = ca.MX(sparsity, ca.vertcat(*sources)[np.concatenate(gathers)[order].tolist()])
    jac_g = ca.Function("nlp_jac_g", [w, data], [ca.vertcat(*g_lin), jac], ["x", "p"], ["g", "jac_g_x"])

    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
    angles = np.concatenate(diagonal)
    weights = np.full(lay.size, damping)
    weights[angles] = SIGMA_REF**-2
    keep = np.flatnonzero(weights > 0)
    hess_sparsity = ca.Sparsity.triplet(lay.size, lay.size, keep.tolist(), keep.tolist())
    hess = ca.MX(hess_sparsity, lam_f * ca.DM(weights[keep]))
    hess_lag = ca.Function("nlp_hess_l", [w, data, lam_f, lam_g], [hess],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    callback = _Iterations(lay.size, ng, data.numel())
    options = {
        "ipopt": {"print_level": 0, "mu_strategy": "adaptive", "linear_solver": "mumps", "sb": "yes", **dict(ipopt)},
        "print_time": False, "grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag,
        "calc_lam_p": False, "calc_lam_x": False, "calc_multipliers": False, "iteration_callback": callback,
    }
    solver_ = ca.nlpsol("fit", "ipopt", nlp, options)
    solver_._dipfit_callback = callback  # keep it alive as long as the solver
    return solver_


def record_data(record: Record, inputs: np.ndarray) -> np.ndarray:
    """The solver's data for one record: vec of the 2 x n angles, vec of the stage inputs.

    Parameters
    ----------
    record : Record
        The record.
    inputs : numpy.ndarray (N-1, 3 n_inputs)
        Its stage inputs ([`Record.stage_inputs`][dipfit.records.Record.stage_inputs]).

    Returns
    -------
    numpy.ndarray (2 N + 3 n_inputs (N-1),)
        The angles (sample by sample) then the inputs (interval by interval).
    """
    return np.concatenate([record.q.ravel(), inputs.ravel()])


def seed_nodes(record: Record) -> np.ndarray:
    """Node seeds (4, N): measured angles, Savitzky-Golay velocities (0.1 periods, cubic).

    The window covers ``SEED_WINDOW_PERIODS`` periods of the record's lowest step frequency, at
    least 21 samples and fewer than the record's.

    Parameters
    ----------
    record : Record
        The record.

    Returns
    -------
    numpy.ndarray (4, N)
        Ankle and hip angles [rad], then their velocities [rad/s].
    """
    from scipy.signal import savgol_filter

    n = record.n
    frequency = min(s.frequency for s in record.steps)
    window = int(np.clip(SEED_WINDOW_PERIODS / (frequency * record.dt), 21, n - 1)) // 2 * 2 + 1
    window = min(window, n - 1 if (n - 1) % 2 else n - 2)
    dq = savgol_filter(record.q, window, 3, deriv=1, delta=record.dt, axis=0)
    return np.vstack([record.q.T, dq.T])


def rollout(loop: ClosedLoop, record: Record, inputs: np.ndarray, x0: np.ndarray, s_per_step: np.ndarray,
            p_ref: tuple[float, ...]) -> np.ndarray:
    """States (n_x, N) of a single-shooting run of the fit's discretisation from ``x0``, step k of
    the record with the scaled parameters ``s_per_step[k]``.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop.
    record : Record
        The record (its sampling interval and steps).
    inputs : numpy.ndarray (N-1, 3 n_inputs)
        Its stage inputs.
    x0 : numpy.ndarray (n_x,)
        Initial state.
    s_per_step : numpy.ndarray (K, n_params)
        Scaled parameters of each of the record's K steps.
    p_ref : tuple of float (n_params,)
        Reference parameters [SI].

    Returns
    -------
    numpy.ndarray (n_x, N)
        The states at every sample, ``x0`` first.
    """
    phi, _ = blocks(loop, record.dt, p_ref)
    s = np.asarray(s_per_step)[record.interval_step].T
    states = evaluate(phi.mapaccum(record.n - 1), x0, inputs.T, s)[0]
    return np.hstack([np.asarray(x0, float)[:, None], states])


def chain(jac_blocks: np.ndarray, interval_step: np.ndarray, n_steps: int, rows=slice(0, 2),
          with_x0: bool = True, extra: np.ndarray | None = None, n_params: int = 8) -> np.ndarray:
    """Chain per-interval blocks [A_i | B_i ...] (m, n_x, >= n_x + n_params) into the single-shooting
    sensitivity of the states ``rows`` to (x0, the n_params parameters of each step, the ``extra``
    columns): S_{i+1} = A_i S_i + [0 | B_i | extra_i], S_0 = [I | 0] (or [0] without x0).

    ``extra`` (m, n_x, n_e) holds further per-interval input columns (an event's d x_next / d u).

    Parameters
    ----------
    jac_blocks : numpy.ndarray (m, n_x, >= n_x + n_params)
        The per-interval blocks [A_i | B_i ...].
    interval_step : numpy.ndarray of int (m,)
        The step of each interval (its parameters' columns).
    n_steps : int
        Steps of the record.
    rows : slice
        The states whose sensitivity is returned, default the two angles.
    with_x0 : bool
        Include the columns of the initial state, default True.
    extra : numpy.ndarray (m, n_x, n_e), optional
        Further per-interval input columns.
    n_params : int
        Parameters of a step (the columns of B_i), default 8.

    Returns
    -------
    numpy.ndarray (m + 1, len(rows), [n_x +] n_params n_steps + n_e)
        The sensitivity at every sample.
    """
    m, nx = jac_blocks.shape[0], jac_blocks.shape[1]
    off = nx if with_x0 else 0
    n_e = 0 if extra is None else extra.shape[2]
    width = off + n_params * n_steps + n_e
    sens = np.zeros((nx, width))
    if with_x0:
        sens[:, :nx] = np.eye(nx)
    out = np.empty((m + 1, len(range(nx)[rows]), width))
    out[0] = sens[rows]
    # Along a diverging solution (a start far from the data) the products overflow: the
    # sensitivities are then not finite, which the covariance reports, not a warning.
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(m):  # small NumPy products: about 20 ms per 1,000 samples and step
            k = interval_step[i]
            sens = jac_blocks[i, :, :nx] @ sens
            sens[:, off + n_params * k : off + n_params * (k + 1)] += jac_blocks[i, :, nx : nx + n_params]
            if n_e:
                sens[:, width - n_e :] += extra[i]
            out[i + 1] = sens[rows]
    return out


def interval_blocks(loop: ClosedLoop, dt: float, p_ref: tuple[float, ...], states: np.ndarray, inputs: np.ndarray,
                    s_per_interval: np.ndarray) -> np.ndarray:
    """The per-interval blocks [A_i | B_i | C_i] (m, n_x, block_width) along ``states`` (n_x, m + 1),
    from one mapped call of the compiled block function.

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop.
    dt : float
        Sampling interval [s].
    p_ref : tuple of float (n_params,)
        Reference parameters [SI].
    states : numpy.ndarray (n_x, m + 1)
        States at the samples.
    inputs : numpy.ndarray (m, 3 n_inputs)
        Stage inputs of each interval.
    s_per_interval : numpy.ndarray (n_params, m)
        Scaled parameters of each interval.

    Returns
    -------
    numpy.ndarray (m, n_x, block_width)
        The blocks, interval by interval.
    """
    _, jphi = blocks(loop, dt, p_ref)
    nx, m = loop.n_states, states.shape[1] - 1
    _, jac_blocks = evaluate(mapped(jphi, m, "thread", THREADS), states[:, :-1], inputs.T, s_per_interval)
    return jac_blocks.reshape(nx, m, block_width(loop)).transpose(1, 0, 2)


def sensitivity(loop: ClosedLoop, record: Record, inputs: np.ndarray, nodes: np.ndarray, s_per_step: np.ndarray,
                p_ref: tuple[float, ...], events: tuple = (), u=()) -> np.ndarray:
    """d(angles)/d(x0, s_k for every step k of the record, each event's u): (2N, 4 + P K + E),
    the single-shooting sensitivity along ``nodes`` (4, N).

    Parameters
    ----------
    loop : ClosedLoop
        The closed loop (four states).
    record : Record
        The record.
    inputs : numpy.ndarray (N-1, 3 n_inputs)
        Its stage inputs.
    nodes : numpy.ndarray (4, N)
        The states along which the blocks are evaluated (a solution's nodes).
    s_per_step : numpy.ndarray (K, P)
        Scaled parameters of each of the record's K steps (P: the loop's ``n_params``).
    p_ref : tuple of float (P,)
        Reference parameters [SI].
    events : tuple of EventSpec
        The record's timed mode changes, default none.
    u : sequence of float
        Each event's u in [0, 1], in the order of ``events``.

    Returns
    -------
    numpy.ndarray (2 N, 4 + P K + E)
        Rows sample by sample (ankle, then hip angle); columns the initial state, the scaled
        parameters of each step, then the events' u.
    """
    s = np.asarray(s_per_step)[record.interval_step].T
    jac_blocks = interval_blocks(loop, record.dt, p_ref, nodes, inputs, s)
    extra, npar = None, len(p_ref)
    if events:
        extra = np.zeros((record.n - 1, loop.n_states, len(events)))
        for e, (spec, value) in enumerate(zip(events, u, strict=True)):
            t_e = spec.start + value * spec.length
            for k in range(3):
                t = np.arange(spec.first, spec.end) * record.dt + k * record.dt / 2
                _, dz = spec.share(t, t_e)
                nxs = loop.n_states
                extra[spec.first : spec.end, :, e] += jac_blocks[spec.first : spec.end, :, nxs + npar + k] * dz[:, None]
    out = chain(jac_blocks, record.interval_step, len(record.steps), extra=extra, n_params=npar)
    return out.reshape(2 * record.n, -1)
