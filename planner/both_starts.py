"""``PlanOptions.free_stage_start = "both"``: the exact-Hessian start of the free stage, run
beside the convexified one.

:class:`ExactStart` is handed to :func:`planner.refine._solve_allocation` as its
``keep_first`` hook: when the convexified solve's first stage (the fixed allocation's optimum)
is done, the hook starts the exact start's free stage and polish from that optimum in a
child process (``python -m planner.both_starts``, :func:`_child_main`: a fresh interpreter,
so a user's script is not run again as with ``multiprocessing``'s spawn) while this process
goes on with the convexified start, when :data:`PARALLEL`, at least two CPUs are usable and
this is not a daemonic worker process (a Dask worker of ``slung plan A B --out-dir``: its
cores are taken); else, or when the child fails (``stats["free_stage_parallel_error"]``),
:meth:`ExactStart.result` solves it in this process afterwards. Either way it is the same
computation from the same numbers (the first stage's optimum is sent as it is; the child pins
its BLAS threads as :func:`planner.api.plan` does), so it gives the same plan bit for bit
(tested). :func:`planner.mintime._both_starts` keeps the shorter plan.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import subprocess
import sys
import tempfile

__all__ = ["ExactStart", "PARALLEL", "SUMMED"]

#: The counters of a plan's ``stats`` that the two starts sum (the exact start's own stats
#: begin at 0 for these; ``planner.mintime._both_starts`` adds them up).
SUMMED = ("iterations", "solve_time_s", "setup_time_s")

#: Run the exact start in a child process beside the convexified one (when possible: see the
#: module docstring). Measured on 2 cores (docs/mintime.md, seventh session of 2026-12-25):
#: zig-zag 16 "both" in 10.4 s wall against 18.3 s in one process (one start: 10.5 s).
PARALLEL = True


def _solve_mod():
    from . import solve

    return solve


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _can_spawn() -> bool:
    return (PARALLEL and _usable_cpus() >= 2
            and not multiprocessing.current_process().daemon)


def _problem(mission, opts, lim, hessian, pr_args):
    """The first stage's problem (``pr_args``: samples per span, passage, extra samples and
    waypoint support of its structure), rebuilt with ``opts``."""
    sps, passage, extra_tau, wp_support = pr_args
    return _solve_mod()._Problem(mission, opts, lim, sps, hessian, passage, extra_tau,
                                 wp_support)


def _run(payload, entry=None):
    """The exact start's ``(plan, stats)`` from ``payload`` (see :meth:`ExactStart.__call__`);
    ``entry``: the first stage's ``done`` entry when in the same process (else rebuilt)."""
    from .nlp import get_solver

    mission, o2, lim, hessian, T, P, tau_wp, before, pr_args, sol, res = payload
    solve = _solve_mod()
    if entry is None:
        pr = _problem(mission, o2, lim, hessian, pr_args)
        sv, _ = get_solver(pr.structure, o2.print_level, o2.max_iter, o2.tol, False, False)
        entry = (pr, sol, res, 0, sv)
    prob = solve._Problem(mission, o2, lim, o2.samples_per_span, hessian)
    st2 = dict(before, **{k: (0 if k == "iterations" else 0.0) for k in SUMMED})
    out = solve._solve_allocation(prob.with_waypoints_at(tau_wp), "min_time", T, P, tau_wp,
                                  False, None, st2, first=entry)
    return out, st2


def _child_main() -> int:
    """``python -m planner.both_starts PAYLOAD``: :func:`_run` on the pickled payload file,
    the pickled ``("ok", result)`` or ``("error", message)`` written to stdout (the C
    libraries' own output, if any, goes to stderr). A fresh interpreter, not
    ``multiprocessing``: the parent's ``__main__`` (a user's script) is not run again."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    try:
        from .ipopt import pin_blas_threads

        with open(sys.argv[1], "rb") as f:
            payload = pickle.load(f)
        pin_blas_threads()
        msg = ("ok", _run(payload))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which solves again
        msg = ("error", f"{type(exc).__name__}: {exc}")
    pickle.dump(msg, out)
    out.close()
    return 0


class ExactStart:
    """The exact-Hessian start of one allocation (``keep_first`` hook, then :meth:`result`).

    Parameters
    ----------
    mission, opts, lim, hessian
        As the convexified solve's problem; ``opts`` is replaced by
        ``free_stage_start = "exact"``.
    guess : tuple
        ``(T, P, tau_wp)``: the duration guess, the load control points and the allocation
        the first stage started from.
    before : dict
        ``stats`` before the convexified solve (the exact start's stats start from it).
    """

    def __init__(self, mission, opts, lim, hessian, guess, before):
        self._head = (mission, opts.replace(free_stage_start="exact"), lim, hessian, *guess,
                      dict(before))
        self.entry = None
        self.payload = None
        self.parallel = False        # whether the exact start ran in a spawned process
        self.error = None            # the spawned process' failure (then solved here)
        self._proc = self._path = None

    def __call__(self, entry) -> None:
        """The first stage is done (``entry``: its ``done`` entry of
        :func:`planner.refine._solve_allocation`): start the exact start beside it."""
        pr, sol, res = entry[:3]
        st = pr.structure
        keep = ("x", "lam_x", "lam_g", "f", "status", "iterations", "tau_wp", "success")
        self.entry = entry
        self.payload = (*self._head, (pr.samples_per_span, st.passage, st.extra_tau,
                                      st.wp_support),
                        sol, {k: res[k] for k in keep if k in res})
        if not _can_spawn():
            return
        try:
            fd, self._path = tempfile.mkstemp(prefix="slung-exact-", suffix=".pkl")
            with os.fdopen(fd, "wb") as f:
                pickle.dump(self.payload, f)
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(
                [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "planner.both_starts", self._path], env=env,
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        except (OSError, pickle.PicklingError, ValueError) as exc:   # no child: solve it here
            self.error = f"{type(exc).__name__}: {exc}"
            self.close()

    def result(self):
        """``((trajectory, margins, res), stats)`` of the exact start (trajectory None when
        it failed); from the spawned process, or solved here now."""
        if self.entry is None:
            raise RuntimeError("ExactStart.result before the first stage was done")
        if self._proc is not None:
            try:
                data, _ = self._proc.communicate()
                tag, out = pickle.loads(data) if data else (
                    "error", f"the child process exited with {self._proc.returncode}")
            except (OSError, EOFError, pickle.UnpicklingError) as exc:
                tag, out = "error", f"{type(exc).__name__}: {exc}"
            finally:
                self.close()
            if tag == "ok":
                self.parallel = True
                return out
            self.error = out
        return _run(self.payload, self.entry)

    def close(self) -> None:
        """End the child process (after its result, or when the plan is abandoned) and remove
        its payload file."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()
        path, self._path = self._path, None
        if path is not None:
            try:
                os.remove(path)
            except OSError:
                pass


if __name__ == "__main__":
    sys.exit(_child_main())
