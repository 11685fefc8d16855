"""Batch planning: several missions planned in parallel on Dask (``slung plan A B --out-dir``).

Each mission is one task (:func:`plan_task`): the worker plans it, writes the plan into a
private temporary directory (the usual :func:`~slung.io.trajectory_files.write_plan`, so the
output is validated and byte-identical to a single ``slung plan``), optionally plots and
verifies it, and returns the files' bytes. The client writes each mission's files into the
output directory as its task finishes, all of a mission's files at once
(:func:`write_files_atomically`): an interrupted or failed batch leaves complete file sets of
the missions already done and nothing of the others.
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import Any, Callable, Sequence

__all__ = ["plan_missions", "plan_task", "plan_options", "write_files_atomically",
           "failure_code"]


def plan_options(mission: Any) -> Any:
    """:class:`planner.options.PlanOptions` from the mission's ``[planner]`` table."""
    from dynamics.errors import InvalidInputError
    from planner.options import PlanOptions

    if not mission.planner_options:
        return PlanOptions()
    try:
        return PlanOptions().replace(**mission.planner_options)
    except (InvalidInputError, TypeError) as exc:
        raise InvalidInputError(f"{mission.name}: [planner] {' '.join(str(exc).split())}"
                                ) from None


def failure_code(exc: BaseException) -> int:
    """The ``slung`` exit code of a mission's failure (3 input, 4 infeasible, 5 verify, 1)."""
    from dynamics.errors import (
        InfeasibleError,
        InvalidInputError,
        SimulationError,
        SolverError,
    )

    if isinstance(exc, (InvalidInputError, OSError)):
        return 3
    if isinstance(exc, (InfeasibleError, SolverError)):
        return 4
    if isinstance(exc, SimulationError):
        return 5
    return 1


def _failure_text(exc: BaseException) -> str:
    from dynamics.errors import InfeasibleError, SolverError
    from slung.cli.common import failure_message, one_line

    if isinstance(exc, (InfeasibleError, SolverError)):
        kind = "infeasible" if isinstance(exc, InfeasibleError) else "solver failed"
        return f"{kind}: {failure_message(exc)}"
    code = failure_code(exc)
    if code == 1:
        return f"internal error: {type(exc).__name__}: {one_line(exc)}"
    return one_line(exc)


def _summary(result: Any, mission: Any, wall: float) -> str:
    import numpy as np

    s = result.samples()
    solver = result.sidecar().get("solver", {})
    f = np.asarray(s["f"])
    it = solver.get("iterations")
    return (f"duration {float(result.duration):.4f} s, thrust {f.min():.4g}..{f.max():.4g} N "
            f"(limits {mission.limits.thrust_min:g}..{mission.limits.thrust_max:g}), min "
            f"tension {np.min(s['tension']):.4g} N, {solver.get('status', '')}"
            + (f", {it} iterations" if it is not None else "") + f", {wall:.2f} s")


def plan_task(job: dict) -> dict:
    """On a worker: plan ``job["mission"]``; returns the files' bytes or the failure."""
    out: dict = {"index": job["index"], "label": job["label"], "ok": False, "files": {},
                 "summary": "", "verify_text": "", "code": 0, "error": ""}
    t0 = time.perf_counter()
    try:
        mission = job["mission"]
        options = plan_options(mission)
        if job["method"] == "collocation":
            from planner.collocation import plan_collocation

            result = plan_collocation(mission, progress=None, plan_options=options)
        else:
            from planner.api import plan

            result = plan(mission, options, progress=None)
        if getattr(result, "success", True) is False:
            from dynamics.errors import SolverError

            raise SolverError(getattr(result, "message", "planning failed"),
                              status=getattr(result, "status", None))
        with tempfile.TemporaryDirectory(prefix="slung-plan-") as d:
            csv = os.path.join(d, job["stem"] + ".csv")
            _write(result, mission, csv, job, out)
        out["summary"] = _summary(result, mission, time.perf_counter() - t0)
        out["ok"] = out["code"] == 0
    except Exception as exc:  # noqa: BLE001 - every failure is one mission's one-line report
        out.update(ok=False, code=failure_code(exc), error=_failure_text(exc), files={})
    return out


def _write(result: Any, mission: Any, csv: str, job: dict, out: dict) -> None:
    from slung.io.trajectory_files import sidecar_path, write_plan

    write_plan(result, csv)
    paths = {".csv": csv, ".json": sidecar_path(csv)}
    if job.get("plot"):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from slung.viz import plan_figure

        png = os.path.splitext(csv)[0] + ".png"
        fig = plan_figure(result.samples(), result.sidecar(), obstacles=list(mission.obstacles))
        try:
            fig.savefig(png, dpi=120, format="png")
        finally:
            plt.close(fig)
        paths[".png"] = png
    for ext, p in paths.items():
        with open(p, "rb") as fh:
            out["files"][ext] = fh.read()
    if job.get("verify"):
        from slung.verify import verify_file

        report = verify_file(csv)
        out["verify_text"] = report.summary().rstrip()
        if not report.success:
            out.update(code=5, error=f"verification failed: {report.message}")


def write_files_atomically(files: dict[str, bytes]) -> list[str]:
    """Write ``{path: bytes}``: every file to a temporary first, then all renamed; on any
    failure nothing new is left behind (earlier files of the same names stay untouched
    unless the renaming itself fails halfway)."""
    from slung.io.atomic import atomic_target, replace_atomically

    temps: list[tuple[str, str]] = []
    try:
        for path, data in files.items():
            path, tmp = atomic_target(path)
            temps.append((path, tmp))
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        for path, tmp in temps:
            replace_atomically(tmp, path)
    finally:
        for _, tmp in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return list(files)


def plan_missions(jobs: Sequence[dict], out_dir: str, *, scheduler: str | None = None,
                  workers: int | None = None,
                  report: Callable[[dict, list[str]], None] | None = None) -> list[dict]:
    """Plan ``jobs`` (dicts: ``label``, ``mission``, ``stem``, ``method``, ``plot``,
    ``verify``) on Dask and write ``out_dir/<stem>.csv`` (+ ``.json``, ``.png``) for each
    success as it finishes; ``report(outcome, written_paths)`` is called per mission.
    Returns the outcomes (dicts of :func:`plan_task`, without the bytes) in job order."""
    from .cluster import dask_client, run_tasks

    jobs = [dict(j, index=i) for i, j in enumerate(jobs)]
    outcomes: list[dict] = [{} for _ in jobs]

    def done(i: int, res: dict) -> None:
        files = res.pop("files", {})
        written: list[str] = []
        if files:
            stem = os.path.join(out_dir, jobs[i]["stem"])
            try:
                written = write_files_atomically({stem + ext: data for ext, data in files.items()})
            except OSError as exc:
                res.update(ok=False, code=3, error=f"{exc.strerror or exc}: "
                                                   f"{getattr(exc, 'filename', '') or stem}")
        outcomes[i] = res
        if report is not None:
            report(res, written)

    if jobs:
        with dask_client(scheduler, workers) as client:
            run_tasks(client, _plan_batch, [[j] for j in jobs], on_result=lambda i, r: done(
                i, r[0]), name="slung-plan")
    return outcomes


def _plan_batch(jobs: list[dict]) -> list[dict]:
    return [plan_task(j) for j in jobs]
