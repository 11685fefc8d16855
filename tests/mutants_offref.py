"""Mutation check of tests/test_controllers_offref.py (not collected by pytest).

Applies each mutant below to the controllers' source, runs the off-reference tests (and, with
``--existing``, also tests/test_controllers.py and tests/test_verify.py), records which tests
fail, and restores the original source text (also on error or Ctrl-C). Every mutant changes a
term that vanishes on the reference, so the on-reference tests cannot see it.

Usage: ``python tests/mutants_offref.py [--existing]`` from the repository root.
"""

import pathlib
import re
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
CORE = "controllers/core.py"
ERRS = "controllers/errors_so3_s2.py"
FF1 = "Fff = (mQ * l * ca.dot(q, ca.cross(qd, dqd)) * ca.cross(q, dq)"
OMFF = "ca.mtimes(hat(Om), ca.mtimes(RtRc, Om_c))"

#: name -> (file, original text, mutated text)
MUTANTS = {
    # --- the four of the brief
    "eq30 first term: sign flipped": (
        CORE, FF1, "Fff = (-mQ * l * ca.dot(q, ca.cross(qd, dqd)) * ca.cross(q, dq)"),
    "eq30 first term: factor m_Q l dropped": (
        CORE, FF1, "Fff = (ca.dot(q, ca.cross(qd, dqd)) * ca.cross(q, dq)"),
    "eq21 hat(Omega) R^T R_d Omega_d feed-forward dropped": (
        CORE, OMFF, "ca.SX.zeros(3)"),
    "eq16 e_Omega without R^T R_d": (
        ERRS, "return Omega - ca.mtimes(R.T, ca.mtimes(Rd, Omega_d))", "return Omega - Omega_d"),
    # --- more terms that vanish on the reference
    "eq30 first term: q x q' -> q_d x q_d'": (
        CORE, FF1, "Fff = (mQ * l * ca.dot(q, ca.cross(qd, dqd)) * ca.cross(qd, dqd)"),
    "eq30 first term: dropped": (
        CORE, FF1, "Fff = (0 * ca.dot(q, ca.cross(qd, dqd)) * ca.cross(q, dq)"),
    "eq21 hat(Omega) feed-forward: sign flipped": (
        CORE, OMFF, "(-ca.mtimes(hat(Om), ca.mtimes(RtRc, Om_c)))"),
    "eq18 e_dq' = q' - q_d'": (
        ERRS, "return dq - ca.cross(ca.cross(qd, dqd), q)", "return dq - dqd"),
    "eq17 e_q sign flipped": (
        ERRS, "return ca.cross(q, ca.cross(q, qd))", "return -ca.cross(q, ca.cross(q, qd))"),
}

OFFREF = ["tests/test_controllers_offref.py"]
EXISTING = ["tests/test_controllers.py", "tests/test_verify.py"]


def run(files):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        "-rf", *files], cwd=ROOT, capture_output=True, text=True)
    failed = sorted(set(re.findall(r"^FAILED (\S+)", p.stdout, re.M)))
    tail = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else p.stderr[-300:]
    return p.returncode, failed, tail, time.perf_counter() - t0


def summarize(failed):
    """Group failed test ids by test function: ``name[n failing params]``."""
    by = {}
    for f in failed:
        name = f.split("::")[-1].split("[")[0]
        by[name] = by.get(name, 0) + 1
    return ", ".join(f"{k} ({v})" for k, v in sorted(by.items())) or "-"


def main():
    existing = "--existing" in sys.argv
    rc, failed, tail, dt = run(OFFREF)
    assert rc == 0, f"unmutated off-reference tests fail: {tail}"
    print(f"unmutated: {tail} ({dt:.1f} s)\n")
    rows = []
    for name, (rel, old, new) in MUTANTS.items():
        path = ROOT / rel
        src = path.read_text()
        assert src.count(old) == 1, f"{name}: pattern not found exactly once in {rel}"
        try:
            path.write_text(src.replace(old, new))
            rc, failed, tail, dt = run(OFFREF)
            row = [name, "CAUGHT" if rc == 1 and failed else f"NOT CAUGHT (rc {rc})",
                   f"{len(failed)} failed", summarize(failed), f"{dt:.1f} s"]
            if existing:
                rc2, failed2, tail2, dt2 = run(EXISTING)
                row.append(f"existing tests: {tail2} ({summarize(failed2)})")
        finally:
            path.write_text(src)
        rows.append(row)
        print(" | ".join(row), flush=True)
    ok = all(r[1] == "CAUGHT" for r in rows)
    print("\nall mutants caught" if ok else "\nSOME MUTANTS SURVIVED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
