"""Optimality gaps against certified references, computed by the framework.

A method plugin that solves some (level, objective) problems exactly declares
it in its ``references`` class attribute, e.g. ``{"velocity": ("kinetic",)}``.
For every scenario whose level and objective have such a reference, the
framework re-solves each step with the reference, at the state the method under
test was in (position level: at the same task point), and reports

    gap_k = (phi(u_k) - phi_ref,k) / max(1, |phi_ref,k|)

so a method is never graded by its own claim. A reference either certifies its
answer (the optimum, or a value with a proven lower bound: the gap is to the optimum)
or gives the best value known (``reference_kind``: the gap is "to best known").
Position-level references walk the trajectory from the framework's start configuration
on their own, never from the method's answers (unless the model's drive limits make
each step's box depend on the method's state), so their values are the same for every
method and are cached per run directory (``references/KEY.npz``, checked when read;
``rrbench run --force`` rebuilds them).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from rrbench.files import (
    atomic_write,
    keyed_digest,
    open_lock,
    read_no_link,
    real_directory,
    secret,
    verify_digest,
)
from rrbench.manipulator import Manipulator
from rrbench.method import METHODS, Method, Resolution
from rrbench.objectives import Objective
from rrbench.problem import State, build_step
from rrbench.registry import source_hash
from rrbench.trajectory import TaskTrajectory

#: Gap thresholds reported as fractions of steps within them (COCO-style targets).
GAP_TARGETS = (1e-6, 1e-4, 1e-2)
#: A feasible value below its certified reference by more than this gap [1] means the
#: reference's certificate failed at that state: a finding, and the step is not graded.
BELOW_REFERENCE_TOL = 1e-6


def reference_for(
    level: str, objective: str, model: Manipulator | None = None, declared: str = "references"
) -> type[Method] | None:
    """The registered reference method for (level, objective name) on ``model``, or None.

    A reference that certifies its answer on the model for the objective comes first
    (``reference-certified`` needs the model's symbolic chart and the objective's closed
    form); where none does, one that gives a best-known value there
    (``reference-global``'s chart grid; see :func:`reference_kind`). Where several plugins
    qualify, the one first by name is used, so that the choice is reproducible.
    ``declared`` is the class attribute read: ``references`` (per step) or
    ``path_references`` (the whole path, :func:`path_reference_for`). Only the project's
    own methods are references (:meth:`~rrbench.registry.Registry.is_builtin`): a reference
    grades every method of its problem, so a third-party plugin declaring one would change
    verdicts other than its own scenario's; the grading process loads no third-party
    method.
    """
    best_known = None
    for cls in METHODS:
        if not METHODS.is_builtin(cls):
            continue
        if objective in getattr(cls, declared, {}).get(level, ()):
            if model is None or cls.certifies(model, objective):
                return cls
            if best_known is None and cls.best_known(model, objective):
                best_known = cls
    return best_known


def reference_kind(cls: type[Method] | None, model: Manipulator, objective: str) -> str:
    """ "certified" (the gap is to the optimum), "best known" (to the best value known), or ""."""
    if cls is None:
        return ""
    return "certified" if cls.certifies(model, objective) else "best known"


#: The columns of a reference table, in the order they are cached.
COLUMNS = ("value", "lower_bound", "certified_gap")


def follows_method(model: Manipulator, level: str, trajectory: TaskTrajectory) -> bool:
    """Whether a position-level reference must solve from the method's states: with drive
    limits each step's box is q_k +- v dt (rrbench.problem.position_bounds), which depends on
    where the method was (not along independent targets, each solved from q0)."""
    return (
        level == "position"
        and not trajectory.independent
        and bool(np.any(np.isfinite(model.rate_limit)))
    )


def reference_table(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    objective: Objective,
    q: np.ndarray,
    qd: np.ndarray | None,
    feedback_gain: float = 0.0,
    cache_dir: Path | None = None,
    integrator: str = "explicit",
    cache_ident: str = "",
    start: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], str]:
    """The reference at every recorded step: columns of :data:`COLUMNS` and its identity.

    ``value`` is the reference's objective value (NaN where it failed); ``lower_bound``
    and ``certified_gap`` the proven lower bound and (value - bound) / max(1, |value|)
    where the reference states them (``reference-certified``'s step diagnostics), NaN
    elsewhere. At the integrated levels ``q`` and ``qd`` are the states the method under
    test was in; the step problem is rebuilt there with the same feedback gain and
    integrator (the acceleration bounds depend on it), so the reference solves the very
    problem the method was given. At the position level the problem at step k depends
    on the task point x_k only, unless the model has drive limits
    (:func:`follows_method`): then, as at the velocity level, step k is solved from the
    method's state q_{k-1} (``start`` at step 0), in the box q_{k-1} +- v dt the method
    had. Otherwise the reference walks the trajectory on its own: from ``start`` (the
    framework's start configuration q0; the model's initial configuration if None), each
    step's state and warm start its own previous answer (q0 again at every step of a
    trajectory of independent targets). Nothing of the method's answers enters, so the
    values are the same for every method, whichever is graded first, and are cached in
    ``cache_dir`` (see :func:`_load_cached`) under a key over the model, trajectory,
    objective, reference and their sources, and ``cache_ident``
    (rrbench.run.metrics.grade passes the scenario's source identity and grading version).
    """
    cls = reference_for(level, objective.name, model)
    steps = len(q)
    empty = {c: np.full(steps, np.nan) for c in COLUMNS}
    if cls is None:
        return empty, ""
    ref = cls()
    cache_path = None
    own_walk = level == "position" and not follows_method(model, level, trajectory)
    if level == "position":
        seed = model.initial_configuration() if start is None else start
        seed = np.array(seed, dtype=float)
    with contextlib.ExitStack() as hold:
        if own_walk and cache_dir is not None:
            ident = json.dumps(
                [
                    model.identity,
                    source_hash(type(model)),
                    trajectory.name,
                    objective.identity,
                    ref.identity,
                    source_hash(cls),
                    steps,
                    cache_ident,
                    hashlib.sha256(seed.tobytes()).hexdigest(),
                ]
            )
            key = hashlib.sha256(ident.encode()).hexdigest()[:20]
            cache_path = Path(cache_dir) / f"{key}.npz"
            hold.enter_context(computing(cache_path))  # one computes, the others wait
            cached = _load_cached(cache_path, key, steps)
            if cached is not None:
                return dict(zip(COLUMNS, cached, strict=True)), ref.identity
        ref.prepare(model)
        n = model.n_joints
        table = empty
        answers = np.full((steps, n), np.nan)  # the reference's answer at each step it solved
        u_prev = seed.copy() if level == "position" else np.zeros(n)
        qd = np.zeros_like(q) if qd is None else qd
        gain, scheme = feedback_gain, integrator if level == "acceleration" else "explicit"
        for k in range(steps):
            if own_walk:  # the reference's own walk, never the method's answers
                if trajectory.independent:
                    u_prev = seed.copy()
                state = State(u_prev.copy(), np.zeros(n))
            elif level == "position":  # from where the method was: its box
                state = State((seed if k == 0 else q[k - 1]).copy(), np.zeros(n))
                u_prev = state.q.copy() if k == 0 else u_prev
            else:
                state = State(q[k], qd[k])
            sample, warm = trajectory.sample(k), u_prev.copy()
            problem = build_step(
                model, level, objective, sample, state, warm, feedback_gain=gain, integrator=scheme
            )
            try:
                out = ref.step(problem)
            except Exception:  # a reference that fails at a step leaves that step ungraded
                continue
            u = np.asarray(out.solution, dtype=float)
            if out.converged and u.shape == (n,) and np.all(np.isfinite(u)):
                answers[k] = u
                diagnostics = out.diagnostics or {}
                for column in COLUMNS[1:]:
                    table[column][k] = float(diagnostics.get(column, np.nan))
                u_prev = u
        solved = np.flatnonzero(np.all(np.isfinite(answers), axis=1))
        if solved.size:  # the objective at every answer, as one batch
            u = answers[solved]
            state_q = u if level == "position" else q[solved]
            values = objective.value(model, level, state_q, qd[solved], u)
            table["value"][solved] = np.asarray(values, dtype=float)
        if cache_path is not None:
            _store(cache_path, key, np.stack([table[c] for c in COLUMNS]))
        return table, ref.identity


@contextlib.contextmanager
def computing(cache_path: Path) -> Iterator[None]:
    """Hold the lock of the cache entry ``cache_path`` (``.KEY.lock`` beside it, the
    kernel's ``flock``) while it is read and, if missing, computed and stored: scenarios
    graded at the same time in other workers that need the same reference wait for the
    first one's entry instead of computing it again. Where no lock can be taken (no
    ``fcntl``; a read-only cache directory, as in a sandboxed worker) each computes its
    own, as without the lock; the lock goes with its process, even one killed."""
    try:
        import fcntl

        handle = open_lock(real_directory(cache_path.parent) / f".{cache_path.stem}.lock")
    except (ImportError, OSError):
        yield
        return
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX)
        except OSError:
            pass
        yield  # closing the file releases the lock


def _store(cache_path: Path, key: str, values: np.ndarray) -> None:
    """Write a cache entry (values, key, digest and keyed digest; see :func:`_load_cached`)
    atomically, through no link (:func:`rrbench.files.atomic_write`)."""
    buffer = io.BytesIO()
    mac = keyed_digest("reference-values", key, _digest(values)) or ""
    np.savez(
        buffer,
        values=values,
        key=np.array(key),
        digest=np.array(_digest(values)),
        mac=np.array(mac),
    )
    try:
        atomic_write(real_directory(cache_path.parent) / cache_path.name, buffer.getvalue())
    except OSError:  # a read-only run directory (a sandboxed worker): not kept
        pass


def _digest(values: np.ndarray) -> str:
    """sha256 of the values' bytes (float64, C order)."""
    return hashlib.sha256(np.ascontiguousarray(values, dtype=float).tobytes()).hexdigest()


def _load_cached(
    path: Path, key: str, steps: int, rows: int | None = len(COLUMNS)
) -> np.ndarray | None:
    """The cached reference table at ``path``, shape (rows, steps) (a step reference's
    COLUMNS; ``rows`` None: shape (steps,), a path reference's value), or None to
    recompute it.

    A cache file holds the table, its key, the sha256 of the table and their keyed
    digest (:func:`rrbench.files.keyed_digest` of the key and that sha256, under the
    user's key, which its writer holds): one whose key is not the file's name, whose
    table does not match its digests (edited by hand, half written, or rewritten by a
    plugin that recomputed the plain sha256), that is read through a symbolic link, or
    has the wrong shape is not used (and is overwritten).
    """
    try:
        raw = read_no_link(path)
    except OSError:  # missing, or a link
        return None
    try:
        data = np.load(io.BytesIO(raw), allow_pickle=False)
        if not hasattr(data, "files"):  # a bare array (.npy), not a cache entry
            return None
        with data:
            values = np.array(data["values"], dtype=float)
            digest = _digest(values)
            ok = str(data["key"]) == key == path.stem and str(data["digest"]) == digest
            mac = str(data["mac"]) if "mac" in data.files else ""
    except (OSError, ValueError, KeyError, EOFError):
        return None
    if secret() is not None and not verify_digest(mac, "reference-values", key, digest):
        return None
    shape = (steps,) if rows is None else (rows, steps)
    return values if ok and values.shape == shape else None


def optimality_gap(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(phi - phi_ref) / max(1, |phi_ref|) per step; NaN where there is no reference."""
    return (values - reference) / np.maximum(1.0, np.abs(reference))


def gap_verdict(gap: np.ndarray, feasible: np.ndarray) -> dict[str, np.ndarray]:
    """Which steps are graded, and which beat their reference (boolean columns).

    A step is graded when it is feasible, has a reference value and its gap is not
    below -BELOW_REFERENCE_TOL; a feasible step below that is ``below_reference``: the
    reference did not find the optimum there, so the gap means nothing.
    """
    gap = np.asarray(gap, dtype=float)
    feasible = np.asarray(feasible, dtype=bool)
    finite = np.isfinite(gap)
    with np.errstate(invalid="ignore"):
        below = feasible & finite & (gap < -BELOW_REFERENCE_TOL)
    return {"graded": feasible & finite & ~below, "below_reference": below}


def gap_summary(gap: np.ndarray, graded: np.ndarray | None = None) -> dict[str, float]:
    """Fractions of steps within each target of GAP_TARGETS, and the gap's median and max.

    Only ``graded`` steps (default: every step with a finite gap; see
    :func:`gap_verdict`) count: a step without a reference value, an infeasible step
    and a step below its reference count as within no target (censored), and the
    fractions are over all the steps done.
    """
    out: dict[str, float] = {}
    gap = np.asarray(gap, dtype=float)
    n = len(gap)
    mask = np.isfinite(gap) if graded is None else np.asarray(graded, dtype=bool)
    values = gap[mask]
    for target in GAP_TARGETS:
        out[f"gap_within_{target:g}"] = float(np.sum(values <= target) / n) if n else np.nan
    out["graded_fraction"] = float(values.size / n) if n else np.nan
    out["median_gap"] = float(np.median(values)) if values.size else np.nan
    out["max_gap"] = float(np.max(values)) if values.size else np.nan
    return out


def path_reference_for(
    level: str, objective: str, model: Manipulator | None = None
) -> type[Method] | None:
    """The registered whole-path reference for (level, objective name) on ``model``, or None.

    A plugin declares the problems whose whole-path optimum it plans in
    ``path_references`` (``{"position": ("potential",)}``: the least integral of the
    objective along the trajectory, :meth:`~rrbench.method.Method.plan`); the first by name
    that holds on the model (``certifies``) is used.
    """
    return reference_for(level, objective, model, declared="path_references")


def path_reference_integral(
    model: Manipulator,
    trajectory: TaskTrajectory,
    level: str,
    objective: Objective,
    start: np.ndarray,
    integral: Callable[[Resolution], float],
    cache_dir: Path | None = None,
    cache_ident: str = "",
    options: dict[str, object] | None = None,
) -> tuple[float, str]:
    """The whole-path reference's integral from the start configuration ``start``, and its name.

    The reference (:func:`path_reference_for`) runs through the framework's own loop
    (:meth:`~rrbench.method.Method.resolve`); ``integral`` turns its resolution into the
    number (rrbench.run.metrics.path_summary: the framework's ``objective_integral``, NaN
    unless every step is feasible). NaN and "" where there is no reference. Cached in
    ``cache_dir`` like the position-level values: it depends on the model, trajectory,
    objective, start, sources and ``options`` (the reference's parameters: the scenario's
    feedback gain at the integrated levels), never on a method.
    """
    cls = path_reference_for(level, objective.name, model)
    if cls is None or trajectory.independent:
        return np.nan, ""
    ref = cls(**(options or {}))
    start = np.array(start, dtype=float)
    cache_path, key = None, ""
    with contextlib.ExitStack() as hold:
        if cache_dir is not None:
            ident = json.dumps(
                [
                    "path",
                    model.identity,
                    source_hash(type(model)),
                    trajectory.name,
                    objective.identity,
                    level,
                    ref.identity,
                    source_hash(cls),
                    trajectory.n_steps,
                    cache_ident,
                    hashlib.sha256(start.tobytes()).hexdigest(),
                ]
            )
            key = "path-" + hashlib.sha256(ident.encode()).hexdigest()[:20]
            cache_path = Path(cache_dir) / f"{key}.npz"
            hold.enter_context(computing(cache_path))  # one computes, the others wait
            cached = _load_cached(cache_path, key, 1, rows=None)
            if cached is not None:
                return float(cached[0]), ref.identity
        resolution = Method.resolve(ref, model, trajectory, level, objective, start)
        value = float(integral(resolution))
        if cache_path is not None:
            _store(cache_path, key, np.array([value], dtype=float))
        return value, ref.identity


def path_gap(integral: float, reference: float) -> float:
    """(I - I_path) / max(1, |I_path|): a scenario's integral against the whole-path optimum [1]."""
    return float((integral - reference) / max(1.0, abs(reference)))
